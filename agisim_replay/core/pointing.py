"""Geo-pointing gimbal: pan/tilt/roll that make a sensor axis stare at a geographic target.

``point:LAT,LON,ALT`` (degrees, degrees, metres ellipsoidal). The sensor axis ``s_bI``
(option ``sensor_axis``, default the IMU's +x) is made parallel to the line of sight from the
IMU origin to the target, resolved in b_c:

    Rz(pan) Ry(tilt) Rx(roll) C_bI_gR s_bI  ∥  w = C_e_bc (r_T_e - r_bc_e) - p_bc(pan, tilt, roll)

where ``p_bc`` is the IMU origin relative to b_c through the lever arms (DESIGN §3). For a
given ``w`` the direction has a closed form (tilt from the down component, pan from the
horizontal ones); the lever arms move the sensor origin with the angles, so the solution is a
fixed point, reached in 3–4 steps (contraction factor ~ lever arm / range, 1e-4 at 1 km).

Derivatives: every quantity is carried as a second-order Taylor *jet* (value, d/dt, d²/dt²)
built from the platform's analytic rates (v, a, omega, alpha of :class:`PlatformState`), so
theta_dot and theta_ddot are the exact time derivatives of the solved angles (to rounding,
~1e-12), not finite differences, and no extra trajectory evaluations are needed. The jet of a
fixed point of a contraction is the fixed point of the jet map, so the same iteration
converges in all three orders.

Roll: ``roll = "zero"`` (default) or ``"horizon"``: the IMU y axis is kept horizontal (local
geodetic vertical at b_c), the solution with |roll| <= 90°.

Branches and the singular configuration (target along the pan axis, straight below or above
b_c): the principal solution has tilt in [-90°, 90°]; when the line of sight passes (within one
sample) through the pan axis its pan would jump by 180°, so the profile switches to the other
branch (pan + 180°, tilt beyond ±90°) and the angles stay continuous through an overflight.
Exactly on the axis (|w_horizontal| < 1e-12 |w|) the pan is undefined: the last pan is held
(rates zero) — carried across chunks, zero at the start of the stream. Pan is unwrapped
(continuous, not limited to ±180°). Calls must come in non-decreasing time order per chunk
(the pipeline's); within a call, times are processed in sorted order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import UsageError
from ..plugins import GimbalProfile, Trajectory
from ..records import GimbalAngles, GimbalGeometry, PlatformState, PoseTruth
from . import earth
from .gimbal_profiles import check_options
from .rotation import angle_between, cross, mtv

Array = np.ndarray
TWO_PI = 2.0 * math.pi
#: |w_horizontal| / |w| below which the line of sight is taken as on the pan axis
SINGULAR_TOL = 1e-12
#: fixed-point tolerance on the angles (rad); the iteration stops when all three orders change less
FIXED_POINT_TOL = 1e-13
MAX_ITER = 20


def _wrap(x: Array) -> Array:
    """Angles wrapped to [-pi, pi] (plain real arithmetic: elementwise, bitwise reproducible)."""
    x = np.asarray(x, float)
    return x - TWO_PI * np.round(x / TWO_PI)



# ----------------------------------------------------------------------------- jets
class Jet:
    """A second-order Taylor jet (value, first and second time derivative) of arrays."""

    __slots__ = ("v", "d", "dd")

    def __init__(self, v: Any, d: Any, dd: Any) -> None:
        self.v, self.d, self.dd = v, d, dd

    @staticmethod
    def const(x: Any, like: Array | None = None) -> Jet:
        x = np.asarray(x, dtype=float)
        if like is not None:
            x = np.broadcast_to(x, np.shape(like)).copy()
        z = np.zeros_like(x)
        return Jet(x, z, z.copy())

    def __getitem__(self, idx: Any) -> Jet:
        return Jet(self.v[idx], self.d[idx], self.dd[idx])

    def __add__(self, o: Any) -> Jet:
        if isinstance(o, Jet):
            return Jet(self.v + o.v, self.d + o.d, self.dd + o.dd)
        return Jet(self.v + o, self.d, self.dd)

    __radd__ = __add__

    def __neg__(self) -> Jet:
        return Jet(-self.v, -self.d, -self.dd)

    def __sub__(self, o: Any) -> Jet:
        return self + (-o)

    def __rsub__(self, o: Any) -> Jet:
        return (-self) + o

    def __mul__(self, o: Any) -> Jet:
        if isinstance(o, Jet):
            return Jet(self.v * o.v, self.d * o.v + self.v * o.d,
                       self.dd * o.v + 2.0 * self.d * o.d + self.v * o.dd)
        return Jet(self.v * o, self.d * o, self.dd * o)

    __rmul__ = __mul__

    def recip(self) -> Jet:
        r = 1.0 / self.v
        r2 = r * r
        return Jet(r, -self.d * r2, -self.dd * r2 + 2.0 * self.d * self.d * r2 * r)

    def __truediv__(self, o: Any) -> Jet:
        if isinstance(o, Jet):
            return self * o.recip()
        return self * (1.0 / o)


def jsin(a: Jet) -> Jet:
    s, c = np.sin(a.v), np.cos(a.v)
    return Jet(s, c * a.d, c * a.dd - s * a.d * a.d)


def jcos(a: Jet) -> Jet:
    s, c = np.sin(a.v), np.cos(a.v)
    return Jet(c, -s * a.d, -s * a.dd - c * a.d * a.d)


def jsqrt(a: Jet) -> Jet:
    s = np.sqrt(a.v)
    d = a.d / (2.0 * s)
    return Jet(s, d, (a.dd - 2.0 * d * d) / (2.0 * s))


def jatan2(y: Jet, x: Jet) -> Jet:
    """atan2 with derivatives; rows with x = y = 0 get zero derivatives (caller handles them)."""
    den = x.v * x.v + y.v * y.v
    ok = den > 0.0
    safe = np.where(ok, den, 1.0)
    num = x.v * y.d - y.v * x.d
    d = np.where(ok, num / safe, 0.0)
    num_d = x.v * y.dd - y.v * x.dd
    den_d = 2.0 * (x.v * x.d + y.v * y.d)
    dd = np.where(ok, (num_d * safe - num * den_d) / (safe * safe), 0.0)
    return Jet(np.arctan2(y.v, x.v), d, dd)


def jasin(a: Jet) -> Jet:
    x = np.clip(a.v, -1.0, 1.0)
    q = np.maximum(1.0 - x * x, 1e-300)
    r = 1.0 / np.sqrt(q)
    return Jet(np.arcsin(x), a.d * r, a.dd * r + x * a.d * a.d * r * r * r)


def jwhere(mask: Array, a: Jet, b: Jet) -> Jet:
    return Jet(np.where(mask, a.v, b.v), np.where(mask, a.d, b.d), np.where(mask, a.dd, b.dd))


Vec = tuple[Jet, Jet, Jet]


def vec(j: Jet) -> Vec:
    """An (N, 3) jet -> three (N,) component jets."""
    return j[:, 0], j[:, 1], j[:, 2]


def rot(axis: int, c: Jet, s: Jet, x: Vec) -> Vec:
    """Active rotation R_axis(angle) x of a component vector, from the angle's cos/sin jets."""
    i, j = ((1, 2), (2, 0), (0, 1))[axis]
    out = list(x)
    out[i] = c * x[i] - s * x[j]
    out[j] = s * x[i] + c * x[j]
    return out[0], out[1], out[2]


