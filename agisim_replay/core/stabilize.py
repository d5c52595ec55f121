"""Inertially stabilised gimbal: a control loop on the simulated gyro drives servo models.

``stabilize`` holds a sensor (b_I) attitude fixed in NED (option ``attitude_deg`` = roll, pitch,
yaw of b_I in NED; default: the platform's attitude at the start of the stream);
``stabilize:LAT,LON,ALT`` keeps the sensor axis on a geographic target (the commanded angles
come from :mod:`.pointing`, with its ``sensor_axis`` and ``roll`` options).

Loop (per joint axis j = pan, tilt, roll; runs once per IMU sample, DESIGN §1 "closed loop"):

* **Attitude estimate** Ĉ (b_I -> n), propagated with the *measured* gyro increment of each
  sample (the error-laden one the pipeline emits) and the navigation-frame rate ω_in_n from the
  platform's navigation solution (taken as truth): ``Ĉ_k = Exp(-ω_in_n dt) Ĉ_{k-1} Exp(ω̃_k dt)``.
  It starts at the true attitude (the gimbal knows its attitude at switch-on). A gyro bias
  therefore rotates the held attitude at the bias rate — as on a real rate-integrating gimbal.
* **P attitude loop**: φ = Log(Ĉᵀ C_cmd) (rotation vector to the command, in b_I), mapped to
  joint coordinates with the joint Jacobian J(θ) (joint axes resolved in b_I, from the encoder
  angles): φ_j = J⁻¹ φ.
* **PI rate loop**: e_j = k_att_j φ_j + (J⁻¹ (ω_ff - ω̃))_j, ω_ff the commanded inertial rate of
  b_I (NED hold: the NED frame's rate; target: from the commanded angles' rates);
  a_cmd_j = k_rate_j e_j + k_int_j ∫ e_j dt (the integral clamped to ±accel_max).
* **Servo** (per joint): joint inertia driven by the motor; the commanded acceleration passes a
  first-order torque lag (``servo_bw_hz``), the torque limit (``accel_max_rps2``), viscous
  (``viscous_per_s``) and Coulomb (``coulomb_rps2``, with stiction) friction, then the rate
  limit (``rate_max_rps``) and soft angle limits (``angle_min_deg``/``angle_max_deg``: the rate
  is bounded so the joint can brake to the stop). The resulting acceleration is held constant
  over the next sample interval (zero-order hold at the IMU rate), so between samples the angles
  are exact quadratics: θ, θ̇, θ̈ are consistent at the interior quadrature nodes.

With k_int = 0 and ideal servos the single-axis attitude response is exactly second order:
ψ̈ + k_rate ψ̇ + k_rate k_att ψ = k_rate k_att ψ_cmd, so ``bandwidth_hz`` (ω_n/2π) and
``damping`` (ζ) set k_rate = 2ζω_n, k_att = ω_n/(2ζ); k_int defaults to k_rate ω_n / 5 (the PI
zero a factor 5 below ω_n; stable for every k_int >= 0 when ζ > 0.5). Explicit ``k_att``,
``k_rate``, ``k_int`` (per axis) override them. The discrete loop adds about one sample of delay.

How the loop gets the simulated gyro: the pipeline's closed-loop hook (``closed_loop = True``)
calls :meth:`StabilizeProfile.step_block`, which evaluates the exact gimbal chain sample by
sample and calls the run's own :func:`apply_errors` with the shared error carry for each
sample, so the loop reads exactly the samples that are emitted. That is a per-sample Python
loop (feedback is sequential): roughly 2–3 k samples/s. The loop state is a carry, so the
output does not depend on the chunking. ``angles()`` (called by the pipeline at the start of
each segment) (re)starts the loop there: servo at the commanded angles and rates.

Backlash is not modelled: it makes the sensor rate jump when the gear engages (an impact),
which no piecewise-polynomial joint motion represents.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import UsageError
from ..plugins import GimbalProfile, Trajectory
from ..records import GimbalAngles, GimbalGeometry, ImuSignals, PlatformState, PoseTruth
from . import earth
from .gimbal import exact_chain
from .gimbal_limits import LimitMonitor
from .gimbal_profiles import check_options, option_number
from .imu_errors import ErrorCarry, ImuErrorModel, apply_errors
from .kinematics import exact_rates, integrate_lobatto, interior_node_times
from .pointing import (
    PanCarry,
    PointingSetup,
    parse_axis,
    parse_roll_mode,
    parse_target,
    pointing_error,
    solve_continuous,
)
from .rotation import angle_between, dcm_to_euler, dcm_to_rotvec, euler_to_dcm, mtv, transpose

Array = np.ndarray
TWO_PI = 2.0 * math.pi
#: joint rates below this (rad/s) count as "at rest" for stiction
STICK_RPS = 1e-9

_VEC_OPTS = ("k_att", "k_rate", "k_int", "servo_bw_hz", "accel_max_rps2", "rate_max_rps", "viscous_per_s",
             "coulomb_rps2", "angle_min_deg", "angle_max_deg", "step_deg")
_SCALAR_OPTS = ("bandwidth_hz", "damping", "step_at_s")
OPTIONS = set(_VEC_OPTS) | set(_SCALAR_OPTS) | {"attitude_deg", "sensor_axis", "roll"}


def _vec(options: dict[str, Any], name: str, default: float) -> Array:
    raw = options.get(name, default)
    try:
        v = np.broadcast_to(np.asarray(raw, dtype=float), (3,)).copy()
    except (TypeError, ValueError) as err:
        raise UsageError(f"gimbal option {name} must be a number or 3 numbers (pan, tilt, roll), got {raw!r}") from err
    if np.any(np.isnan(v)):
        raise UsageError(f"gimbal option {name} must not be NaN")
    return v


def _scalar(options: dict[str, Any], name: str, default: float) -> float:
    return option_number(name, options.get(name, default))


@dataclass(frozen=True)
class LoopParams:
    """Validated loop and servo parameters, per joint axis (pan, tilt, roll)."""

    k_att: Array  # 1/s
    k_rate: Array  # 1/s
    k_int: Array  # 1/s²
    servo_bw_hz: Array  # torque lag bandwidth, inf = none
    accel_max: Array  # rad/s²
    rate_max: Array  # rad/s
    viscous: Array  # 1/s
    coulomb: Array  # rad/s²
    angle_min: Array  # rad
    angle_max: Array  # rad
    step: Array  # rad, command step on the joint angles
    step_at_s: float

    @staticmethod
    def from_options(options: dict[str, Any]) -> LoopParams:
        bw = _scalar(options, "bandwidth_hz", 2.0)
        zeta = _scalar(options, "damping", 0.7)
        if bw <= 0 or zeta <= 0:
            raise UsageError("gimbal options bandwidth_hz and damping must be > 0")
        wn = TWO_PI * bw
        k_rate = _vec(options, "k_rate", 2.0 * zeta * wn)
        k_int = _vec(options, "k_int", 0.0) if "k_int" in options else k_rate * wn / 5.0
        p = LoopParams(
            k_att=_vec(options, "k_att", wn / (2.0 * zeta)), k_rate=k_rate, k_int=k_int,
            servo_bw_hz=_vec(options, "servo_bw_hz", math.inf), accel_max=_vec(options, "accel_max_rps2", math.inf),
            rate_max=_vec(options, "rate_max_rps", math.inf), viscous=_vec(options, "viscous_per_s", 0.0),
            coulomb=_vec(options, "coulomb_rps2", 0.0),
            angle_min=np.radians(_vec(options, "angle_min_deg", -math.inf)),
            angle_max=np.radians(_vec(options, "angle_max_deg", math.inf)),
            step=np.radians(_vec(options, "step_deg", 0.0)), step_at_s=_scalar(options, "step_at_s", 0.0),
        )
        for name in ("k_att", "k_rate", "k_int", "viscous", "coulomb"):
            v = getattr(p, name)
            if np.any(v < 0) or not np.all(np.isfinite(v)):
                raise UsageError(f"gimbal option {name} must be finite and >= 0")
        for name in ("servo_bw_hz", "accel_max", "rate_max"):
            if np.any(getattr(p, name) <= 0):
                raise UsageError(f"gimbal option {name} must be > 0")
        if np.any(p.angle_min >= p.angle_max):
            raise UsageError("gimbal options angle_min_deg must be below angle_max_deg")
        return p


# ------------------------------------------------------------------ small 3x3 float helpers
def _mm(A: list[list[float]], B: list[list[float]]) -> list[list[float]]:
    return [[A[i][0] * B[0][j] + A[i][1] * B[1][j] + A[i][2] * B[2][j] for j in range(3)] for i in range(3)]


def _exp(x: float, y: float, z: float) -> list[list[float]]:
    """Rodrigues: Exp([x, y, z]×) as nested lists."""
    a2 = x * x + y * y + z * z
    if a2 < 1e-8:
        s1 = 1.0 - a2 / 6.0 + a2 * a2 / 120.0
        s2 = 0.5 - a2 / 24.0 + a2 * a2 / 720.0
    else:
        a = math.sqrt(a2)
        s1 = math.sin(a) / a
        s2 = (1.0 - math.cos(a)) / a2
    return [
        [1.0 - s2 * (y * y + z * z), -s1 * z + s2 * x * y, s1 * y + s2 * x * z],
        [s1 * z + s2 * x * y, 1.0 - s2 * (x * x + z * z), -s1 * x + s2 * y * z],
        [-s1 * y + s2 * x * z, s1 * x + s2 * y * z, 1.0 - s2 * (x * x + y * y)],
    ]


def _log(E: list[list[float]]) -> tuple[float, float, float]:
    """Rotation vector of a rotation matrix (angle < pi)."""
    vx, vy, vz = E[2][1] - E[1][2], E[0][2] - E[2][0], E[1][0] - E[0][1]
    c = max(-1.0, min(1.0, 0.5 * (E[0][0] + E[1][1] + E[2][2] - 1.0)))
    s = 0.5 * math.sqrt(vx * vx + vy * vy + vz * vz)
    ang = math.atan2(s, c)
    k = 0.5 + ang * ang / 12.0 if ang < 1e-6 else 0.5 * ang / s
    return k * vx, k * vy, k * vz


def _jinv(th: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    """Joint rates (pan, tilt, roll) that give the rate b (resolved in g_R) at joint angles th.

    Joint axes in g_R: pan [-st, ct sr, ct cr], tilt [0, cr, -sr], roll [1, 0, 0]; singular at
    tilt = ±90° (cos tilt clamped to ±1e-3 there).
    """
    st, ct = math.sin(th[1]), math.cos(th[1])
    sr, cr = math.sin(th[2]), math.cos(th[2])
    if abs(ct) < 1e-3:
        ct = math.copysign(1e-3, ct)
    pd = (sr * b[1] + cr * b[2]) / ct
    return pd, cr * b[1] - sr * b[2], b[0] + st * pd


def joint_rates_for(theta: Array, w_gR: Array) -> Array:
    """Vectorised :func:`_jinv`: theta (N, 3) rad, w_gR (N, 3) rad/s -> joint rates (N, 3)."""
    st, ct = np.sin(theta[:, 1]), np.cos(theta[:, 1])
    sr, cr = np.sin(theta[:, 2]), np.cos(theta[:, 2])
    ct = np.where(np.abs(ct) < 1e-3, np.copysign(1e-3, ct), ct)
    pd = (sr * w_gR[:, 1] + cr * w_gR[:, 2]) / ct
    return np.stack([pd, cr * w_gR[:, 1] - sr * w_gR[:, 2], w_gR[:, 0] + st * pd], -1)


def C_gR_bc(theta: Array) -> Array:
    """Rz(pan) Ry(tilt) Rx(roll) (N, 3, 3) for joint angles (N, 3)."""
    from .rotation import rot_axis

    return rot_axis(2, theta[:, 0]) @ rot_axis(1, theta[:, 1]) @ rot_axis(0, theta[:, 2])


def nav_rate_n(st: PlatformState) -> tuple[Array, Array]:
    """(C_bc_n (N, 3, 3), omega_in_n (N, 3) rad/s) of the platform's navigation solution."""
    lat, lon, h, v_n, C_bc_n = earth.state_ned_pose(st)
    R_N, R_E = earth.radii(lat)
    w = np.stack([
        earth.OMEGA_IE * np.cos(lat) + v_n[:, 1] / (R_E + h),
        -v_n[:, 0] / (R_N + h),
        -earth.OMEGA_IE * np.sin(lat) - v_n[:, 1] * np.tan(lat) / (R_E + h),
    ], -1)
    return C_bc_n, w


