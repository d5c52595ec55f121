"""Compare a body-mounted, error-free simulated IMU with the IMU a flight log recorded.

``agisim-replay compare LOG [--json] [--plot FILE.png]``

The log's navigation solution is replayed through the pipeline with the gimbal ``off``, IMU
errors ``none`` and ``exact`` kinematics, with the IMU at the position offset the log's
parameters give (ArduPilot ``INS_POSn_X/Y/Z``, PX4 ``EKF2_IMU_POS_X/Y/Z``), at a rate of at
least 4x the recorded IMU's (>= 200 Hz). The simulated signals get the low-pass the vehicle
applied before logging (ArduPilot: 2-pole Butterworth at ``INS_GYRO_FILTER`` /
``INS_ACCEL_FILTER``, causal, at the simulation rate), are interpolated to the recorded IMU's
sample instants, and then both signals get the same zero-phase 2-pole Butterworth low-pass
(``--lowpass``, default 5 Hz, at most 0.4x the recorded rate): the navigation solution carries
no vibration above a few Hz.

Logs have gaps (a logger paused, a link lost, a segment of the replay cut out): the recorded
rate is the one of the median sample step, and every filter and window (the low-pass, the air
and ground decision below) runs on each *stretch* on its own — recorded samples without a
step over 3 median steps, inside one replayed segment — with that stretch's own median step.
With less than 2 s of the recorded IMU inside the replay, compare refuses with one line.

Statistics per axis (FRD IMU axes), for gyro (rad/s) and accelerometer (m/s²), separately on
the ground and in the air, of d = recorded - simulated:
``bias`` = mean(d), ``rms`` = RMS of d - bias, ``corr`` = Pearson correlation of recorded and
simulated (null when either is constant), ``n`` = samples.

Air or ground is decided from the navigation solution, per recorded sample: in the air when
the logged height is more than ``--air-height`` (1 m) above the ground level (the lowest
height within 30 s either side: baro and GPS heights drift over minutes) or the ground speed exceeds ``--air-speed`` (1 m/s) or the navigation
solution turns (2 s RMS of its angular rate above 0.05 rad/s: a vehicle on the ground keeps
its attitude, one flying low and slow, e.g. a copter hovering, does not); air stretches
shorter than 2 s are dropped, and 1 s either side of every air/ground change is left out of
both.
Samples within 1 s before to 2 s after a recorded saturation (|accel| >= 150 m/s² on an axis,
16 g sensors, or |gyro| >= 34 rad/s) or impact (more than 5 g of specific force across the body
x-y plane, which lift along z never gives) are left out: impacts are not flight.

``--json`` prints::

    {"gyro": {"air": {"x": {"bias", "rms", "corr", "n"}, "y": ..., "z": ...},
              "ground": {...}},
     "accel": {...},
     "log": ..., "imu": ..., "lowpass_hz": ..., "vehicle_lpf_hz": {"gyro", "accel"},
     "sim_rate_hz": ..., "samples": {"air", "ground", "excluded"}, "offset_m": [x, y, z],
     "gyro_delay_s": ...}

``gyro_delay_s`` is a diagnostic: the delay of the recorded gyro against the simulation
(within ±50 ms) that would maximise their correlation; the statistics are not shifted.

Vibration and the sensor's front end (the run options ``--vibration``, ``--front-end``,
``--front-end-mode``, ``--front-end-opt``, ``--seed``): the simulated IMU carries them (the IMU
error model stays ``none``). ``--vibration fit`` first compares without vibration, fits the
residual (recorded − simulated, the simulation after the vehicle's low-pass, unfiltered
otherwise) in the air (:mod:`agisim_replay.core.vibration_fit`), then compares again with the
fitted vibration; ``--vibration-out FILE.toml`` writes the model (``--vibration model:FILE.toml``
replays it). Every run of compare also reports, from the signals before the common low-pass:

* ``psd_db`` per axis in the air: mean |10·log10(PSD_sim / PSD_rec)| over the Welch bins (~2.5 s
  segments) from 2 Hz to the recorded Nyquist frequency, over steady flight (in the air for at
  least 5 s either side: take-off and landing are transients, not vibration);
* ``hover``: the RMS (about the mean) and kurtosis (3 for a Gaussian) of the specific force
  along x and y, recorded and simulated, in steady flight holding position and attitude (logged
  ground speed below 1 m/s, climb rate below 0.5 m/s, 2 s RMS of the angular rate below
  0.5 rad/s: in a fast manoeuvre the simulated horizontal specific force carries g·θ that the
  navigation solution's smoothed velocity does not cancel, up to 0.7 m/s² at 7 rad/s on a
  shared log); ``band_*`` the same for the signals high-passed at 2 Hz (4-pole, zero-phase: the
  vibration band);
* ``vibration`` (with ``--vibration``): the model's provenance and ``residual_psd_db``: the same
  distance between the simulated vibration (simulated with − without it) and the recorded
  residual (recorded − simulated without it), per sensor and axis in the air;
* ``thrust_line`` (a multirotor replayed on its thrust axis, core.resample): where the recorded
  IMU sits from the thrust line, ``nav_point_m`` [x, y, z] m body FRD, the least-squares lever
  arm r whose rigid-body acceleration α × r + ω × (ω × r) (from the replayed attitude) best
  explains the horizontal residual (recorded − simulated, x and y) in steady flight between
  THRUST_LINE_BAND_HZ, with its standard errors ``se_m`` (x and y rest on the yaw acceleration
  alone, so they are often poorly known), the share of that residual's variance it explains and
  the band.
  Replaying with ``--source-opt nav_point_m=X,Y,Z`` puts that motion into the truth; the
  replayed attitude is independent of the accelerometer's vibration, so r is not biased by it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.signal import butter, filtfilt, lfilter, lfilter_zi

from ..core.resets import violent_mask
from ..core.vibration import HOVER_CLIMB_MPS, HOVER_RATE_RPS, HOVER_SPEED_MPS
from ..errors import SinkError, SourceError, UsageError

AXES = ("x", "y", "z")
AIR_RATE = 0.05  #: rad/s, 2 s RMS of the navigation solution's rate above which a vehicle flies
#: rad/s or m/s²: a signal whose SD is below this is constant (float rounding of values ~10 is
#: ~1e-15; the finest real IMU resolution is ~1e-6): its correlation is null, not noise
CONST_SD = 1e-9
#: a step longer than this many median steps of the recorded IMU ends a stretch (a gap)
GAP_STEPS = 3.0
#: s of recorded IMU inside the replay that compare needs: the air/ground decision averages
#: the rate over 2 s and keeps no air stretch shorter than 2 s
MIN_OVERLAP_S = 2.0


EXAMPLE = 'agisim-replay compare flight.bin --plot cmp.png --out aligned.csv'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", help="flight log: .bin, .tlog or .ulg")
    parser.add_argument("--json", action="store_true", help="print the statistics as JSON")
    parser.add_argument("--plot", metavar="FILE.png", help="write a PNG of both signals and their residual per axis")
    parser.add_argument("--out", metavar="FILE.csv", help="write the aligned, filtered series (recorded, simulated, "
                        "air/ground) as CSV")
    parser.add_argument("--imu", dest="imu_name", metavar="NAME",
                        help="recorded IMU to compare (e.g. IMU[1], IMU2, SCALED_IMU2; default: the first)")
    parser.add_argument("--lowpass", type=float, default=5.0, metavar="HZ",
                        help="common low-pass of both signals (default 5 Hz)")
    parser.add_argument("--rate", type=float, metavar="HZ", help="simulation rate (default max(200, 4x recorded))")
    parser.add_argument("--air-height", type=float, default=1.0, metavar="M",
                        help="height above ground level that counts as air (default 1 m)")
    parser.add_argument("--air-speed", type=float, default=1.0, metavar="M/S",
                        help="ground speed that counts as air (default 1 m/s)")
    parser.add_argument("--truth", choices=["nav", "sim"], help="navigation solution (default) or SITL truth")
    parser.add_argument("--smoothing", type=float, metavar="HZ", help="velocity low-pass of the resampler")
    parser.add_argument("--max-gap", type=float, dest="max_gap_s", metavar="S", help="longest gap inside a segment")
    parser.add_argument("--origin", metavar="LAT,LON,ALT", help="origin of a log whose position is local only")
    parser.add_argument("--thrust-axis", dest="thrust_axis", choices=["auto", "on", "off"],
                        help="a multirotor's acceleration above the velocity's coherent band from its thrust axis "
                             "(auto: when the log says multirotor; the default)")
    parser.add_argument("--source-opt", action="append", default=[], metavar="KEY=VALUE", help="any source option")
    v = parser.add_argument_group("vibration and front end of the simulated IMU")
    v.add_argument("--vibration", default="none", metavar="SPEC",
                   help="none (default), fit (fit the residual of this log), psd:FILE.csv, model:FILE.toml")
    v.add_argument("--vibration-out", metavar="FILE.toml", help="write the vibration model used (e.g. the fit)")
    v.add_argument("--front-end", default="none", metavar="NAME", help="none (default), icm-42688-p, bmi088")
    v.add_argument("--front-end-mode", default="integrate", choices=["integrate", "sample"],
                   help="how the host reads the front end (default integrate, as PX4's sensor_combined)")
    v.add_argument("--front-end-opt", action="append", default=[], metavar="KEY=VALUE",
                   help="front-end preset option, e.g. odr_hz=2000")
    v.add_argument("--seed", type=int, default=0, help="random seed of the vibration (default 0)")


@dataclass
class Aligned:
    """Recorded and simulated signals on the recorded IMU's instants, after the filters."""

    t_s: np.ndarray
    gyro_rec: np.ndarray
    gyro_sim: np.ndarray
    acc_rec: np.ndarray
    acc_sim: np.ndarray
    air: np.ndarray  # bool
    ground: np.ndarray  # bool
    #: the same signals before the common low-pass (simulated: after the vehicle's low-pass), the
    #: simulation without vibration, and the logged horizontal speed and climb rate (m/s)
    gyro_rec_raw: np.ndarray
    gyro_sim_raw: np.ndarray
    acc_rec_raw: np.ndarray
    acc_sim_raw: np.ndarray
    gyro_truth_raw: np.ndarray
    acc_truth_raw: np.ndarray
    speed_h: np.ndarray
    climb: np.ndarray


