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
calls :meth:`StabilizeProfile.step_block` once per chunk. Everything that does not depend on
the loop is computed there on whole arrays: the platform at every quadrature node, the
commands, and the error model's random draws for the chunk (:func:`.imu_errors.draw_chunk`,
from the same streams, so the numbers are those a sample-by-sample draw gives). One compiled
kernel (:func:`_loop_rows`) then steps sample by sample: the joint motion, the exact chain and
its Lobatto integral (the chain's and the error model's own row kernels), the run's error model
on that sample, the controller — so the loop reads exactly the samples that are emitted. The
loop state is a carry, so the output does not depend on the chunking; it equals the plain
per-sample loop tests/reference/ref_stabilize.py bit for bit. ``angles()`` (called by the
pipeline at the start of each segment) (re)starts the loop there: servo at the commanded
angles and rates. The samples at which each limit acted are counted (:class:`LimitCounts`,
:meth:`StabilizeProfile.report`) for the run's summary, warnings and metadata.

Backlash is not modelled: it makes the sensor rate jump when the gear engages (an impact),
which no piecewise-polynomial joint motion represents.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..errors import UsageError
from ..plugins import GimbalProfile, Trajectory
from ..records import GimbalAngles, GimbalGeometry, ImuSignals, PlatformState, PoseTruth
from . import earth
from .gimbal import _lever_arm, _mounting, chain_links
from .gimbal_limits import LimitMonitor
from .gimbal_profiles import check_options, option_number
from .imu_errors import (
    ChunkDraws,
    ErrorCarry,
    ImuErrorModel,
    draw_chunk,
    quantise_row,
    quantiser_lsb,
    sensor_arguments,
    sensor_row,
)
from .jit import kernel, mat9, mul9, sincos_into, store9
from .kinematics import LOB_W, exact_rates_row, interior_node_times, lobatto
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


# ------------------------------------------------------------------ the loop's row kernels
# Rotations are row-major 9-tuples (core.jit); scalar sin/cos/atan2/sqrt are libm's (as the
# per-sample reference loop tests/reference/ref_stabilize.py computes them with Python's math).


@kernel
def _exp9(x, y, z):  # pragma: no cover - compiled
    """Rodrigues: Exp([x, y, z]×) (rad) as a row-major 9-tuple."""
    a2 = x * x + y * y + z * z
    if a2 < 1e-8:
        s1 = 1.0 - a2 / 6.0 + a2 * a2 / 120.0
        s2 = 0.5 - a2 / 24.0 + a2 * a2 / 720.0
    else:
        a = math.sqrt(a2)
        s1 = math.sin(a) / a
        s2 = (1.0 - math.cos(a)) / a2
    return (1.0 - s2 * (y * y + z * z), -s1 * z + s2 * x * y, s1 * y + s2 * x * z,
            s1 * z + s2 * x * y, 1.0 - s2 * (x * x + z * z), -s1 * x + s2 * y * z,
            -s1 * y + s2 * x * z, s1 * x + s2 * y * z, 1.0 - s2 * (x * x + y * y))


@kernel
def _log9(E):  # pragma: no cover - compiled
    """Rotation vector (rad) of a rotation matrix (row-major 9-tuple, angle < pi)."""
    e00, e01, e02, e10, e11, e12, e20, e21, e22 = E
    vx, vy, vz = e21 - e12, e02 - e20, e10 - e01
    c = _max(-1.0, _min(1.0, 0.5 * (e00 + e11 + e22 - 1.0)))
    s = 0.5 * math.sqrt(vx * vx + vy * vy + vz * vz)
    ang = math.atan2(s, c)
    k = 0.5 + ang * ang / 12.0 if ang < 1e-6 else 0.5 * ang / s
    return k * vx, k * vy, k * vz


@kernel
def _jinv(st, ct, sr, cr, b0, b1, b2):  # pragma: no cover - compiled
    """Joint rates (pan, tilt, roll) that give the rate b (resolved in g_R) at the tilt and roll
    with sines and cosines st, ct, sr, cr.

    Joint axes in g_R: pan [-st, ct sr, ct cr], tilt [0, cr, -sr], roll [1, 0, 0]; singular at
    tilt = ±90° (cos tilt clamped to ±1e-3 there).
    """
    if abs(ct) < 1e-3:
        ct = math.copysign(1e-3, ct)
    pd = (sr * b1 + cr * b2) / ct
    return pd, cr * b1 - sr * b2, b0 + st * pd


