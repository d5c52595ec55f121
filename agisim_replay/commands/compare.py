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
    parser.add_argument("--source-opt", action="append", default=[], metavar="KEY=VALUE", help="any source option")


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


def align(source: Any, imu: Any, *, lowpass_hz: float = 5.0, rate_hz: float | None = None,
          air_height_m: float = 1.0, air_speed_mps: float = 1.0) -> tuple[Aligned, dict[str, Any]]:
    """Simulate from ``source`` and put both signals on ``imu``'s instants (see module doc)."""
    from ..pipeline import simulate

    rate = float(rate_hz) if rate_hz else float(min(max(200.0, 4.0 * recorded_rate_hz(imu)), 1000.0))
    geometry = {"l_gPgT_gP": [0.0, 0.0, 0.0], "l_gTgR_gT": [0.0, 0.0, 0.0],
                "l_gRbI_gR": [float(v) for v in imu.offset_m]}
    ch = simulate(source, gimbal="off", imu="none", kinematics="exact", imu_rate_hz=rate,
                  geometry=geometry, quiet=True)
    return align_chunk(ch, ch.true, rate, imu, getattr(source, "nav", None), lowpass_hz=lowpass_hz,
                       air_height_m=air_height_m, air_speed_mps=air_speed_mps)


def align_chunk(ch: Any, signals: Any, rate: float, imu: Any, nav: Any, *, lowpass_hz: float = 5.0,
                air_height_m: float = 1.0, air_speed_mps: float = 1.0) -> tuple[Aligned, dict[str, Any]]:
    """Put ``signals`` (``ch.true`` or ``ch.meas``: ImuSignals of the run ``ch``, simulated at
    ``rate`` Hz) and the recorded ``imu`` on the recorded instants; ``nav`` is the log's
    navigation solution (None: the run's platform truth gives height and speed).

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
    if nav is not None:  # the logged height and speed (the fit's height follows ∫v)
        h = np.interp(t, nav.pos.t_s, nav.pos.values[:, 2])
        speed = np.interp(t, nav.vel.t_s, np.linalg.norm(nav.vel.values, axis=1))
    else:
        h = np.interp(t, t_sim, ch.platform.h_m)
        speed = np.interp(t, t_sim, np.linalg.norm(ch.platform.v_n, axis=1))
    from scipy.ndimage import minimum_filter1d

    fc = min(lowpass_hz, 0.4 * fs_rec) if lowpass_hz and lowpass_hz > 0 else None
    keep = np.zeros(len(t), bool)
    air = np.zeros(len(t), bool)
    change = np.zeros(len(t), bool)
    h_ground_t = np.empty(len(t))
    for r in stretches:
        n = r.stop - r.start
        fs = _median_rate(t[r]) if n > 1 else fs_rec
        # common low-pass on both (zero phase), never across a gap
        if fc is None:
            keep[r] = True
        elif n >= 16:
            b, a = butter(2, min(fc, 0.4 * fs) / (0.5 * fs))
            for arr in (g_rec, g_sim, a_rec, a_sim):
                arr[r] = filtfilt(b, a, arr[r], axis=0, padlen=min(n - 1, 30))
            keep[r] = True
        # air / ground from the navigation solution; ground level: the lowest height within
        # +-30 s (baro/GPS heights drift over minutes)
        h_ground_t[r] = minimum_filter1d(h[r], size=max(1, int(round(60.0 * fs))) | 1, mode="nearest")
        win = max(1, int(round(2.0 * fs)))
        turning = np.sqrt(_moving_mean(np.sum(g_sim[r] ** 2, axis=1), win)) > AIR_RATE
        air_r = (h[r] - h_ground_t[r] > air_height_m) | (speed[r] > air_speed_mps) | turning
        air[r] = _drop_short(air_r, t[r], 2.0)
        change[r] = np.r_[False, air[r][1:] != air[r][:-1]]
    h_ground = float(np.median(h_ground_t))
    margin = _grow(change, t, 1.0, 1.0)
    sat = violent_mask(gyr_raw, acc_raw)  # saturated or an impact: excluded with a margin
    excluded = _grow(sat, t, 1.0, 2.0) | margin | ~keep
    al = Aligned(t, g_rec, g_sim, a_rec, a_sim, air & ~excluded, ~air & ~excluded)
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


def statistics(al: Aligned) -> dict[str, Any]:
    """The stable JSON body: {"gyro": {"air": {...}, "ground": {...}}, "accel": {...}}."""
    return {
        "gyro": {"air": _stats(al.gyro_rec[al.air], al.gyro_sim[al.air]),
                 "ground": _stats(al.gyro_rec[al.ground], al.gyro_sim[al.ground])},
        "accel": {"air": _stats(al.acc_rec[al.air], al.acc_sim[al.air]),
                  "ground": _stats(al.acc_rec[al.ground], al.acc_sim[al.ground])},
    }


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
                air_height_m: float = 1.0, air_speed_mps: float = 1.0) -> tuple[dict[str, Any], Aligned]:
    """Run the comparison on the log at ``path``; returns (JSON-able result, aligned signals)."""
    from ..plugins import make_source

    src = make_source(path, dict(source_options or {}))
    try:
        imu = pick_imu(src, imu_name)
        al, meta = align(src, imu, lowpass_hz=lowpass_hz, rate_hz=rate_hz,
                         air_height_m=air_height_m, air_speed_mps=air_speed_mps)
    finally:
        src.close()
    result = statistics(al)
    result.update({"log": path, "imu": imu.name, "offset_m": [float(v) for v in imu.offset_m],
                   "vehicle_lpf_hz": {"gyro": imu.lpf_gyro_hz, "accel": imu.lpf_accel_hz}, **meta})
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
    for name in ("truth", "smoothing", "max_gap_s", "origin"):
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
    result, al = compare_log(args.log, imu_name=args.imu_name, lowpass_hz=args.lowpass,
                             rate_hz=args.rate, source_options=opts,
                             air_height_m=args.air_height, air_speed_mps=args.air_speed)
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
                print(f"{kind:5s} {where:6s} {ax}: bias {_fmt(st['bias'], '9.4f')} rms {_fmt(st['rms'], '9.4f')} "
                      f"{unit:6s} corr {_fmt(st['corr'], '7.4f')}", file=out)
    return 0
