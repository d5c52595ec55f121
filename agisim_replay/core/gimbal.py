"""Gimbal chain b_c -> g_P -> g_T -> g_R -> b_I (paper §3.2, DESIGN §3).

Two modes:

* ``exact``: the rigid-body chain on the continuous-time trajectory — each link carries the
  full ECEF state (position, velocity, acceleration, attitude, rate, angular acceleration)
  using the joint angle and its analytic derivatives (:func:`transfer_state`).
* ``paper``: eqs (1)–(8) exactly as written — LLA position through the Jacobian M_p, NED
  velocity through a backward-difference rate per junction (:func:`paper_chain`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..records import GimbalAngles, GimbalGeometry, PlatformState
from . import earth
from .earth import E2, R_0
from .jit import kernel
from .rotation import cross, mtv, mv, rot_axis

Array = np.ndarray

#: joint axis of each gimbal link (pan about z, tilt about y, roll about x)
JOINT_AXES = (2, 1, 0)


def _lever(C_b_e: Array, l: Array) -> Array:
    """C_b_e @ l for a constant lever arm (3,), touching only its non-zero components."""
    out = np.zeros(C_b_e.shape[:-1])
    for k in np.flatnonzero(l):
        out += C_b_e[:, :, k] * l[k]
    return out


def transfer_state(
    s1: PlatformState, C_b2_b1: Array | None, omega_12_2: Array | None, alpha_12_2: Array | None,
    l_b1b2_b1: Array, *, axis: int | None = None, cos_sin: tuple[Array, Array] | None = None,
) -> PlatformState:
    """State of frame b2 rigidly linked to b1 through a joint.

    C_b2_b1 (N, 3, 3): b2 -> b1, with omega_12_2, alpha_12_2 (N, 3) the rate of b2 w.r.t. b1
    and its derivative resolved in b2 (rad/s, rad/s²; None = zero). Or, for a joint about one
    body axis (the fast, compiled path): C_b2_b1 None, ``axis`` and ``cos_sin`` = (cos, sin) of
    the joint angle (N,), omega_12_2 and alpha_12_2 the joint rate and acceleration (N,).
    l_b1b2_b1 (3,): lever arm b1 -> b2 origin in b1 (m).

        r2 = r1 + C1 l;  v2 = v1 + C1 (w1 × l);  a2 = a1 + C1 (al1 × l + w1 × (w1 × l))
        w2 = C^T w1 + w12;  al2 = C^T al1 - w12 × (C^T w1) + al12
    """
    l = np.asarray(l_b1b2_b1, dtype=float)
    if C_b2_b1 is None:
        assert axis is not None and cos_sin is not None
        n = len(s1)
        r2, v2, a2, w2, al2 = (np.empty((n, 3)) for _ in range(5))
        C2 = np.empty((n, 3, 3))
        zero = np.zeros(n)
        th_d = zero if omega_12_2 is None else omega_12_2
        th_dd = zero if alpha_12_2 is None else alpha_12_2
        args = (s1.r_e, s1.v_e, s1.a_e, s1.C_b_e, s1.omega_eb_b, s1.alpha_eb_b, *cos_sin, th_d, th_dd)
        _axis_link_rows(*(np.ascontiguousarray(x, dtype=float) for x in args), l, int(axis), r2, v2, a2, C2, w2, al2)
        return PlatformState(s1.t_s, r2, v2, a2, C2, w2, al2)
    w1, al1 = s1.omega_eb_b, s1.alpha_eb_b
    if np.any(l):
        wl = cross(w1, l)
        r2 = s1.r_e + _lever(s1.C_b_e, l)
        v2 = s1.v_e + mv(s1.C_b_e, wl)
        a2 = s1.a_e + mv(s1.C_b_e, cross(al1, l) + cross(w1, wl))
    else:
        r2, v2, a2 = s1.r_e, s1.v_e, s1.a_e
    C2 = s1.C_b_e @ C_b2_b1
    w1_in_2 = mtv(C_b2_b1, w1)
    al1_in_2 = mtv(C_b2_b1, al1)
    if omega_12_2 is None:
        w2, al2 = w1_in_2, al1_in_2
    else:
        w2 = w1_in_2 + omega_12_2
        al2 = al1_in_2 - cross(omega_12_2, w1_in_2) + (0.0 if alpha_12_2 is None else alpha_12_2)
    return PlatformState(s1.t_s, r2, v2, a2, C2, w2, al2)


@kernel
def _axis_link_rows(r1, v1, a1, C1, w1, al1, c, s, th_d, th_dd, l, axis,
                    r2, v2, a2, C2, w2, al2):  # pragma: no cover - compiled
    """Row loop of :func:`transfer_state` for a joint about body axis ``axis``."""
    i, j = (1, 2) if axis == 0 else ((2, 0) if axis == 1 else (0, 1))
    lx, ly, lz = l[0], l[1], l[2]
    for k in range(r1.shape[0]):
        wx, wy, wz = w1[k, 0], w1[k, 1], w1[k, 2]
        # w1 × l, then al1 × l + w1 × (w1 × l)
        qx, qy, qz = wy * lz - wz * ly, wz * lx - wx * lz, wx * ly - wy * lx
        ux = al1[k, 1] * lz - al1[k, 2] * ly + wy * qz - wz * qy
        uy = al1[k, 2] * lx - al1[k, 0] * lz + wz * qx - wx * qz
        uz = al1[k, 0] * ly - al1[k, 1] * lx + wx * qy - wy * qx
        for m in range(3):
            r2[k, m] = r1[k, m] + (C1[k, m, 0] * lx + C1[k, m, 1] * ly + C1[k, m, 2] * lz)
            v2[k, m] = v1[k, m] + (C1[k, m, 0] * qx + C1[k, m, 1] * qy + C1[k, m, 2] * qz)
            a2[k, m] = a1[k, m] + (C1[k, m, 0] * ux + C1[k, m, 1] * uy + C1[k, m, 2] * uz)
            ci, cj = C1[k, m, i], C1[k, m, j]
            C2[k, m, axis] = C1[k, m, axis]
            C2[k, m, i] = ci * c[k] + cj * s[k]
            C2[k, m, j] = cj * c[k] - ci * s[k]
        # rates of b1 resolved in b2 (R^T w), plus the joint's own
        wi = c[k] * w1[k, i] + s[k] * w1[k, j]
        wj = c[k] * w1[k, j] - s[k] * w1[k, i]
        w2[k, axis] = w1[k, axis] + th_d[k]
        w2[k, i] = wi
        w2[k, j] = wj
        # al2 = R^T al1 - theta_dot u × (R^T w1) + theta_ddot u
        al2[k, axis] = al1[k, axis] + th_dd[k]
        al2[k, i] = c[k] * al1[k, i] + s[k] * al1[k, j] + th_d[k] * wj
        al2[k, j] = c[k] * al1[k, j] - s[k] * al1[k, i] - th_d[k] * wi


def links(geometry: GimbalGeometry) -> list[tuple[int | None, Array]]:
    """(joint axis or None for the fixed mounting, lever arm b1 -> b2 in b1) for the four links."""
    return [
        (JOINT_AXES[0], geometry.l_bcgP_bc),
        (JOINT_AXES[1], geometry.l_gPgT_gP),
        (JOINT_AXES[2], geometry.l_gTgR_gT),
        (None, geometry.l_gRbI_gR),
    ]


def exact_chain(platform: PlatformState, angles: GimbalAngles, geometry: GimbalGeometry) -> PlatformState:
    """IMU body frame b_I state from the platform b_c state and the joint angles (exact mode)."""
    s = platform
    n = len(platform)
    for j, (axis, l) in enumerate(links(geometry)):
        if axis is None:
            if not np.any(l) and np.array_equal(geometry.C_bI_gR, np.eye(3)):
                continue  # identity mounting at the roll origin: b_I == g_R
            C = np.broadcast_to(geometry.C_bI_gR, (n, 3, 3))
            s = transfer_state(s, C, None, None, l)
        else:
            th = angles.theta_rad[:, j]
            s = transfer_state(s, None, angles.theta_dot[:, j], angles.theta_ddot[:, j], l,
                               axis=axis, cos_sin=(np.cos(th), np.sin(th)))
    return s


# ----------------------------------------------------------------------------- paper mode


@dataclass(frozen=True)
class GeoPose:
    """Pose of one frame as the paper carries it: LLA, NED velocity, C_b_n, and C_b_e."""

    lat_rad: Array
    lon_rad: Array
    h_m: Array
    v_n: Array
    C_b_n: Array
    C_b_e: Array

    def take(self, idx: slice | Array) -> GeoPose:
        return GeoPose(*(getattr(self, k)[idx] for k in ("lat_rad", "lon_rad", "h_m", "v_n", "C_b_n", "C_b_e")))


def geo_pose_from_state(s: PlatformState) -> GeoPose:
    """ECEF state -> the paper's geodetic pose of the same frame."""
    lat, lon, h, v_n, C_b_n = earth.ned_pose(s.r_e, s.v_e, s.C_b_e)
    return GeoPose(lat, lon, h, v_n, C_b_n, s.C_b_e)