@kernel
def _min(a, b):  # pragma: no cover - compiled
    """Python's min(a, b) (the first unless the second is smaller)."""
    return b if b < a else a


@kernel
def _max(a, b):  # pragma: no cover - compiled
    """Python's max(a, b) (the first unless the second is larger)."""
    return b if b > a else a


def joint_rates_for(theta: Array, w_gR: Array) -> Array:
    """Joint rates (:func:`_jinv`) for whole arrays: theta (N, 3) rad, w_gR (N, 3) rad/s -> joint rates (N, 3)."""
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
    theta_dot: Array | None  # (n, 3) rad/s commanded joint rates (before the step), if computed


@dataclass
class LoopState:
    """The carry of the loop across samples and chunks."""

    t_prev: float
    th: Array  # (3,) rad joint angles
    v: Array  # (3,) rad/s joint rates
    a: Array  # (3,) rad/s² joint accelerations held over the next interval
    a_lag: Array  # (3,) rad/s² torque-lag state
    integ: Array  # (3,) rad/s² rate-loop integrators
    C_hat: Array  # (3, 3) attitude estimate C_bI_n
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
        self.limits = LimitCounts()
        p = self.params
        self.limit_monitor = LimitMonitor(p.angle_min, p.angle_max, p.rate_max, p.accel_max)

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
    def _command(self, st: PlatformState, pan_carry: PanCarry, cmd_pan: float,
                 rates: bool = True) -> tuple[Command, PanCarry, float]:
        """Commanded angles/attitude/rates at the states ``st`` (time-ordered); ``rates``: also
        the commanded joint rates in NED-hold mode (only the loop's start needs them)."""
        C_bc_n, w_in_n = nav_rate_n(st)
        w_ibc_bc = st.omega_eb_b + earth.OMEGA_IE * st.C_b_e[:, 2, :]
        M = self.geometry.C_bI_gR
        R: Array | None = None  # C_gR_bc of the unstepped command, where computed
        theta_dot: Array | None = None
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
            if rates:
                w_ff = mtv(np.broadcast_to(self.C_hold, (len(st), 3, 3)), w_in_n)  # b_I fixed in n: rate of n
                R = C_gR_bc(theta)
                w_gR = mtv(R, w_ibc_bc)
                theta_dot = joint_rates_for(theta, w_ff @ M.T - w_gR)
        cmd_pan = float(theta[-1, 0])
        on = (st.t_s - self.stream_t0 >= self.params.step_at_s - 1e-9)[:, None] & np.any(self.params.step != 0.0)
        theta_c = theta + np.where(on, self.params.step, 0.0)
        # theta + 0.0 is theta itself unless an angle is -0.0 (then its sines' zeros change sign)
        same = R is not None and not on.any() and not np.any(np.signbit(theta) & (theta == 0.0))
        C_cmd = C_bc_n @ (R if same else C_gR_bc(theta_c)) @ M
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
        assert cmd.theta_dot is not None
        th, v = cmd.theta[0].copy(), cmd.theta_dot[0].copy()
        C_true = (earth.state_ned_pose(st0)[4] @ C_gR_bc(cmd.theta) @ self.geometry.C_bI_gR)[0]
        # the integrator (if any) starts balancing the viscous friction
        integ = np.where(self.params.k_int > 0, self.params.viscous * v, 0.0)
        self.state = LoopState(float(platform.t_s[0]), th, v, np.zeros(3), np.zeros(3), integ, C_true.copy(), pc, cp)
        n = len(t_rel)
        z = np.zeros((n, 3))
        return GimbalAngles(np.broadcast_to(cmd.theta[0], (n, 3)).copy(), np.broadcast_to(cmd.theta_dot[0], (n, 3)).copy(), z)

    # ------------------------------------------------------------------ the loop
    def step_block(
        self, piece: Trajectory, t_end: Array, stream_t0: float, dt: float, model: ImuErrorModel, err_carry: ErrorCarry
    ) -> tuple[ImuSignals, PoseTruth, PoseTruth, Array, ImuSignals, ErrorCarry, dict[str, Array]]:
        """Run the loop over the intervals ending at ``t_end`` (n,) s (absolute), in one compiled pass.

        The platform states at every node, the commands and the error model's random draws of
        the chunk are computed up front (whole arrays); the kernel then steps sample by sample.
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
        # each interval's start node is the previous one's end: 3n + 1 distinct instants
        st_all = piece.state(np.concatenate([[s.t_prev], nodes[:, 1:].ravel()]))
        st_end = st_all.take(slice(3, None, 3))
        cmd, s.pan_carry, s.cmd_pan = self._command(st_end, s.pan_carry, s.cmd_pan, rates=False)
        p = self.params
        geo = self.geometry
        beta = np.array([1.0 - math.exp(-TWO_PI * b * dt) if math.isfinite(b) else 1.0 for b in p.servo_bw_hz.tolist()])
        error_free = model.is_error_free
        if error_free:
            none = np.zeros((0, 3))
            draws = ChunkDraws(none, none, none, none)
        else:
            draws, err_carry = draw_chunk(model, err_carry, n, dt)
        lsb_dv, lsb_dth = quantiser_lsb(model, dt)
        quant = np.array([err_carry.sum_dv, err_carry.level_dv, err_carry.sum_dth, err_carry.level_dth], dtype=float)
        out = {k: np.empty((n, 3)) for k in ("f", "w", "dv", "dth", "fm", "wm", "dvm", "dthm", "ang", "rate", "r_e", "v_e")}
        C_e = np.empty((n, 3, 3))
        counts = np.zeros((len(LIMITS), 3), dtype=np.int64)
        first_sat = np.full(3, -1, dtype=np.int64)
        state = np.concatenate([s.th, s.v, s.a, s.a_lag, s.integ, s.C_hat.ravel()])
        _loop_rows(
            *(np.ascontiguousarray(x, dtype=float) for x in (st_all.r_e, st_all.v_e, st_all.a_e, st_all.C_b_e,
                                                              st_all.omega_eb_b, st_all.alpha_eb_b)),
            nodes - t_start[:, None], geo.levers, geo.C_bI_gR, geo.has_mounting,
            np.ascontiguousarray(cmd.C_cmd_n), np.ascontiguousarray(cmd.w_ff_bI), -cmd.w_in_n * dt,
            p.k_att, p.k_rate, p.k_int, beta, p.accel_max, p.rate_max, p.viscous, p.coulomb, p.angle_min, p.angle_max,
            float(dt), error_free, *sensor_arguments(model, draws, dt)[:-1], lsb_dv, lsb_dth, quant, state,
            out["f"], out["w"], out["dv"], out["dth"], out["fm"], out["wm"], out["dvm"], out["dthm"], out["ang"],
            out["rate"], out["r_e"], out["v_e"], C_e, counts, first_sat)
        s.th, s.v, s.a, s.a_lag, s.integ = (state[3 * i:3 * i + 3].copy() for i in range(5))
        s.C_hat = state[15:].reshape(3, 3).copy()
        s.t_prev = float(t_end[-1])
        if not error_free:
            err_carry = replace(err_carry, sum_dv=quant[0].copy(), level_dv=quant[1].copy(), sum_dth=quant[2].copy(),
                                level_dth=quant[3].copy())
        self.limits.add(n, counts)
        true = ImuSignals(out["f"], out["w"], out["dv"], out["dth"])
        meas_all = ImuSignals(out["fm"], out["wm"], out["dvm"], out["dthm"])
        imu_pose = earth.pose_truth(*earth.ned_pose(out["r_e"], out["v_e"], C_e))
        plat_pose = earth.state_pose_truth(st_end)
        # true b_I attitude w.r.t. the platform's NED (the frame the command is resolved in)
        C_true = transpose(earth.C_n_e(plat_pose.lat_rad, plat_pose.lon_rad)) @ C_e
        extra = self._extras(imu_pose, C_true, cmd, out["ang"], out["rate"])
        self.limit_monitor.add(t_end - stream_t0, dt, out["ang"], out["rate"], cmd.theta, extra["pointing_error_rad"])
        self.limit_monitor.add_saturation(t_end - stream_t0, counts[2], counts[3], first_sat)
        return true, imu_pose, plat_pose, out["ang"], meas_all, err_carry, extra

    def report(self) -> dict[str, Any]:
        """What the loop met so far: samples at each limit per joint axis (:class:`LimitCounts`)."""
        return {"profile": "stabilize", **self.limits.report()}

    def report_lines(self) -> list[str]:
        """The run summary's line of the limit counts (the warnings are :meth:`run_warnings`)."""
        return [self.limits.line()]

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



