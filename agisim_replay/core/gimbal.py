"""Gimbal chain b_c -> g_P -> g_T -> g_R -> b_I (paper §3.2, DESIGN §3).

Two modes:

* ``exact``: the rigid-body chain on the continuous-time trajectory — each link carries the
  full ECEF state (position, velocity, acceleration, attitude, rate, angular acceleration)
  using the joint angle and its analytic derivatives (:func:`exact_chain`).
* ``paper``: eqs (1)–(8) exactly as written — LLA position through the Jacobian M_p, NED
  velocity through a backward-difference rate per junction (:func:`paper_chain`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..records import GeodeticPose, GimbalAngles, GimbalGeometry, PlatformState
from . import earth
from .earth import E2, R_0
from .jit import BLOCK, SOA, get3, get9, kernel, mat9, mul9, put3, put9, sincos, sincos_into, store9

Array = np.ndarray

#: joint axis of each gimbal link (pan about z, tilt about y, roll about x)
JOINT_AXES = (2, 1, 0)


# ----------------------------------------------------------------------------- exact mode


def exact_chain(platform: PlatformState, angles: GimbalAngles, geometry: GimbalGeometry) -> PlatformState:
    """IMU body frame b_I state from the platform b_c state and the joint angles (exact mode).

    Per link b1 -> b2 with lever arm l (in b1) and joint rotation C = C_b2_b1 (about the joint
    axis u by theta, or the fixed mounting):

        r2 = r1 + C1 l;  v2 = v1 + C1 (w1 × l);  a2 = a1 + C1 (al1 × l + w1 × (w1 × l))
        C2 = C1 C;  w2 = C^T w1 + theta' u;  al2 = C^T al1 - theta' u × (C^T w1) + theta'' u
    """
    n = len(platform)
    levers, M, mount = geometry.levers, geometry.C_bI_gR, geometry.has_mounting
    r2, v2, a2, w2, al2 = (np.empty((n, 3)) for _ in range(5))
    C2 = np.empty((n, 3, 3))
    args = (platform.r_e, platform.v_e, platform.a_e, platform.C_b_e, platform.omega_eb_b, platform.alpha_eb_b,
            *sincos(angles.theta_rad), angles.theta_dot, angles.theta_ddot)
    _exact_chain_rows(*(np.ascontiguousarray(x, dtype=float) for x in args), levers, M, mount,
                      r2, v2, a2, C2, w2, al2)
    return PlatformState(platform.t_s, r2, v2, a2, C2, w2, al2)


# A rigid frame's state in the kernels: a tuple (r, v, a, C row-major, w, al) of 24 floats
# (values, not arrays: no allocation or reference counting per row).


@kernel
def _lever_arm(st, lx, ly, lz):  # pragma: no cover - compiled
    """The state of the point at lever arm l (in the frame) rigidly attached to the frame
    (branch free, so that loops over rows vectorise: a zero arm adds exact zeros)."""
    (r0, r1, r2, v0, v1, v2, a0, a1, a2, c00, c01, c02, c10, c11, c12, c20, c21, c22,
     w0, w1, w2, b0, b1, b2) = st
    qx, qy, qz = w1 * lz - w2 * ly, w2 * lx - w0 * lz, w0 * ly - w1 * lx  # w × l
    ux = b1 * lz - b2 * ly + w1 * qz - w2 * qy  # al × l + w × (w × l)
    uy = b2 * lx - b0 * lz + w2 * qx - w0 * qz
    uz = b0 * ly - b1 * lx + w0 * qy - w1 * qx
    return (r0 + (c00 * lx + c01 * ly + c02 * lz), r1 + (c10 * lx + c11 * ly + c12 * lz),
            r2 + (c20 * lx + c21 * ly + c22 * lz),
            v0 + (c00 * qx + c01 * qy + c02 * qz), v1 + (c10 * qx + c11 * qy + c12 * qz),
            v2 + (c20 * qx + c21 * qy + c22 * qz),
            a0 + (c00 * ux + c01 * uy + c02 * uz), a1 + (c10 * ux + c11 * uy + c12 * uz),
            a2 + (c20 * ux + c21 * uy + c22 * uz),
            c00, c01, c02, c10, c11, c12, c20, c21, c22, w0, w1, w2, b0, b1, b2)


@kernel
def _joint(st, axis, c, s, d, dd):  # pragma: no cover - compiled
    """Rotate the frame about its own axis u (0 x, 1 y, 2 z) by an angle with cos c, sin s,
    rate d and acceleration dd: C <- C R, w <- R^T w + d u, al <- R^T al - d u × (R^T w) + dd u."""
    (r0, r1, r2, v0, v1, v2, a0, a1, a2, c00, c01, c02, c10, c11, c12, c20, c21, c22,
     w0, w1, w2, b0, b1, b2) = st
    R = _axis_rot9(axis, c, s)
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = R
    C = mul9((c00, c01, c02, c10, c11, c12, c20, c21, c22), R)
    x0, x1, x2 = m00 * w0 + m10 * w1 + m20 * w2, m01 * w0 + m11 * w1 + m21 * w2, m02 * w0 + m12 * w1 + m22 * w2
    y0, y1, y2 = m00 * b0 + m10 * b1 + m20 * b2, m01 * b0 + m11 * b1 + m21 * b2, m02 * b0 + m12 * b1 + m22 * b2
    u0, u1, u2 = (1.0 if axis == 0 else 0.0), (1.0 if axis == 1 else 0.0), (1.0 if axis == 2 else 0.0)
    return (r0, r1, r2, v0, v1, v2, a0, a1, a2, *C,
            x0 + d * u0, x1 + d * u1, x2 + d * u2,
            y0 - d * (u1 * x2 - u2 * x1) + dd * u0,
            y1 - d * (u2 * x0 - u0 * x2) + dd * u1,
            y2 - d * (u0 * x1 - u1 * x0) + dd * u2)


@kernel
def _mounting(st, M):  # pragma: no cover - compiled
    """Fixed rotation M = C_b2_b1 (3, 3): C <- C M, w <- M^T w, al <- M^T al."""
    (r0, r1, r2, v0, v1, v2, a0, a1, a2, c00, c01, c02, c10, c11, c12, c20, c21, c22,
     w0, w1, w2, b0, b1, b2) = st
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = (M[0, 0], M[0, 1], M[0, 2], M[1, 0], M[1, 1], M[1, 2],
                                                    M[2, 0], M[2, 1], M[2, 2])
    return (r0, r1, r2, v0, v1, v2, a0, a1, a2,
            c00 * m00 + c01 * m10 + c02 * m20, c00 * m01 + c01 * m11 + c02 * m21, c00 * m02 + c01 * m12 + c02 * m22,
            c10 * m00 + c11 * m10 + c12 * m20, c10 * m01 + c11 * m11 + c12 * m21, c10 * m02 + c11 * m12 + c12 * m22,
            c20 * m00 + c21 * m10 + c22 * m20, c20 * m01 + c21 * m11 + c22 * m21, c20 * m02 + c21 * m12 + c22 * m22,
            m00 * w0 + m10 * w1 + m20 * w2, m01 * w0 + m11 * w1 + m21 * w2, m02 * w0 + m12 * w1 + m22 * w2,
            m00 * b0 + m10 * b1 + m20 * b2, m01 * b0 + m11 * b1 + m21 * b2, m02 * b0 + m12 * b1 + m22 * b2)


# work buffer of the exact chain: the frame state (24 components: :func:`_get_state`) and per
# joint (pan, tilt, roll) its cos, sin, rate and acceleration (12)
_X_JOINT, _X_SIZE = 24, 36


@kernel
def _exact_chain_rows(r1, v1, a1, C1, w1, al1, s_th, c_th, th_d, th_dd, levers, M, mount,
                      r2, v2, a2, C2, w2, al2):  # pragma: no cover - compiled
    """Over blocks of rows: the platform states and joint angles are copied into a work
    buffer, the chain runs in one loop over the block's rows (rows are independent: LLVM
    vectorises it; per row the links are a serial, latency-bound chain) and the IMU states
    are copied out."""
    n = r1.shape[0]
    X = np.empty(_X_SIZE * SOA)
    l0, l1, l2, l3 = levers[0], levers[1], levers[2], levers[3]
    for b0 in range(0, n, BLOCK):
        m = min(BLOCK, n - b0)
        for k in range(m):
            r = b0 + k
            _put_state(X, k, (r1[r, 0], r1[r, 1], r1[r, 2], v1[r, 0], v1[r, 1], v1[r, 2], a1[r, 0], a1[r, 1],
                              a1[r, 2], *mat9(C1, r), w1[r, 0], w1[r, 1], w1[r, 2], al1[r, 0], al1[r, 1], al1[r, 2]))
            for j in range(3):
                c = _X_JOINT + 4 * j
                X[c * SOA + k], X[(c + 1) * SOA + k] = c_th[r, j], s_th[r, j]
                X[(c + 2) * SOA + k], X[(c + 3) * SOA + k] = th_d[r, j], th_dd[r, j]
        for k in range(m):  # JOINT_AXES: pan about z, tilt about y, roll about x
            st = _joint(_lever_arm(_get_state(X, k), l0[0], l0[1], l0[2]), 2, *_get_joint(X, 0, k))
            st = _joint(_lever_arm(st, l1[0], l1[1], l1[2]), 1, *_get_joint(X, 1, k))
            st = _joint(_lever_arm(st, l2[0], l2[1], l2[2]), 0, *_get_joint(X, 2, k))
            _put_state(X, k, st)
        if mount:  # else identity mounting at the roll origin: b_I == g_R
            for k in range(m):
                _put_state(X, k, _mounting(_lever_arm(_get_state(X, k), l3[0], l3[1], l3[2]), M))
        for k in range(m):
            r = b0 + k
            (r2[r, 0], r2[r, 1], r2[r, 2], v2[r, 0], v2[r, 1], v2[r, 2], a2[r, 0], a2[r, 1], a2[r, 2],
             c00, c01, c02, c10, c11, c12, c20, c21, c22,
             w2[r, 0], w2[r, 1], w2[r, 2], al2[r, 0], al2[r, 1], al2[r, 2]) = _get_state(X, k)
            store9(C2, r, (c00, c01, c02, c10, c11, c12, c20, c21, c22))


@kernel
def chain_links(st, pan, tilt, roll, l0, l1, l2):  # pragma: no cover - compiled
    """One frame state (24-tuple, as in :func:`_lever_arm`) carried from b_c through the pan,
    tilt and roll links (JOINT_AXES) to g_R, for kernels that step one row at a time; each
    joint as (cos, sin, rate, acceleration), lever arms l0, l1, l2 (3,) m; the fixed mounting
    (:func:`_mounting` after the lever arm l3) is the caller's. (:func:`_exact_chain_rows`
    writes the same three links in its loop: behind a call the loop does not vectorise.)"""
    st = _joint(_lever_arm(st, l0[0], l0[1], l0[2]), 2, *pan)
    st = _joint(_lever_arm(st, l1[0], l1[1], l1[2]), 1, *tilt)
    return _joint(_lever_arm(st, l2[0], l2[1], l2[2]), 0, *roll)


@kernel
def _get_joint(X, j, k):  # pragma: no cover - compiled
    """Joint j's (cos, sin, rate, acceleration) of row k from the exact chain's work buffer."""
    c = _X_JOINT + 4 * j
    return X[c * SOA + k], X[(c + 1) * SOA + k], X[(c + 2) * SOA + k], X[(c + 3) * SOA + k]


@kernel
def _get_state(X, k):  # pragma: no cover - compiled
    """Row k's frame state, the 24-tuple (r, v, a, C row-major, w, al), from a work buffer."""
    return (*get9(X, 0, k), *get9(X, 9, k), *get3(X, 18, k), *get3(X, 21, k))


