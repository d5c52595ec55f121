"""Reference gimbal chain and kinematics, per sample (loops over samples are intended).

Written from the AGISim paper (sections 3.2-3.3, eqs 1-16) and Groves' ``Kinematics_ECEF``
without reading ``agisim_replay/core``. Two modes:

* ``paper_mode``: eqs (1)-(8) per junction with backward-difference frame rates (eqs 5-8),
  positions carried in LLA through the Jacobian M_p (eqs 2, 4), velocities in NED (eq 3);
  then eqs (9)-(16): the rate from the inertial delta-DCM with the sc/sin(sc) scale above
  2e-5, the specific force from the velocity difference with gravity at the *old* position
  and the Coriolis term on the old velocity, resolved with the averaged DCM (eps = 1e-8).
* ``exact_mode``: the continuous-time rigid-body chain evaluated at Gauss-Legendre nodes
  (``N_NODES`` per interval) and integrated: dtheta = ∫ omega_ibI_bI dt and
  dv = ∫ f_ibI_bI dt (instantaneous IMU axes; no coning/sculling compensation).

Link convention (DESIGN §3): frames bc -> gP -> gT -> gR -> bI, each link a rotation
C_b2_b1 (pan about z, tilt about y, roll about x, then the fixed mounting C_bI_gR) and a
lever arm l_b1b2_b1 from the b1 origin to the b2 origin resolved in b1.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from . import ref_earth as E

N_NODES = 6  # Gauss-Legendre nodes per interval (exact for polynomials of degree 11)
EPS_ALPHA = 1e-8  # paper eq (14)
SC_MIN = 2e-5  # Groves: apply sc/sin(sc) only above this angle


@dataclass
class RefGeometry:
    """Gimbal geometry: lever arms (m) and the IMU mounting rotation (DESIGN §3 defaults)."""

    l_bcgP_bc: np.ndarray = field(default_factory=lambda: np.zeros(3))
    l_gPgT_gP: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.1]))
    l_gTgR_gT: np.ndarray = field(default_factory=lambda: np.array([0.1, 0.0, 0.0]))
    l_gRbI_gR: np.ndarray = field(default_factory=lambda: np.zeros(3))
    C_bI_gR: np.ndarray = field(default_factory=lambda: np.eye(3))

    def arms(self) -> list[np.ndarray]:
        return [np.asarray(a, float) for a in
                (self.l_bcgP_bc, self.l_gPgT_gP, self.l_gTgR_gT, self.l_gRbI_gR)]


@dataclass
class SineAngles:
    """Sinusoidal joint angles theta_j(t) = amp_j sin(2 pi t / period_j) + offset_j.

    Columns (pan, tilt, roll); defaults are the paper's Table 3. ``t_rel`` s from the
    start of the stream. Returns (theta, theta_dot, theta_ddot), each (3,).
    """

    amp: Sequence[float] = (math.pi / 6, math.pi / 6, math.pi / 12)
    period: Sequence[float] = (4.0, 6.0, 10.0)
    offset: Sequence[float] = (0.0, 0.0, 0.0)

    def __call__(self, t_rel: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        th, thd, thdd = np.zeros(3), np.zeros(3), np.zeros(3)
        for j in range(3):
            w = 2.0 * math.pi / self.period[j]
            s, c = math.sin(w * t_rel), math.cos(w * t_rel)
            th[j] = self.amp[j] * s + self.offset[j]
            thd[j] = self.amp[j] * w * c
            thdd[j] = -self.amp[j] * w * w * s
        return th, thd, thdd


def zero_angles(t_rel: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gimbal off: all joint angles and their derivatives zero."""
    return np.zeros(3), np.zeros(3), np.zeros(3)


_AXES = (np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0]))
_ROT = (E.Rz, E.Ry, E.Rx)


def link_rotations(theta: np.ndarray, geom: RefGeometry) -> list[np.ndarray]:
    """C_b2_b1 of the four links bc->gP, gP->gT, gT->gR, gR->bI for joint angles theta."""
    return [_ROT[j](float(theta[j])) for j in range(3)] + [np.asarray(geom.C_bI_gR, float)]


# --------------------------------------------------------------------------- exact mode
@dataclass
class RigidState:
    """Rigid-frame state in ECEF: r, v, a (m, m/s, m/s²), C_b_e, omega_eb_b, alpha_eb_b."""

    r: np.ndarray
    v: np.ndarray
    a: np.ndarray
    C: np.ndarray
    w: np.ndarray
    al: np.ndarray