def _unwrap_pan(pan: Array, prev: float) -> Array:
    """Pan continued from ``prev`` (integer turns, elementwise exact)."""
    w = pan - TWO_PI * np.round(pan / TWO_PI)
    base = np.concatenate([[prev - TWO_PI * round(prev / TWO_PI)], w[:-1]])
    step = np.round((base - w) / TWO_PI)
    step[0] = round((prev - w[0]) / TWO_PI)
    return w + TWO_PI * np.cumsum(step)


@dataclass
class Command:
    """Commanded joint angles and sensor attitude at the interval ends of one chunk."""

    theta: Array  # (n, 3) rad (including the step)
    C_cmd_n: Array  # (n, 3, 3) commanded C_bI_n
    w_ff_bI: Array  # (n, 3) rad/s commanded inertial rate of b_I
    w_in_n: Array  # (n, 3) rad/s navigation-frame rate
    theta_dot: Array  # (n, 3) rad/s commanded joint rates (before the step)


@dataclass
class LoopState:
    """The carry of the loop across samples and chunks."""

    t_prev: float
    th: list[float]
    v: list[float]
    a: list[float]
    a_lag: list[float]
    integ: list[float]
    C_hat: list[list[float]]
    pan_carry: PanCarry = field(default_factory=PanCarry)
    cmd_pan: float = 0.0