def rot_t(axis: int, c: Jet, s: Jet, x: Vec) -> Vec:
    """R_axis(angle)^T x."""
    return rot(axis, c, -s, x)


def cvec(x: Array, like: Array) -> Vec:
    """A constant (3,) vector as component jets shaped like ``like`` (N,)."""
    return Jet.const(x[0], like), Jet.const(x[1], like), Jet.const(x[2], like)


def vadd(a: Vec, b: Vec) -> Vec:
    return a[0] + b[0], a[1] + b[1], a[2] + b[2]


# --------------------------------------------------------------------- platform jets
def body_jet(st: PlatformState, x: Jet) -> Jet:
    """y = C_e_bc x (ECEF (N, 3) jet -> resolved in b_c), with (C^T)' = -[w×] C^T,
    (C^T)'' = ([w×]² - [alpha×]) C^T, w = omega_eb_b."""
    w, al = st.omega_eb_b, st.alpha_eb_b
    y0, y1, y2 = mtv(st.C_b_e, x.v), mtv(st.C_b_e, x.d), mtv(st.C_b_e, x.dd)
    wy0 = cross(w, y0)
    return Jet(y0, y1 - wy0, y2 - 2.0 * cross(w, y1) - cross(al, y0) + cross(w, wy0))


def geodetic_jets(st: PlatformState) -> tuple[Jet, Jet]:
    """Latitude and longitude (rad) of b_c with their exact time derivatives."""
    lat, lon, h, v_n, _ = earth.state_ned_pose(st)
    Cne = earth.C_n_e(lat, lon)
    R_N, R_E = earth.radii(lat)
    dR_N, dR_E = earth.radii_derivatives(lat)
    sL, cL = np.sin(lat), np.cos(lat)
    Ld = v_n[:, 0] / (R_N + h)
    lamd = v_n[:, 1] / ((R_E + h) * cL)
    hd = -v_n[:, 2]
    w_en = np.stack([lamd * cL, -Ld, -lamd * sL], -1)
    vn_d = mtv(Cne, st.a_e) - cross(w_en, v_n)
    Ldd = (vn_d[:, 0] - Ld * (dR_N * Ld + hd)) / (R_N + h)
    lamdd = (vn_d[:, 1] - lamd * ((dR_E * Ld + hd) * cL - (R_E + h) * sL * Ld)) / ((R_E + h) * cL)
    return Jet(lat, Ld, Ldd), Jet(lon, lamd, lamdd)