def exact_chain(plat: RigidState, theta: np.ndarray, theta_dot: np.ndarray,
                theta_ddot: np.ndarray, geom: RefGeometry) -> list[RigidState]:
    """Continuous-time states of bc, gP, gT, gR, bI (rigid-body kinematics per link)."""
    frames = [plat]
    rots = link_rotations(theta, geom)
    arms = geom.arms()
    for j in range(4):
        s = frames[-1]
        R, arm = rots[j], arms[j]
        if j < 3:
            u = _AXES[j]
            rate, acc = float(theta_dot[j]), float(theta_ddot[j])
        else:
            u, rate, acc = np.zeros(3), 0.0, 0.0
        wxl = np.cross(s.w, arm)
        r2 = s.r + s.C @ arm
        v2 = s.v + s.C @ wxl
        a2 = s.a + s.C @ (np.cross(s.al, arm) + np.cross(s.w, wxl))
        C2 = s.C @ R
        w_in2 = R.T @ s.w
        w2 = w_in2 + rate * u
        al2 = R.T @ s.al + acc * u + np.cross(w_in2, rate * u)
        frames.append(RigidState(r2, v2, a2, C2, w2, al2))
    return frames


def inertial_signals(s: RigidState) -> tuple[np.ndarray, np.ndarray]:
    """Instantaneous (f_ib_b m/s², omega_ib_b rad/s) of a rigid frame.

    f = C_e_b (a + 2 Omega_ie v - g(r)) with g = gravitation + centrifugal (Gravity_ECEF);
    omega_ib_b = omega_eb_b + C_e_b omega_ie_e.
    """
    C_e_b = s.C.T
    f = C_e_b @ (s.a + 2.0 * np.cross(E.OMEGA_IE_E, s.v) - E.gravity_ecef(s.r))
    w = s.w + C_e_b @ E.OMEGA_IE_E
    return f, w


def _states(traj, t: np.ndarray) -> list[RigidState]:
    ps = traj.state(np.asarray(t, dtype=float))
    return [RigidState(ps.r_e[i], ps.v_e[i], ps.a_e[i], ps.C_b_e[i], ps.omega_eb_b[i],
                       ps.alpha_eb_b[i]) for i in range(len(t))]


@dataclass
class RefOutput:
    """Reference output per interval k (labelled by its end time t_s[k]).

    f, w, dv, dth (N, 3) in b_I; imu_* and plat_*: geodetic pose at t_s (lat, lon, h (N,),
    v_n (N, 3), C_n (N, 3, 3) body->NED, rpy (N, 3)).
    """

    t_s: np.ndarray
    f: np.ndarray
    w: np.ndarray
    dv: np.ndarray
    dth: np.ndarray
    imu_lat: np.ndarray
    imu_lon: np.ndarray
    imu_h: np.ndarray
    imu_v_n: np.ndarray
    imu_C_n: np.ndarray
    imu_rpy: np.ndarray
    plat_lat: np.ndarray
    plat_lon: np.ndarray
    plat_h: np.ndarray
    plat_v_n: np.ndarray
    plat_C_n: np.ndarray
    plat_rpy: np.ndarray


def _alloc(n: int) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for k in ("f", "w", "dv", "dth", "imu_v_n", "imu_rpy", "plat_v_n", "plat_rpy"):
        out[k] = np.zeros((n, 3))
    for k in ("imu_lat", "imu_lon", "imu_h", "plat_lat", "plat_lon", "plat_h"):
        out[k] = np.zeros(n)
    out["imu_C_n"] = np.zeros((n, 3, 3))
    out["plat_C_n"] = np.zeros((n, 3, 3))
    return out


def _store_pose(out: dict, pre: str, k: int, lat: float, lon: float, h: float,
                v_n: np.ndarray, C_n: np.ndarray) -> None:
    out[pre + "_lat"][k], out[pre + "_lon"][k], out[pre + "_h"][k] = lat, lon, h
    out[pre + "_v_n"][k] = v_n
    out[pre + "_C_n"][k] = C_n
    out[pre + "_rpy"][k] = E.dcm_to_euler(C_n)


def _store_pose_ecef(out: dict, pre: str, k: int, s: RigidState) -> None:
    lat, lon, h, v_n, C_n = E.ecef_to_ned(s.r, s.v, s.C)
    _store_pose(out, pre, k, lat, lon, h, v_n, C_n)