#: the limits :func:`_loop_rows` counts (the bit of limit i in a sample's flag: 1 << i)
LIMITS = ("rate_limit", "travel_limit", "torque_limit", "integrator_limit")
RATE_LIMIT, TRAVEL_LIMIT, TORQUE_LIMIT, INTEGRATOR_LIMIT = 1, 2, 4, 8


@dataclass
class LimitCounts:
    """Samples at which each limit acted, per joint axis (pan, tilt, roll), over a run.

    A sample counts at a limit when the acceleration the loop decided at it (held over the next
    interval) was cut: ``rate_limit`` by ``rate_max_rps``, ``travel_limit`` by the braking bound
    of the travel stops (``angle_min_deg``/``angle_max_deg``), ``torque_limit`` when the lagged
    torque command exceeded ``accel_max_rps2``; ``integrator_limit`` when the rate loop's
    integrator sat at its clamp (±accel_max). The last two are the loop saturating.
    """

    samples: int = 0
    counts: Array = field(default_factory=lambda: np.zeros((len(LIMITS), 3), dtype=np.int64))

    def add(self, n: int, counts: Array) -> None:
        """Add a chunk of n samples and its counts (len(LIMITS), 3) per limit and joint axis."""
        self.samples += int(n)
        self.counts += counts

    def report(self) -> dict[str, Any]:
        """{"samples": N, "rate_limit": [pan, tilt, roll], ...}: plain ints (JSON-able)."""
        return {"samples": self.samples, **{name: self.counts[i].tolist() for i, name in enumerate(LIMITS)}}

    def line(self) -> str:
        """The summary line of :meth:`report`."""
        return (f"gimbal stabilize: samples at a limit (pan/tilt/roll of {self.samples}): "
                + ", ".join(f"{name.split('_')[0]} {'/'.join(str(int(c)) for c in self.counts[i])}"
                            for i, name in enumerate(LIMITS)))


