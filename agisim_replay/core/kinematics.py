"""True interval-average specific force and angular rate of the IMU (paper §3.3, DESIGN §4).

* :func:`exact_rates` / :func:`integrate_nodes`: instantaneous omega_ibI_bI and f_ibI_bI from
  the continuous-time IMU state, integrated over each interval with Gauss–Legendre nodes
  (dtheta = ∫ omega dt, dv = ∫ f dt in each instant's axes; no coning/sculling terms).
* :func:`paper_kinematics`: eqs (9)–(16), Groves' ``Kinematics_ECEF`` on successive poses.
"""

from __future__ import annotations

import numpy as np

from ..records import PlatformState
from .earth import OMEGA_IE, gravity_row
from .gimbal import _SERIES_X, _skew_of_delta, _small_angle_scale, dcm_pair_rate
from .jit import BLOCK, SOA, get3, get9, inline_kernel, kernel, mat9, mul9, put3, put9

Array = np.ndarray

#: Gauss–Lobatto nodes on [-1, 1] and weights (4 nodes, the end points shared with the
#: neighbouring intervals: exact for polynomials of degree 5; for a 1.6 rad/s sinusoid at
#: 100 Hz the relative quadrature error is ~(w dt)^6 / 1.5e6 ≈ 1e-17)
LOB_X = np.array([-1.0, -1.0 / np.sqrt(5.0), 1.0 / np.sqrt(5.0), 1.0])
LOB_W = np.array([1.0 / 6.0, 5.0 / 6.0, 5.0 / 6.0, 1.0 / 6.0])


def exact_rates(s: PlatformState) -> tuple[Array, Array]:
    """Instantaneous (f_ib_b, omega_ib_b) (N, 3) of the frame whose ECEF state is ``s``.

    omega_ib_b = omega_eb_b + C_e_b omega_ie_e; f_ib_b = C_e_b (a_eb_e + 2 Omega_ie v_eb_e - g_e(r)).
    """
    f, w = np.empty((len(s), 3)), np.empty((len(s), 3))
    args = (s.C_b_e, s.r_e, s.v_e, s.a_e, s.omega_eb_b)
    _exact_rates_rows(*(np.ascontiguousarray(x, dtype=float) for x in args), f, w)
    return f, w


@kernel
def _exact_rates_rows(C, r, v, a, w_eb, f, w):  # pragma: no cover - compiled
    """:func:`exact_rates` into f, w (N, 3) from C_b_e (N, 3, 3), r_e, v_e, a_e, omega_eb_b (N, 3)."""
    for k in range(C.shape[0]):
        (f[k, 0], f[k, 1], f[k, 2], w[k, 0], w[k, 1], w[k, 2]) = exact_rates_row(
            (r[k, 0], r[k, 1], r[k, 2]), (v[k, 0], v[k, 1], v[k, 2]), (a[k, 0], a[k, 1], a[k, 2]), mat9(C, k),
            (w_eb[k, 0], w_eb[k, 1], w_eb[k, 2]))


@inline_kernel
def exact_rates_row(r, v, a, C, w_eb):  # pragma: no cover - compiled
    """One row of :func:`exact_rates` (callable from other kernels): (f_ib_b, omega_ib_b) as a 6-tuple from r_e, v_e, a_e,
    omega_eb_b (3-tuples) and C_b_e (row-major 9-tuple)."""
    c00, c01, c02, c10, c11, c12, c20, c21, c22 = C
    gx, gy, gz = gravity_row(r[0], r[1], r[2])
    fx = a[0] - gx - 2.0 * OMEGA_IE * v[1]
    fy = a[1] - gy + 2.0 * OMEGA_IE * v[0]
    fz = a[2] - gz
    return (c00 * fx + c10 * fy + c20 * fz, c01 * fx + c11 * fy + c21 * fz, c02 * fx + c12 * fy + c22 * fz,
            w_eb[0] + OMEGA_IE * c20, w_eb[1] + OMEGA_IE * c21, w_eb[2] + OMEGA_IE * c22)


def interior_node_times(t_end_s: Array, dt_s: float) -> Array:
    """The two interior Lobatto node times (N, 2) of each interval [t_end - dt, t_end]."""
    return (t_end_s - 0.5 * dt_s)[:, None] + (0.5 * dt_s) * LOB_X[None, 1:3]


def integrate_lobatto(start: Array, interior: Array, end: Array, dt_s: float) -> Array:
    """∫ over each interval from values at its start (N, 3), interior nodes (N, 2, 3), end (N, 3)."""
    out = np.empty(np.shape(start))
    _lobatto_rows(*(np.ascontiguousarray(x, dtype=float) for x in (start, interior, end)), float(dt_s), LOB_W, out)
    return out


@kernel
def _lobatto_rows(start, interior, end, dt_s, wt, out):  # pragma: no cover - compiled
    """:func:`integrate_lobatto` into out (N, 3) with the weights wt (:data:`LOB_W`)."""
    for k in range(start.shape[0]):
        for m in range(3):
            out[k, m] = lobatto(dt_s, wt, start[k, m], interior[k, 0, m], interior[k, 1, m], end[k, m])


