"""Fit a vibration model (:mod:`.vibration`) to the residual of a flight: recorded − simulated
IMU, on the recorded instants, where the vehicle flew (pure).

Per sensor:

1. PSD per axis: Welch (Hann, 50 % overlap, segments of ~10 s) over every contiguous stretch
   of the mask, periodograms averaged over all segments, of the residual r = rec − sim, of rec
   and of sim. With rec = m + v (motion, vibration) and sim = m + ε (the motion as the navigation
   solution gives it, with its error ε), all independent: P_r = P_v + P_ε, P_rec − P_sim =
   P_v − P_ε, so the vibration's spectrum is P_v = (P_r + P_rec − P_sim)/2 = P_rec − Re S_rec,sim,
   the recorded power the simulation does not share (kept >= a tenth of P_r: a difference of
   noisy spectra). Where the simulation carries no motion (above a few Hz on a 10 Hz navigation
   solution) P_v = P_r; below, on the shared logs, the simulated specific force carries 2–5 Hz
   tilt content g·θ that the log does not (the velocity is smoothed at 1–2 Hz): fitting P_r there
   would count it twice.
2. Lines, detected and tracked in 8 s windows (step 2 s): peaks of the axis-summed spectrum
   ``line_db`` (6 dB) above its running median over ±1 Hz, between ``fit_min_hz`` and the
   Nyquist frequency, each with the window's mean throttle; a line is a chain of such peaks in
   at least a quarter of the windows whose frequency is one linear function of the throttle
   (the slope is kept when frequency and throttle correlate, |r| >= 0.5 over >= 5 windows, else
   the line is fixed): a motor line moves with the rotor speed, so in the whole flight's
   spectrum it is smeared over its sweep, in 8 s it is narrow. Its power per axis is its excess
   over each window's median at the frequency the fit gives there, averaged over all windows
   (detected or not); its width the scatter of its frequency about the fit.
3. Broadband: the PSD less each line's share (its power spread over the frequencies it took),
   smoothed over ±2 bins.
4. Both divided by the observation transfer |H_obs(f)|² (what the comparison does to a simulated
   signal on its way to the recorded instants: the simulator's interval average, the vehicle's
   low-pass, the interpolation), so that a simulation carrying the model shows the fitted
   spectrum after the same processing. Below ``fit_min_hz`` (2 Hz: there the residual is the
   navigation solution's error, not vibration) the PSD falls as f⁴ from its value there.
5. Envelope: the residual band-passed to [fit_min, Nyquist) has a local power p_j(t) per axis
   (1 s windows); ``log p_j = 2 beta_j · z + c_j + e_j`` by least squares against the motors'
   activity z (their spread and throttle rate); the remaining spread of the amplitude (SD
   ``sigma_j``) is what brings the model's kurtosis 3 E[g⁴]/E[g²]² to the vibration's own on that
   axis (its fourth cumulant decomposed like its spectrum: (k4(r) + k4(rec) − k4(sim))/2, in the
   band) (g = exp(beta_j · (z - z0) + s_j), s_j Gaussian), its correlation time where the
   autocorrelation of e falls below 1/e.
   By flight phase (given the phase of every sample, :func:`.vibration.flight_phase`): the
   regression within each phase, and the band variance and kurtosis decomposed in hover and in
   moving flight apart, so that each phase has its level (their ratio: ``gamma``) and its spread
   (``sigma``, ``sigma_moving``): a steady hover is close to Gaussian, manoeuvres are not, and
   one envelope for both carries the manoeuvres' tails into the hover. An axis keeps one envelope
   where either phase is shorter than MIN_PHASE_S or not mostly vibration (MIN_VIBRATION_SHARE).
6. The gyro from GYRO_FIT_MIN_HZ (5 Hz) up, and none below: there its residual is the flight's
   own rotation (an f⁴ roll-off below 5 Hz, as the accelerometer has below 2 Hz, put as much into
   compare's 5 Hz band as the tail of its low-pass lets through from above).

The first and last 5 s of every stretch in the air are left out: take-off and landing (spool-up,
ground effect, contact) are transients, not the airframe's vibration; on one shared log the
2–5 s after take-off alone carry the kurtosis 12 of its whole hover.

The grid of the fitted PSD ends at the log's Nyquist frequency: a log sampled at 25 Hz tells
where the vibration lands in 0–12.5 Hz after the vehicle's filters and aliasing, not where above
it came from, and the model says exactly that (nothing above).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .vibration import FEATURES, Envelope, Line, MotorSignal, SensorVibration, VibrationModel

Array = np.ndarray


RESIDUAL_FLOOR = 0.1  #: the vibration's PSD is at least this fraction of the residual's (see step 1)
EDGE_S = 5.0  #: s left out at both ends of every stretch of the mask (take-off, landing)
#: longest step, in sample periods, inside a stretch: a single dropped sample (2 periods) does not
#: end one (PX4's sensor_combined drops 1.6 % of its samples on a shared real log, so stretches
#: cut at every drop would be ~0.3 s long); the Welch segments then run across the drop, a time
#: shift of one sample in ~60 that smears a spectrum far less than its estimation variance
MAX_STEP = 2.5


def _trim_edges(mask: Array, t: Array, fs: float, edge_s: float) -> Array:
    out = mask.copy()
    for run in runs_of(mask, t, MAX_STEP / fs):
        a, b = run.start, run.stop
        out[a:min(b, int(np.searchsorted(t, t[a] + edge_s, side="left")) + 0)] = False
        out[max(a, int(np.searchsorted(t, t[b - 1] - edge_s, side="right"))):b] = False
    return out


def runs_of(mask: Array, t_s: Array, max_step_s: float) -> list[slice]:
    """Contiguous stretches where ``mask`` holds and consecutive instants are at most
    ``max_step_s`` apart."""
    m = np.asarray(mask, bool)
    t = np.asarray(t_s, float)
    if not m.any():
        return []
    cut = np.r_[True, np.diff(t) > max_step_s]  # a gap before each instant
    start = m & (cut | np.r_[True, ~m[:-1]])
    end = m & (np.r_[cut[1:], True] | np.r_[~m[1:], True])
    return [slice(int(a), int(b) + 1) for a, b in zip(np.flatnonzero(start), np.flatnonzero(end), strict=True)]


def segment_length(fs_hz: float, seconds: float) -> int:
    """Welch segment length: the power of two nearest ``seconds`` × fs (at least 16)."""
    return int(2 ** max(4, round(math.log2(max(seconds * fs_hz, 16.0)))))


def welch_runs(x: Array, mask: Array, t_s: Array, fs_hz: float, nperseg: int) -> tuple[Array, Array, int]:
    """Welch PSD (one-sided, unit²/Hz) of each column of ``x`` (N, C) over the stretches of ``mask``
    (Hann, 50 % overlap, constant detrend per segment), averaged over all segments: (f (K,), P
    (K, C), segments used). Stretches shorter than a segment are skipped."""
    from scipy.signal import welch

    x = np.asarray(x, float)
    if x.ndim == 1:
        x = x[:, None]
    total = None
    count = 0
    f = np.fft.rfftfreq(nperseg, 1.0 / fs_hz)
    for r in runs_of(mask, t_s, MAX_STEP / fs_hz):
        n = r.stop - r.start
        if n < nperseg:
            continue
        nseg = 1 + (n - nperseg) // (nperseg // 2)
        _, P = welch(x[r], fs=fs_hz, window="hann", nperseg=nperseg, noverlap=nperseg // 2, axis=0,
                     detrend="constant", scaling="density")
        total = P * nseg if total is None else total + P * nseg
        count += nseg
    if total is None:
        return f, np.full((len(f), x.shape[1]), np.nan), 0
    return f, total / count, count


def psd_distance_db(f: Array, P_a: Array, P_b: Array, f_lo: float, f_hi: float) -> list[float | None]:
    """Mean over the bins in [f_lo, f_hi] of |10 log10(P_a / P_b)| per column (None where a
    spectrum is missing or zero)."""
    sel = (f >= f_lo - 1e-9) & (f <= f_hi + 1e-9)
    out: list[float | None] = []
    for j in range(P_a.shape[1]):
        a, b = P_a[sel, j], P_b[sel, j]
        if not len(a) or not (np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.all(a > 0) and np.all(b > 0)):
            out.append(None)
            continue
        out.append(float(np.mean(np.abs(10.0 * np.log10(a / b)))))
    return out


def _running(P: Array, half: int, fn: Callable[..., Array]) -> Array:
    pad = np.pad(P, ((half, half), (0, 0)), mode="reflect")
    win = np.lib.stride_tricks.sliding_window_view(pad, 2 * half + 1, axis=0)
    return fn(win, axis=-1)


@dataclass
class _Windows:
    """The 8 s window spectra of a residual: excess over the running median (W, K, 3) (float32),
    each window's mean throttle (W,), the bin width (Hz) and frequencies (K,)."""

    excess: Array
    u: Array
    df: float
    freqs: Array

    def line_power(self, f_at: float, slope: float, u0: float) -> Array:
        """Mean over all windows of the excess within ±2 bins of the line's frequency there (3,)."""
        k = np.rint((f_at + slope * (self.u - u0)) / self.df).astype(int)
        tot = np.zeros(3)
        for d in range(-2, 3):
            kk = np.clip(k + d, 0, len(self.freqs) - 1)
            tot += np.maximum(self.excess[np.arange(len(k)), kk], 0.0).sum(axis=0)
        return tot * self.df / max(len(k), 1)