@kernel
def _loop_rows(r1, v1, a1, C1, w1, al1, tau, levers, M, mount, C_cmd, w_ff, win_dt,
               k_att, k_rate, k_int, beta, amax, vmax, cv, cc, lo, hi, dt, error_free,
               b_a, b_g, bias_a, bias_g, A, G, Gg, range_a, range_g, z_a, z_g, sd_a, sd_g, lsb_dv, lsb_dth, quant,
               state, f, w, dv, dth, fm, wm, dvm, dthm, ang, rate, r_e, v_e, C_e, counts,
               first_sat):  # pragma: no cover - compiled
    """The stabilise loop over the n samples of a chunk (the module docstring's loop, in order).

    Inputs: the platform's ECEF states at the 4 Lobatto nodes of every interval (3n + 1 rows:
    interval k's are rows 3k to 3k + 3, its start shared with the previous end) and the nodes'
    offsets from the interval start ``tau`` (n, 4) s; the gimbal geometry; the command (C_cmd (n, 3, 3), w_ff (n, 3) rad/s, win_dt = -ω_in_n dt (n, 3) rad); the loop and
    servo parameters (3,) each; the error model (:func:`~.imu_errors.sensor_arguments` and the
    draws of the chunk, the quantiser steps and ``quant`` (4, 3): running sums and levels of
    dv and dtheta, updated). ``state`` (24,): θ, θ̇, θ̈, torque lag, integrators, Ĉ (row-major),
    updated. Per sample: the joint motion (constant acceleration) at the nodes, the exact chain
    and rates there (:mod:`.gimbal`, :mod:`.kinematics`), the Lobatto integral, the run's error
    model on that sample (:func:`~.imu_errors.sensor_row`, :func:`~.imu_errors.quantise_row`),
    then the controller on the emitted gyro. Outputs (n, 3): true and measured f, ω, dv, dθ,
    the joint angles and rates at the interval ends, the IMU's ECEF r, v, C at the ends;
    ``counts`` (len(LIMITS), 3): the samples at each limit per joint axis, incremented; and
    ``first_sat`` (3,): per axis the first sample that saturated the loop (torque or integrator
    limit), where it is still -1."""
    n = tau.shape[0]
    th4, c4, s4, v4 = np.empty(12), np.empty(12), np.empty(12), np.empty(12)
    fn, wnod = np.empty((4, 3)), np.empty((4, 3))
    l0, l1, l2, l3 = levers[0], levers[1], levers[2], levers[3]
    th, v, a = state[0:3], state[3:6], state[6:9]
    a_lag, integ = state[9:12], state[12:15]
    Ch = (state[15], state[16], state[17], state[18], state[19], state[20], state[21], state[22], state[23])
    q_sum_dv, q_lev_dv, q_sum_dth, q_lev_dth = quant[0], quant[1], quant[2], quant[3]
    quant_dv = lsb_dv[0] > 0 or lsb_dv[1] > 0 or lsb_dv[2] > 0
    quant_dth = lsb_dth[0] > 0 or lsb_dth[1] > 0 or lsb_dth[2] > 0
    for k in range(n):
        # joint motion over the interval: constant acceleration a (decided at the last sample)
        for i in range(4):
            t = tau[k, i]
            for j in range(3):
                th4[3 * i + j] = th[j] + v[j] * t + 0.5 * a[j] * t * t
                v4[3 * i + j] = v[j] + a[j] * t
        sincos_into(th4, s4, c4)
        for i in range(4):  # the exact chain and the instantaneous rates at the 4 nodes
            q = 3 * k + i  # the instants of interval k: rows 3k (its start) to 3k + 3 (its end)
            u = 3 * i
            plat = (r1[q, 0], r1[q, 1], r1[q, 2], v1[q, 0], v1[q, 1], v1[q, 2], a1[q, 0], a1[q, 1], a1[q, 2],
                    *mat9(C1, q), w1[q, 0], w1[q, 1], w1[q, 2], al1[q, 0], al1[q, 1], al1[q, 2])
            st = chain_links(plat, (c4[u], s4[u], v4[u], a[0]), (c4[u + 1], s4[u + 1], v4[u + 1], a[1]),
                             (c4[u + 2], s4[u + 2], v4[u + 2], a[2]), l0, l1, l2)
            if mount:
                st = _mounting(_lever_arm(st, l3[0], l3[1], l3[2]), M)
            (fn[i, 0], fn[i, 1], fn[i, 2], wnod[i, 0], wnod[i, 1], wnod[i, 2]) = exact_rates_row(
                (st[0], st[1], st[2]), (st[3], st[4], st[5]), (st[6], st[7], st[8]),
                (st[9], st[10], st[11], st[12], st[13], st[14], st[15], st[16], st[17]), (st[18], st[19], st[20]))
            if i == 3:
                r_e[k, 0], r_e[k, 1], r_e[k, 2], v_e[k, 0], v_e[k, 1], v_e[k, 2] = st[0], st[1], st[2], st[3], st[4], st[5]
                store9(C_e, k, (st[9], st[10], st[11], st[12], st[13], st[14], st[15], st[16], st[17]))
        for j in range(3):
            dv[k, j] = lobatto(dt, LOB_W, fn[0, j], fn[1, j], fn[2, j], fn[3, j])
            dth[k, j] = lobatto(dt, LOB_W, wnod[0, j], wnod[1, j], wnod[2, j], wnod[3, j])
            f[k, j], w[k, j] = dv[k, j] / dt, dth[k, j] / dt
        # ---- the run's error model on this sample: what the pipeline emits
        if error_free:
            for j in range(3):
                fm[k, j], wm[k, j], dvm[k, j], dthm[k, j] = f[k, j], w[k, j], dv[k, j], dth[k, j]
        else:
            sensor_row(f, w, k, b_a, b_g, bias_a, bias_g, A, G, Gg, range_a, range_g, z_a, z_g, sd_a, sd_g, dt,
                       dvm, dthm)
            if quant_dv:
                quantise_row(dvm, k, lsb_dv, q_sum_dv, q_lev_dv)
            if quant_dth:
                quantise_row(dthm, k, lsb_dth, q_sum_dth, q_lev_dth)
            for j in range(3):
                fm[k, j], wm[k, j] = dvm[k, j] / dt, dthm[k, j] / dt
        for j in range(3):
            th[j], v[j] = th4[9 + j], v4[9 + j]
            ang[k, j], rate[k, j] = th[j], v[j]
        # ---- controller: estimate, attitude error, PI rate loop
        Ch = mul9(mul9(_exp9(win_dt[k, 0], win_dt[k, 1], win_dt[k, 2]), Ch), _exp9(dthm[k, 0], dthm[k, 1], dthm[k, 2]))
        h00, h01, h02, h10, h11, h12, h20, h21, h22 = Ch
        m00, m01, m02, m10, m11, m12, m20, m21, m22 = mat9(C_cmd, k)
        phi0, phi1, phi2 = _log9((  # Ĉᵀ C_cmd
            h00 * m00 + h10 * m10 + h20 * m20, h00 * m01 + h10 * m11 + h20 * m21, h00 * m02 + h10 * m12 + h20 * m22,
            h01 * m00 + h11 * m10 + h21 * m20, h01 * m01 + h11 * m11 + h21 * m21, h01 * m02 + h11 * m12 + h21 * m22,
            h02 * m00 + h12 * m10 + h22 * m20, h02 * m01 + h12 * m11 + h22 * m21, h02 * m02 + h12 * m12 + h22 * m22))
        d0, d1, d2 = w_ff[k, 0] - wm[k, 0], w_ff[k, 1] - wm[k, 1], w_ff[k, 2] - wm[k, 2]
        # b_I -> g_R: x_gR = M x_bI
        s_t, c_t, s_r, c_r = math.sin(th[1]), math.cos(th[1]), math.sin(th[2]), math.cos(th[2])
        e_rate = _jinv(s_t, c_t, s_r, c_r, M[0, 0] * d0 + M[0, 1] * d1 + M[0, 2] * d2,
                       M[1, 0] * d0 + M[1, 1] * d1 + M[1, 2] * d2, M[2, 0] * d0 + M[2, 1] * d1 + M[2, 2] * d2)
        e_att = _jinv(s_t, c_t, s_r, c_r, M[0, 0] * phi0 + M[0, 1] * phi1 + M[0, 2] * phi2,
                      M[1, 0] * phi0 + M[1, 1] * phi1 + M[1, 2] * phi2, M[2, 0] * phi0 + M[2, 1] * phi1 + M[2, 2] * phi2)
        for j in range(3):
            flag = 0
            e = k_att[j] * e_att[j] + e_rate[j]
            ij = integ[j] + k_int[j] * e * dt
            if ij > amax[j]:
                ij, flag = amax[j], INTEGRATOR_LIMIT
            elif ij < -amax[j]:
                ij, flag = -amax[j], INTEGRATOR_LIMIT
            integ[j] = ij
            a_cmd = k_rate[j] * e + ij
            a_lag[j] += beta[j] * (a_cmd - a_lag[j])
            if a_lag[j] > amax[j] or a_lag[j] < -amax[j]:
                flag |= TORQUE_LIMIT
            drive = _min(_max(a_lag[j], -amax[j]), amax[j])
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
            hi_by, lo_by = RATE_LIMIT, RATE_LIMIT  # which limit sets each bound
            if math.isfinite(hi[j]):
                room = _max(hi[j] - th[j], 0.0)
                bound = 2.0 * room / dt - vj
                if bound < v_hi:
                    v_hi, hi_by = bound, TRAVEL_LIMIT
                if math.isfinite(amax[j]):
                    bound = math.sqrt(2.0 * amax[j] * room)
                    if bound < v_hi:
                        v_hi, hi_by = bound, TRAVEL_LIMIT
            if math.isfinite(lo[j]):
                room = _max(th[j] - lo[j], 0.0)
                bound = -2.0 * room / dt - vj
                if bound > v_lo:
                    v_lo, lo_by = bound, TRAVEL_LIMIT
                if math.isfinite(amax[j]):
                    bound = -math.sqrt(2.0 * amax[j] * room)
                    if bound > v_lo:
                        v_lo, lo_by = bound, TRAVEL_LIMIT
            if v_lo > v_hi:
                v_hi, hi_by = v_lo, lo_by
            v_end = vj + acc * dt
            if v_end > v_hi:
                acc, flag = (v_hi - vj) / dt, flag | hi_by
            elif v_end < v_lo:
                acc, flag = (v_lo - vj) / dt, flag | lo_by
            a[j] = acc
            for bit in range(4):  # the samples at each limit (LIMITS), per joint axis
                if flag & (1 << bit):
                    counts[bit, j] += 1
            if flag & (TORQUE_LIMIT | INTEGRATOR_LIMIT) and first_sat[j] < 0:
                first_sat[j] = k
    for i in range(9):
        state[15 + i] = Ch[i]
