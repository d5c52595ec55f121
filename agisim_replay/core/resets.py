"""Estimator resets in a logged navigation solution: find them, and remove them.

A log's navigation solution jumps when its estimator resets (yaw alignment, a new origin, a
height reset, a glitch); the vehicle did not jump (DESIGN §1, "Truth is what the vehicle did").
A reset is removed by moving the stretch *before* it by the reset's delta, so that the
trajectory stays continuous and the part after the reset — the estimator's newer knowledge —
stays as logged:

* attitude: ``C_bc_n <- C_delta_n @ C_bc_n`` before the reset, where ``C_delta_n`` is the
  rotation, resolved in NED, that the reset applied (PX4: ``q_after = delta_q_reset ⊗ q_before``);
* position: ``[lat, lon, h] <- [lat, lon, h] + delta`` before the reset (geodetic offset, so a
  new reference moves the earlier stretch with it);
* velocity: ``v_n <- v_n + delta_v_n`` before the reset.

Where the log has no reset records, a jump is found by consistency with the log's own sensors:

* :func:`heading_steps`: an attitude change about the local vertical that the logged gyro does
  not explain — per attitude interval k the NED residual rotation
  ``delta_k = Log(C_k (C_{k-1} Exp(∫omega dt))^T)`` (earth and transport rate, < 1e-4 rad/s,
  neglected), less the local median rate (gyro bias, slow estimator corrections);
* :func:`position_steps`: a position change that the logged velocity does not explain —
  ``e_k = Δr_n - ∫v_n dt`` per position interval, less its local median.

A step is accepted when it is isolated and persistent, beyond what the log's own noise
allows: larger than a floor, than ``k_sigma`` robust standard deviations of the residual
around it (1.4826 × median absolute deviation over ±``window_s``), and (attitude) than a
fraction of the interval's own rotation (timing and interpolation errors grow with motion);
not undone by the residuals of the following ``persist_s`` (a timing wobble is: its residuals
alternate in sign); and, for attitude, about the vertical: in-flight resets realign heading,
while roll and pitch stay observable from gravity, and their residuals on a vibrating
multirotor are an order of magnitude noisier (measured on the shared real copter logs:
robust SD 0.08–0.28° in roll/pitch vs 0.03–0.15° in yaw per 0.1 s interval).

Everything here is pure numpy on whole arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import median_filter

from . import earth
from .rotation import dcm_to_rotvec, rot_axis, rotvec_to_dcm, transpose

Array = np.ndarray

#: robust SD factor of the median absolute deviation (normal distribution)
MAD_SD = 1.4826


@dataclass(frozen=True)
class StepLimits:
    """Detection thresholds of one detector (see the module docstring).

    floor: smallest step accepted (rad for attitude, m for position); k_sigma: step / local
    robust SD; motion_frac: step / the interval's own gyro rotation (attitude only);
    window_s: half-width of the local statistics; persist_s: span after a step whose residuals
    must not undo it (a step keeps at least half of itself).
    """

    floor: float
    k_sigma: float = 8.0
    motion_frac: float = 0.25
    window_s: float = 1.0
    persist_s: float = 0.5
    #: step / (the gyro's rate change across the interval x its length): where the rate
    #: changes within an interval, integrating the gyro's samples misses up to half that
    #: (a step of rate anywhere inside); 1.0 is twice the worst case (attitude only)
    rate_change_frac: float = 1.0


#: Heading steps: 0.5 deg. The floor is the smallest heading jump worth removing: 0.5 deg in a
#: 0.1 s interval reads as a 0.09 rad/s yaw-rate spike. 8 robust SD, a quarter of the
#: interval's own rotation and its rate change x length: on the shared logs the yaw residual
#: outside crashes and resets stays below these (largest 1.1 deg at 4.9 deg of rotation, real
#: copter at touchdown; 0.7 deg at 6.9 deg, 25 Hz attitude of a SITL plane at 175 deg/s; a SITL
#: rover's steering steps at 10 Hz leave 0.5-0.8 deg, 0.48-0.65 of its rate change x length,
#: where its SIMSTATE turns as its attitude does), while the resets found stand at 19-700 SD with
#: under 1 deg of rotation and 5-300 x the rate change (ArduCopter's EKF2 in-flight yaw
#: alignment: 1.0 deg at 0.2 deg; PX4's in-flight yaw reset: 21.9 deg at 0.9 deg).
HEADING_LIMITS = StepLimits(floor=np.radians(0.5))
#: Position steps: 2 m. A step of D metres costs ~D (2 pi 0.005 Hz)^2 = 1e-3 D m/s^2 through the
#: 30 s position pull (DESIGN §4), so 2 m is harmless where left; the largest unexplained
#: per-interval change on the clean shared logs is 0.8 m (real hover copter, robust SD 0.07-0.15 m).
POSITION_LIMITS = StepLimits(floor=2.0, motion_frac=0.0)


@dataclass(frozen=True)
class Step:
    """A jump found between samples ``index - 1`` and ``index`` of a stream.

    delta: attitude — rotation vector (3,) rad resolved in NED (``C_after = Exp(delta)
    C_predicted``); position — [Δlat, Δlon, Δh] (rad, rad, m); noise: the local robust SD of
    the residual (rad or m) the step stood out of (0 where not estimated).
    """

    index: int
    delta: Array
    noise: float


# ------------------------------------------------------------------ shared statistics
def _window_samples(t_s: Array, window_s: float) -> int:
    dt = np.diff(t_s)
    med = float(np.median(dt)) if len(dt) else 1.0
    return max(3, int(round(window_s / max(med, 1e-6))))


def _local(resid: Array, dt: Array, m: int) -> tuple[Array, Array]:
    """Residual less its local median rate, and the local robust SD (both (N, k))."""
    rate = resid / dt[:, None]
    size = (2 * m + 1, 1)
    med = median_filter(rate, size=size, mode="nearest")
    r = resid - med * dt[:, None]
    sd = MAD_SD * median_filter(np.abs(r), size=size, mode="nearest")
    return r, sd


def _following_sum(r: Array, t_end: Array, span_s: float) -> Array:
    """Sum of ``r`` (N, k) over the rows after each row, within ``span_s`` of its time."""
    c = np.concatenate([np.zeros((1, r.shape[1])), np.cumsum(r, axis=0)])
    hi = np.searchsorted(t_end, t_end + span_s, side="right")
    idx = np.arange(len(t_end))
    return c[hi] - c[idx + 1]


def _spread_mask(t_end: Array, bad_t: Array, before_s: float, after_s: float) -> Array:
    """True for instants within [t - before_s, t + after_s] of any of ``bad_t``."""
    if len(bad_t) == 0:
        return np.zeros(len(t_end), dtype=bool)
    bad_t = np.sort(bad_t)
    i = np.searchsorted(bad_t, t_end - after_s, side="left")
    j = np.searchsorted(bad_t, t_end + before_s, side="right")
    return j > i


# ------------------------------------------------------------------ attitude
def gyro_rotation(t_s: Array, t_gyro: Array, omega_b: Array, max_gap_s: float) -> tuple[Array, Array]:
    """Integrated body rotation between consecutive ``t_s``: (N-1, 3) rad, and validity (N-1,).

    The gyro (trapezoid on its own samples) is summed as a vector, good to second order in
    the interval's rotation; an interval is invalid where the gyro does not cover it or has a
    hole longer than ``max_gap_s`` inside it.
    """
    t_g = np.asarray(t_gyro, dtype=float)
    w = np.asarray(omega_b, dtype=float)
    phi = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(t_g)[:, None], axis=0)])
    P = np.column_stack([np.interp(t_s, t_g, phi[:, j]) for j in range(3)])
    inside = (t_s >= t_g[0]) & (t_s <= t_g[-1])
    valid = inside[1:] & inside[:-1]
    holes = t_g[1:][np.diff(t_g) > max_gap_s]
    if len(holes):
        # an interval is invalid when a gyro hole ends inside it (or at its end)
        k = np.searchsorted(t_s, holes, side="left")
        bad = np.zeros(len(t_s) - 1, dtype=bool)
        bad[np.clip(k - 1, 0, len(bad) - 1)] = True
        valid &= ~bad
    return np.diff(P, axis=0), valid


def attitude_residuals(t_s: Array, C_bc_n: Array, dphi_b: Array) -> Array:
    """NED residual rotation vectors (N-1, 3) rad: ``Log(C_k (C_{k-1} Exp(dphi_k))^T)``."""
    C_pred = C_bc_n[:-1] @ rotvec_to_dcm(dphi_b)
    return np.asarray(dcm_to_rotvec(C_bc_n[1:] @ transpose(C_pred)))


def heading_steps(
    t_s: Array,
    C_bc_n: Array,
    t_gyro: Array,
    omega_b: Array,
    max_gap_s: float,
    exclude_t: Array | None = None,
    limits: StepLimits = HEADING_LIMITS,
) -> list[Step]:
    """Heading jumps of an attitude stream that its gyro does not explain (module docstring).

    t_s (N,) s and C_bc_n (N, 3, 3) body -> NED; t_gyro (M,) s and omega_b (M, 3) rad/s in
    the same body axes; exclude_t: instants of violent motion (gyro near its range, impacts)
    around which (-1 s, +2 s) nothing is detected. Returns the steps with their delta as a
    rotation about the NED down axis.
    """
    t_s = np.asarray(t_s, dtype=float)
    if len(t_s) < 8:
        return []
    dphi, valid = gyro_rotation(t_s, t_gyro, omega_b, max_gap_s)
    dt = np.diff(t_s)
    valid &= (dt > 0) & (dt <= max_gap_s)
    if not np.any(valid):
        return []
    d = attitude_residuals(t_s, C_bc_n, dphi)
    d = np.where(valid[:, None], d, 0.0)
    m = _window_samples(t_s, limits.window_s)
    r, sd = _local(d, np.where(dt > 0, dt, 1.0), m)
    t_end = t_s[1:]
    undo = _following_sum(r, t_end, limits.persist_s)
    rz, sdz = r[:, 2], sd[:, 2]
    rxy = np.hypot(r[:, 0], r[:, 1])
    sdxy = np.hypot(sd[:, 0], sd[:, 1])
    motion = np.linalg.norm(dphi, axis=1)
    w_at = np.column_stack([np.interp(t_s, t_gyro, omega_b[:, j]) for j in range(3)])
    rate_change = np.linalg.norm(np.diff(w_at, axis=0), axis=1) * dt
    big = np.abs(rz) > np.maximum.reduce([np.full_like(rz, limits.floor), limits.k_sigma * sdz,
                                          limits.motion_frac * motion, limits.rate_change_frac * rate_change])
    vertical = rxy < np.maximum(0.25 * np.abs(rz), limits.k_sigma * sdxy)
    persistent = np.abs(rz + undo[:, 2]) > 0.5 * np.abs(rz)
    ok = valid & big & vertical & persistent
    if exclude_t is not None and len(exclude_t):
        ok &= ~_spread_mask(t_end, np.asarray(exclude_t, float), 1.0, 2.0)
    out = []
    for k in np.flatnonzero(ok):
        out.append(Step(int(k) + 1, np.array([0.0, 0.0, float(rz[k])]), float(sdz[k])))
    return out


@dataclass(frozen=True)
class DriftLimits:
    """Thresholds of :func:`heading_drifts`: over any ``window_s``, the heading residual (less
    the gyro bias, its median rate over ±``bias_window_s``) exceeds ``floor`` rad and
    ``motion_frac`` of the gyro's own rotation in that window."""

    floor: float
    motion_frac: float = 0.5
    window_s: float = 2.0
    bias_window_s: float = 10.0