def down_e_jet(st: PlatformState) -> Jet:
    """Local geodetic down unit vector at b_c, in ECEF (N, 3), as a jet."""
    L, lam = geodetic_jets(st)
    cL, sL, cl, sl = jcos(L), jsin(L), jcos(lam), jsin(lam)
    comps = [-(cL * cl), -(cL * sl), -sL]
    return Jet(*(np.stack([getattr(c, k) for c in comps], -1) for k in ("v", "d", "dd")))


# --------------------------------------------------------------------------- solver
@dataclass(frozen=True)
class PointingSetup:
    """Static pointing configuration: target (ECEF, m), sensor axis in b_I, roll mode, geometry."""

    target_e: Array
    sensor_axis_bI: Array
    roll_mode: str
    geometry: GimbalGeometry

    @property
    def u_gR(self) -> Array:
        """Sensor axis in g_R."""
        return self.geometry.C_bI_gR @ self.sensor_axis_bI

    @property
    def m_gR(self) -> Array:
        """IMU y axis in g_R."""
        return self.geometry.C_bI_gR[:, 1]


def _direction(u: Array, w: Vec, roll: Jet, flip: Array) -> tuple[Jet, Jet]:
    """Pan and tilt that turn Rx(roll) u into the direction of w (closed form), on branch ``flip``."""
    like = roll.v
    if u[1] == 0.0 and u[2] == 0.0:
        q = cvec(u, like)
    else:
        q = rot(0, jcos(roll), jsin(roll), cvec(u, like))
    rho = jsqrt(q[0] * q[0] + q[2] * q[2])
    beta = jatan2(q[2], q[0])
    wn = jsqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    a = jasin(w[2] / (wn * rho))
    # -sin(t) q_x + cos(t) q_z = rho sin(beta - t) = w_z/|w|  ->  t = beta - a  or  beta - pi + a
    tilt = jwhere(flip, beta - math.pi + a, beta - a)
    ct, st = jcos(tilt), jsin(tilt)
    xp = ct * q[0] + st * q[2]
    pan = jatan2(w[1], w[0]) - jatan2(q[1], xp)
    return pan, tilt


def _horizon_roll(pan: Jet, tilt: Jet, down_bc: Vec, m: Array) -> Jet:
    """Roll (|roll| <= 90° branch) that makes the IMU y axis (m in g_R) horizontal."""
    g = rot_t(1, jcos(tilt), jsin(tilt), rot_t(2, jcos(pan), jsin(pan), down_bc))  # down in g_T
    A = g[1] * m[1] + g[2] * m[2]
    B = g[2] * m[1] - g[1] * m[2]
    K = g[0] * m[0]
    R = jsqrt(A * A + B * B)
    phi = jatan2(B, A)
    acos_ = math.pi / 2 - jasin(-K / R)  # A cos r + B sin r = -K  ->  r = phi ± acos(-K/R)
    r1, r2 = phi + acos_, phi - acos_
    w1 = np.abs(_wrap(r1.v))
    w2 = np.abs(_wrap(r2.v))
    r = jwhere(w1 < w2, r1, r2)
    k = np.round(r.v / TWO_PI)
    return r - k * TWO_PI