@kernel
def _put_state(X, k, st):  # pragma: no cover - compiled
    """Row k's frame state into a work buffer."""
    (r0, r1, r2, v0, v1, v2, a0, a1, a2, c00, c01, c02, c10, c11, c12, c20, c21, c22, w0, w1, w2, b0, b1, b2) = st
    put9(X, 0, k, (r0, r1, r2, v0, v1, v2, a0, a1, a2))
    put9(X, 9, k, (c00, c01, c02, c10, c11, c12, c20, c21, c22))
    put3(X, 18, k, (w0, w1, w2))
    put3(X, 21, k, (b0, b1, b2))


# ----------------------------------------------------------------------------- paper mode


@dataclass(frozen=True)
class GeoPose(GeodeticPose):
    """Pose of one frame as the paper carries it: the geodetic pose (LLA, NED velocity, C_b_n)
    and C_b_e."""

    C_b_e: Array

    def take(self, idx: slice | Array) -> GeoPose:
        lat, lon, h, v_n, C_b_n = self.as_tuple()
        return GeoPose(lat[idx], lon[idx], h[idx], v_n[idx], C_b_n[idx], self.C_b_e[idx])


def geo_pose_from_state(s: PlatformState) -> GeoPose:
    """ECEF state -> the paper's geodetic pose of the same frame."""
    lat, lon, h, v_n, C_b_n = earth.state_ned_pose(s)
    return GeoPose(lat, lon, h, v_n, C_b_n, s.C_b_e)