def exact_mode(traj, t_end: np.ndarray, dt: np.ndarray,
               angles: Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]],
               geom: RefGeometry, t_stream0: float = 0.0, n_nodes: int = N_NODES
               ) -> RefOutput:
    """Exact-mode reference over intervals (t_end[k] - dt[k], t_end[k]].

    ``traj``: object with ``state(t)`` (the common platform input); ``angles(t_rel)``:
    joint angles at t_rel = t - t_stream0.
    """
    x, wts = np.polynomial.legendre.leggauss(n_nodes)
    n = len(t_end)
    out = _alloc(n)
    for k in range(n):
        t1, h = float(t_end[k]), float(dt[k])
        t0 = t1 - h
        tn = t0 + 0.5 * h * (x + 1.0)
        nodes = _states(traj, np.append(tn, t1))
        dv, dth = np.zeros(3), np.zeros(3)
        for i in range(n_nodes):
            th = angles(float(tn[i]) - t_stream0)
            fr = exact_chain(nodes[i], *th, geom)
            f, w = inertial_signals(fr[-1])
            dv += 0.5 * h * wts[i] * f
            dth += 0.5 * h * wts[i] * w
        out["dv"][k], out["dth"][k] = dv, dth
        out["f"][k], out["w"][k] = dv / h, dth / h
        fr = exact_chain(nodes[-1], *angles(t1 - t_stream0), geom)
        _store_pose_ecef(out, "imu", k, fr[-1])
        _store_pose_ecef(out, "plat", k, fr[0])
    return RefOutput(t_s=np.asarray(t_end, float).copy(), **out)


def exact_instant(traj, t: float, angles, geom: RefGeometry, t_stream0: float = 0.0
                  ) -> tuple[np.ndarray, np.ndarray, RigidState]:
    """Instantaneous (f_ibI_bI, omega_ibI_bI, b_I state) at one instant (closed-form checks)."""
    s = _states(traj, np.array([t]))[0]
    fr = exact_chain(s, *angles(t - t_stream0), geom)
    f, w = inertial_signals(fr[-1])
    return f, w, fr[-1]


# --------------------------------------------------------------------------- paper mode
def rate_from_delta_dcm(dC: np.ndarray, dt: float) -> np.ndarray:
    """Paper eqs (6)-(8): omega = skew part of dC / (2 dt), scaled by sc/sin(sc) when
    sc = acos((tr dC - 1)/2) exceeds 2e-5 (Groves' threshold; below it the factor is 1)."""
    w = np.array([dC[1, 2] - dC[2, 1], dC[2, 0] - dC[0, 2], dC[0, 1] - dC[1, 0]]) / (2.0 * dt)
    c = 0.5 * (dC[0, 0] + dC[1, 1] + dC[2, 2] - 1.0)
    sc = math.acos(max(-1.0, min(1.0, c)))
    if sc > SC_MIN:
        w = w * (sc / math.sin(sc))
    return w


def M_p(lat: float, h: float) -> np.ndarray:
    """Paper eq (4): NED displacement -> (dlat, dlon, dh)."""
    R_N, R_E = E.radii(lat)
    return np.diag([1.0 / (R_N + h), 1.0 / ((R_E + h) * math.cos(lat)), -1.0])


@dataclass
class PaperPva:
    """Geodetic PVA of one frame: lat, lon (rad), h (m), v_n (3,) NED m/s, C_n body->NED."""

    lat: float
    lon: float
    h: float
    v_n: np.ndarray
    C_n: np.ndarray

    def C_e(self) -> np.ndarray:
        return E.C_n_e(self.lat, self.lon) @ self.C_n

    def v_e(self) -> np.ndarray:
        return E.C_n_e(self.lat, self.lon) @ self.v_n

    def r_e(self) -> np.ndarray:
        return E.geodetic_to_ecef(self.lat, self.lon, self.h)


def paper_chain(plat: PaperPva, theta: np.ndarray, geom: RefGeometry,
                prev_C_e: list[np.ndarray] | None, dt: float
                ) -> tuple[list[PaperPva], list[np.ndarray]]:
    """Paper eqs (1)-(8) through the four links at one instant.

    ``prev_C_e``: C_b1_e of the four link base frames (bc, gP, gT, gR) at t - dt, or None
    at the first instant (then the frame rates are taken as zero). Returns the five frames'
    PVA (bc, gP, gT, gR, bI) and the four base frames' C_b1_e at t (to memorise).
    """
    frames = [plat]
    rots = link_rotations(theta, geom)
    arms = geom.arms()
    cur_C_e: list[np.ndarray] = []
    for j in range(4):
        b1 = frames[-1]
        C1e = b1.C_e()
        cur_C_e.append(C1e)
        if prev_C_e is None:
            w1 = np.zeros(3)
        else:
            dC = C1e.T @ prev_C_e[j]  # eq (5)
            w1 = rate_from_delta_dcm(dC, dt)  # eqs (6)-(8)
        arm = arms[j]
        dp = M_p(b1.lat, b1.h) @ (b1.C_n @ arm)  # eq (2)
        v2 = b1.v_n + b1.C_n @ np.cross(w1, arm)  # eq (3)
        C2 = b1.C_n @ rots[j]  # eq (1)
        frames.append(PaperPva(b1.lat + dp[0], b1.lon + dp[1], b1.h + dp[2], v2, C2))
    return frames, cur_C_e