#: 3 deg in 2 s, and half the gyro's rotation: on the clean shared logs the 2 s heading residual
#: stays below 0.8 deg wherever it exceeds a quarter of the gyro's rotation (it grows with motion:
#: 25 Hz attitude through 500 deg/s rolls leaves 5 deg, with 300 deg of rotation); the magnetic
#: heading excursion of the shared GPS-less PX4 flight is 17 deg in 2 s with 4 deg of rotation.
DRIFT_LIMITS = DriftLimits(floor=np.radians(3.0))


def heading_drifts(
    t_s: Array,
    C_bc_n: Array,
    t_gyro: Array,
    omega_b: Array,
    max_gap_s: float,
    exclude_t: Array | None = None,
    limits: DriftLimits = DRIFT_LIMITS,
) -> list[list[Step]]:
    """Stretches in which the heading turns in a way the gyro does not show (an estimator's
    magnetic or GPS heading correction): per stretch, the per-interval steps that make its
    heading follow the gyro (plus its bias). Arguments as :func:`heading_steps`."""
    t_s = np.asarray(t_s, dtype=float)
    if len(t_s) < 8:
        return []
    dphi, valid = gyro_rotation(t_s, t_gyro, omega_b, max_gap_s)
    dt = np.diff(t_s)
    valid &= (dt > 0) & (dt <= max_gap_s)
    t_end = t_s[1:]
    if exclude_t is not None and len(exclude_t):
        valid &= ~_spread_mask(t_end, np.asarray(exclude_t, float), 1.0, 2.0)
    if not np.any(valid):
        return []
    dz = np.where(valid, attitude_residuals(t_s, C_bc_n, dphi)[:, 2], 0.0)
    m = _window_samples(t_s, limits.bias_window_s)
    r, _ = _local(dz[:, None], np.where(dt > 0, dt, 1.0), m)
    r = np.where(valid, r[:, 0], 0.0)
    motion = np.where(valid, np.linalg.norm(dphi, axis=1), 0.0)
    c_r = np.concatenate([[0.0], np.cumsum(r)])
    c_m = np.concatenate([[0.0], np.cumsum(motion)])
    idx = np.arange(len(t_end))
    hi = np.searchsorted(t_end, t_end + limits.window_s, side="right")
    S, G = c_r[hi] - c_r[idx], c_m[hi] - c_m[idx]
    start = np.flatnonzero((np.abs(S) > limits.floor) & (np.abs(S) > limits.motion_frac * G))
    if len(start) == 0:
        return []
    inside = np.zeros(len(t_end) + 1, dtype=int)  # flagged windows [k, hi_k) as a difference array
    np.add.at(inside, start, 1)
    np.add.at(inside, hi[start], -1)
    flagged = np.cumsum(inside)[:-1] > 0
    edges = np.flatnonzero(np.diff(np.r_[0, flagged.astype(int), 0]))
    out = []
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        out.append([Step(int(k) + 1, np.array([0.0, 0.0, float(r[k])]), 0.0) for k in range(a, b) if r[k] != 0.0])
    return [run for run in out if run]


