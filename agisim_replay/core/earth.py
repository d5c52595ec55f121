"""WGS84 earth model: radii, geodetic <-> ECEF, NED frames, Groves' gravity, earth rate.

All functions are vectorised: latitude/longitude/height arrays (N,) or scalars, positions
(N, 3) in ECEF metres. Heights are ellipsoidal.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from ..records import PlatformState, PoseTruth
from .jit import BLOCK, SOA, get3, get9, kernel, mat9, mul9, put3, put9, sincos, store9
from .rotation import dcm_to_euler

Array = np.ndarray

R_0 = 6378137.0  #: WGS84 equatorial radius, m
ECC = 0.0818191908425  #: WGS84 eccentricity (Groves)
E2 = ECC * ECC
R_P = R_0 * np.sqrt(1.0 - E2)  #: polar radius, m
MU = 3.986004418e14  #: WGS84 earth gravitational constant, m^3/s^2
J_2 = 1.082627e-3  #: WGS84 second gravitational constant
OMEGA_IE = 7.292115e-5  #: earth rotation rate, rad/s
OMEGA_IE_E = np.array([0.0, 0.0, OMEGA_IE])  #: omega_ie_e, rad/s


def radii(lat_rad: npt.ArrayLike) -> tuple[Array, Array]:
    """Meridian radius R_N and transverse radius R_E (m) at geodetic latitude ``lat_rad``."""
    s2 = np.sin(lat_rad) ** 2
    d = 1.0 - E2 * s2
    R_E = R_0 / np.sqrt(d)
    R_N = R_0 * (1.0 - E2) / (d * np.sqrt(d))
    return R_N, R_E


def radii_derivatives(lat_rad: Array) -> tuple[Array, Array]:
    """dR_N/dL and dR_E/dL (m/rad) at latitude ``lat_rad``."""
    s, c = np.sin(lat_rad), np.cos(lat_rad)
    d = 1.0 - E2 * s * s
    dR_E = R_0 * E2 * s * c / d**1.5
    dR_N = 3.0 * R_0 * (1.0 - E2) * E2 * s * c / d**2.5
    return dR_N, dR_E


def geodetic_to_ecef(lat_rad: npt.ArrayLike, lon_rad: npt.ArrayLike, h_m: npt.ArrayLike) -> Array:
    """Geodetic latitude, longitude (rad) and ellipsoidal height (m) -> r_e (N, 3) m."""
    lat, lon, h = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (lat_rad, lon_rad, h_m)))
    _, R_E = radii(lat)
    cl, sl = np.cos(lat), np.sin(lat)
    return np.stack(
        [(R_E + h) * cl * np.cos(lon), (R_E + h) * cl * np.sin(lon), ((1.0 - E2) * R_E + h) * sl], -1
    )


@kernel
def heikkinen_row(x: float, y: float, z: float) -> tuple[float, float, float]:  # pragma: no cover - compiled
    """Closed-form (Heikkinen) geodetic conversion of one ECEF position (m): returns
    (h_m, num, p) with tan(lat) = num / p and p = hypot(x, y), so that callers get sin/cos of
    latitude and longitude without trigonometric calls."""
    return _heikkinen_finish(x, y, z, np.cbrt(_heikkinen_cbrt_arg(x, y, z)))


@kernel
def _heikkinen_cbrt_arg(x, y, z):  # pragma: no cover - compiled
    """The argument of Heikkinen's cube root, 1 + c + sqrt(c² + 2c) (1 to ~1.04 near the earth)."""
    a, b = R_0, R_P
    p = np.sqrt(x * x + y * y)
    F = 54.0 * b * b * z * z
    G = p * p + (1.0 - E2) * z * z - E2 * (a * a - b * b)
    c = E2 * E2 * F * p * p / (G**3)
    return 1.0 + c + np.sqrt(c * c + 2.0 * c)