def paper_chain(
    platform: GeoPose, angles_rad: Array, geometry: GimbalGeometry, carry: Array | None, dt_s: float
) -> tuple[GeoPose, Array]:
    """Paper eqs (1)–(8) over a chunk of consecutive grid samples, junction by junction.

    Per junction b1 -> b2: eq (1) C2_n = C1_n C_b2_b1; eqs (5)–(8) the rate omega_eb1_b1 from
    ΔC = C1_e^T C1_e_old, C1_e_old the previous sample's (sc/sin(sc) above sc = 2e-5, as
    Groves); eqs (2)–(4) the LLA position through M_p; eq (3) v2_n = v1_n + C1_n (omega × l);
    C2_e from the moved LLA. A zero lever arm moves neither position nor velocity (C2_e = C1_e C).

    ``carry`` (4, 3, 3) holds each junction's C_b1_e of the previous sample (b_c, g_P, g_T,
    g_R), or None at the start of a segment (the memorised CTM is then the current one: zero
    rate at the first sample, as a fresh MATLAB run does). Returns the IMU pose and the new carry.
    """
    n = angles_rad.shape[0]
    levers, M, mount = geometry.levers, geometry.C_bI_gR, geometry.has_mounting
    lat, lon, h = np.empty(n), np.empty(n), np.empty(n)
    v_n, C_n, C_e = np.empty((n, 3)), np.empty((n, 3, 3)), np.empty((n, 3, 3))
    new_carry = np.empty((4, 3, 3))
    prev = np.zeros((4, 3, 3)) if carry is None else np.ascontiguousarray(carry, dtype=float)
    args = (platform.lat_rad, platform.lon_rad, platform.h_m, *sincos(platform.lat_rad), *sincos(platform.lon_rad),
            platform.v_n, platform.C_b_n, platform.C_b_e, *sincos(angles_rad))
    _paper_chain_rows(*(np.ascontiguousarray(x, dtype=float) for x in args), levers, M, mount, prev, carry is None,
                      float(dt_s), lat, lon, h, v_n, C_n, C_e, new_carry)
    return GeoPose(lat, lon, h, v_n, C_n, C_e), new_carry


