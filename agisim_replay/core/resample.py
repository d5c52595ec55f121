"""Resampling irregular, low-rate truth samples into one consistent continuous-time trajectory.

Position, velocity and acceleration come from one curve P(t) in ECEF (offset from the first
sample): v = P', a = P''. Two fits:

* ``smoothing_hz=None`` (exact rows, e.g. a CSV on the IMU clock): a piecewise quintic
  Hermite through every row's position and velocity, with the acceleration at each row taken
  from a cubic spline of the velocity rows. Rows are reproduced exactly at their instants.
* ``smoothing_hz=fc`` (noisy logs): acceleration comes from the logged *velocity* (DESIGN §4):
  the velocity is put on a uniform grid, low-passed at ``fc`` (zero-phase Butterworth, order 2)
  and splined (V); position is its integral plus a slow correction D (the logged position
  minus ∫V, low-passed at ``pos_corner_hz``, 0.005 Hz by default) so that P = ∫V + D stays on
  the logged positions at low frequency while v = V + D' and a = V' + D'' remain the
  derivatives of P. The corner is that low because logs' positions and velocities disagree by
  metres to tens of metres (measured: 60 m on a shared hover log): a correction of 10 m at
  fc/10 = 0.2 Hz would add (2π·0.2)²·10 ≈ 16 m/s² of false acceleration, at 0.005 Hz
  ≈ 0.01 m/s². Never a double differentiation of position.

Multirotors (``thrust_axis=True``, smoothing fits only): what the velocity's low-pass takes out
above ``smoothing_hz`` is refilled from the thrust axis. A multirotor's rotors push along its body
z axis, so above the drag pole (~0.05 Hz) its horizontal acceleration is the tilt of that thrust:
a = g + f with f = -T z_b. A log's velocity, low-passed at fc (and on the shared copter logs
already incoherent with the tilt above ~2 Hz), does not carry that acceleration, and the replayed
body-axis specific force then holds a spurious g·θ wherever the attitude moves faster than fc. So
the horizontal velocity becomes the complementary pair V = LP_fc(v_log) + HP_fc(W), W = ∫(g_e - T z_b^e) dt
(the vertical stays the logged velocity's),
with the specific thrust T = -z_b·(V_log' - g_e) (the low band's specific force along the body z
axis, >= 0) and HP = 1 - LP the same zero-phase Butterworth. W is formed on a grid of at least
40 Hz (MIN_THRUST_GRID_HZ) so that its spline follows the attitude spline's tilt between the
logged samples; position and acceleration are that V's integral and derivative as above. The
thrust acts at the centre of gravity; a log's navigation solution refers to the point its
estimator tracks (the autopilot's IMU unless the autopilot corrects its outputs to the body
origin), so with that point at ``nav_point_b_m`` from the CG (body axes) W's acceleration also
carries the point's rigid-body motion about the CG, C_b_e (α × r + ω × (ω × r)).

Attitude: ``scipy.spatial.transform.RotationSpline`` through C_bc_e (body -> ECEF; ECEF is
rigid, so its rate is omega_ebc_bc and its angular acceleration alpha_ebc_bc, both in body
axes), optionally low-passed at ``att_smoothing_hz`` first. Gimbal angles: cubic splines of
the unwrapped angles.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import BPoly, CubicSpline
from scipy.signal import butter, filtfilt
from scipy.spatial.transform import Rotation, RotationSpline, Slerp

from ..errors import InputError
from ..plugins import Trajectory
from ..records import GimbalAngles, PlatformState
from . import earth
from .rotation import mv

Array = np.ndarray


def find_breaks(t_s: Array, max_gap_s: float) -> list[tuple[int, str, float]]:
    """Places where a clean segment must end: (index of the first sample after, kind, dt).

    kind is "gap" (dt > max_gap_s) or "backward" (time jumps back or repeats: a log restart).
    """
    dt = np.diff(np.asarray(t_s, dtype=float))
    out = []
    for i in np.flatnonzero((dt > max_gap_s) | (dt <= 0.0)):
        out.append((int(i) + 1, "gap" if dt[i] > 0 else "backward", float(dt[i])))
    return out


def split_segments(t_s: Array, max_gap_s: float) -> list[slice]:
    """Slices of strictly increasing runs without gaps longer than ``max_gap_s`` (≥ 2 samples each)."""
    n = len(t_s)
    edges = [0] + [b[0] for b in find_breaks(t_s, max_gap_s)] + [n]
    return [slice(a, b) for a, b in zip(edges[:-1], edges[1:], strict=True) if b - a >= 2]


def _lowpass(x: Array, fs: float, fc: float | None) -> Array:
    if fc is None or fc <= 0 or fc >= 0.45 * fs or len(x) < 4:
        return x
    b, a = butter(2, fc / (0.5 * fs))
    pad = min(len(x) - 1, 3 * max(len(a), len(b)) * 10)
    return filtfilt(b, a, x, axis=0, padlen=pad)


def _uniform_grid(t_s: Array) -> tuple[Array, float]:
    dt = float(np.median(np.diff(t_s)))
    n = max(int(np.ceil((t_s[-1] - t_s[0]) / dt)) + 1, 2)
    grid = np.linspace(t_s[0], t_s[-1], n)
    return grid, (n - 1) / (t_s[-1] - t_s[0])


def _check(name: str, a: Array, shape_tail: tuple[int, ...], n: int) -> Array:
    a = np.asarray(a, dtype=float)
    if a.shape != (n,) + shape_tail:
        raise InputError(f"{name} has shape {a.shape}, expected {(n,) + shape_tail}")
    if not np.all(np.isfinite(a)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(a.reshape(n, -1)), axis=1))[0])
        raise InputError(f"{name} is not finite at sample {bad}")
    return a


class SplineTrajectory(Trajectory):
    """The continuous-time fit made by :func:`fit_trajectory` (see the module docstring)."""

    def __init__(self, t_s: Array, r0_e: Array, pos: list, vel: list | None, acc: list | None,
                 att: RotationSpline, gimbal: CubicSpline | None) -> None:
        self.t_start_s = float(t_s[0])
        self.t_end_s = float(t_s[-1])
        self._r0 = r0_e
        self._pos, self._vel, self._acc = pos, vel, acc
        self._att = att
        self._gimbal = gimbal
        #: the crossover (Hz) above which the acceleration follows the thrust axis, None = never
        self.thrust_axis_hz: float | None = None

    def _clip(self, t_s: Array) -> Array:
        t = np.asarray(t_s, dtype=float)
        tol = 1e-9 * max(1.0, abs(self.t_end_s))
        if t.size and (t.min() < self.t_start_s - tol or t.max() > self.t_end_s + tol):
            raise InputError(
                f"trajectory evaluated at {t.min():.6f}..{t.max():.6f} s outside its window "
                f"{self.t_start_s:.6f}..{self.t_end_s:.6f} s"
            )
        return np.clip(t, self.t_start_s, self.t_end_s)

    def state(self, t_s: Array) -> PlatformState:
        t = self._clip(t_s)
        r = self._r0 + np.stack([p(t) for p in self._pos], -1)
        if self._vel is None:
            v = np.stack([p(t, 1) for p in self._pos], -1)
            a = np.stack([p(t, 2) for p in self._pos], -1)
        else:
            v = np.stack([p(t) for p in self._vel], -1)
            a = np.stack([p(t) for p in self._acc], -1)  # type: ignore[union-attr]
        C = self._att(t).as_matrix()
        w = self._att(t, 1)
        al = self._att(t, 2)
        return PlatformState(t, r, v, a, C, w, al)

    def gimbal(self, t_s: Array) -> GimbalAngles | None:
        if self._gimbal is None:
            return None
        t = self._clip(t_s)
        return GimbalAngles(self._gimbal(t), self._gimbal(t, 1), self._gimbal(t, 2))


def fit_trajectory(
    t_s: Array,
    lat_rad: Array,
    lon_rad: Array,
    h_m: Array,
    v_n: Array,
    C_bc_n: Array,
    *,
    gimbal_rad: Array | None = None,
    smoothing_hz: float | None = None,
    att_smoothing_hz: float | None = None,
    pos_corner_hz: float = 0.005,
    thrust_axis: bool = False,
    nav_point_b_m: Array | None = None,
) -> SplineTrajectory:
    """Fit one consistent continuous-time trajectory through truth samples.

    t_s (N,) strictly increasing s; lat_rad, lon_rad, h_m (N,); v_n (N, 3) m/s NED;
    C_bc_n (N, 3, 3) body -> NED; gimbal_rad (N, 3) optional pan, tilt, roll; thrust_axis: a
    multirotor, whose acceleration above ``smoothing_hz`` follows its thrust axis (module
    docstring; ignored without smoothing); nav_point_b_m (3,) m: where the samples' point sits
    from the centre of gravity in body axes (thrust axis only; None = at it).
    """
    t = np.asarray(t_s, dtype=float)
    n = t.shape[0]
    if n < 2:
        raise InputError(f"need at least 2 truth samples to fit a trajectory, got {n}")
    _check("t_s", t, (), n)
    if np.any(np.diff(t) <= 0):
        raise InputError("truth sample times must be strictly increasing within a segment")
    lat = _check("lat_rad", lat_rad, (), n)
    lon = _check("lon_rad", lon_rad, (), n)
    h = _check("h_m", h_m, (), n)
    vn = _check("v_n", v_n, (3,), n)
    Cbn = _check("C_bc_n", C_bc_n, (3, 3), n)
    Cne = earth.C_n_e(lat, lon)
    r_e = earth.geodetic_to_ecef(lat, lon, h)
    r0 = r_e[0].copy()
    dr = r_e - r0
    v_e = mv(Cne, vn)
    C_be = Cne @ Cbn

    thrust_hz = None
    rot = Rotation.from_matrix(C_be)
    t_att = t
    if att_smoothing_hz is not None and n >= 4:
        grid, fs = _uniform_grid(t)
        q = Slerp(t, rot)(grid).as_quat()
        q = _continuous_quat(q)
        q = _lowpass(q, fs, att_smoothing_hz)
        rot = Rotation.from_quat(q / np.linalg.norm(q, axis=1, keepdims=True))
        t_att = grid
    att = RotationSpline(t_att, rot)

    if smoothing_hz is None:
        vs = CubicSpline(t, v_e, axis=0, bc_type="natural") if n >= 3 else None
        a_e = vs(t, 1) if vs is not None else np.zeros_like(v_e) + (v_e[1] - v_e[0]) / (t[1] - t[0])
        pos = [BPoly.from_derivatives(t, np.stack([dr[:, j], v_e[:, j], a_e[:, j]], -1)) for j in range(3)]
        vel = acc = None
    else:
        grid, fs = _uniform_grid(t)
        v_raw = np.stack([np.interp(grid, t, v_e[:, j]) for j in range(3)], -1)
        V = CubicSpline(grid, _lowpass(v_raw, fs, smoothing_hz), axis=0)
        if thrust_axis and len(grid) >= 4 and smoothing_hz < 0.45 * fs:
            r_g = r0 + np.stack([np.interp(grid, t, dr[:, j]) for j in range(3)], -1)
            V, thrust_hz = _thrust_axis_velocity(v_raw, V, grid, r_g, att, smoothing_hz, nav_point_b_m)
        IV = V.antiderivative()
        d = dr - (IV(t) - IV(t[0]))
        d_g = np.stack([np.interp(grid, t, d[:, j]) for j in range(3)], -1)
        if len(grid) >= 4 and pos_corner_hz * (t[-1] - t[0]) < 1.0:
            # shorter than one period of the corner: only the mean offset and drift are kept
            coef = np.polynomial.polynomial.polyfit(grid - grid[0], d_g, 1)
            d_g = coef[0] + np.outer(grid - grid[0], coef[1])
        else:
            d_g = _lowpass(d_g, fs, pos_corner_hz)
        D = CubicSpline(grid, d_g, axis=0)
        IV0 = IV(t[0])
        pos = [_Sum(IV, D, j, -IV0[j]) for j in range(3)]
        vel = [_Sum(V, D.derivative(1), j, 0.0) for j in range(3)]
        acc = [_Sum(V.derivative(1), D.derivative(2), j, 0.0) for j in range(3)]

    gim = None
    if gimbal_rad is not None:
        g = _check("gimbal_rad", gimbal_rad, (3,), n)
        gim = CubicSpline(t, np.unwrap(g, axis=0), axis=0) if n >= 3 else CubicSpline(t, g, axis=0, bc_type="natural")
    out = SplineTrajectory(t, r0, pos, vel, acc, att, gim)
    out.thrust_axis_hz = thrust_hz
    return out


#: Lowest rate (Hz) of the grid on which a multirotor's thrust-axis velocity is formed: 8 points
#: per period at the 5 Hz Nyquist frequency of a 10 Hz log's attitude (a cubic spline's error there
#: is ~(2π·5/40)⁴/384 ≈ 0.2 %)
MIN_THRUST_GRID_HZ = 40.0
#: Welch segment (s) of the coherence that sets the thrust-axis crossover (0.25 Hz bins) and the
#: fewest segments it needs: with 8 the coherence of independent signals scatters to ~0.3
#: (1 - 0.05^(1/7) at 95 %), below the 0.5 that marks the crossover
THRUST_COHERENCE_SEG_S = 4.0
THRUST_COHERENCE_MIN_SEGS = 8
#: the coherence below which the logged velocity no longer follows the thrust axis
THRUST_COHERENCE = 0.5
#: lowest crossover (Hz): a multirotor's drag pole k/2π is ~0.05 Hz (k ~ 0.3 1/s), and gusts and
#: drag changes live below ~0.5 Hz, where only the navigation solution knows them
MIN_THRUST_CROSSOVER_HZ = 0.5


def thrust_crossover_hz(t_s: Array, a_log: Array, a_thrust: Array, up_e: Array, fc_max_hz: float) -> float:
    """Where a multirotor's logged velocity stops following its thrust axis (Hz).

    a_log, a_thrust (N, 3) ECEF m/s² on the uniform ``t_s``: the logged velocity's derivative
    and the acceleration of the thrust's tilt; up_e (3,) the local vertical. The horizontal parts'
    Welch coherence (THRUST_COHERENCE_SEG_S segments, both horizontal axes summed) first falls
    below THRUST_COHERENCE at the crossover, searched from MIN_THRUST_CROSSOVER_HZ up to
    ``fc_max_hz`` (returned when the coherence never falls, or when the stretch is shorter than
    THRUST_COHERENCE_MIN_SEGS segments).
    """
    from scipy.signal import csd, welch

    fs = (len(t_s) - 1) / (t_s[-1] - t_s[0])
    nper = int(round(THRUST_COHERENCE_SEG_S * fs))
    if len(t_s) < THRUST_COHERENCE_MIN_SEGS * nper or fc_max_hz <= MIN_THRUST_CROSSOVER_HZ:
        return fc_max_hz
    x = a_log - np.outer(a_log @ up_e, up_e)  # horizontal parts (ECEF components)
    y = a_thrust - np.outer(a_thrust @ up_e, up_e)
    f, pxy = csd(x, y, fs=fs, nperseg=nper, axis=0)
    pxy = np.sum(pxy, axis=1)
    pxx = np.sum(welch(x, fs=fs, nperseg=nper, axis=0)[1], axis=1)
    pyy = np.sum(welch(y, fs=fs, nperseg=nper, axis=0)[1], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        coh = np.nan_to_num(np.abs(pxy) ** 2 / (pxx * pyy), nan=0.0)
    band = (f >= MIN_THRUST_CROSSOVER_HZ) & (f <= fc_max_hz)
    low = np.flatnonzero(band & (coh < THRUST_COHERENCE))
    if not len(low):
        return fc_max_hz
    k = int(low[0])
    if k == 0 or f[k] <= MIN_THRUST_CROSSOVER_HZ or not band[k - 1]:
        return MIN_THRUST_CROSSOVER_HZ
    # between the last coherent bin and the first incoherent one, linearly
    c0, c1 = coh[k - 1], coh[k]
    return float(f[k - 1] + (f[k] - f[k - 1]) * (c0 - THRUST_COHERENCE) / (c0 - c1))


def _thrust_axis_velocity(v_log: Array, V: CubicSpline, grid: Array, r_e: Array, att: RotationSpline,
                          fc_max_hz: float, nav_point_b_m: Array | None = None) -> tuple[CubicSpline, float]:
    """The velocity LP(v_log) + HP(W) of a multirotor (module docstring) and its crossover (Hz).

    v_log (len(grid), 3): the logged velocity (ECEF, m/s) on the uniform ``grid`` (s) before the
    low-pass, V: its low-passed spline, r_e (len(grid), 3) ECEF position (m) there; att: the
    body -> ECEF attitude spline; fc_max_hz: the velocity's low-pass, the highest crossover. The
    crossover is :func:`thrust_crossover_hz`; the pair is complementary on the grid
    (W + LP(v_log - W), one filter), and W's own spline on a grid of at least
    MIN_THRUST_GRID_HZ carries the thrust axis between the logged samples. nav_point_b_m (3,) m:
    the samples' point from the centre of gravity, body axes (its motion about the CG joins W).
    """
    fs = (len(grid) - 1) / (grid[-1] - grid[0])
    up = max(1, int(np.ceil(MIN_THRUST_GRID_HZ / fs - 1e-9)))
    tf = np.linspace(grid[0], grid[-1], (len(grid) - 1) * up + 1)
    rf = np.stack([np.interp(tf, grid, r_e[:, j]) for j in range(3)], -1)
    g_e = earth.gravity_ecef(rf)
    C_be = att(tf).as_matrix()
    z_b = C_be[:, :, 2]  # the body z axis (thrust points along -z) in ECEF
    a_log = V(tf, 1)
    f_low = a_log - g_e  # the low band's specific force (Coriolis, < 1e-3 m/s², left in the low band)
    thrust = np.maximum(-np.einsum("ij,ij->i", z_b, f_low), 0.0)  # specific thrust T, m/s²
    a_thrust = g_e - thrust[:, None] * z_b
    if nav_point_b_m is not None and np.any(nav_point_b_m):
        r_b = np.asarray(nav_point_b_m, dtype=float)
        w, al = att(tf, 1), att(tf, 2)  # body rate and angular acceleration w.r.t. ECEF, body axes
        a_rel = np.cross(al, r_b) + np.cross(w, np.cross(w, r_b))
        a_thrust = a_thrust + mv(C_be, a_rel)
    up_e = -np.mean(g_e, axis=0)
    fc = thrust_crossover_hz(tf, a_log, a_thrust, up_e / np.linalg.norm(up_e), fc_max_hz)
    w_f = CubicSpline(tf, a_thrust, axis=0).antiderivative()(tf)
    low = CubicSpline(grid, _lowpass(v_log - w_f[::up], fs, fc), axis=0)
    v = w_f + low(tf)
    # the vertical stays the logged velocity's (low-passed at the corner as before): the crossover
    # is the horizontal's, and the thrust's magnitude changes (climb, altitude hold) are in the
    # vertical velocity, not in the model's low-band T
    u = -g_e / np.linalg.norm(g_e, axis=1, keepdims=True)
    v += np.einsum("ki,ki->k", V(tf) - v, u)[:, None] * u
    return CubicSpline(tf, v, axis=0), fc


def _continuous_quat(q: Array) -> Array:
    """Flip quaternion signs so that consecutive quaternions are in the same hemisphere."""
    sign = np.ones(len(q))
    dots = np.sum(q[1:] * q[:-1], axis=1)
    sign[1:] = np.cumprod(np.where(dots < 0, -1.0, 1.0))
    return q * sign[:, None]


class _Sum:
    """Callable ``f(t)[:, j] + g(t)[:, j] + c`` of two vector splines (position/velocity parts)."""

    def __init__(self, f: CubicSpline, g: CubicSpline, j: int, c: float) -> None:
        self.f, self.g, self.j, self.c = f, g, j, c

    def __call__(self, t: Array) -> Array:
        return self.f(t)[:, self.j] + self.g(t)[:, self.j] + self.c