@kernel
def _heikkinen_finish(x, y, z, s):  # pragma: no cover - compiled
    """Heikkinen's conversion from s, the cube root of :func:`_heikkinen_cbrt_arg`: (h, num, p)."""
    a, b = R_0, R_P
    ep2 = (a * a - b * b) / (b * b)
    p = np.sqrt(x * x + y * y)  # no overflow at earth scales; hypot is 8x slower
    F = 54.0 * b * b * z * z
    G = p * p + (1.0 - E2) * z * z - E2 * (a * a - b * b)
    k = s + 1.0 + 1.0 / s
    P = F / (3.0 * k * k * G * G)
    Q = np.sqrt(1.0 + 2.0 * E2 * E2 * P)
    r0 = -P * E2 * p / (1.0 + Q) + np.sqrt(
        max(0.5 * a * a * (1.0 + 1.0 / Q) - P * (1.0 - E2) * z * z / (Q * (1.0 + Q)) - 0.5 * P * p * p, 0.0)
    )
    V = np.sqrt((p - E2 * r0) ** 2 + (1.0 - E2) * z * z)
    U = np.sqrt((p - E2 * r0) ** 2 + z * z)
    z0 = b * b * z / (a * V)
    return U * (1.0 - b * b / (a * V)), z + ep2 * z0, p


@kernel
def cbrt_near_one(t):  # pragma: no cover - compiled
    """Cube root of t in [1, 1.1] without a libm call (vectorisable): the series of
    (1 + u)^(1/3) to u³ (error < 4e-6 at u = 0.1), then two Newton steps (error squared each
    time: < 1e-21, so the result is within rounding, ~1 ulp, of the true root)."""
    u = t - 1.0
    y = 1.0 + u * (1.0 / 3.0 + u * (-1.0 / 9.0 + u * (5.0 / 81.0)))
    y = (2.0 * y + t / (y * y)) / 3.0
    return (2.0 * y + t / (y * y)) / 3.0


@kernel
def _geodetic_rows(r, num, p, h):  # pragma: no cover - compiled
    for k in range(r.shape[0]):
        h[k], num[k], p[k] = heikkinen_row(r[k, 0], r[k, 1], r[k, 2])


def ecef_to_geodetic(r_e: Array) -> tuple[Array, Array, Array]:
    """r_e (..., 3) m -> (lat_rad, lon_rad, h_m), closed form (Heikkinen), sub-mm accurate."""
    r = np.asarray(r_e, dtype=float)
    flat = np.ascontiguousarray(r.reshape(-1, 3))
    num, p, h = np.empty((3, flat.shape[0]))
    _geodetic_rows(flat, num, p, h)
    shape = r.shape[:-1]
    return (np.arctan2(num, p).reshape(shape), np.arctan2(flat[:, 1], flat[:, 0]).reshape(shape), h.reshape(shape))


def _C_n_e_from_trig(sl: Array, cl: Array, so: Array, co: Array) -> Array:
    C = np.empty(np.shape(sl) + (3, 3))
    # columns are the N, E, D unit vectors in ECEF
    C[..., 0, 0] = -sl * co
    C[..., 1, 0] = -sl * so
    C[..., 2, 0] = cl
    C[..., 0, 1] = -so
    C[..., 1, 1] = co
    C[..., 2, 1] = 0.0
    C[..., 0, 2] = -cl * co
    C[..., 1, 2] = -cl * so
    C[..., 2, 2] = -sl
    return C


def C_n_e(lat_rad: npt.ArrayLike, lon_rad: npt.ArrayLike) -> Array:
    """DCMs NED -> ECEF (N, 3, 3) at geodetic latitude/longitude (rad)."""
    lat, lon = np.broadcast_arrays(np.asarray(lat_rad, float), np.asarray(lon_rad, float))
    return _C_n_e_from_trig(np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon))


def gravity_ecef(r_e: Array) -> Array:
    """Groves' Gravity_ECEF: gravitation (J2) plus centrifugal acceleration g_e (..., 3) m/s²
    at positions r_e (..., 3) m (zero at the earth's centre)."""
    r = np.asarray(r_e, dtype=float)
    flat = np.ascontiguousarray(r.reshape(-1, 3))
    out = np.empty_like(flat)
    _gravity_rows(flat, out)
    return out.reshape(r.shape)