def _butter_causal(x: np.ndarray, fs: float, fc: float | None) -> np.ndarray:
    if fc is None or not fc > 0 or fc >= 0.45 * fs:
        return x
    b, a = butter(2, fc / (0.5 * fs))
    out = np.empty_like(x)
    zi = lfilter_zi(b, a)  # start settled at the first value
    for j in range(x.shape[1]):
        out[:, j], _ = lfilter(b, a, x[:, j], zi=zi * x[0, j])
    return out


def _runs(t: np.ndarray, max_step: float) -> list[slice]:
    cuts = np.flatnonzero(np.diff(t) > max_step) + 1
    edges = np.r_[0, cuts, len(t)]
    return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]


def _grow(mask: np.ndarray, t: np.ndarray, before: float, after: float) -> np.ndarray:
    """Mark every instant within [t_i - before, t_i + after] of a marked instant."""
    tm = t[mask]  # sorted with t
    return np.searchsorted(tm, t + before, side="right") > np.searchsorted(tm, t - after, side="left")


def _drop_short(mask: np.ndarray, t: np.ndarray, min_s: float) -> np.ndarray:
    out = mask.copy()
    edges = np.flatnonzero(np.diff(np.r_[0, mask.astype(int), 0]))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        if t[b - 1] - t[a] < min_s:
            out[a:b] = False
    return out


def _median_rate(t: np.ndarray) -> float:
    """Sample rate (Hz) of ``t`` (s, increasing) from its median step: gaps do not move it."""
    return 1.0 / float(np.median(np.diff(t)))


def _moving_mean(x: np.ndarray, win: int) -> np.ndarray:
    """Centred moving mean over ``win`` samples, zero beyond the ends (``np.convolve``'s
    "same" window), of the length of ``x`` also when ``x`` is shorter than the window."""
    lead = (win - 1) // 2
    return np.convolve(x, np.ones(win) / win, mode="full")[lead:lead + len(x)]