@inline_kernel
def lobatto(dt_s, wt, y0, y1, y2, y3):  # pragma: no cover - compiled
    """∫ over one interval of length dt_s from the values y0..y3 at its 4 Lobatto nodes, weights
    wt (:data:`LOB_W`); callable from other kernels."""
    return dt_s * (wt[0] * y0 + wt[1] * y1 + wt[2] * y2 + wt[3] * y3) / 2.0


@kernel
def rodrigues_terms(mag2: float) -> tuple[float, float]:  # pragma: no cover - compiled
    """(1 - cos m) / m² and (1 - sin(m)/m) / m² for m = sqrt(mag2) (rad), both 0 for m <= 1e-8
    (eq 14's epsilon): below m = 0.1 by :func:`_rodrigues_series`, beyond by the direct forms."""
    if mag2 < _RODRIGUES_SERIES:
        return _rodrigues_series(mag2)
    mag = np.sqrt(mag2)
    return (1.0 - np.cos(mag)) / mag2, (1.0 - np.sin(mag) / mag) / mag2


#: below m² = 1e-2 the series of :func:`_rodrigues_series` are exact to rounding
_RODRIGUES_SERIES = 1e-2


@kernel
def _rodrigues_series(u: float) -> tuple[float, float]:  # pragma: no cover - compiled
    """Eq (15)'s terms at m² = u < 1e-2 by their series, branch free; 0 at m <= 1e-8. Exact to
    rounding there (the first dropped terms, m¹⁰/12! and m¹⁰/13!, are < 5e-19 of the sums) and
    free of the direct forms' cancellation (a relative error of ~1e-16/m²)."""
    c1 = 0.5 - u * (1.0 / 24.0 - u * (1.0 / 720.0 - u * (1.0 / 40320.0 - u * (1.0 / 3628800.0))))
    c2 = 1.0 / 6.0 - u * (1.0 / 120.0 - u * (1.0 / 5040.0 - u * (1.0 / 362880.0 - u * (1.0 / 39916800.0))))
    tiny = u <= 1e-16
    return (0.0 if tiny else c1), (0.0 if tiny else c2)


def paper_kinematics(
    C_b_e: Array, v_e: Array, r_e: Array, prev: tuple[Array, Array, Array], dt_s: float
) -> tuple[Array, Array]:
    """Eqs (9)–(16) over consecutive grid samples.

    C_b_e (N, 3, 3), v_e, r_e (N, 3): IMU pose (ECEF) at the grid instants; ``prev`` = (C_b_e
    (3, 3), v_e (3,), r_e (3,)) at the instant before the first, so that interval k runs from
    sample k-1 to sample k. Returns (f_ib_b, omega_ib_b) (N, 3), the average over each interval.
    """
    n = C_b_e.shape[0]
    f, w = np.empty((n, 3)), np.empty((n, 3))
    args = (C_b_e, v_e, r_e, *prev)
    _paper_kinematics_rows(*(np.ascontiguousarray(x, dtype=float) for x in args), float(dt_s), f, w)
    return f, w


# work buffer: the pose (C_b_e, v_e, r_e) of sample k at column k + 1 (column 0: the sample
# before the block); at column k the interval's alpha_ib_b and eq (15)'s two terms
_KC, _KV, _KR, _KA, _KT, _K_SIZE = 0, 9, 12, 15, 18, 20