@kernel
def gravity_row(x: float, y: float, z: float) -> tuple[float, float, float]:  # pragma: no cover - compiled
    """Groves' Gravity_ECEF at one ECEF position (m) -> g_e (m/s²); callable from kernels
    (branch free, so that loops over rows vectorise; zero at the earth's centre)."""
    mag2 = x * x + y * y + z * z
    centre = mag2 == 0.0
    mag = np.sqrt(1.0 if centre else mag2)
    z_scale = 5.0 * (z / mag) ** 2
    k = 1.5 * J_2 * R_0 * R_0 / (mag * mag)
    f = 0.0 if centre else -MU / mag**3
    w2 = OMEGA_IE * OMEGA_IE
    return (f * (x + k * (1.0 - z_scale) * x) + w2 * x,
            f * (y + k * (1.0 - z_scale) * y) + w2 * y,
            f * (z + k * (3.0 - z_scale) * z))


@kernel
def _gravity_rows(r, out):  # pragma: no cover - compiled
    for k in range(r.shape[0]):
        out[k, 0], out[k, 1], out[k, 2] = gravity_row(r[k, 0], r[k, 1], r[k, 2])


def ned_pose(r_e: Array, v_e: Array, C_b_e: Array) -> tuple[Array, Array, Array, Array, Array]:
    """ECEF pose (N, 3), (N, 3), (N, 3, 3) -> (lat_rad, lon_rad, h_m, v_n (N, 3), C_b_n (N, 3, 3)).

    Heikkinen's closed form; the NED frame is built from the conversion's own sin/cos of
    latitude and longitude (no extra trigonometric calls: this runs for every emitted sample).
    """
    r, v, C = (np.ascontiguousarray(x, dtype=float) for x in (r_e, v_e, C_b_e))
    n = r.shape[0]
    num, p, h = np.empty(n), np.empty(n), np.empty(n)
    v_n, C_b_n = np.empty((n, 3)), np.empty((n, 3, 3))
    _ned_pose_rows(r, v, C, num, p, h, v_n, C_b_n)
    # numpy's arctan2 is vectorised (SIMD), several times faster than a scalar call per row
    return np.arctan2(num, p), np.arctan2(r[:, 1], r[:, 0]), h, v_n, C_b_n


# work buffer of the NED pose: r_e (3), v_e (3), C_b_e (9), then the cube root s (1)
_GR, _GV, _GC, _GS, _G_SIZE = 0, 3, 6, 15, 16


@kernel
def _ned_pose_rows(r, v, C, num_, p_, h, v_n, C_b_n):  # pragma: no cover - compiled
    """Per row: h, and tan(lat) = num / p; v_n and C_b_n in the NED frame at that point. Over
    blocks of rows in a work buffer (core.jit), in loops that LLVM vectorises: Heikkinen's
    cube root near 1 by :func:`cbrt_near_one` (libm's for the rare rows outside [1, 1.1])."""
    X = np.empty(_G_SIZE * SOA)
    n = r.shape[0]
    for b0 in range(0, n, BLOCK):
        m = min(BLOCK, n - b0)
        for k in range(m):
            q = b0 + k
            put3(X, _GR, k, (r[q, 0], r[q, 1], r[q, 2]))
        far = 0
        for k in range(m):
            t = _heikkinen_cbrt_arg(*get3(X, _GR, k))
            X[_GS * SOA + k] = cbrt_near_one(t)
            far += 0 if (t >= 1.0 and t <= 1.1) else 1
        if far:
            for k in range(m):
                t = _heikkinen_cbrt_arg(*get3(X, _GR, k))
                if not (t >= 1.0 and t <= 1.1):
                    X[_GS * SOA + k] = np.cbrt(t)
        for k in range(m):
            q = b0 + k
            put3(X, _GV, k, (v[q, 0], v[q, 1], v[q, 2]))
            put9(X, _GC, k, mat9(C, q))
        for k in range(m):
            x, y, z = get3(X, _GR, k)
            hh, num, p = _heikkinen_finish(x, y, z, X[_GS * SOA + k])
            hyp = np.sqrt(num * num + p * p)
            safe_hyp = hyp if hyp > 0 else 1.0
            sl, cl = num / safe_hyp, p / safe_hyp
            safe_p = p if p > 0 else 1.0
            so = y / safe_p if p > 0 else 0.0
            co = x / safe_p if p > 0 else 1.0
            # C_b_n = C_n_e^T C_b_e; the columns of C_n_e are the N, E, D unit vectors in ECEF
            Ct = (-sl * co, -sl * so, cl, -so, co, 0.0, -cl * co, -cl * so, -sl)
            vx, vy, vz = get3(X, _GV, k)
            put3(X, _GV, k, (Ct[0] * vx + Ct[1] * vy + Ct[2] * vz, Ct[3] * vx + Ct[4] * vy + Ct[5] * vz,
                             Ct[6] * vx + Ct[7] * vy + Ct[8] * vz))
            put9(X, _GC, k, mul9(Ct, get9(X, _GC, k)))
            put3(X, _GR, k, (hh, num, p))
        for k in range(m):
            q = b0 + k
            h[q], num_[q], p_[q] = get3(X, _GR, k)
            v_n[q, 0], v_n[q, 1], v_n[q, 2] = get3(X, _GV, k)
            store9(C_b_n, q, get9(X, _GC, k))