def paper_transfer(p1: GeoPose, C_b1_e_prev: Array, C_b2_b1: Array, l_b1b2_b1: Array, dt_s: float) -> GeoPose:
    """Paper eqs (1)–(8) for one junction over consecutive grid samples.

    ``C_b1_e_prev`` (3, 3) is the memorised CTM of the sample before the first (each later
    sample memorises its predecessor's C_b1_e). eq (1) C2_n = C1_n C_b2_b1; eqs (5)–(8) the
    rate omega_eb1_b1 from ΔC = C1_e^T C1_e_old (sc/sin(sc) scaling above sc = 2e-5, as
    Groves); eqs (2)–(4) the LLA position through M_p; eq (3) v2_n = v1_n + C1_n (omega × l).
    A zero lever arm moves neither position nor velocity, so the rate is not needed then.
    """
    l = np.asarray(l_b1b2_b1, dtype=float)
    n = len(p1.lat_rad)
    C2_n, C2_e = np.empty((n, 3, 3)), np.empty((n, 3, 3))
    if not np.any(l):
        _compose_rows(p1.C_b_n, p1.C_b_e, np.ascontiguousarray(C_b2_b1, dtype=float), C2_n, C2_e)
        return GeoPose(p1.lat_rad, p1.lon_rad, p1.h_m, p1.v_n, C2_n, C2_e)
    lat, lon, h = np.empty(n), np.empty(n), np.empty(n)
    v_n = np.empty((n, 3))
    args = (p1.lat_rad, p1.lon_rad, p1.h_m, p1.v_n, p1.C_b_n, p1.C_b_e, C_b1_e_prev, C_b2_b1)
    _paper_transfer_rows(*(np.ascontiguousarray(x, dtype=float) for x in args), l, float(dt_s),
                         lat, lon, h, v_n, C2_n, C2_e)
    return GeoPose(lat, lon, h, v_n, C2_n, C2_e)


