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
from .gimbal import dcm_pair_rate
from .jit import kernel, mat9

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
    for k in range(C.shape[0]):
        gx, gy, gz = gravity_row(r[k, 0], r[k, 1], r[k, 2])
        fx = a[k, 0] - gx - 2.0 * OMEGA_IE * v[k, 1]
        fy = a[k, 1] - gy + 2.0 * OMEGA_IE * v[k, 0]
        fz = a[k, 2] - gz
        for m in range(3):
            w[k, m] = w_eb[k, m] + OMEGA_IE * C[k, 2, m]
            f[k, m] = C[k, 0, m] * fx + C[k, 1, m] * fy + C[k, 2, m] * fz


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
    for k in range(start.shape[0]):
        for m in range(3):
            out[k, m] = dt_s * (wt[0] * start[k, m] + wt[1] * interior[k, 0, m] + wt[2] * interior[k, 1, m]
                                + wt[3] * end[k, m]) / 2.0


def paper_kinematics(
    C_b_e: Array, v_e: Array, r_e: Array, old: tuple[Array, Array, Array], dt_s: float
) -> tuple[Array, Array]:
    """Eqs (9)–(16) over consecutive grid samples.

    C_b_e (N, 3, 3), v_e, r_e (N, 3): IMU pose at the interval ends; ``old`` = (C_b_e, v_e, r_e)
    at the interval starts (N, ...). Returns (f_ib_b, omega_ib_b) (N, 3), average over each interval.
    """
    n = C_b_e.shape[0]
    f, w = np.empty((n, 3)), np.empty((n, 3))
    args = (C_b_e, v_e, r_e, *old)
    _paper_kinematics_rows(*(np.ascontiguousarray(x, dtype=float) for x in args), float(dt_s), f, w)
    return f, w


@kernel
def _paper_kinematics_rows(C, v, r, C_old, v_old, r_old, dt_s, f, w):  # pragma: no cover - compiled
    a_ie = OMEGA_IE * dt_s
    ce, se = np.cos(a_ie), np.sin(a_ie)
    M = np.empty((3, 3))  # ave_C, eqs (13)-(16)
    for k in range(C.shape[0]):
        Co = C_old[k]
        Ce = (ce * Co[0, 0] + se * Co[1, 0], ce * Co[0, 1] + se * Co[1, 1], ce * Co[0, 2] + se * Co[1, 2],  # eq (9)
              -se * Co[0, 0] + ce * Co[1, 0], -se * Co[0, 1] + ce * Co[1, 1], -se * Co[0, 2] + ce * Co[1, 2],
              Co[2, 0], Co[2, 1], Co[2, 2])
        ax, ay, az = dcm_pair_rate(mat9(C, k), Ce, 1.0, 2e-5)  # eq (10): alpha_ib_b (rad)
        w[k, 0], w[k, 1], w[k, 2] = ax / dt_s, ay / dt_s, az / dt_s
        gx, gy, gz = gravity_row(r_old[k, 0], r_old[k, 1], r_old[k, 2])
        fx = (v[k, 0] - v_old[k, 0]) / dt_s - gx - 2.0 * OMEGA_IE * v_old[k, 1]  # eq (11)
        fy = (v[k, 1] - v_old[k, 1]) / dt_s - gy + 2.0 * OMEGA_IE * v_old[k, 0]
        fz = (v[k, 2] - v_old[k, 2]) / dt_s - gz
        mag2 = ax * ax + ay * ay + az * az
        mag = np.sqrt(mag2)
        c1, c2 = 0.0, 0.0
        if mag > 1e-8:
            c1 = (1.0 - np.cos(mag)) / mag2
            c2 = (1.0 - np.sin(mag) / mag) / mag2
        # eq (15): C_avg = I + c1 A + c2 A², with A² = alpha alpha^T - |alpha|² I for A = [alpha ×]
        d = 1.0 - c2 * mag2
        B00, B01, B02 = d + c2 * ax * ax, -c1 * az + c2 * ax * ay, c1 * ay + c2 * ax * az
        B10, B11, B12 = c1 * az + c2 * ay * ax, d + c2 * ay * ay, -c1 * ax + c2 * ay * az
        B20, B21, B22 = -c1 * ay + c2 * az * ax, c1 * ax + c2 * az * ay, d + c2 * az * az
        for i in range(3):  # eq (14): ave_C = C_old C_avg - 0.5 [alpha_ie ×] C_old
            M[i, 0] = Co[i, 0] * B00 + Co[i, 1] * B10 + Co[i, 2] * B20
            M[i, 1] = Co[i, 0] * B01 + Co[i, 1] * B11 + Co[i, 2] * B21
            M[i, 2] = Co[i, 0] * B02 + Co[i, 1] * B12 + Co[i, 2] * B22
        for j in range(3):
            M[0, j] += 0.5 * a_ie * Co[1, j]
            M[1, j] -= 0.5 * a_ie * Co[0, j]
        # eq (13): f_ib_b = ave_C^-1 f_ib_e (Cramer's rule: ave_C is within ~1e-8 of a rotation)
        c0x = M[1, 1] * M[2, 2] - M[2, 1] * M[1, 2]
        c0y = M[2, 1] * M[0, 2] - M[0, 1] * M[2, 2]
        c0z = M[0, 1] * M[1, 2] - M[1, 1] * M[0, 2]
        c1x = M[1, 2] * M[2, 0] - M[2, 2] * M[1, 0]
        c1y = M[2, 2] * M[0, 0] - M[0, 2] * M[2, 0]
        c1z = M[0, 2] * M[1, 0] - M[1, 2] * M[0, 0]
        c2x = M[1, 0] * M[2, 1] - M[2, 0] * M[1, 1]
        c2y = M[2, 0] * M[0, 1] - M[0, 0] * M[2, 1]
        c2z = M[0, 0] * M[1, 1] - M[1, 0] * M[0, 1]
        det = M[0, 0] * c0x + M[1, 0] * c0y + M[2, 0] * c0z
        f[k, 0] = (c0x * fx + c0y * fy + c0z * fz) / det
        f[k, 1] = (c1x * fx + c1y * fy + c1z * fz) / det
        f[k, 2] = (c2x * fx + c2y * fy + c2z * fz) / det


__all__ = ["exact_rates", "integrate_lobatto", "interior_node_times", "paper_kinematics"]