@kernel
def _axis_rot9(axis, c, s):  # pragma: no cover - compiled
    """Active rotation about body axis 0 (x), 1 (y) or 2 (z) by the angle with cos c, sin s."""
    if axis == 2:
        return (c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
    if axis == 1:
        return (c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
    return (1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)


# work buffer of the paper chain, per row: frame b1's lat, lon, h, sin lat, cos lat, sin lon,
# cos lon (_P), v_n (_V), C_b1_n (_N), omega_eb1_b1 (_W), the link's C_b2_b1 (_L) and C_b1_e
# (_E, row k at column k + 1; column 0 holds the sample before the block)
_P, _V, _N, _W, _L, _E, _P_SIZE = 0, 7, 10, 19, 22, 31, 40


@kernel
def _paper_chain_rows(lat1, lon1, h1, sL, cL, sO, cO, v1, Cn1, Ce1, s_th, c_th, levers, M, mount, prev, fresh, dt_s,
                      lat, lon, h, v_n, C_n, C_e, new_carry):  # pragma: no cover - compiled
    """The chain over blocks of rows, junction by junction. A junction's rate needs only its
    b1 frame at this sample and the previous one, not the junction's own output, so each step
    is a loop over the block's rows with no dependence between rows, in a work buffer (see
    core.jit): LLVM vectorises these loops (the per-row chain was latency-bound)."""
    n = lat1.shape[0]
    X = np.empty(_P_SIZE * SOA)
    mem = np.empty((4, 3, 3))  # each junction's memorised C_b1_e (the last sample's)
    mem[:] = prev
    n_links = 4 if mount else 3
    for b0 in range(0, n, BLOCK):
        m = min(BLOCK, n - b0)
        for k in range(m):
            r = b0 + k
            put3(X, _P, k, (lat1[r], lon1[r], h1[r]))
            X[(_P + 3) * SOA + k], X[(_P + 4) * SOA + k] = sL[r], cL[r]
            X[(_P + 5) * SOA + k], X[(_P + 6) * SOA + k] = sO[r], cO[r]
            put3(X, _V, k, (v1[r, 0], v1[r, 1], v1[r, 2]))
            put9(X, _N, k, mat9(Cn1, r))
            put9(X, _E, k + 1, mat9(Ce1, r))
        for j in range(n_links):
            # the memorised CTM; a fresh segment starts from the current one (zero rate)
            put9(X, _E, 0, get9(X, _E, 1) if (fresh and b0 == 0) else mat9(mem, j))
            store9(mem, j, get9(X, _E, m))
            if j < 3:  # JOINT_AXES: pan about z, tilt about y, roll about x
                for k in range(m):
                    put9(X, _L, k, _axis_rot9(2 - j, c_th[b0 + k, j], s_th[b0 + k, j]))
            else:
                Mt = mat9(M.reshape(1, 3, 3), 0)
                for k in range(m):
                    put9(X, _L, k, Mt)
            lx, ly, lz = levers[j, 0], levers[j, 1], levers[j, 2]
            if lx == 0.0 and ly == 0.0 and lz == 0.0:  # the origin stays: C_b2_e = C_b1_e C_b2_b1
                for k in range(m):
                    Cl = get9(X, _L, k)
                    put9(X, _N, k, mul9(get9(X, _N, k), Cl))  # eq (1)
                    put9(X, _E, k + 1, mul9(get9(X, _E, k + 1), Cl))
            else:
                _rates_block(X, m, dt_s)
                _move_block(X, m, lx, ly, lz)  # eqs (2)-(4): b2's LLA and v_n
                sincos_into(X[_P * SOA:_P * SOA + m], X[(_P + 3) * SOA:(_P + 3) * SOA + m],
                            X[(_P + 4) * SOA:(_P + 4) * SOA + m])
                sincos_into(X[(_P + 1) * SOA:(_P + 1) * SOA + m], X[(_P + 5) * SOA:(_P + 5) * SOA + m],
                            X[(_P + 6) * SOA:(_P + 6) * SOA + m])
                for k in range(m):
                    C2n = mul9(get9(X, _N, k), get9(X, _L, k))  # eq (1)
                    sl, cl = X[(_P + 3) * SOA + k], X[(_P + 4) * SOA + k]
                    so, co = X[(_P + 5) * SOA + k], X[(_P + 6) * SOA + k]
                    put9(X, _N, k, C2n)
                    put9(X, _E, k + 1, mul9((-sl * co, -so, -cl * co, -sl * so, co, -cl * so, cl, 0.0, -sl), C2n))
        for k in range(m):
            r = b0 + k
            lat[r], lon[r], h[r] = get3(X, _P, k)
            v_n[r, 0], v_n[r, 1], v_n[r, 2] = get3(X, _V, k)
            store9(C_n, r, get9(X, _N, k))
            store9(C_e, r, get9(X, _E, k + 1))
    new_carry[:] = mem


@kernel
def _rates_block(X, m, dt_s):  # pragma: no cover - compiled
    """omega_eb1_b1 (eqs 5-8) of rows 0..m-1 from C_b1_e now (column k+1) and before (k): the
    series branch for every row (vectorised), then the rare wide angles again by arccos."""
    wide = 0
    for k in range(m):
        sx, sy, sz, x = _skew_of_delta(get9(X, _E, k + 1), get9(X, _E, k))
        scale = (0.5 / dt_s) * _small_angle_scale(x, 2e-5)
        put3(X, _W, k, (sx * scale, sy * scale, sz * scale))
        wide += 0 if x < _SERIES_X else 1
    if wide:
        for k in range(m):  # only those rows: a row's result never depends on its block
            a, b = get9(X, _E, k + 1), get9(X, _E, k)
            if _skew_of_delta(a, b)[3] >= _SERIES_X:
                put3(X, _W, k, dcm_pair_rate(a, b, dt_s, 2e-5))


@kernel
def _move_block(X, m, lx, ly, lz):  # pragma: no cover - compiled
    """Eqs (2)-(4) in place: b2's lat, lon, h through M_p of C_b1_n l, and eq (3) v2_n =
    v1_n + C_b1_n (omega × l), for rows 0..m-1 (sin/cos of the new lat/lon: the caller's)."""
    for k in range(m):
        lat, lon, hh = get3(X, _P, k)
        sl, cl = X[(_P + 3) * SOA + k], X[(_P + 4) * SOA + k]
        d = 1.0 - E2 * sl * sl
        R_E = R_0 / np.sqrt(d)
        R_N = R_0 * (1.0 - E2) / (d * np.sqrt(d))
        n00, n01, n02, n10, n11, n12, n20, n21, n22 = get9(X, _N, k)
        put3(X, _P, k, (lat + (n00 * lx + n01 * ly + n02 * lz) / (R_N + hh),
                        lon + (n10 * lx + n11 * ly + n12 * lz) / ((R_E + hh) * cl),
                        hh - (n20 * lx + n21 * ly + n22 * lz)))
        wx, wy, wz = get3(X, _W, k)
        qx, qy, qz = wy * lz - wz * ly, wz * lx - wx * lz, wx * ly - wy * lx
        v0, v1, v2 = get3(X, _V, k)
        put3(X, _V, k, (v0 + (n00 * qx + n01 * qy + n02 * qz), v1 + (n10 * qx + n11 * qy + n12 * qz),
                        v2 + (n20 * qx + n21 * qy + n22 * qz)))


@kernel
def dcm_pair_rate(C_now, C_old, dt_s: float, threshold: float) -> tuple[float, float, float]:  # pragma: no cover - compiled
    """Average rate (rad/s) over ``dt_s`` from ΔC = C_now^T C_old (row-major 9-tuples; paper
    eqs 5–8, Groves' Kinematics_ECEF): the antisymmetric part of ΔC scaled by sc/sin(sc)
    where the angle sc exceeds ``threshold``."""
    sx, sy, sz, x = _skew_of_delta(C_now, C_old)
    scale = 0.5 / dt_s
    if x < _SERIES_X:
        scale *= _small_angle_scale(x, threshold)
    else:
        sc = np.arccos(1.0 - x)
        if sc > threshold:
            scale *= sc / np.sin(sc)
    return sx * scale, sy * scale, sz * scale


@kernel
def _skew_of_delta(C_now, C_old):  # pragma: no cover - compiled
    """ΔC = C_now^T C_old (9-tuples): twice its antisymmetric part (x, y, z) and x = 1 - cos(sc),
    sc its rotation angle (cos sc = (tr ΔC - 1)/2, clamped to [-1, 1])."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = C_now
    b00, b01, b02, b10, b11, b12, b20, b21, b22 = C_old
    d01 = a00 * b01 + a10 * b11 + a20 * b21
    d10 = a01 * b00 + a11 * b10 + a21 * b20
    d02 = a00 * b02 + a10 * b12 + a20 * b22
    d20 = a02 * b00 + a12 * b10 + a22 * b20
    d12 = a01 * b02 + a11 * b12 + a21 * b22
    d21 = a02 * b01 + a12 * b11 + a22 * b21
    tr = (a00 * b00 + a10 * b10 + a20 * b20) + (a01 * b01 + a11 * b11 + a21 * b21) + (a02 * b02 + a12 * b12 + a22 * b22)
    c = min(max(0.5 * (tr - 1.0), -1.0), 1.0)
    return d12 - d21, d20 - d02, d01 - d10, 1.0 - c


@kernel
def _small_angle_scale(x, threshold):  # pragma: no cover - compiled
    """sc/sin(sc) for x = 1 - cos(sc) < _SERIES_X, and 1 at sc <= threshold (Groves); branch
    free (sc² = 2x to rounding at the threshold)."""
    return angle_over_sin(x) if x > 0.5 * threshold * threshold else 1.0


#: below x = 1 - cos(sc) = 1e-3 (sc < 0.0447 rad) :func:`angle_over_sin`'s series is exact to
#: rounding: the first dropped terms are 16x⁵/1575 < 1e-17 in sc² and 73sc¹⁰/3421440 < 1e-18
_SERIES_X = 1e-3


@kernel
def angle_over_sin(x: float) -> float:  # pragma: no cover - compiled
    """sc / sin(sc) for sc = arccos(1 - x), 0 <= x < 1e-3, by series: sc² = 2 Σ (2x)^n /
    (n² C(2n, n)) (arccos through arcsin²), then sc/sin(sc) = 1 + sc²/6 + 7sc⁴/360 + …"""
    u = x * (2.0 + x * (1.0 / 3.0 + x * (4.0 / 45.0 + x * (1.0 / 35.0))))
    return 1.0 + u * (1.0 / 6.0 + u * (7.0 / 360.0 + u * (31.0 / 15120.0 + u * (127.0 / 604800.0))))