def _sensor_origin(g: GimbalGeometry, pan: Jet, tilt: Jet, roll: Jet) -> Vec:
    """IMU origin relative to b_c, resolved in b_c (m), as component jets."""
    like = pan.v
    x = cvec(g.l_gRbI_gR, like)
    if np.any(g.l_gRbI_gR[1:]):
        x = rot(0, jcos(roll), jsin(roll), x)
    x = vadd(cvec(g.l_gTgR_gT, like), x)
    x = vadd(cvec(g.l_gPgT_gP, like), rot(1, jcos(tilt), jsin(tilt), x))
    return vadd(cvec(g.l_bcgP_bc, like), rot(2, jcos(pan), jsin(pan), x))


def solve_pointing(
    st: PlatformState, setup: PointingSetup, flip: Array | None = None, pan_hold: Array | None = None
) -> tuple[GimbalAngles, Array, Array]:
    """Joint angles (pan, tilt, roll) with exact derivatives that point the sensor at the target.

    st: platform (b_c) states (N); flip (N,) bool: use the branch with tilt beyond ±90°;
    pan_hold (N,): pan used where the line of sight is on the pan axis.
    Returns (angles, singular mask (N,), principal-branch pan (N,) before unwrapping, rad).
    Pan is returned wrapped to (-pi, pi].
    """
    n = len(st)
    flip = np.zeros(n, bool) if flip is None else np.asarray(flip, bool)
    hold = np.zeros(n) if pan_hold is None else np.asarray(pan_hold, float)
    rel = Jet(setup.target_e[None, :] - st.r_e, -st.v_e, -st.a_e)
    T = vec(body_jet(st, rel))  # target relative to b_c, in b_c
    down = vec(body_jet(st, down_e_jet(st))) if setup.roll_mode == "horizon" else None
    z = np.zeros(n)
    # start from zero angles, not from the held pan: a row's result must not depend on the carry
    pan, tilt, roll = Jet.const(z), Jet.const(z), Jet.const(z)
    u, m = setup.u_gR, setup.m_gR
    g = setup.geometry
    sing = np.zeros(n, bool)
    active = np.ones(n, bool)  # rows still iterating: each row stops on its own convergence, so a
    for _ in range(MAX_ITER):  # row's result does not depend on the other rows (chunk invariance)
        p_s = _sensor_origin(g, pan, tilt, roll)
        w = (T[0] - p_s[0], T[1] - p_s[1], T[2] - p_s[2])
        horiz = np.hypot(w[0].v, w[1].v)
        sing_n = horiz < SINGULAR_TOL * np.sqrt(horiz**2 + w[2].v ** 2)
        pan_n, tilt_n = _direction(u, w, roll, flip)
        pan_n = jwhere(sing_n, Jet.const(hold), pan_n)
        roll_n = _horizon_roll(pan_n, tilt_n, down, m) if down is not None else roll
        change = np.abs(_wrap(pan_n.v - pan.v))
        for new, old in ((tilt_n, tilt), (roll_n, roll)):
            change = np.maximum(change, np.abs(new.v - old.v))
        for new, old in ((pan_n, pan), (tilt_n, tilt), (roll_n, roll)):
            change = np.maximum(change, np.maximum(np.abs(new.d - old.d), np.abs(new.dd - old.dd)))
        pan, tilt, roll = (jwhere(active, a, b) for a, b in ((pan_n, pan), (tilt_n, tilt), (roll_n, roll)))
        sing = np.where(active, sing_n, sing)
        active &= ~(change < FIXED_POINT_TOL)
        if not np.any(active):
            break
    pan_w = _wrap(pan.v)
    principal = np.where(flip, _wrap(pan_w - math.pi), pan_w)
    ang = GimbalAngles(np.stack([pan_w, tilt.v, roll.v], -1), np.stack([pan.d, tilt.d, roll.d], -1),
                       np.stack([pan.dd, tilt.dd, roll.dd], -1))
    return ang, sing, principal


@dataclass
class PanCarry:
    """Pan state carried across calls (time order): last principal pan, branch parity, final pan."""

    principal: float | None = None
    flip: bool = False
    pan: float = 0.0  # last final (unwrapped) pan, rad