def state_ned_pose(s: PlatformState) -> tuple[Array, Array, Array, Array, Array]:
    """:func:`ned_pose` of a state: the geodetic pose its source computed it from, if it
    carries one (exact; no conversion), else converted from r_e, v_e and C_b_e."""
    if s.geodetic is not None:
        return s.geodetic.as_tuple()
    return ned_pose(s.r_e, s.v_e, s.C_b_e)


def pose_truth(lat_rad: Array, lon_rad: Array, h_m: Array, v_n: Array, C_b_n: Array) -> PoseTruth:
    """The truth record of a pose (geodetic position, NED velocity, C_b_n) with its Groves
    Euler angles."""
    return PoseTruth(lat_rad, lon_rad, h_m, v_n, C_b_n, dcm_to_euler(C_b_n))


def state_pose_truth(s: PlatformState) -> PoseTruth:
    """:func:`pose_truth` of a state's NED pose (:func:`state_ned_pose`)."""
    return pose_truth(*state_ned_pose(s))


def ecef_position_velocity(lat_rad: Array, lon_rad: Array, h_m: Array, v_n: Array) -> tuple[Array, Array]:
    """Geodetic position (N,) rad, rad, m and NED velocity (N, 3) m/s -> (r_e, v_e) (N, 3)."""
    lat, lon, h, v = (np.ascontiguousarray(x, dtype=float) for x in (lat_rad, lon_rad, h_m, v_n))
    r_e, v_e = np.empty((lat.shape[0], 3)), np.empty((lat.shape[0], 3))
    _ecef_pv_rows(*sincos(lat), *sincos(lon), h, v, r_e, v_e)
    return r_e, v_e


@kernel
def _ecef_pv_rows(s_lat, c_lat, s_lon, c_lon, h, v, r_e, v_e):  # pragma: no cover - compiled
    for k in range(h.shape[0]):
        sl, cl, so, co = s_lat[k], c_lat[k], s_lon[k], c_lon[k]
        R_E = R_0 / np.sqrt(1.0 - E2 * sl * sl)
        r_e[k, 0] = (R_E + h[k]) * cl * co
        r_e[k, 1] = (R_E + h[k]) * cl * so
        r_e[k, 2] = ((1.0 - E2) * R_E + h[k]) * sl
        vn, ve, vd = v[k, 0], v[k, 1], v[k, 2]
        v_e[k, 0] = -sl * co * vn - so * ve - cl * co * vd
        v_e[k, 1] = -sl * so * vn + co * ve - cl * so * vd
        v_e[k, 2] = cl * vn - sl * vd


def ecef_pose(lat_rad: Array, lon_rad: Array, h_m: Array, v_n: Array, C_b_n: Array) -> tuple[Array, Array, Array]:
    """Geodetic pose -> (r_e (N, 3), v_e (N, 3), C_b_e (N, 3, 3))."""
    r_e, v_e = ecef_position_velocity(lat_rad, lon_rad, h_m, v_n)
    return r_e, v_e, C_n_e(lat_rad, lon_rad) @ C_b_n