def _rodrigues_coefficients(mag: float) -> tuple[float, float]:
    """Eq (15)'s (1 - cos m)/m² and (1 - sin(m)/m)/m², to full precision.

    Written as the paper has them, both lose ~1e-16/m² of their value to cancellation: at
    earth-rate-only motion (m ~ 7e-7 rad per 5 ms) that is 1e-4 relative, 1.7e-10 m/s² in f,
    a rounding artefact larger than the comparison's tolerance. Below m = 1 they are summed
    here from their Taylor series term by term until the terms vanish."""
    if mag >= 1.0:
        return (1.0 - math.cos(mag)) / mag**2, (1.0 - math.sin(mag) / mag) / mag**2
    c1 = c2 = 0.0
    term1, term2, k = 0.5, 1.0 / 6.0, 0  # (-1)^k m^2k / (2k+2)! and / (2k+3)!
    while abs(term2) > 1e-40 or abs(term1) > 1e-40:
        c1, c2 = c1 + term1, c2 + term2
        k += 1
        term1 *= -mag * mag / ((2 * k + 1) * (2 * k + 2))
        term2 *= -mag * mag / ((2 * k + 2) * (2 * k + 3))
    return c1, c2


def paper_kinematics(dt: float, C_e: np.ndarray, C_e_old: np.ndarray, v_e: np.ndarray,
                     v_e_old: np.ndarray, r_e_old: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Paper eqs (9)-(16) (Groves ``Kinematics_ECEF``): (f_ib_b, omega_ib_b)."""
    a_ie = E.OMEGA_IE * dt
    dC_e_i = np.array([[math.cos(a_ie), math.sin(a_ie), 0.0],
                       [-math.sin(a_ie), math.cos(a_ie), 0.0],
                       [0.0, 0.0, 1.0]])  # eq (9)
    dC = C_e.T @ dC_e_i @ C_e_old  # eq (10)
    w = rate_from_delta_dcm(dC, dt)
    Om = E.skew(E.OMEGA_IE_E)  # eq (12)
    f_e = (v_e - v_e_old) / dt - E.gravity_ecef(r_e_old) + 2.0 * Om @ v_e_old  # eq (11)
    alpha = w * dt
    mag = math.sqrt(float(alpha @ alpha))
    A = E.skew(alpha)  # eq (16)
    if mag > EPS_ALPHA:  # eq (14)-(15)
        c1, c2 = _rodrigues_coefficients(mag)
        Cbb = np.eye(3) + c1 * A + c2 * (A @ A)
        Cbar = C_e_old @ Cbb - 0.5 * dt * Om @ C_e_old
    else:
        Cbar = C_e_old - 0.5 * dt * Om @ C_e_old
    f_b = np.linalg.solve(Cbar, f_e)  # eq (13): inverse, not transpose
    return f_b, w


def paper_mode(traj, t_inst: np.ndarray,
               angles: Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]],
               geom: RefGeometry, t_stream0: float = 0.0) -> RefOutput:
    """Paper-mode reference on the instants ``t_inst`` (M+1,), uniform spacing dt.

    The platform PVA at each instant comes from ``traj.state`` converted to LLA / NED
    velocity / C_bc_n. Output rows are the M intervals (t_inst[k-1], t_inst[k]], k >= 1;
    the junction rates at t_inst[0] have no predecessor and are taken as zero (so the
    first output row carries the paper's start-up transient).
    """
    t_inst = np.asarray(t_inst, float)
    ps = traj.state(t_inst)
    dts = np.diff(t_inst)
    n = len(t_inst) - 1
    out = _alloc(n)
    prev_C_e = None
    prev_bI = None
    for k in range(n + 1):
        lat, lon, h, v_n, C_n = E.ecef_to_ned(ps.r_e[k], ps.v_e[k], ps.C_b_e[k])
        plat = PaperPva(lat, lon, h, v_n, C_n)
        theta, _, _ = angles(float(t_inst[k]) - t_stream0)
        dt = float(dts[k - 1]) if k > 0 else float(dts[0])
        frames, prev_C_e = paper_chain(plat, theta, geom, prev_C_e, dt)
        bI = frames[-1]
        if k > 0:
            f, w = paper_kinematics(dt, bI.C_e(), prev_bI.C_e(), bI.v_e(), prev_bI.v_e(),
                                    prev_bI.r_e())
            i = k - 1
            out["f"][i], out["w"][i] = f, w
            out["dv"][i], out["dth"][i] = f * dt, w * dt
            _store_pose(out, "imu", i, bI.lat, bI.lon, bI.h, bI.v_n, bI.C_n)
            _store_pose(out, "plat", i, plat.lat, plat.lon, plat.h, plat.v_n, plat.C_n)
        prev_bI = bI
    return RefOutput(t_s=t_inst[1:].copy(), **out)


# ------------------------------------------------- analytic platforms for closed-form tests
def _trajectory_base():
    # subclass the public ABC when the package is importable, so the pipeline accepts it
    try:
        from agisim_replay.plugins import Trajectory
        return Trajectory
    except ImportError:  # pragma: no cover - reference usable stand-alone
        return object


def _platform_state(t, r, v, a, C, w, al):
    from agisim_replay.records import PlatformState
    return PlatformState(t_s=t, r_e=r, v_e=v, a_e=a, C_b_e=C, omega_eb_b=w, alpha_eb_b=al)


class StaticPlatform(_trajectory_base()):  # type: ignore[misc]
    """Platform fixed to the earth at (lat, lon, h) with attitude C_bc_n from (roll, pitch, yaw)."""

    def __init__(self, lat_rad: float, lon_rad: float, h_m: float,
                 rpy_rad: Sequence[float] = (0.0, 0.0, 0.0), t_start_s: float = 0.0,
                 t_end_s: float = 60.0) -> None:
        self.t_start_s, self.t_end_s = float(t_start_s), float(t_end_s)
        self.r0 = E.geodetic_to_ecef(lat_rad, lon_rad, h_m)
        self.C_bc_n = E.euler_to_dcm(*rpy_rad)
        self.C_bc_e = E.C_n_e(lat_rad, lon_rad) @ self.C_bc_n

    def state(self, t_s):
        t = np.atleast_1d(np.asarray(t_s, float))
        n = len(t)
        z = np.zeros((n, 3))
        C = np.tile(self.C_bc_e, (n, 1, 1))
        return _platform_state(t, np.tile(self.r0, (n, 1)), z, z.copy(), C, z.copy(), z.copy())


class ConingPlatform(StaticPlatform):
    """Earth-fixed position; attitude in classical coning about the base frame's x axis.

    C_bc_e(t) = C_b0_e exp([phi(t) x]), phi(t) = a [0, cos(W t), sin(W t)] (half-cone angle
    a rad, coning rate W rad/s). Body rate (w.r.t. the base, hence the earth):
    omega = [-(1 - cos a) W, -W sin a sin(W t), W sin a cos(W t)].
    """

    def __init__(self, lat_rad: float, lon_rad: float, h_m: float, cone_rad: float,
                 rate_rad_s: float, **kw) -> None:
        super().__init__(lat_rad, lon_rad, h_m, **kw)
        self.a, self.W = float(cone_rad), float(rate_rad_s)

    def phi(self, t: float) -> np.ndarray:
        return self.a * np.array([0.0, math.cos(self.W * t), math.sin(self.W * t)])

    def state(self, t_s):
        t = np.atleast_1d(np.asarray(t_s, float))
        n = len(t)
        a, W = self.a, self.W
        C = np.zeros((n, 3, 3))
        w = np.zeros((n, 3))
        al = np.zeros((n, 3))
        for i, ti in enumerate(t):
            C[i] = self.C_bc_e @ E.so3_exp(self.phi(float(ti)))
            s, c = math.sin(W * ti), math.cos(W * ti)
            w[i] = [-(1.0 - math.cos(a)) * W, -W * math.sin(a) * s, W * math.sin(a) * c]
            al[i] = [0.0, -W * W * math.sin(a) * c, -W * W * math.sin(a) * s]
        z = np.zeros((n, 3))
        return _platform_state(t, np.tile(self.r0, (n, 1)), z, z.copy(), C, w, al)

    def integral_omega_eb(self, t0: float, t1: float) -> np.ndarray:
        """Closed form ∫ omega_eb_b dt over [t0, t1] (no coning compensation)."""
        a, W = self.a, self.W
        return np.array([-(1.0 - math.cos(a)) * W * (t1 - t0),
                         math.sin(a) * (math.cos(W * t1) - math.cos(W * t0)),
                         math.sin(a) * (math.sin(W * t1) - math.sin(W * t0))])