@kernel
def _mat_mul_into(A, B, out):  # pragma: no cover - compiled
    """out = A @ B for 3×3 arrays."""
    for i in range(3):
        a0, a1, a2 = A[i, 0], A[i, 1], A[i, 2]
        for j in range(3):
            out[i, j] = a0 * B[0, j] + a1 * B[1, j] + a2 * B[2, j]


@kernel
def _compose_rows(C1_n, C1_e, C12, C2_n, C2_e):  # pragma: no cover - compiled
    """eq (1) for a junction without lever arm: C2_n = C1_n C12, C2_e = C1_e C12 per row."""
    for k in range(C1_n.shape[0]):
        _mat_mul_into(C1_n[k], C12[k], C2_n[k])
        _mat_mul_into(C1_e[k], C12[k], C2_e[k])


@kernel
def dcm_pair_rate(C_now, C_old, dt_s: float, threshold: float) -> tuple[float, float, float]:  # pragma: no cover - compiled
    """Average rate (rad/s) over ``dt_s`` from ΔC = C_now^T C_old (3, 3) each (paper eqs 5–8,
    Groves' Kinematics_ECEF): the antisymmetric part of ΔC scaled by sc/sin(sc) where the
    angle sc exceeds ``threshold``."""
    d01 = C_now[0, 0] * C_old[0, 1] + C_now[1, 0] * C_old[1, 1] + C_now[2, 0] * C_old[2, 1]
    d10 = C_now[0, 1] * C_old[0, 0] + C_now[1, 1] * C_old[1, 0] + C_now[2, 1] * C_old[2, 0]
    d02 = C_now[0, 0] * C_old[0, 2] + C_now[1, 0] * C_old[1, 2] + C_now[2, 0] * C_old[2, 2]
    d20 = C_now[0, 2] * C_old[0, 0] + C_now[1, 2] * C_old[1, 0] + C_now[2, 2] * C_old[2, 0]
    d12 = C_now[0, 1] * C_old[0, 2] + C_now[1, 1] * C_old[1, 2] + C_now[2, 1] * C_old[2, 2]
    d21 = C_now[0, 2] * C_old[0, 1] + C_now[1, 2] * C_old[1, 1] + C_now[2, 2] * C_old[2, 1]
    tr = 0.0
    for i in range(3):
        tr += C_now[0, i] * C_old[0, i] + C_now[1, i] * C_old[1, i] + C_now[2, i] * C_old[2, i]
    sc = np.arccos(min(max(0.5 * (tr - 1.0), -1.0), 1.0))
    scale = 0.5 / dt_s
    if sc > threshold:
        scale *= sc / np.sin(sc)
    return (d12 - d21) * scale, (d20 - d02) * scale, (d01 - d10) * scale