def solve_continuous(st: PlatformState, setup: PointingSetup, carry: PanCarry) -> tuple[GimbalAngles, PanCarry]:
    """:func:`solve_pointing` with the branch switch, pan hold and pan unwrapping carried in time order."""
    n = len(st)
    order = np.argsort(st.t_s, kind="stable")
    ss = st.take(order)
    flip0 = np.full(n, carry.flip)
    hold0 = np.full(n, carry.pan)
    ang, sing, princ = solve_pointing(ss, setup, flip0, hold0)
    # principal pan sequence (singular rows carry the previous one), jumps > 90° toggle the branch
    idx = np.where(~sing, np.arange(n), -1)
    idx = np.maximum.accumulate(idx)
    p_prev0 = carry.principal
    seq = np.where(idx >= 0, princ[np.maximum(idx, 0)], np.nan if p_prev0 is None else p_prev0)
    prev = np.concatenate([[np.nan if p_prev0 is None else p_prev0], seq[:-1]])
    jump = np.abs(_wrap(seq - prev)) > 0.5 * math.pi
    jump &= np.isfinite(prev) & np.isfinite(seq)
    flip = carry.flip ^ (np.cumsum(jump) % 2 == 1)
    # re-solve rows on a switched branch and rows on the pan axis (held pan)
    if np.any(flip != flip0) or np.any(sing):
        ang, sing, princ = _resolve_sequential(ss, setup, flip, flip0, ang, sing, princ, carry.pan)
    pan_w = ang.theta_rad[:, 0]
    prev_final = carry.pan
    # integer turns: round((previous final - this wrapped) / 2 pi), sequentially exact
    base = np.concatenate([[prev_final], pan_w[:-1]])
    step = np.round((_wrap(base) - pan_w) / TWO_PI)  # -1, 0, +1 between wrapped neighbours
    k0 = np.round((prev_final - pan_w[0]) / TWO_PI) if n else 0.0
    step[0] = k0
    turns = np.cumsum(step)
    theta = ang.theta_rad.copy()
    theta[:, 0] = pan_w + TWO_PI * turns
    out = GimbalAngles(np.empty_like(theta), np.empty_like(theta), np.empty_like(theta))
    out.theta_rad[order] = theta
    out.theta_dot[order] = ang.theta_dot
    out.theta_ddot[order] = ang.theta_ddot
    good = np.flatnonzero(~sing)
    last_p = float(princ[good[-1]]) if good.size else carry.principal
    new = PanCarry(last_p, bool(flip[-1]) if n else carry.flip, float(theta[-1, 0]) if n else carry.pan)
    return out, new


def _resolve_sequential(ss: PlatformState, setup: PointingSetup, flip: Array, flip0: Array, ang: GimbalAngles,
                        sing: Array, princ: Array, pan0: float) -> tuple[GimbalAngles, Array, Array]:
    """Re-solve the rows on a switched branch, then the rows on the pan axis with the held pan."""
    th, thd, thdd = ang.theta_rad.copy(), ang.theta_dot.copy(), ang.theta_ddot.copy()
    sing, princ = sing.copy(), princ.copy()
    rows = np.flatnonzero(flip != flip0)
    if rows.size:
        a, s, p = solve_pointing(ss.take(rows), setup, flip[rows], th[rows, 0])
        th[rows], thd[rows], thdd[rows], sing[rows], princ[rows] = a.theta_rad, a.theta_dot, a.theta_ddot, s, p
    srows = np.flatnonzero(sing)
    if srows.size:
        # held pan: the previous non-singular final pan in time order
        idx = np.maximum.accumulate(np.where(~sing, np.arange(len(sing)), -1))
        prev_idx = np.concatenate([[-1], idx[:-1]])[srows]
        hold = np.where(prev_idx >= 0, th[np.maximum(prev_idx, 0), 0], pan0)
        a, s, p = solve_pointing(ss.take(srows), setup, flip[srows], hold)
        th[srows], thd[srows], thdd[srows], sing[srows], princ[srows] = a.theta_rad, a.theta_dot, a.theta_ddot, s, p
    return GimbalAngles(th, thd, thdd), sing, princ