#: The gyro follows the attitude when its unexplained rotation is under 30 % of its rotation
#: (intervals that rotate > 0.2°): measured 0.05-0.14 on the shared logs, 0.39-1.34 with the
#: gyro's x and y swapped; below 20 such intervals the vehicle barely turns and it is not judged.
GYRO_AGREEMENT = 0.3


def gyro_disagreement(t_s: Array, C_bc_n: Array, t_gyro: Array, omega_b: Array, max_gap_s: float) -> float | None:
    """Sum of |residual| over sum of |gyro rotation| for the intervals that rotate more than
    0.2° (None when there are fewer than 20): how well a gyro explains an attitude stream —
    a gyro in other axes than the attitude (a board rotation not applied) gives ~1."""
    t_s = np.asarray(t_s, dtype=float)
    if len(t_s) < 8:
        return None
    dphi, valid = gyro_rotation(t_s, t_gyro, omega_b, max_gap_s)
    motion = np.linalg.norm(dphi, axis=1)
    sel = valid & (motion > np.radians(0.2)) & (np.diff(t_s) <= max_gap_s)
    if np.sum(sel) < 20:
        return None
    res = np.linalg.norm(attitude_residuals(t_s, C_bc_n, dphi), axis=1)
    return float(np.sum(res[sel]) / np.sum(motion[sel]))