class StabilizeProfile(GimbalProfile):
    """``stabilize`` / ``stabilize:LAT,LON,ALT``: closed-loop stabilised gimbal (module docstring)."""

    closed_loop = True
    #: the ImuChunk.extra arrays of every chunk (name -> width), for RunInfo.extra_fields
    extra_fields = {"gimbal_cmd_rad": 3, "gimbal_rate_rps": 3, "attitude_error_rad": 3, "pointing_error_rad": 1}

    def __init__(self, arg: str, options: dict[str, Any]) -> None:
        check_options(options, OPTIONS, "stabilize")
        self.params = LoopParams.from_options(options)
        self.geometry = GimbalGeometry()
        self.target: PointingSetup | None = None
        if arg:
            self.target = PointingSetup(parse_target(arg, "stabilize"), parse_axis(options.get("sensor_axis", "+x")),
                                        parse_roll_mode(options.get("roll", "zero")), self.geometry)
        elif "sensor_axis" in options or "roll" in options:
            raise UsageError("gimbal options sensor_axis and roll need a target (stabilize:LAT,LON,ALT)")
        self.sensor_axis = self.target.sensor_axis_bI if self.target else np.array([1.0, 0.0, 0.0])
        self.C_hold: Array | None = None
        if "attitude_deg" in options:
            rpy = _vec(options, "attitude_deg", 0.0)
            if not np.all(np.isfinite(rpy)):
                raise UsageError("gimbal option attitude_deg must be 3 finite numbers (roll, pitch, yaw)")
            self.C_hold = euler_to_dcm(np.radians(rpy))
        self.state: LoopState | None = None
        self.stream_t0 = 0.0
        p = self.params
        self.limit_monitor = LimitMonitor(p.angle_min, p.angle_max, p.rate_max)

    def run_warnings(self) -> list[str]:
        """The profile's own report at the end of a run: axes that sat at a travel stop or
        rate limit, or were commanded beyond their travel (the pipeline prints these)."""
        return self.limit_monitor.warnings()

    def bind(self, geometry: GimbalGeometry) -> None:
        """Use the run's gimbal geometry (the pipeline's hook calls this)."""
        self.geometry = geometry
        if self.target is not None:
            t = self.target
            self.target = PointingSetup(t.target_e, t.sensor_axis_bI, t.roll_mode, geometry)

    # ------------------------------------------------------------------ commands
    def _command(self, st: PlatformState, pan_carry: PanCarry, cmd_pan: float) -> tuple[Command, PanCarry, float]:
        """Commanded angles/attitude/rates at the states ``st`` (time-ordered)."""
        C_bc_n, w_in_n = nav_rate_n(st)
        w_ibc_bc = st.omega_eb_b + earth.OMEGA_IE * st.C_b_e[:, 2, :]
        M = self.geometry.C_bI_gR
        if self.target is not None:
            ang, pan_carry = solve_continuous(st, self.target, pan_carry)
            theta, theta_dot = ang.theta_rad, ang.theta_dot
            R = C_gR_bc(theta)
            w_gR = mtv(R, w_ibc_bc)
            rel = _joint_rate_vec(theta, theta_dot)
            w_ff = (w_gR + rel) @ M  # C_gR_bI = M^T: (M^T x) as row @ M
        else:
            assert self.C_hold is not None
            Mt = transpose(C_bc_n) @ self.C_hold @ M.T  # Rz Ry Rx = C_n_bc C_bI_n C_gR_bI
            rpy = dcm_to_euler(Mt)
            theta = np.stack([rpy[:, 2], rpy[:, 1], rpy[:, 0]], -1)
            theta[:, 0] = _unwrap_pan(theta[:, 0], cmd_pan)
            w_ff = mtv(np.broadcast_to(self.C_hold, (len(st), 3, 3)), w_in_n)  # b_I fixed in n: rate of n
            R = C_gR_bc(theta)
            w_gR = mtv(R, w_ibc_bc)
            theta_dot = joint_rates_for(theta, w_ff @ M.T - w_gR)
        cmd_pan = float(theta[-1, 0])
        on = (st.t_s - self.stream_t0 >= self.params.step_at_s - 1e-9)[:, None] & np.any(self.params.step != 0.0)
        theta_c = theta + np.where(on, self.params.step, 0.0)
        C_cmd = C_bc_n @ C_gR_bc(theta_c) @ M
        if self.target is None:
            w_ff = mtv(C_cmd, w_in_n)  # the (stepped) commanded attitude is fixed in n
        return Command(theta_c, C_cmd, w_ff, w_in_n, theta_dot), pan_carry, cmd_pan

    # ------------------------------------------------------------------ reset
    def angles(self, t_rel_s: Any, platform: PlatformState, trajectory: Trajectory) -> GimbalAngles:
        """(Re)start the loop at the first instant (the pipeline calls this at each segment start).

        The servo starts at the commanded angles and rates, the attitude estimate at the truth.
        Returns those angles (rates, zero acceleration) at every requested instant.
        """
        t_rel = np.asarray(t_rel_s, float)
        st0 = platform.take(slice(0, 1))
        self.stream_t0 = float(platform.t_s[0] - t_rel[0])
        if self.C_hold is None and self.target is None:
            C_bc_n, _ = nav_rate_n(st0)
            self.C_hold = C_bc_n[0] @ self.geometry.C_bI_gR
        prev = self.state
        cmd, pc, cp = self._command(st0, prev.pan_carry if prev else PanCarry(), prev.cmd_pan if prev else 0.0)
        th = cmd.theta[0].tolist()
        v = cmd.theta_dot[0].tolist()
        C_true = (earth.state_ned_pose(st0)[4] @ C_gR_bc(cmd.theta) @ self.geometry.C_bI_gR)[0]
        self.state = LoopState(float(platform.t_s[0]), th, v, [0.0] * 3, [0.0] * 3,
                               # the integrator (if any) starts balancing the viscous friction
                               [float(self.params.viscous[j]) * v[j] if self.params.k_int[j] > 0 else 0.0
                                for j in range(3)], C_true.tolist(), pc, cp)
        n = len(t_rel)
        z = np.zeros((n, 3))
        return GimbalAngles(np.broadcast_to(cmd.theta[0], (n, 3)).copy(), np.broadcast_to(cmd.theta_dot[0], (n, 3)).copy(), z)

    # ------------------------------------------------------------------ the loop
    def step_block(
        self, piece: Trajectory, t_end: Array, stream_t0: float, dt: float, model: ImuErrorModel, err_carry: ErrorCarry
    ) -> tuple[ImuSignals, PoseTruth, PoseTruth, Array, ImuSignals, ErrorCarry, dict[str, Array]]:
        """Run the loop over the intervals ending at ``t_end`` (n,) s (absolute), one sample at a time.

        Returns (true signals, IMU truth, platform truth, joint angles (n, 3), measured signals,
        error carry, extras) — what the pipeline puts into the chunk.
        """
        s = self.state
        if s is None:
            raise UsageError("stabilize: the loop was not started (the pipeline calls angles() first)")
        n = len(t_end)
        t_start = np.concatenate([[s.t_prev], t_end[:-1]])
        nodes = np.empty((n, 4))
        nodes[:, 0] = t_start
        nodes[:, 1:3] = interior_node_times(t_end, dt)
        nodes[:, 3] = t_end
        st_all = piece.state(nodes.ravel())
        st_end = st_all.take(slice(3, None, 4))
        cmd, s.pan_carry, s.cmd_pan = self._command(st_end, s.pan_carry, s.cmd_pan)
        p = self.params
        geo = self.geometry
        M = geo.C_bI_gR
        Ml = M.tolist()
        k_att, k_rate, k_int = p.k_att.tolist(), p.k_rate.tolist(), p.k_int.tolist()
        beta = [1.0 - math.exp(-TWO_PI * b * dt) if math.isfinite(b) else 1.0 for b in p.servo_bw_hz.tolist()]
        amax, vmax = p.accel_max.tolist(), p.rate_max.tolist()
        cv, cc = p.viscous.tolist(), p.coulomb.tolist()
        lo, hi = p.angle_min.tolist(), p.angle_max.tolist()
        C_cmd_l = cmd.C_cmd_n.tolist()
        wff_l = cmd.w_ff_bI.tolist()
        win_l = (-cmd.w_in_n * dt).tolist()
        tau = (nodes - t_start[:, None]).tolist()
        f_rows = np.empty((n, 3))
        w_rows = np.empty((n, 3))
        fm_rows = np.empty((n, 3))
        wm_rows = np.empty((n, 3))
        dv_rows = np.empty((n, 3))
        dth_rows = np.empty((n, 3))
        dvm_rows = np.empty((n, 3))
        dthm_rows = np.empty((n, 3))
        ang = np.empty((n, 3))
        rate = np.empty((n, 3))
        r_e, v_e, C_e = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3, 3))
        th, v, a = s.th, s.v, s.a
        C_hat, integ, a_lag = s.C_hat, s.integ, s.a_lag
        for k in range(n):
            # joint motion over the interval: constant acceleration a (decided at the last sample)
            tk = np.asarray(tau[k])[:, None]
            th4 = np.asarray(th) + np.asarray(v) * tk + 0.5 * np.asarray(a) * tk * tk
            v4 = np.asarray(v) + np.asarray(a) * tk
            a4 = np.broadcast_to(np.asarray(a), (4, 3))
            imu = exact_chain(st_all.take(slice(4 * k, 4 * k + 4)), GimbalAngles(th4, v4, a4), geo)
            f, w = exact_rates(imu)
            dv = integrate_lobatto(f[0:1], f[None, 1:3], f[3:4], dt)
            dth = integrate_lobatto(w[0:1], w[None, 1:3], w[3:4], dt)
            meas, err_carry = apply_errors(ImuSignals(dv / dt, dth / dt, dv, dth), dt, model, err_carry)
            f_rows[k], w_rows[k], dv_rows[k], dth_rows[k] = dv[0] / dt, dth[0] / dt, dv[0], dth[0]
            fm_rows[k], wm_rows[k] = meas.f_ibI_bI[0], meas.omega_ibI_bI[0]
            dvm_rows[k], dthm_rows[k] = meas.dv_ibI_bI[0], meas.dtheta_ibI_bI[0]
            r_e[k], v_e[k], C_e[k] = imu.r_e[3], imu.v_e[3], imu.C_b_e[3]
            th = th4[3].tolist()
            v = v4[3].tolist()
            ang[k], rate[k] = th4[3], v4[3]
            # ---- controller (plain floats): estimate, attitude error, PI rate loop
            gx, gy, gz = meas.dtheta_ibI_bI[0].tolist()
            wn = win_l[k]
            C_hat = _mm(_mm(_exp(wn[0], wn[1], wn[2]), C_hat), _exp(gx, gy, gz))
            Cc = C_cmd_l[k]
            E = [[C_hat[0][i] * Cc[0][j] + C_hat[1][i] * Cc[1][j] + C_hat[2][i] * Cc[2][j] for j in range(3)]
                 for i in range(3)]
            phi = _log(E)
            wm = meas.omega_ibI_bI[0].tolist()
            wf = wff_l[k]
            de = (wf[0] - wm[0], wf[1] - wm[1], wf[2] - wm[2])
            # b_I -> g_R: x_gR = M x_bI
            de_g = tuple(Ml[i][0] * de[0] + Ml[i][1] * de[1] + Ml[i][2] * de[2] for i in range(3))
            ph_g = tuple(Ml[i][0] * phi[0] + Ml[i][1] * phi[1] + Ml[i][2] * phi[2] for i in range(3))
            thc = (th[0], th[1], th[2])
            ej_rate = _jinv(thc, de_g)  # type: ignore[arg-type]
            ej_att = _jinv(thc, ph_g)  # type: ignore[arg-type]
            a_new = [0.0, 0.0, 0.0]
            for j in range(3):
                e = k_att[j] * ej_att[j] + ej_rate[j]
                ij = integ[j] + k_int[j] * e * dt
                if ij > amax[j]:
                    ij = amax[j]
                elif ij < -amax[j]:
                    ij = -amax[j]
                integ[j] = ij
                a_cmd = k_rate[j] * e + ij
                a_lag[j] += beta[j] * (a_cmd - a_lag[j])
                drive = min(max(a_lag[j], -amax[j]), amax[j])
                vj = v[j]
                acc = drive - cv[j] * vj
                if cc[j] > 0.0:
                    if abs(vj) < STICK_RPS and abs(acc) <= cc[j]:
                        acc = -vj / dt  # stiction holds (the joint comes to rest)
                    else:
                        moving_up = vj >= STICK_RPS or (abs(vj) < STICK_RPS and acc > 0.0)
                        acc2 = acc - (cc[j] if moving_up else -cc[j])
                        if abs(vj) >= STICK_RPS and (vj + acc2 * dt) * vj < 0.0 and abs(acc) <= cc[j]:
                            acc2 = -vj / dt  # friction brings the joint to rest within the interval
                        acc = acc2
                # rate and soft angle limits on the rate at the end of the next interval
                v_hi, v_lo = vmax[j], -vmax[j]
                if math.isfinite(hi[j]):
                    room = max(hi[j] - th[j], 0.0)
                    v_hi = min(v_hi, 2.0 * room / dt - vj)
                    if math.isfinite(amax[j]):
                        v_hi = min(v_hi, math.sqrt(2.0 * amax[j] * room))
                if math.isfinite(lo[j]):
                    room = max(th[j] - lo[j], 0.0)
                    v_lo = max(v_lo, -2.0 * room / dt - vj)
                    if math.isfinite(amax[j]):
                        v_lo = max(v_lo, -math.sqrt(2.0 * amax[j] * room))
                v_hi = max(v_hi, v_lo)
                v_end = vj + acc * dt
                if v_end > v_hi:
                    acc = (v_hi - vj) / dt
                elif v_end < v_lo:
                    acc = (v_lo - vj) / dt
                a_new[j] = acc
            a = a_new
        s.th, s.v, s.a, s.C_hat, s.integ, s.a_lag = th, v, a, C_hat, integ, a_lag
        s.t_prev = float(t_end[-1])
        true = ImuSignals(f_rows, w_rows, dv_rows, dth_rows)
        meas_all = ImuSignals(fm_rows, wm_rows, dvm_rows, dthm_rows)
        imu_pose = earth.pose_truth(*earth.ned_pose(r_e, v_e, C_e))
        plat_pose = earth.state_pose_truth(st_end)
        # true b_I attitude w.r.t. the platform's NED (the frame the command is resolved in)
        C_true = transpose(earth.C_n_e(plat_pose.lat_rad, plat_pose.lon_rad)) @ C_e
        extra = self._extras(imu_pose, C_true, cmd, ang, rate)
        self.limit_monitor.add(t_end - stream_t0, dt, ang, rate, cmd.theta, extra["pointing_error_rad"])
        return true, imu_pose, plat_pose, ang, meas_all, err_carry, extra

    def _extras(self, imu: PoseTruth, C_true: Array, cmd: Command, ang: Array, rate: Array) -> dict[str, Array]:
        C_err = transpose(C_true) @ cmd.C_cmd_n  # commanded b_I -> true b_I
        att = dcm_to_rotvec(C_err)
        if self.target is not None:
            perr = pointing_error(imu, self.target.target_e, self.sensor_axis)
        else:
            s_true = C_true @ self.sensor_axis
            s_cmd = cmd.C_cmd_n @ self.sensor_axis
            perr = angle_between(s_true, s_cmd)
        return {"gimbal_cmd_rad": cmd.theta, "gimbal_rate_rps": rate, "attitude_error_rad": att,
                "pointing_error_rad": perr}


def _joint_rate_vec(theta: Array, theta_dot: Array) -> Array:
    """Rate of g_R w.r.t. b_c, resolved in g_R, from joint angles and rates (N, 3)."""
    st, ct = np.sin(theta[:, 1]), np.cos(theta[:, 1])
    sr, cr = np.sin(theta[:, 2]), np.cos(theta[:, 2])
    pd, td, rd = theta_dot[:, 0], theta_dot[:, 1], theta_dot[:, 2]
    return np.stack([-st * pd + rd, ct * sr * pd + cr * td, ct * cr * pd - sr * td], -1)