@kernel
def _paper_kinematics_rows(C, v, r, C0, v0, r0, dt_s, f, w):  # pragma: no cover - compiled
    """Blocks of rows in a work buffer (core.jit), in loops over rows that LLVM vectorises:
    every interval's rotation by the small-angle forms, the rare wide ones again by the
    general forms, then the specific force of every interval."""
    a_ie = OMEGA_IE * dt_s
    ce, se = np.cos(a_ie), np.sin(a_ie)
    h = 0.5 * a_ie
    n = C.shape[0]
    X = np.empty(_K_SIZE * SOA)
    put9(X, _KC, 0, mat9(C0.reshape(1, 3, 3), 0))
    put3(X, _KV, 0, (v0[0], v0[1], v0[2]))
    put3(X, _KR, 0, (r0[0], r0[1], r0[2]))
    for b0 in range(0, n, BLOCK):
        m = min(BLOCK, n - b0)
        for k in range(m):
            q = b0 + k
            put9(X, _KC, k + 1, mat9(C, q))
            put3(X, _KV, k + 1, (v[q, 0], v[q, 1], v[q, 2]))
            put3(X, _KR, k + 1, (r[q, 0], r[q, 1], r[q, 2]))
        wide = 0
        for k in range(m):
            sx, sy, sz, x = _skew_of_delta(get9(X, _KC, k + 1), _earth_turned(get9(X, _KC, k), ce, se))  # eqs (9)-(10)
            scale = 0.5 * _small_angle_scale(x, 2e-5)
            ax, ay, az = sx * scale, sy * scale, sz * scale  # alpha_ib_b (rad)
            mag2 = ax * ax + ay * ay + az * az
            put3(X, _KA, k, (ax, ay, az))
            X[_KT * SOA + k], X[(_KT + 1) * SOA + k] = _rodrigues_series(mag2)
            wide += 0 if (x < _SERIES_X and mag2 < _RODRIGUES_SERIES) else 1
        if wide:
            for k in range(m):  # only those rows (a row's result never depends on its block)
                C_new, C_old = get9(X, _KC, k + 1), _earth_turned(get9(X, _KC, k), ce, se)
                ax, ay, az = dcm_pair_rate(C_new, C_old, 1.0, 2e-5)
                mag2 = ax * ax + ay * ay + az * az
                if _skew_of_delta(C_new, C_old)[3] >= _SERIES_X or mag2 >= _RODRIGUES_SERIES:
                    put3(X, _KA, k, (ax, ay, az))
                    X[_KT * SOA + k], X[(_KT + 1) * SOA + k] = rodrigues_terms(mag2)
        for k in range(m):
            q = b0 + k
            o00, o01, o02, o10, o11, o12, o20, o21, o22 = get9(X, _KC, k)  # C_b_e at the interval start
            vo0, vo1, vo2 = get3(X, _KV, k)
            ro0, ro1, ro2 = get3(X, _KR, k)
            gx, gy, gz = gravity_row(ro0, ro1, ro2)
            vn0, vn1, vn2 = get3(X, _KV, k + 1)
            fx = (vn0 - vo0) / dt_s - gx - 2.0 * OMEGA_IE * vo1  # eq (11)
            fy = (vn1 - vo1) / dt_s - gy + 2.0 * OMEGA_IE * vo0
            fz = (vn2 - vo2) / dt_s - gz
            ax, ay, az = get3(X, _KA, k)
            c1, c2 = X[_KT * SOA + k], X[(_KT + 1) * SOA + k]
            mag2 = ax * ax + ay * ay + az * az
            # eq (15): C_avg = I + c1 A + c2 A², with A² = alpha alpha^T - |alpha|² I for A = [alpha ×]
            d = 1.0 - c2 * mag2
            B = (d + c2 * ax * ax, -c1 * az + c2 * ax * ay, c1 * ay + c2 * ax * az,
                 c1 * az + c2 * ay * ax, d + c2 * ay * ay, -c1 * ax + c2 * ay * az,
                 -c1 * ay + c2 * az * ax, c1 * ax + c2 * az * ay, d + c2 * az * az)
            # eq (14): ave_C = C_old C_avg - 0.5 [alpha_ie ×] C_old
            m00, m01, m02, m10, m11, m12, m20, m21, m22 = mul9((o00, o01, o02, o10, o11, o12, o20, o21, o22), B)
            m00, m01, m02 = m00 + h * o10, m01 + h * o11, m02 + h * o12
            m10, m11, m12 = m10 - h * o00, m11 - h * o01, m12 - h * o02
            # eq (13): f_ib_b = ave_C^-1 f_ib_e (Cramer's rule: ave_C is within ~1e-8 of a rotation)
            c0x, c0y, c0z = m11 * m22 - m21 * m12, m21 * m02 - m01 * m22, m01 * m12 - m11 * m02
            c1x, c1y, c1z = m12 * m20 - m22 * m10, m22 * m00 - m02 * m20, m02 * m10 - m12 * m00
            c2x, c2y, c2z = m10 * m21 - m20 * m11, m20 * m01 - m00 * m21, m00 * m11 - m10 * m01
            det = m00 * c0x + m10 * c0y + m20 * c0z
            f[q, 0] = (c0x * fx + c0y * fy + c0z * fz) / det
            f[q, 1] = (c1x * fx + c1y * fy + c1z * fz) / det
            f[q, 2] = (c2x * fx + c2y * fy + c2z * fz) / det
            w[q, 0], w[q, 1], w[q, 2] = ax / dt_s, ay / dt_s, az / dt_s
        put9(X, _KC, 0, get9(X, _KC, m))  # the block's last sample starts the next block
        put3(X, _KV, 0, get3(X, _KV, m))
        put3(X, _KR, 0, get3(X, _KR, m))


@kernel
def _earth_turned(C, ce, se):  # pragma: no cover - compiled
    """Eq (9): C_Earth C for the earth's turn over the interval (cos ce, sin se about z)."""
    o00, o01, o02, o10, o11, o12, o20, o21, o22 = C
    return (ce * o00 + se * o10, ce * o01 + se * o11, ce * o02 + se * o12,
            -se * o00 + ce * o10, -se * o01 + ce * o11, -se * o02 + ce * o12, o20, o21, o22)


__all__ = ["exact_rates", "integrate_lobatto", "interior_node_times", "paper_kinematics"]