# -------------------------------------------------------------------------- profile
def parse_target(arg: str, who: str) -> Array:
    """``'LAT,LON,ALT'`` (deg, deg, m ellipsoidal) -> target position in ECEF (3,) m."""
    try:
        vals = [float(x) for x in arg.split(",")]
    except ValueError as err:
        raise UsageError(f"gimbal {who}:LAT,LON,ALT needs three numbers (deg, deg, m), got {arg!r}") from err
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals) or abs(vals[0]) > 90.0:
        raise UsageError(f"gimbal {who}:LAT,LON,ALT needs three finite numbers, |LAT| <= 90, got {arg!r}")
    return earth.geodetic_to_ecef(math.radians(vals[0]), math.radians(vals[1]), vals[2]).reshape(3)


def parse_axis(raw: Any) -> Array:
    """Sensor axis option: 3 numbers (normalised) or one of '+x', '-x', '+y', ..."""
    names = {"+x": [1, 0, 0], "-x": [-1, 0, 0], "+y": [0, 1, 0], "-y": [0, -1, 0], "+z": [0, 0, 1],
             "-z": [0, 0, -1], "x": [1, 0, 0], "y": [0, 1, 0], "z": [0, 0, 1]}
    try:
        v = np.asarray(names[raw] if isinstance(raw, str) else raw, dtype=float).reshape(3)
    except (KeyError, ValueError, TypeError) as err:
        raise UsageError(f"gimbal option sensor_axis must be 3 numbers or +x/-x/+y/-y/+z/-z, got {raw!r}") from err
    nrm = float(np.linalg.norm(v))
    if not math.isfinite(nrm) or nrm == 0.0:
        raise UsageError(f"gimbal option sensor_axis must be a non-zero finite vector, got {raw!r}")
    return v / nrm


def parse_roll_mode(raw: Any) -> str:
    if raw not in ("zero", "horizon"):
        raise UsageError(f"gimbal option roll must be 'zero' or 'horizon', got {raw!r}")
    return str(raw)


def pointing_error(imu: PoseTruth, target_e: Array, sensor_axis_bI: Array) -> Array:
    """Angle (N,) rad between the sensor axis (from the IMU truth pose) and the line of sight to the target."""
    r, _, C_b_e = earth.ecef_pose(imu.lat_rad, imu.lon_rad, imu.h_m, np.zeros((len(imu.h_m), 3)), imu.C_b_n)
    los = target_e[None, :] - r
    s = C_b_e @ sensor_axis_bI
    return angle_between(s, los)


class PointProfile(GimbalProfile):
    """``point:LAT,LON,ALT``: the sensor axis stares at a geographic target (see the module docstring).

    gimbal_options: ``sensor_axis`` (3 numbers in b_I or '+x'..., default +x), ``roll``
    ('zero' | 'horizon'). The gimbal geometry is the run's (the pipeline calls :meth:`bind`).
    Chunk extras: ``gimbal_cmd_rad`` (N, 3) (= the angles, servos are ideal) and
    ``pointing_error_rad`` (N,) from the IMU truth.
    """

    #: the ImuChunk.extra arrays of every chunk (name -> width), for RunInfo.extra_fields
    extra_fields = {"gimbal_cmd_rad": 3, "pointing_error_rad": 1}

    def __init__(self, arg: str, options: dict[str, Any]) -> None:
        check_options(options, {"sensor_axis", "roll"}, "point")
        self.setup = PointingSetup(
            parse_target(arg, "point"), parse_axis(options.get("sensor_axis", "+x")),
            parse_roll_mode(options.get("roll", "zero")), GimbalGeometry(),
        )
        self.carry = PanCarry()

    def bind(self, geometry: GimbalGeometry) -> None:
        """Use the run's gimbal geometry (called by the pipeline when it has the hook)."""
        self.setup = PointingSetup(self.setup.target_e, self.setup.sensor_axis_bI, self.setup.roll_mode, geometry)

    def angles(self, t_rel_s: Any, platform: PlatformState, trajectory: Trajectory) -> GimbalAngles:
        ang, self.carry = solve_continuous(platform, self.setup, self.carry)
        return ang

    def chunk_extra(self, chunk: Any) -> dict[str, Array]:
        """Commanded angles and pointing error for the chunk's truth (ImuChunk.extra)."""
        return {"gimbal_cmd_rad": chunk.gimbal_rad.copy(),
                "pointing_error_rad": pointing_error(chunk.imu, self.setup.target_e, self.setup.sensor_axis_bI)}