LINE_WINDOW_S = 8.0  #: s, the windows lines are tracked in (the power of two of samples nearest; step a quarter of it)
MIN_LINE_WINDOWS = 8  #: windows a flight should give; a shorter flight halves the window (down to 2 s)


def _line_window(mask: Array, t: Array, fs: float) -> tuple[int, int]:
    """(samples per line-tracking window, samples between window starts): LINE_WINDOW_S with a
    step of a quarter of it (2 s for 8 s), halved (to 2 s at least) while the flight's stretches
    give fewer than MIN_LINE_WINDOWS windows: a line is a chain of peaks in a quarter of the
    windows, at least 3, so a 13 s flight tracked in 8 s windows (3 windows) had to show a line in
    all of them, each window one noisy periodogram."""
    lengths = [r.stop - r.start for r in runs_of(mask, t, MAX_STEP / fs)]
    seconds = LINE_WINDOW_S
    while True:
        n, step = segment_length(fs, seconds), max(1, int(round(0.25 * seconds * fs)))
        if seconds <= 2.0 or sum(1 + (m - n) // step for m in lengths if m >= n) >= MIN_LINE_WINDOWS:
            return n, step
        seconds /= 2.0


def _window_peaks(t: Array, r: Array, mask: Array, fs: float, motor: MotorSignal | None, fit_min: float,
                  line_db: float) -> tuple[list[tuple[float, float, Array]], _Windows]:
    """Peaks of 8 s windows (step 2 s) of the residual: (frequency Hz, mean throttle, excess power
    per axis (3,) unit²) where the axis-summed spectrum stands ``line_db`` above its running
    median over ±1 Hz; and the windows themselves."""
    n, step = _line_window(mask, t, fs)
    win = np.hanning(n)
    scale = 2.0 / (fs * float(np.sum(win ** 2)))  # one-sided density
    freqs = np.fft.rfftfreq(n, 1.0 / fs)
    df = freqs[1]
    half = max(2, int(round(1.0 / df)))
    lo, hi = fit_min, 0.95 * 0.5 * fs
    peaks: list[tuple[float, float, Array]] = []
    excess, us = [], []
    for run in runs_of(mask, t, MAX_STEP / fs):
        for a in range(run.start, run.stop - n + 1, step):
            seg = r[a:a + n] - r[a:a + n].mean(axis=0)
            P = scale * np.abs(np.fft.rfft(seg * win[:, None], axis=0)) ** 2
            floor = _running(P, half, np.median)
            S, Sf = P.sum(axis=1), floor.sum(axis=1)
            u = float(np.mean(motor.throttle(t[a:a + n]))) if motor is not None else 0.0
            excess.append((P - floor).astype(np.float32))
            us.append(u)
            k = np.flatnonzero((S[1:-1] >= S[:-2]) & (S[1:-1] >= S[2:]) & (S[1:-1] > Sf[1:-1] * 10 ** (line_db / 10.0))) + 1
            for i in k:
                if not lo <= freqs[i] <= hi:
                    continue
                y0, y1, y2 = np.log(S[i - 1]), np.log(S[i]), np.log(S[i + 1])
                den = y0 - 2.0 * y1 + y2
                off = 0.5 * (y0 - y2) / den if den < 0 else 0.0  # parabolic peak position
                sl = slice(max(i - 2, 0), i + 3)
                ex = np.maximum(P[sl] - floor[sl], 0.0).sum(axis=0) * df
                peaks.append((float(freqs[i] + off * df), u, ex))
    shape = (0, len(freqs), 3)
    return peaks, _Windows(np.stack(excess) if excess else np.zeros(shape, np.float32), np.array(us), float(df), freqs)


def _detect_lines(t: Array, r: Array, mask: Array, fs: float, motor: MotorSignal | None, fit_min: float,
                  line_db: float, max_lines: int = 5) -> list[tuple[float, float, float, Array, float, Array]]:
    """Lines from the window peaks: (f0 Hz at u0, slope Hz per throttle unit, u0, mean power per axis
    (3,) unit², -3 dB width Hz, the frequencies it took in its windows). A line is a chain of
    peaks present in at least a quarter of the windows whose frequency is one linear function
    of the throttle (slope kept when |r| >= 0.5 over >= 5 windows, else fixed)."""
    peaks, windows = _window_peaks(t, r, mask, fs, motor, fit_min, line_db)
    count, df = len(windows.u), windows.df
    if not peaks or count == 0:
        return []
    f = np.array([p[0] for p in peaks])
    u = np.array([p[1] for p in peaks])
    ex = np.array([p[2] for p in peaks])
    power = ex.sum(axis=1)
    free = np.ones(len(f), bool)
    out: list[tuple[float, float, float, Array, float, Array]] = []
    tol = 2.0 * df
    u_span = float(np.ptp(u)) if motor is not None else 0.0
    while free.any() and len(out) < max_lines:
        seed = int(np.argmax(np.where(free, power, -1.0)))
        # the slope through the seed that most peaks (weighted by their power) agree with (a Hough
        # transform through the seed); a rotor line may sweep by 60 % of its frequency (at least
        # 6 Hz) over the throttle's range
        sweep = max(6.0, 0.6 * f[seed])
        slopes = np.linspace(-sweep / u_span, sweep / u_span, 481) if u_span > 0 else np.zeros(1)
        cand = free & (np.abs(f - f[seed]) <= sweep)
        du = u[cand] - u[seed]
        hit = np.abs(f[cand][None, :] - (f[seed] + slopes[:, None] * du[None, :])) <= tol
        slope = float(slopes[int(np.argmax(hit @ power[cand]))])
        u0 = float(u[seed])
        f_at = float(f[seed])
        members = cand & (np.abs(f - (f_at + slope * (u - u0))) <= tol)
        for _ in range(3):  # least squares on the members, reselect, refit
            if members.sum() >= 5 and motor is not None and np.std(u[members]) > 0 and np.std(f[members]) > 0 \
                    and abs(float(np.corrcoef(u[members], f[members])[0, 1])) >= 0.5:
                u0 = float(u[members].mean())
                slope, f_at = (float(x) for x in np.polyfit(u[members] - u0, f[members], 1))
            elif members.any():
                slope, f_at = 0.0, float(np.mean(f[members]))
            members = cand & (np.abs(f - (f_at + slope * (u - u0))) <= tol)
        free &= ~members
        free[seed] = False
        if members.sum() < max(3, 0.25 * count):
            continue
        resid = f[members] - (f_at + slope * (u[members] - u0))
        width = max(df, 2.355 * float(np.std(resid)))
        out.append((f_at, slope, u0, windows.line_power(f_at, slope, u0), width, f[members]))
    return out


def highpass_runs(x: Array, mask: Array, t: Array, fs: float, f_lo: float, fill: float = 0.0) -> Array:
    """``x`` (N, C) high-passed at ``f_lo`` Hz (4-pole Butterworth, zero phase) over each stretch
    of ``mask`` longer than 60 samples; ``fill`` elsewhere, and everywhere when ``f_lo`` is not
    below the Nyquist frequency fs/2 (a log that slow has no such band)."""
    from scipy.signal import butter, sosfiltfilt

    out = np.full_like(x, fill)
    if not f_lo < 0.5 * fs:
        return out
    sos = butter(4, f_lo, btype="highpass", fs=fs, output="sos")
    for run in runs_of(mask, t, MAX_STEP / fs):
        if run.stop - run.start > 60:
            out[run] = sosfiltfilt(sos, x[run], axis=0)
    return out


def _acf_time(e: Array, fs: float, min_s: float, max_s: float) -> float:
    """Lag (s) where the autocorrelation of e first falls below 1/e, within [min_s, max_s]."""
    x = e - e.mean()
    if len(x) < 8 or not np.any(x):
        return min_s
    n = len(x)
    spec = np.fft.rfft(x, 2 * n)
    ac = np.fft.irfft(np.abs(spec) ** 2)[:n]
    ac /= ac[0]
    below = np.flatnonzero(ac < math.exp(-1.0))
    lag = below[0] / fs if len(below) else max_s
    return float(min(max(lag, min_s), max_s))


MIN_SEGMENTS = 8  #: Welch averages the fitted spectrum needs at least (see _fit_segment)


def _fit_segment(mask: Array, t: Array, fs: float) -> int:
    """Welch segment of the fit: ~10 s (the power of two nearest), shorter where the flight is too
    short to average MIN_SEGMENTS of them: a spectrum from K averages scatters by ~4.3/sqrt(K) dB
    per bin (a single periodogram: 5.6 dB, and its log is biased by -2.5 dB; 8: 1.5 dB, ~0.7 dB
    after the fit's 5-bin smoothing), and the model must be far inside the 3 dB it is judged by;
    more averages would cost resolution the broadband shape needs (16 moved a 65 s flight's
    first-half prediction from 2.2 to 2.9 dB); at least 64 samples."""
    lengths = [s.stop - s.start for s in runs_of(mask, t, MAX_STEP / fs)]
    nper = min(segment_length(fs, 10.0), 2 ** int(math.log2(max(max(lengths, default=0), 16))))
    while nper > 64 and sum(max(0, 1 + (n - nper) // (nper // 2)) for n in lengths) < MIN_SEGMENTS:
        nper //= 2
    return nper


def fit_sensor(t_s: Array, rec: Array, sim: Array, mask: Array, fs_hz: float, transfer2: Callable[[Array], Array],
               motor: MotorSignal | None = None, fit_min_hz: float = 2.0, line_db: float = 6.0,
               edge_s: float = EDGE_S, phase: Array | None = None,
               below: Literal["rolloff", "zero"] = "rolloff") -> SensorVibration:
    """The vibration of one sensor from its recorded ``rec`` and simulated ``sim`` (N, 3) signals
    at ``t_s`` (N,) where ``mask`` (N,) holds, recorded at ``fs_hz``; ``transfer2(f)`` =
    |H_obs(f)|² (see the module docstring). The first and last ``edge_s`` of every stretch of the
    mask are left out (take-off and touchdown: contact transients, not the airframe's vibration).
    ``phase`` (N,): the flight phase there (:func:`.vibration.flight_phase`), for an envelope
    by phase (step 5 of the module docstring). ``below`` ``fit_min_hz``: "rolloff" (the PSD falls
    as f⁴ from its value there) or "zero" (no vibration in the motion's band: the gyro, step 6)."""
    if not fit_min_hz < 0.5 * fs_hz:
        raise ValueError(f"the recorded IMU at {fs_hz:.3g} Hz has no band above {fit_min_hz:g} Hz to fit "
                         f"(its Nyquist frequency is {0.5 * fs_hz:.3g} Hz)")
    t = np.asarray(t_s, float)
    rec, sim = np.asarray(rec, float), np.asarray(sim, float)
    r = rec - sim
    m = _trim_edges(np.asarray(mask, bool), t, fs_hz, edge_s)
    nper = _fit_segment(m, t, fs_hz)
    f, P_res, nseg = welch_runs(r, m, t, fs_hz, nper)
    if nseg == 0:
        raise ValueError("no stretch of the flight is long enough to estimate a spectrum")
    _, P_rec, _ = welch_runs(rec, m, t, fs_hz, nper)
    _, P_sim, _ = welch_runs(sim, m, t, fs_hz, nper)
    # the recording's own part of the residual: P_v = P_rec - Re S_rec,sim = (P_res + P_rec - P_sim) / 2
    P = np.maximum(0.5 * (P_res + P_rec - P_sim), RESIDUAL_FLOOR * P_res)
    df = f[1] - f[0]
    bb = P.copy()
    lines: list[Line] = []
    for f0, slope, u0, power_obs, width, took in _detect_lines(t, r, m, fs_hz, motor, fit_min_hz, line_db):
        # its share of the long-term spectrum: its power spread over the frequencies it took
        sd = math.hypot(width / 2.355, 1.5 * df)
        pdf = np.exp(-0.5 * ((f[:, None] - took[None, :]) / sd) ** 2).sum(axis=1)
        pdf /= max(float(np.sum(pdf)) * df, 1e-300)
        bb = np.maximum(bb - pdf[:, None] * power_obs[None, :], RESIDUAL_FLOOR * P)
        h2 = max(float(transfer2(np.array([f0]))[0]), 1e-12)
        # held in the band it was seen in (the throttle of a run moves faster and further than
        # the windows' means it was fitted on)
        f_lo = max(fit_min_hz, float(took.min()) - width)
        f_hi = max(f_lo, min(0.5 * fs_hz, float(took.max()) + width))
        lines.append(Line(f0, np.sqrt(power_obs / h2), width, slope, u0, f_lo, f_hi))
    bb = _running(bb, 2, np.mean)
    h2 = np.maximum(transfer2(f), 1e-12)
    psd = bb / h2[:, None]
    lo = f < fit_min_hz
    if lo.any() and (~lo).any():
        ref = psd[np.argmax(~lo)]
        psd[lo] = 0.0 if below == "zero" else ref[None, :] * (f[lo, None] / fit_min_hz) ** 4
    env = _envelope(t, rec, sim, m, fs_hz, motor, fit_min_hz, bb, f, lines,
                    lambda fc: float(transfer2(np.array([fc]))[0]), phase)
    return SensorVibration(f, psd, tuple(lines), env)


def _cumulants(x: Array) -> tuple[Array, Array]:
    """(variance, fourth cumulant) per column of x (N, C)."""
    x = x - x.mean(axis=0)
    v = np.mean(x ** 2, axis=0)
    return v, np.mean(x ** 4, axis=0) - 3.0 * v ** 2


MIN_PHASE_S = 20.0  #: s of hover and of moving flight (each) the envelope by phase needs (else one phase)
MIN_VIBRATION_SHARE = 0.5  #: share of the recorded band power in each phase an axis needs for its own phase levels


def _band_cumulants(r: Array, rec: Array, sim: Array, sel: Array) -> tuple[Array, Array]:
    """The vibration's own (variance, kurtosis) per axis on the samples ``sel`` of the band-passed
    residual, recorded and simulated signals, decomposed like its spectrum (step 1): for rec = m + v,
    sim = m + ε, all independent, var(v) = (var r + var rec - var sim) / 2 and likewise the fourth
    cumulant."""
    v_r, k_r = _cumulants(r[sel])
    v_a, k_a = _cumulants(rec[sel])
    v_s, k_s = _cumulants(sim[sel])
    var_v = np.maximum(0.5 * (v_r + v_a - v_s), RESIDUAL_FLOOR * v_r)
    return var_v, 3.0 + 0.5 * (k_r + k_a - k_s) / np.where(var_v > 0, var_v, 1.0) ** 2


def _sigma_for(k_meas: float, var_bb: float, var_ln: float, ln_sq: float, k_z: float) -> float:
    """The random log-amplitude SD that gives broadband + lines the kurtosis ``k_meas``, with
    regressors of kurtosis factor k_z. Fourth cumulants add over independent parts; a line is a
    sinusoid of steady amplitude (kurtosis 1.5: fourth cumulant -1.5 v² for its variance v), so
    the lines carry -1.5 ``ln_sq`` (ln_sq = the sum of their variances squared) and the
    broadband the rest: k4_bb = (k_meas - 3)(var_bb + var_ln)² + 1.5 ln_sq."""
    if not var_bb > 0:
        return 0.0
    k_bb = 3.0 + ((k_meas - 3.0) * (var_bb + var_ln) ** 2 + 1.5 * ln_sq) / var_bb ** 2
    return math.sqrt(max(0.0, math.log(max(k_bb, 1e-9) / (3.0 * k_z)) / 4.0))


def _k_z(g: Array) -> float:
    """The kurtosis factor E[g⁴] / E[g²]² of the regressors' amplitude g over the samples given."""
    return float(np.mean(g ** 4) / np.mean(g ** 2) ** 2)


def _one_envelope(gz: Array, k_meas: float, var_bb: float, var_ln: float, ln_sq: float) -> tuple[float, float]:
    """(sigma, norm) of an axis with one envelope for the whole flight: the spread that gives the
    measured kurtosis, and E[g²] = mean(gz²) exp(2 sigma²)."""
    sigma = _sigma_for(k_meas, var_bb, var_ln, ln_sq, _k_z(gz))
    return sigma, float(np.mean(gz ** 2)) * math.exp(2.0 * sigma ** 2)


def _envelope(t: Array, rec: Array, sim: Array, m: Array, fs: float, motor: MotorSignal | None, f_lo: float,
              bb: Array, f: Array, lines: list[Line], transfer2_at: Callable[[float], float],
              phase: Array | None = None) -> Envelope:
    nq = len(FEATURES)
    r = rec - sim
    rb = highpass_runs(r, m, t, fs, f_lo)
    w = max(3, int(round(fs)))  # 1 s
    kern = np.ones(w) / w
    p = np.column_stack([np.convolve(rb[:, j] ** 2, kern, mode="same") for j in range(3)])
    keep = m.copy()
    for run in runs_of(m, t, MAX_STEP / fs):  # the filter's and the window's edges
        keep[run.start:min(run.stop, run.start + w)] = False
        keep[max(run.start, run.stop - w):run.stop] = False
    if keep.sum() < 4 * w:
        return Envelope()
    ell = np.log(np.maximum(p[keep], 1e-300))  # (n, 3)
    beta = np.zeros((3, nq))
    z0, z_sd, z_tau = np.zeros(nq), np.zeros(nq), np.ones(nq)
    z_lo, z_hi = np.zeros(nq), np.zeros(nq)  # no motors: no regressor (beta 0)
    e = ell - ell.mean(axis=0)
    zc = np.zeros((int(keep.sum()), nq))
    # the phase of each kept sample, where both phases are long enough to be told apart
    ph = None
    if phase is not None:
        ph = np.asarray(phase, float)[keep]
        if min(int((ph < 0.5).sum()), int((ph >= 0.5).sum())) < max(4 * w, MIN_PHASE_S * fs):
            ph = None
    if motor is not None:
        z = motor.features(t[keep])
        z0, z_sd = z.mean(axis=0), z.std(axis=0)
        z_lo, z_hi = z.min(axis=0), z.max(axis=0)
        use = z_sd > 0
        zc = z - z0
        if use.any():
            # within each phase (the phase's own level is decomposed below, not regressed)
            X = np.column_stack([np.ones(len(z)), zc[:, use], *(() if ph is None else (ph,))])
            coef, *_ = np.linalg.lstsq(X, ell, rcond=None)  # (1 + q [+ 1], 3)
            beta[:, use] = 0.5 * coef[1:1 + int(use.sum())].T  # p ∝ g²
            e = ell - X @ coef
            z_tau = np.array([_acf_time(zc[:, q], fs, 1.0, 60.0) if use[q] else 1.0 for q in range(nq)])
    # per axis: the kurtosis the broadband part must carry so that broadband + lines (sinusoids
    # of steady amplitude) show the measured one, then the random log-amplitude SD that brings
    # 3 E[g⁴]/E[g²]² there
    sel = f >= f_lo
    var_bb = np.trapezoid(bb[sel], f[sel], axis=0) if sel.sum() > 1 else np.zeros(3)
    v_lines = [ln.amp ** 2 * float(transfer2_at(ln.f0_hz)) for ln in lines]
    var_ln = sum(v_lines, np.zeros(3))
    ln_sq = sum((v ** 2 for v in v_lines), np.zeros(3))
    # the vibration's own variance and fourth cumulant, decomposed like its spectrum (step 1)
    rb_k = rb[keep]
    rec_k, sim_k = highpass_runs(rec, m, t, fs, f_lo)[keep], highpass_runs(sim, m, t, fs, f_lo)[keep]
    every = np.ones(len(rb_k), bool)
    var_v, kurt_v = _band_cumulants(rb_k, rec_k, sim_k, every)
    sigma, norm = np.zeros(3), np.ones(3)
    gamma, sigma_mv = np.zeros(3), np.zeros(3)
    tau = float(np.median([_acf_time(e[:, j], fs, 1.0, 60.0) for j in range(3)]))
    if ph is None:
        for j in range(3):
            sigma[j], norm[j] = _one_envelope(np.exp(zc @ beta[j]), float(kurt_v[j]), var_bb[j], var_ln[j], ln_sq[j])
        return Envelope(beta, z0, sigma, tau, norm, z_sd, z_tau, z_lo, z_hi)
    # by phase: each phase's own broadband level and spread (the lines keep theirs), the level of
    # the moving flight against the hover's as gamma; the broadband variance of a phase is the
    # whole flight's (its spectrum, var_bb) scaled by that phase's decomposed band variance
    hov, mov = ph < 0.5, ph >= 0.5
    (var_h, kurt_h), (var_m, kurt_m) = _band_cumulants(rb_k, rec_k, sim_k, hov), _band_cumulants(rb_k, rec_k, sim_k, mov)
    # an axis whose recorded band is not mostly vibration in either phase keeps one envelope for
    # both: there the decomposition is a difference of far larger powers, its kurtosis noise
    # (on a shared log the vertical axis in manoeuvres: 7 % of the recorded band, kurtosis "-19")
    share = np.minimum(var_h / np.maximum(_cumulants(rec_k[hov])[0], 1e-300),
                       var_m / np.maximum(_cumulants(rec_k[mov])[0], 1e-300))
    for j in range(3):
        gz = np.exp(zc @ beta[j])
        if not share[j] >= MIN_VIBRATION_SHARE:
            sigma[j], norm[j] = _one_envelope(gz, float(kurt_v[j]), var_bb[j], var_ln[j], ln_sq[j])
            sigma_mv[j] = sigma[j]
            continue
        bb_all = max(float(var_v[j]) - var_ln[j], RESIDUAL_FLOOR * float(var_v[j]))
        lv = []
        for sel, var_p, kurt_p in ((hov, var_h, kurt_h), (mov, var_m, kurt_m)):
            bb_p = max(float(var_p[j]) - var_ln[j], RESIDUAL_FLOOR * float(var_p[j]))
            g = gz[sel]
            lv.append((_sigma_for(float(kurt_p[j]), var_bb[j] * bb_p / bb_all, var_ln[j], ln_sq[j], _k_z(g)), bb_p,
                       float(np.mean(g ** 2))))
        (sigma[j], bb_h, g2_h), (sigma_mv[j], bb_m, g2_m) = lv
        # E_m[g²] / E_h[g²] = bb_m / bb_h with E_p[g²] = mean_p(gz²) exp(2 gamma [p = moving] + 2 sigma_p²)
        gamma[j] = 0.5 * (math.log(bb_m / bb_h) - math.log(g2_m / g2_h)) - sigma_mv[j] ** 2 + sigma[j] ** 2
        s_t = sigma[j] + (sigma_mv[j] - sigma[j]) * ph
        norm[j] = float(np.mean(gz ** 2 * np.exp(2.0 * gamma[j] * ph + 2.0 * s_t ** 2)))
    return Envelope(beta, z0, sigma, tau, norm, z_sd, z_tau, z_lo, z_hi, gamma, sigma_mv, float(np.mean(ph)))


#: Hz: the gyro's vibration is fitted above this, not from ``fit_min_hz``: below it the gyro's
#: residual is rotation the navigation solution smoothed away (a 10 Hz solution resolves up to
#: 5 Hz), i.e. the flight's own motion, and independent noise there would decorrelate the replayed
#: rotation from the flight (on the shared real logs, fitted from 2 Hz, the gyro's correlation
#: below 5 Hz fell by up to 0.005; from 5 Hz by at most 0.002, through the tail of compare's low-pass)
GYRO_FIT_MIN_HZ = 5.0


def fit_model(t_s: Array, signals: dict[str, tuple[Array, Array]], mask: Array, fs_hz: float,
              transfer2: dict[str, Callable[[Array], Array]], motor: MotorSignal | None = None,
              fit_min_hz: float = 2.0, source: str = "", phase: Array | None = None,
              gyro_fit_min_hz: float = GYRO_FIT_MIN_HZ) -> VibrationModel:
    """:func:`fit_sensor` for each sensor in ``signals`` ("accel", "gyro" -> (recorded, simulated));
    the gyro from ``gyro_fit_min_hz`` (none where that is not below the Nyquist frequency)."""
    parts: dict[str, SensorVibration] = {}
    for name, (rec, sim) in signals.items():
        f_lo = max(fit_min_hz, gyro_fit_min_hz) if name == "gyro" else fit_min_hz
        if name == "gyro" and not f_lo < 0.5 * fs_hz and fit_min_hz < 0.5 * fs_hz:
            continue  # a log this slow shows no gyro vibration above the motion's band
        parts[name] = fit_sensor(t_s, rec, sim, mask, fs_hz, transfer2[name], motor, f_lo, phase=phase,
                                 below="zero" if name == "gyro" else "rolloff")
    return VibrationModel(parts.get("accel"), parts.get("gyro"), source)


__all__ = ["fit_model", "fit_sensor", "welch_runs", "psd_distance_db", "runs_of", "segment_length"]