def remove_attitude_steps(t_s: Array, C_bc_n: Array, events: list[tuple[float, Array]]) -> Array:
    """Move every stretch before an event by the event's rotation: ``C <- C_delta_n @ C``.

    events: (t_event, C_delta_n (3, 3)) — the first sample at or after t_event is the first
    one after the reset. Later events apply to everything before them, so the samples before
    several events get the product of their rotations (latest outermost).
    """
    C = np.array(C_bc_n, dtype=float, copy=True)
    M = np.eye(3)
    for t_e, C_delta in sorted(events, key=lambda e: -e[0]):
        M = M @ np.asarray(C_delta, dtype=float)
        k = int(np.searchsorted(t_s, t_e, side="left"))
        prev = int(np.searchsorted(t_s, _next_earlier(events, t_e), side="left"))
        C[prev:k] = M @ C[prev:k]
    return C


def _next_earlier(events: list[tuple[float, Array]], t_e: float) -> float:
    earlier = [e[0] for e in events if e[0] < t_e]
    return max(earlier) if earlier else -np.inf


def heading_rotation(angle_rad: float) -> Array:
    """NED rotation (3, 3) of a heading change about the down axis."""
    return np.asarray(rot_axis(2, np.array(angle_rad)))


# ------------------------------------------------------------------ position
def ned_displacements(llh: Array) -> Array:
    """Displacement between consecutive geodetic positions (N-1, 3) m, resolved in the NED
    frame of the earlier one."""
    r = earth.geodetic_to_ecef(llh[:, 0], llh[:, 1], llh[:, 2])
    C_n_e = earth.C_n_e(llh[:-1, 0], llh[:-1, 1])
    return np.einsum("nji,nj->ni", C_n_e, np.diff(r, axis=0))


def velocity_integral(t_s: Array, t_vel: Array, v_n: Array) -> tuple[Array, Array]:
    """∫v_n dt between consecutive ``t_s`` (N-1, 3) m (trapezoid on the velocity's own
    samples), and validity (N-1,): the velocity covers the interval."""
    V = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (v_n[1:] + v_n[:-1]) * np.diff(t_vel)[:, None], axis=0)])
    P = np.column_stack([np.interp(t_s, t_vel, V[:, j]) for j in range(3)])
    inside = (t_s >= t_vel[0]) & (t_s <= t_vel[-1])
    return np.diff(P, axis=0), inside[1:] & inside[:-1]