@kernel
def _paper_transfer_rows(lat1, lon1, h1, v1_n, C1_n, C1_e, C_prev, C12, l, dt_s,
                         lat, lon, h, v_n, C2_n, C2_e):  # pragma: no cover - compiled
    lx, ly, lz = l[0], l[1], l[2]
    for k in range(lat1.shape[0]):
        _mat_mul_into(C1_n[k], C12[k], C2_n[k])  # eq (1)
        wx, wy, wz = dcm_pair_rate(C1_e[k], C1_e[k - 1] if k > 0 else C_prev, dt_s, 2e-5)
        sL = np.sin(lat1[k])
        d = 1.0 - E2 * sL * sL
        R_E = R_0 / np.sqrt(d)
        R_N = R_0 * (1.0 - E2) / (d * np.sqrt(d))
        dn0 = C1_n[k, 0, 0] * lx + C1_n[k, 0, 1] * ly + C1_n[k, 0, 2] * lz  # C_b1_n l
        dn1 = C1_n[k, 1, 0] * lx + C1_n[k, 1, 1] * ly + C1_n[k, 1, 2] * lz
        dn2 = C1_n[k, 2, 0] * lx + C1_n[k, 2, 1] * ly + C1_n[k, 2, 2] * lz
        lat[k] = lat1[k] + dn0 / (R_N + h1[k])  # eqs (2), (4)
        lon[k] = lon1[k] + dn1 / ((R_E + h1[k]) * np.cos(lat1[k]))
        h[k] = h1[k] - dn2
        qx, qy, qz = wy * lz - wz * ly, wz * lx - wx * lz, wx * ly - wy * lx  # omega × l
        for m in range(3):  # eq (3)
            v_n[k, m] = v1_n[k, m] + (C1_n[k, m, 0] * qx + C1_n[k, m, 1] * qy + C1_n[k, m, 2] * qz)
        sl, cl, so, co = np.sin(lat[k]), np.cos(lat[k]), np.sin(lon[k]), np.cos(lon[k])
        for m, u in enumerate(((-sl * co, -so, -cl * co), (-sl * so, co, -cl * so), (cl, 0.0, -sl))):
            for j in range(3):  # C2_e = C_n_e(lat, lon) C2_n, row m of C_n_e is u
                C2_e[k, m, j] = u[0] * C2_n[k, 0, j] + u[1] * C2_n[k, 1, j] + u[2] * C2_n[k, 2, j]


def paper_chain(
    platform: GeoPose, angles_rad: Array, geometry: GimbalGeometry, carry: list[Array] | None, dt_s: float
) -> tuple[GeoPose, list[GeoPose], list[Array]]:
    """Paper-mode chain over a chunk of consecutive grid samples.

    ``carry`` is the list of the four C_b1_e of the previous sample (b_c, g_P, g_T, g_R), or
    None at the start of a segment (the memorised CTM is then the current one: zero rate at the
    first sample, as a fresh MATLAB run does). Returns the IMU pose, the pose of every frame
    (b_c, g_P, g_T, g_R, b_I) and the new carry.
    """
    n = angles_rad.shape[0]
    p = platform
    frames = [p]
    new_carry: list[Array] = []
    for j, (axis, l) in enumerate(links(geometry)):
        prev = p.C_b_e[0] if carry is None else carry[j]
        new_carry.append(p.C_b_e[-1].copy())
        if axis is None:
            if not np.any(l) and np.array_equal(geometry.C_bI_gR, np.eye(3)):
                frames.append(p)  # identity mounting at the roll origin: b_I == g_R
                continue
            C = np.broadcast_to(geometry.C_bI_gR, (n, 3, 3))
        else:
            C = rot_axis(axis, angles_rad[:, j])
        p = paper_transfer(p, prev, C, l, dt_s)
        frames.append(p)
    return p, frames, new_carry