def _usable_recorded(imu: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The recorded samples with finite values, in time order, repeated instants dropped."""
    t = np.asarray(imu.t_s, float)
    g = np.asarray(imu.gyro, float).reshape(len(t), 3)
    a = np.asarray(imu.accel, float).reshape(len(t), 3)
    ok = np.isfinite(t) & np.all(np.isfinite(g), axis=1) & np.all(np.isfinite(a), axis=1)
    t, g, a = t[ok], g[ok], a[ok]
    o = np.argsort(t, kind="stable")
    o = o[np.r_[True, np.diff(t[o]) > 0]] if len(o) else o
    return t[o], g[o], a[o]


def recorded_rate_hz(imu: Any) -> float:
    """Sample rate (Hz) of a recorded IMU from the median step of its usable samples (a gap in
    the log does not lower it); 0 with fewer than two."""
    t = _usable_recorded(imu)[0]
    return _median_rate(t) if len(t) > 1 else 0.0


def sim_rate(imu: Any, rate_hz: float | None = None) -> float:
    """The simulation rate of a comparison: ``rate_hz``, else max(200, 4x the recorded rate), <= 1 kHz."""
    return float(rate_hz) if rate_hz else float(min(max(200.0, 4.0 * recorded_rate_hz(imu)), 1000.0))


def align(source: Any, imu: Any, *, lowpass_hz: float = 5.0, rate_hz: float | None = None,
          air_height_m: float = 1.0, air_speed_mps: float = 1.0,
          run: dict[str, Any] | None = None) -> tuple[Aligned, dict[str, Any]]:
    """Simulate from ``source`` and put both signals on ``imu``'s instants (see module doc);
    ``run``: further run options of the simulation (vibration, front end, seed)."""
    rate = sim_rate(imu, rate_hz)
    geometry = {"l_gPgT_gP": [0.0, 0.0, 0.0], "l_gTgR_gT": [0.0, 0.0, 0.0],
                "l_gRbI_gR": [float(v) for v in imu.offset_m]}
    from ..pipeline import simulate

    ch = simulate(source, keep_open=True, gimbal="off", imu="none", kinematics="exact", imu_rate_hz=rate,
                  geometry=geometry, quiet=True, **(run or {}))
    # the simulated IMU (meas: with vibration and front end when asked; the error model is "none")
    return align_chunk(ch, ch.meas, rate, imu, getattr(source, "nav", None), lowpass_hz=lowpass_hz,
                       air_height_m=air_height_m, air_speed_mps=air_speed_mps, truth=ch.true)


def align_chunk(ch: Any, signals: Any, rate: float, imu: Any, nav: Any, *, lowpass_hz: float = 5.0,
                air_height_m: float = 1.0, air_speed_mps: float = 1.0,
                truth: Any = None) -> tuple[Aligned, dict[str, Any]]:
    """Put ``signals`` (``ch.true`` or ``ch.meas``: ImuSignals of the run ``ch``, simulated at
    ``rate`` Hz) and the recorded ``imu`` on the recorded instants; ``nav`` is the log's
    navigation solution (None: the run's platform truth gives height and speed); ``truth``: the
    same run's motion alone (ImuSignals without vibration; default ``signals``), which tells the
    air from the ground and gives the ``*_truth_raw`` signals.

    Rates, windows and filters come from each stretch (median step), never from the whole
    span: a stretch is a run of recorded samples without a step above ``GAP_STEPS`` median
    steps inside one replayed segment. Raises :class:`SourceError` when less than
    ``MIN_OVERLAP_S`` of the recorded IMU overlaps the replay.
    """
    spec = getattr(nav, "name", None) or "the run"
    t_all, gyr_all, acc_all = _usable_recorded(imu)
    if len(t_all) < 2:
        raise SourceError(f"{spec}: the recorded IMU {imu.name} has {len(t_all)} usable sample(s)")
    fs_rec = _median_rate(t_all)
    dt = 1.0 / rate
    t_sim = ch.t_s - 0.5 * dt  # interval averages belong to the interval's middle
    gyro_sim = _per_run(signals.omega_ibI_bI, t_sim, dt, imu.lpf_gyro_hz, rate)
    acc_sim = _per_run(signals.f_ibI_bI, t_sim, dt, imu.lpf_accel_hz, rate)
    vibrating = truth is not None and truth is not signals
    if vibrating:  # the same simulation without vibration and front end (the motion alone)
        gyro_true = _per_run(truth.omega_ibI_bI, t_sim, dt, imu.lpf_gyro_hz, rate)
        acc_true = _per_run(truth.f_ibI_bI, t_sim, dt, imu.lpf_accel_hz, rate)
    # recorded instants covered by the simulation (not across a segment gap), and which run
    runs = _runs(t_sim, 1.5 * dt)
    starts = np.array([t_sim[r][0] for r in runs])
    ends = np.array([t_sim[r][-1] for r in runs])
    run_of = np.searchsorted(starts, t_all, side="right") - 1
    inside = (run_of >= 0) & (t_all <= ends[np.maximum(run_of, 0)])
    if not np.any(inside):
        raise SourceError(f"{spec}: the recorded IMU {imu.name} (t = {t_all[0]:.3f} to {t_all[-1]:.3f} s) does not "
                          f"overlap the replayed navigation (t = {t_sim[0]:.3f} to {t_sim[-1]:.3f} s)")
    from ..adapters.sources._logcommon import interp_linear

    t, run_of = t_all[inside], run_of[inside]
    gyr_raw, acc_raw = gyr_all[inside], acc_all[inside]
    # stretches: continuous recorded samples inside one replayed segment
    cut = (np.diff(t) > GAP_STEPS / fs_rec) | (np.diff(run_of) != 0)
    edges = np.r_[0, np.flatnonzero(cut) + 1, len(t)]
    stretches = [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]
    overlap_s = float(sum(t[s][-1] - t[s][0] for s in stretches))
    if overlap_s < MIN_OVERLAP_S:
        raise SourceError(f"{spec}: only {overlap_s:.2f} s of the recorded IMU {imu.name} overlaps the replayed "
                          f"navigation (compare needs at least {MIN_OVERLAP_S:g} s)")
    g_rec, a_rec = gyr_raw.copy(), acc_raw.copy()
    g_sim = interp_linear(t_sim, gyro_sim, t)
    a_sim = interp_linear(t_sim, acc_sim, t)
    g_true = interp_linear(t_sim, gyro_true, t) if vibrating else g_sim
    a_true = interp_linear(t_sim, acc_true, t) if vibrating else a_sim
    raw = {"gyro_rec_raw": g_rec.copy(), "gyro_sim_raw": g_sim.copy(), "acc_rec_raw": a_rec.copy(),
           "acc_sim_raw": a_sim.copy(), "gyro_truth_raw": g_true.copy(), "acc_truth_raw": a_true.copy()}
    if nav is not None:  # the logged height and speed (the fit's height follows ∫v)
        h = np.interp(t, nav.pos.t_s, nav.pos.values[:, 2])
        speed = np.interp(t, nav.vel.t_s, np.linalg.norm(nav.vel.values, axis=1))
        v_n = np.column_stack([np.interp(t, nav.vel.t_s, nav.vel.values[:, j]) for j in range(3)])
    else:
        h = np.interp(t, t_sim, ch.platform.h_m)
        speed = np.interp(t, t_sim, np.linalg.norm(ch.platform.v_n, axis=1))
        v_n = np.column_stack([np.interp(t, t_sim, ch.platform.v_n[:, j]) for j in range(3)])
    from scipy.ndimage import minimum_filter1d

    fc = min(lowpass_hz, 0.4 * fs_rec) if lowpass_hz and lowpass_hz > 0 else None
    keep = np.zeros(len(t), bool)
    air = np.zeros(len(t), bool)
    change = np.zeros(len(t), bool)
    h_ground_t = np.empty(len(t))
    g_motion = g_true.copy() if vibrating else g_sim  # what tells a turn: the motion, not its vibration
    for r in stretches:
        n = r.stop - r.start
        fs = _median_rate(t[r]) if n > 1 else fs_rec
        # common low-pass on both (zero phase), never across a gap
        if fc is None:
            keep[r] = True
        elif n >= 16:
            b, a = butter(2, min(fc, 0.4 * fs) / (0.5 * fs))
            for arr in (g_rec, g_sim, a_rec, a_sim, *((g_motion,) if vibrating else ())):
                arr[r] = filtfilt(b, a, arr[r], axis=0, padlen=min(n - 1, 30))
            keep[r] = True
        # air / ground from the navigation solution; ground level: the lowest height within
        # +-30 s (baro/GPS heights drift over minutes)
        h_ground_t[r] = minimum_filter1d(h[r], size=max(1, int(round(60.0 * fs))) | 1, mode="nearest")
        win = max(1, int(round(2.0 * fs)))
        turning = np.sqrt(_moving_mean(np.sum(g_motion[r] ** 2, axis=1), win)) > AIR_RATE
        air_r = (h[r] - h_ground_t[r] > air_height_m) | (speed[r] > air_speed_mps) | turning
        air[r] = _drop_short(air_r, t[r], 2.0)
        change[r] = np.r_[False, air[r][1:] != air[r][:-1]]
    h_ground = float(np.median(h_ground_t))
    margin = _grow(change, t, 1.0, 1.0)
    sat = violent_mask(gyr_raw, acc_raw)  # saturated or an impact: excluded with a margin
    excluded = _grow(sat, t, 1.0, 2.0) | margin | ~keep
    al = Aligned(t, g_rec, g_sim, a_rec, a_sim, air & ~excluded, ~air & ~excluded, **raw,
                 speed_h=np.hypot(v_n[:, 0], v_n[:, 1]), climb=-v_n[:, 2])
    n_unusable = len(np.asarray(imu.t_s)) - len(t_all)
    meta = {"sim_rate_hz": rate, "lowpass_hz": fc, "recorded_rate_hz": fs_rec,
            "gyro_delay_s": _gyro_delay(al),
            "ground_level_m": h_ground, "samples": {"air": int(al.air.sum()), "ground": int(al.ground.sum()),
                                                   "excluded": int(excluded.sum() + (~inside).sum() + n_unusable)}}
    return al, meta


def _gyro_delay(al: Aligned, max_s: float = 0.05, step_s: float = 0.001) -> float | None:
    """Delay d (s) of the recorded gyro against the simulation that maximises their correlation
    (rec(t) ~ sim(t - d)), over the air samples (all kept samples without air); a diagnostic
    only: the statistics are computed without any shift."""
    mask = al.air if al.air.sum() >= 50 else (al.air | al.ground)
    if mask.sum() < 50:
        return None
    t = al.t_s
    best, best_d = -np.inf, 0.0
    for d in np.arange(-max_s, max_s + 0.5 * step_s, step_s):
        sim = np.column_stack([np.interp(t[mask] - d, t, al.gyro_sim[:, j]) for j in range(3)])
        rec = al.gyro_rec[mask]
        score = 0.0
        for j in range(3):
            if np.std(rec[:, j]) > 0 and np.std(sim[:, j]) > 0:
                score += float(np.corrcoef(rec[:, j], sim[:, j])[0, 1])
        if score > best:
            best, best_d = score, float(d)
    return round(best_d, 4)


def _per_run(x: np.ndarray, t: np.ndarray, dt: float, fc: float | None, rate: float) -> np.ndarray:
    out = np.empty_like(x)
    for r in _runs(t, 1.5 * dt):
        out[r] = _butter_causal(x[r], rate, fc)
    return out


def _stats(rec: np.ndarray, sim: np.ndarray) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for j, ax in enumerate(AXES):
        if len(rec) < 2:
            out[ax] = {"bias": None, "rms": None, "corr": None, "n": int(len(rec))}
            continue
        d = rec[:, j] - sim[:, j]
        bias = float(np.mean(d))
        rms = float(np.sqrt(np.mean((d - bias) ** 2)))
        sr, ss = float(np.std(rec[:, j])), float(np.std(sim[:, j]))
        corr = float(np.corrcoef(rec[:, j], sim[:, j])[0, 1]) if sr > CONST_SD and ss > CONST_SD else None
        out[ax] = {k: (v if v is None or math.isfinite(v) else None)
                   for k, v in (("bias", bias), ("rms", rms), ("corr", corr))} | {"n": int(len(rec))}
    return out


PSD_MIN_HZ = 2.0  #: lower edge of the PSD distances (below it the residual is the navigation solution's error)
PSD_SEGMENT_S = 2.5  #: Welch segment of the PSD distances (~0.4 Hz bins; ~100 segments in 4 min of air)


def _psd_db(t: np.ndarray, a: np.ndarray, b: np.ndarray, mask: np.ndarray, fs: float,
            f_lo: float = PSD_MIN_HZ) -> list[float | None]:
    """mean |10 log10(PSD_a / PSD_b)| per axis over f_lo .. fs/2 (Welch over the runs of mask)."""
    from ..core.vibration_fit import psd_distance_db, segment_length, welch_runs

    n = segment_length(fs, PSD_SEGMENT_S)
    f, Pa, na = welch_runs(a, mask, t, fs, n)
    _, Pb, nb = welch_runs(b, mask, t, fs, n)
    if na == 0 or nb == 0:
        return [None, None, None]
    if not f_lo < 0.5 * fs:
        return [None, None, None]
    return psd_distance_db(f, Pa, Pb, f_lo, 0.5 * fs)


def statistics(al: Aligned, fs_hz: float | None = None) -> dict[str, Any]:
    """The stable JSON body: {"gyro": {"air": {...}, "ground": {...}}, "accel": {...}}; with the
    recorded rate ``fs_hz`` the air statistics carry ``psd_db`` (see the module docstring)."""
    out = {
        "gyro": {"air": _stats(al.gyro_rec[al.air], al.gyro_sim[al.air]),
                 "ground": _stats(al.gyro_rec[al.ground], al.gyro_sim[al.ground])},
        "accel": {"air": _stats(al.acc_rec[al.air], al.acc_sim[al.air]),
                  "ground": _stats(al.acc_rec[al.ground], al.acc_sim[al.ground])},
    }
    if fs_hz is not None:
        for kind, rec, sim in (("gyro", al.gyro_rec_raw, al.gyro_sim_raw), ("accel", al.acc_rec_raw, al.acc_sim_raw)):
            for ax, v in zip(AXES, _psd_db(al.t_s, sim, rec, flight_mask(al), fs_hz), strict=True):
                out[kind]["air"][ax]["psd_db"] = v
    return out


def flight_mask(al: Aligned) -> np.ndarray:
    """Steady flight: in the air for at least EDGE_S (5 s) either side (take-off and landing are
    transients: spool-up, ground effect, contact), the samples the vibration fit uses."""
    from ..core.vibration_fit import EDGE_S

    return al.air & ~_grow(~al.air, al.t_s, EDGE_S, EDGE_S)




def hover_mask(al: Aligned, speed_mps: float = HOVER_SPEED_MPS, climb_mps: float = HOVER_CLIMB_MPS,
               rate_rps: float = HOVER_RATE_RPS) -> np.ndarray:
    """Hover: steady flight (:func:`flight_mask`) holding position and attitude: the logged ground
    speed below ``speed_mps``, the climb rate below ``climb_mps``, the 2 s RMS of the simulated
    angular rate (the navigation solution's) below ``rate_rps``: by default the vibration model's
    own bounds (core.vibration.HOVER_*)."""
    fs = 1.0 / float(np.median(np.diff(al.t_s))) if len(al.t_s) > 1 else 1.0
    win = max(1, int(round(2.0 * fs)))
    rate = np.sqrt(np.convolve(np.sum(al.gyro_truth_raw ** 2, axis=1), np.ones(win) / win, mode="same"))
    return flight_mask(al) & (al.speed_h < speed_mps) & (np.abs(al.climb) < climb_mps) & (rate < rate_rps)


def flight_phase_of(al: Aligned) -> np.ndarray:
    """The vibration model's flight phase (core.vibration.flight_phase) at the recorded instants:
    from the logged ground speed and climb rate and the simulated motion's angular rate, started
    afresh in every stretch between gaps."""
    from ..core.vibration import flight_phase

    out = np.zeros(len(al.t_s))
    for r in _runs(al.t_s, 2.5 * float(np.median(np.diff(al.t_s))) if len(al.t_s) > 1 else 1.0):
        fs = _median_rate(al.t_s[r]) if r.stop - r.start > 1 else 1.0
        out[r], _ = flight_phase(1.0 / fs, al.speed_h[r], al.climb[r], np.linalg.norm(al.gyro_truth_raw[r], axis=1), None)
    return out


def hover_statistics(al: Aligned, fs_hz: float) -> dict[str, Any]:
    """RMS about the mean and kurtosis of f_x, f_y in hover, recorded and simulated, whole band and
    high-passed at PSD_MIN_HZ ("band")."""
    from scipy.stats import kurtosis

    m = hover_mask(al)
    out: dict[str, Any] = {"n": int(m.sum())}
    from ..core.vibration_fit import highpass_runs

    whole = np.ones(len(al.t_s), bool)  # filtered over every stretch, then taken in hover
    rec_b = highpass_runs(al.acc_rec_raw, whole, al.t_s, fs_hz, PSD_MIN_HZ, np.nan)
    sim_b = highpass_runs(al.acc_sim_raw, whole, al.t_s, fs_hz, PSD_MIN_HZ, np.nan)
    mb = m & np.all(np.isfinite(rec_b), axis=1)
    for j, ax in ((0, "x"), (1, "y")):
        d: dict[str, Any] = {}
        for tag, rec, sim, mm in (("", al.acc_rec_raw, al.acc_sim_raw, m), ("band_", rec_b, sim_b, mb)):
            ok = mm.sum() >= 50
            d[f"{tag}rms_rec"] = float(np.std(rec[mm, j])) if ok else None
            d[f"{tag}rms_sim"] = float(np.std(sim[mm, j])) if ok else None
            d[f"{tag}kurtosis_rec"] = float(kurtosis(rec[mm, j], fisher=False)) if ok else None
            d[f"{tag}kurtosis_sim"] = float(kurtosis(sim[mm, j], fisher=False)) if ok else None
        out[ax] = d
    return out


#: band (Hz) of the thrust-line lever arm: above the drag and gust band, at most compare's 5 Hz
#: low-pass and 0.4 × the recorded rate (where the attitude still carries the flight's rotation)
THRUST_LINE_BAND_HZ = (1.0, 5.0)


def thrust_line(al: Aligned, fs_hz: float, mask: np.ndarray | None = None) -> dict[str, Any] | None:
    """The recorded IMU's lever arm from the thrust line (see the module docstring), over
    ``mask`` (default: steady flight); None with fewer than 200 samples."""
    from scipy.signal import butter, sosfiltfilt

    from ..core.rotation import skew

    m = flight_mask(al) if mask is None else mask
    lo, hi = THRUST_LINE_BAND_HZ[0], min(THRUST_LINE_BAND_HZ[1], 0.4 * fs_hz)
    if m.sum() < 200 or hi <= lo:
        return None
    sos = butter(2, [lo, hi], btype="band", fs=fs_hz, output="sos")
    res = al.acc_rec_raw - al.acc_truth_raw
    rows: list[np.ndarray] = []
    ys: list[np.ndarray] = []
    keep = np.zeros(len(al.t_s), bool)
    for r in _runs(al.t_s, 2.5 / fs_hz):
        if r.stop - r.start < 60:
            continue
        w = al.gyro_truth_raw[r]  # the replayed rate: free of the accelerometer's vibration
        W = skew(w)
        M = skew(np.gradient(w, al.t_s[r], axis=0)) + W @ W  # α × r + ω × (ω × r) = ([α×] + [ω×]²) r
        Mb = sosfiltfilt(sos, M.reshape(len(w), 9), axis=0).reshape(-1, 3, 3)
        yb = sosfiltfilt(sos, res[r], axis=0)
        sel = m[r]
        rows += [Mb[sel, 0, :], Mb[sel, 1, :]]  # the x and y rows: z carries the thrust's changes
        ys += [yb[sel, 0], yb[sel, 1]]
        keep[r] = sel
    if keep.sum() < 200:
        return None
    A, y = np.concatenate(rows), np.concatenate(ys)
    r_b, *_ = np.linalg.lstsq(A, y, rcond=None)
    e = y - A @ r_b
    explained = 1.0 - float(np.var(e) / np.var(y)) if np.var(y) > 0 else 0.0
    # standard errors: the band-passed rows are correlated; a band B wide holds 2·B independent
    # values per second (Nyquist), so the covariance is scaled by fs / (2 B)
    cov = np.linalg.pinv(A.T @ A) * float(np.mean(e ** 2)) * fs_hz / (2.0 * (hi - lo))
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return {"nav_point_m": [round(float(v), 4) for v in r_b], "se_m": [round(float(v), 4) for v in se],
            "explained": round(explained, 4), "band_hz": [lo, round(hi, 3)], "n": int(keep.sum())}


def residual_psd(al: Aligned, fs_hz: float) -> dict[str, Any]:
    """PSD distance per sensor and axis in the air between the simulated vibration (simulated with
    minus without it) and the recorded residual (recorded minus simulated without it), over the
    band each sensor's vibration is fitted in: 2 Hz (accelerometer), 5 Hz (gyro:
    core.vibration_fit.GYRO_FIT_MIN_HZ, below is the flight's rotation) … Nyquist."""
    from ..core.vibration_fit import GYRO_FIT_MIN_HZ

    out: dict[str, Any] = {}
    for kind, rec, sim, true, f_lo in (("gyro", al.gyro_rec_raw, al.gyro_sim_raw, al.gyro_truth_raw, GYRO_FIT_MIN_HZ),
                                       ("accel", al.acc_rec_raw, al.acc_sim_raw, al.acc_truth_raw, PSD_MIN_HZ)):
        out[kind] = dict(zip(AXES, _psd_db(al.t_s, sim - true, rec - true, flight_mask(al), fs_hz, f_lo), strict=True))
    return out


def observation_transfer2(rate_hz: float, lpf_hz: float | None, channel: Any = None,
                          mode: str = "integrate") -> Any:
    """|H_obs(f)|² of a simulated signal on its way to the recorded instants: the simulated IMU's
    chain (interval average, or the front end), the vehicle's causal 2-pole low-pass at the
    simulation rate (as :func:`_butter_causal` applies it), the linear interpolation to the
    recorded instants (1 - (1 - cos 2πf/rate)/3 in power for instants uniformly placed between
    the simulated ones)."""
    from ..core.frontend import chain_response

    def h2(f: np.ndarray) -> np.ndarray:
        f = np.asarray(f, float)
        out = np.abs(chain_response(f, channel, rate_hz, mode)) ** 2
        if lpf_hz is not None and 0 < lpf_hz < 0.45 * rate_hz:
            from scipy.signal import freqz

            b, a = butter(2, lpf_hz / (0.5 * rate_hz))
            _, h = freqz(b, a, worN=2.0 * np.pi * f / rate_hz)
            out = out * np.abs(h) ** 2
        return out * (1.0 - (1.0 - np.cos(2.0 * np.pi * f / rate_hz)) / 3.0)

    return h2


def fit_aligned(al: Aligned, meta: dict[str, Any], imu: Any, motor: Any = None, run: dict[str, Any] | None = None,
                source_name: str = "") -> Any:
    """The vibration model of the residual of a vibration-free comparison ``al`` (in the air)."""
    from ..core.frontend import front_end
    from ..core.vibration_fit import fit_model

    run = run or {}
    fe = front_end(run.get("front_end", "none"), dict(run.get("front_end_options", {})),
                   run.get("front_end_mode", "integrate"))
    rate = float(meta["sim_rate_hz"])
    mode = fe.mode if fe is not None else "integrate"
    h2 = {"accel": observation_transfer2(rate, imu.lpf_accel_hz, fe.accel if fe else None, mode),
          "gyro": observation_transfer2(rate, imu.lpf_gyro_hz, fe.gyro if fe else None, mode)}
    fs = float(meta["recorded_rate_hz"])
    what = f"fitted to {os.path.basename(source_name) or 'the log'} {imu.name} ({fs:.1f} Hz, {int(al.air.sum())} samples in the air)"
    if motor is not None:
        what += f"; motors: {motor.source}"
    try:
        return fit_model(al.t_s, {"accel": (al.acc_rec_raw, al.acc_truth_raw), "gyro": (al.gyro_rec_raw, al.gyro_truth_raw)},
                         al.air, fs, h2, motor, PSD_MIN_HZ, what, flight_phase_of(al))
    except ValueError as err:
        raise SourceError(f"{source_name}: cannot fit a vibration model: {err}") from err


def fit_source_vibration(source: Any, imu_name: str | None = None) -> Any:
    """The vibration model of a log source's own residual (``--vibration fit`` in a run): its first
    recorded IMU compared at compare's defaults, without vibration."""
    from ..sensing_config import motor_signal_of

    imu = pick_imu(source, imu_name)
    motor = motor_signal_of(source)
    al, meta = align(source, imu, lowpass_hz=0.0)
    return fit_aligned(al, meta, imu, motor, None, getattr(source, "spec", ""))


def pick_imu(source: Any, name: str | None) -> Any:
    """The recorded IMU called ``name`` (default: the first the log has)."""
    getter = getattr(source, "recorded_imus", None)
    if getter is None:
        raise UsageError(f"compare needs a flight log (.bin, .tlog, .ulg), not {source.spec!r}")
    imus = getter()
    if not imus:
        raise SourceError(f"{source.spec}: the log has no recorded IMU to compare with (compare needs the "
                          "vehicle's own IMU: RAW_IMU/SCALED_IMU*/HIGHRES_IMU in a .tlog, IMU in a .bin, "
                          "sensor_combined in a .ulg; a telemetry log such as samples/c310_paper.tlog has none)")
    if name is None:
        return imus[0]
    for imu in imus:
        if imu.name == name:
            return imu
    raise UsageError(f"no recorded IMU {name!r} in {source.spec} (has: {', '.join(i.name for i in imus)})")


def compare_log(path: str, *, imu_name: str | None = None, lowpass_hz: float = 5.0,
                rate_hz: float | None = None, source_options: dict[str, Any] | None = None,
                air_height_m: float = 1.0, air_speed_mps: float = 1.0, vibration: Any = "none",
                run: dict[str, Any] | None = None, vibration_out: str | None = None,
                overwrite: bool = False) -> tuple[dict[str, Any], Aligned]:
    """Run the comparison on the log at ``path``; returns (JSON-able result, aligned signals).

    ``vibration``: "none", "fit" or any ``--vibration`` spec; ``run``: the simulated IMU's other
    run options (front_end, front_end_mode, front_end_options, seed); ``vibration_out``: write
    the model used there (TOML)."""
    from ..plugins import make_source
    from ..sensing_config import motor_signal_of, resolve_vibration, write_model_toml

    run = dict(run or {})
    if vibration_out is not None and vibration in ("none", ""):
        raise UsageError("--vibration-out needs a vibration model (e.g. --vibration fit)")
    if vibration_out is not None and os.path.exists(vibration_out) and not overwrite:
        raise UsageError(f"{vibration_out} exists (remove it first)")
    src = make_source(path, dict(source_options or {}))
    model = None
    thrust_hz: list[float] = []
    try:
        imu = pick_imu(src, imu_name)
        if vibration == "fit":
            motor = motor_signal_of(src)
            al0, meta0 = align(src, imu, lowpass_hz=0.0, rate_hz=rate_hz, air_height_m=air_height_m,
                               air_speed_mps=air_speed_mps, run=run)
            model = fit_aligned(al0, meta0, imu, motor, run, path)
        else:
            model = resolve_vibration(vibration, src)
        if model is not None:
            run["vibration"] = model.to_dict()
        al, meta = align(src, imu, lowpass_hz=lowpass_hz, rate_hz=rate_hz, air_height_m=air_height_m,
                         air_speed_mps=air_speed_mps, run=run)
        thrust_hz = list(getattr(getattr(src, "nav", None), "thrust_axis_hz", []) or [])
    finally:
        src.close()
    fs = float(meta["recorded_rate_hz"])
    result = statistics(al, fs)
    result.update({"log": path, "imu": imu.name, "offset_m": [float(v) for v in imu.offset_m],
                   "vehicle_lpf_hz": {"gyro": imu.lpf_gyro_hz, "accel": imu.lpf_accel_hz}, **meta})
    result["hover"] = hover_statistics(al, fs)
    if thrust_hz:
        result["thrust_line"] = thrust_line(al, fs)
    if model is not None:
        result["vibration"] = {"spec": vibration if isinstance(vibration, str) else "inline",
                               "source": model.source, "residual_psd_db": residual_psd(al, fs)}
        if vibration_out is not None:
            write_model_toml(model, vibration_out, overwrite)
    return result, al


ALIGNED_COLUMNS = (["t_s"] + [f"gyro_rec_{a}" for a in AXES] + [f"gyro_sim_{a}" for a in AXES]
                   + [f"accel_rec_{a}" for a in AXES] + [f"accel_sim_{a}" for a in AXES] + ["air", "ground"])


def write_aligned(al: Aligned, path: str) -> None:
    """CSV of the aligned series (:data:`ALIGNED_COLUMNS`: s, rad/s, m/s², 0/1 flags; FRD), written
    through ``path.partial``; ``air``/``ground`` = 0 on both marks an excluded sample."""
    table = np.column_stack([al.t_s, al.gyro_rec, al.gyro_sim, al.acc_rec, al.acc_sim,
                             al.air.astype(float), al.ground.astype(float)])
    tmp = path + ".partial"
    try:
        np.savetxt(tmp, table, delimiter=",", header=",".join(ALIGNED_COLUMNS), comments="", fmt="%.17g")
        os.replace(tmp, path)
    except OSError as err:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise SinkError(f"cannot write {path}: {err.strerror or err}") from err


def plot(al: Aligned, result: dict[str, Any], path: str) -> None:
    """PNG per axis: recorded and simulated gyro and accel, and below each the residual
    (recorded − simulated) with its air bias as a reference line; air stretches shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(12, 1, figsize=(11, 22), sharex=True,
                            gridspec_kw={"height_ratios": [2, 1] * 6})
    pairs = [("gyro", "rad/s", al.gyro_rec, al.gyro_sim), ("accel", "m/s²", al.acc_rec, al.acc_sim)]
    k = 0
    for kind, unit, rec, sim in pairs:
        for j, ax_name in enumerate(AXES):
            ax, axr = axs[k], axs[k + 1]
            ax.plot(al.t_s, rec[:, j], lw=0.8, label="recorded")
            ax.plot(al.t_s, sim[:, j], lw=0.8, label="simulated")
            axr.plot(al.t_s, rec[:, j] - sim[:, j], lw=0.6, color="k", label="recorded − simulated")
            st = result[kind]["air"][ax_name]
            if st["bias"] is not None:
                axr.axhline(st["bias"], color="tab:red", lw=0.8, ls="--", label=f"air bias {st['bias']:.3g}")
                axr.axhspan(st["bias"] - 2 * st["rms"], st["bias"] + 2 * st["rms"], color="tab:red", alpha=0.1,
                            lw=0, label="air bias ± 2 RMS")
            for a in (ax, axr):
                a.fill_between(al.t_s, 0, 1, where=al.air, transform=a.get_xaxis_transform(),
                               color="0.85", alpha=0.5, lw=0, label="air" if a is ax else None)
                a.grid(alpha=0.3)
            cc = "n/a" if st["corr"] is None else f"{st['corr']:.3f}"
            ax.set_ylabel(f"{kind} {ax_name} [{unit}]")
            axr.set_ylabel(f"residual [{unit}]", fontsize=8)
            ax.set_title(f"{kind} {ax_name}: air corr {cc}", fontsize=8, loc="left")
            axr.legend(loc="upper right", fontsize=6, ncol=3)
            k += 2
    axs[0].legend(loc="upper right", fontsize=7)
    axs[-1].set_xlabel("t [s]")
    fig.suptitle(f"{result['log']} — {result['imu']} (low-pass {result['lowpass_hz']} Hz)", fontsize=9)
    fig.tight_layout()
    tmp = path + ".partial"
    try:
        fig.savefig(tmp, format="png", dpi=90)
        os.replace(tmp, path)
    except OSError as err:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise SinkError(f"cannot write plot {path}: {err.strerror or err}") from err
    finally:
        plt.close(fig)


def _fmt(v: Any, spec: str) -> str:
    return "   n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def run(args: argparse.Namespace) -> int:
    from ..cli import _kv

    opts: dict[str, Any] = dict(_kv(x) for x in args.source_opt)
    for name in ("truth", "smoothing", "max_gap_s", "origin", "thrust_axis"):
        v = getattr(args, name)
        if v is not None:
            opts[name] = v
    if args.plot and not args.plot.lower().endswith(".png"):
        raise UsageError(f"--plot needs a .png file name, got {args.plot!r}")
    if not (args.lowpass >= 0):
        raise UsageError(f"--lowpass must be >= 0, got {args.lowpass}")
    if args.plot and os.path.exists(args.plot):
        raise UsageError(f"{args.plot} exists (remove it first)")
    if args.out and not args.out.lower().endswith(".csv"):
        raise UsageError(f"--out needs a .csv file name, got {args.out!r}")
    if args.out and os.path.exists(args.out):
        raise UsageError(f"{args.out} exists (remove it first)")
    run_opts: dict[str, Any] = {"seed": args.seed, "front_end": args.front_end, "front_end_mode": args.front_end_mode,
                                "front_end_options": dict(_kv(x) for x in args.front_end_opt)}
    if args.seed < 0:
        raise UsageError(f"--seed must be a non-negative integer, got {args.seed}")
    result, al = compare_log(args.log, imu_name=args.imu_name, lowpass_hz=args.lowpass,
                             rate_hz=args.rate, source_options=opts,
                             air_height_m=args.air_height, air_speed_mps=args.air_speed,
                             vibration=args.vibration, run=run_opts, vibration_out=args.vibration_out)
    if args.plot:
        plot(al, result, args.plot)
    if args.out:
        write_aligned(al, args.out)
    if args.json:
        print(json.dumps(result, indent=2, allow_nan=False))
        return 0
    out = sys.stdout
    print(f"{result['log']}: {result['imu']} vs simulated (low-pass {result['lowpass_hz']} Hz, "
          f"vehicle LPF gyro {result['vehicle_lpf_hz']['gyro']} / accel {result['vehicle_lpf_hz']['accel']} Hz)",
          file=out)
    s = result["samples"]
    print(f"samples: air {s['air']}, ground {s['ground']}, excluded {s['excluded']}; "
          f"best-fit gyro delay {result['gyro_delay_s']} s (not applied)", file=out)
    for kind, unit in (("gyro", "rad/s"), ("accel", "m/s^2")):
        for where in ("air", "ground"):
            for ax in AXES:
                st = result[kind][where][ax]
                psd = f" psd {_fmt(st['psd_db'], '5.1f')} dB" if "psd_db" in st else ""
                print(f"{kind:5s} {where:6s} {ax}: bias {_fmt(st['bias'], '9.4f')} rms {_fmt(st['rms'], '9.4f')} "
                      f"{unit:6s} corr {_fmt(st['corr'], '7.4f')}{psd}", file=out)
    hv = result["hover"]
    for ax in ("x", "y"):
        h = hv[ax]
        print(f"hover accel {ax} ({hv['n']} samples): rms rec {_fmt(h['rms_rec'], '7.4f')} sim {_fmt(h['rms_sim'], '7.4f')} "
              f"m/s^2, kurtosis rec {_fmt(h['kurtosis_rec'], '6.2f')} sim {_fmt(h['kurtosis_sim'], '6.2f')}", file=out)
    tl = result.get("thrust_line")
    if tl:
        r, se = tl["nav_point_m"], tl["se_m"]
        print(f"thrust line: the IMU at x {r[0]:+.3f} ± {se[0]:.3f}, y {r[1]:+.3f} ± {se[1]:.3f}, z {r[2]:+.3f} ± "
              f"{se[2]:.3f} m from it (explains {100 * tl['explained']:.0f} % of the {tl['band_hz'][0]:g}-"
              f"{tl['band_hz'][1]:g} Hz horizontal residual; --source-opt nav_point_m=X,Y,Z replays it)", file=out)
    if "vibration" in result:
        v = result["vibration"]
        print(f"vibration: {v['source']}", file=out)
        for kind in ("accel", "gyro"):
            r = v["residual_psd_db"][kind]
            print(f"  {kind} residual PSD distance x {_fmt(r['x'], '5.2f')} y {_fmt(r['y'], '5.2f')} "
                  f"z {_fmt(r['z'], '5.2f')} dB (2 Hz .. Nyquist)", file=out)
    return 0