def position_steps(
    t_s: Array, llh: Array, t_vel: Array, v_n: Array, max_gap_s: float,
    limits: StepLimits = POSITION_LIMITS,
) -> list[Step]:
    """Position jumps that the logged velocity does not explain (module docstring).

    Horizontal and vertical are tested apart (a new height reference moves only h). Returns
    the steps with delta = [Δlat, Δlon, Δh] that moves the earlier stretch onto the later one.
    """
    t_s = np.asarray(t_s, dtype=float)
    if len(t_s) < 8:
        return []
    dt = np.diff(t_s)
    vint, valid = velocity_integral(t_s, t_vel, v_n)
    holes = np.asarray(t_vel)[1:][np.diff(t_vel) > max_gap_s]
    if len(holes):
        at = np.searchsorted(t_s, holes, side="left")
        valid[np.clip(at - 1, 0, len(valid) - 1)] = False
    valid &= (dt > 0) & (dt <= max_gap_s)
    if not np.any(valid):
        return []
    e = np.where(valid[:, None], ned_displacements(llh) - vint, 0.0)
    m = _window_samples(t_s, limits.window_s)
    r, sd = _local(e, np.where(dt > 0, dt, 1.0), m)
    undo = _following_sum(r, t_s[1:], limits.persist_s)
    out = []
    for comp in (slice(0, 2), slice(2, 3)):
        rc = np.linalg.norm(r[:, comp], axis=1)
        sdc = np.linalg.norm(sd[:, comp], axis=1)
        keep = np.linalg.norm(r[:, comp] + undo[:, comp], axis=1)
        ok = valid & (rc > np.maximum(limits.floor, limits.k_sigma * sdc)) & (keep > 0.5 * rc)
        for i in np.flatnonzero(ok):
            step_n = np.zeros(3)
            step_n[comp] = r[i, comp]
            out.append(Step(int(i) + 1, ned_to_geodetic_delta(llh[i], step_n), float(sdc[i])))
    out.sort(key=lambda s: s.index)
    merged: list[Step] = []
    for s in out:  # a step both horizontal and vertical is one step
        if merged and merged[-1].index == s.index:
            merged[-1] = Step(s.index, merged[-1].delta + s.delta, max(merged[-1].noise, s.noise))
        else:
            merged.append(s)
    return merged


def ned_to_geodetic_delta(llh: Array, d_n: Array) -> Array:
    """[Δlat, Δlon, Δh] of a small NED displacement ``d_n`` (3,) m at ``llh`` (3,)."""
    R_N, R_E = earth.radii(np.array([llh[0]]))
    lat, h = float(llh[0]), float(llh[2])
    return np.array([d_n[0] / (float(R_N[0]) + h), d_n[1] / ((float(R_E[0]) + h) * np.cos(lat)), -d_n[2]])


def remove_offsets(t_s: Array, values: Array, events: list[tuple[float, Array]]) -> Array:
    """Add each event's delta to every sample before it (positions [lat, lon, h] or NED
    velocities): the samples before several events get the sum of their deltas."""
    out = np.array(values, dtype=float, copy=True)
    for t_e, delta in events:
        k = int(np.searchsorted(t_s, t_e, side="left"))
        out[:k] += np.asarray(delta, dtype=float)
    return out


# ------------------------------------------------------------------ violent motion
#: m/s², a 16 g accelerometer's range less margin (a recorded value there is clipped)
ACC_SAT_MPS2 = 150.0
#: rad/s, a 2000 deg/s gyro's range less margin
GYRO_SAT_RPS = 34.0
#: m/s², 5 g across the body x-y plane: no lifting flight gives it, an impact does
IMPACT_XY_MPS2 = 49.0


def violent_mask(gyro: Array, accel: Array) -> Array:
    """(N,) bool: samples of a recorded IMU (gyro rad/s, accel m/s², body axes, (N, 3)) at
    saturation on any axis or in an impact."""
    sat = (np.max(np.abs(accel), axis=1) >= ACC_SAT_MPS2) | (np.max(np.abs(gyro), axis=1) >= GYRO_SAT_RPS)
    return sat | (np.hypot(accel[:, 0], accel[:, 1]) >= IMPACT_XY_MPS2)


def violent_instants(t_s: Array, gyro: Array, accel: Array) -> Array:
    """Instants (s) of a recorded IMU at saturation (any axis) or in an impact."""
    return np.asarray(t_s)[violent_mask(gyro, accel)]
