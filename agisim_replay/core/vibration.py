"""Airframe vibration at the IMU: a model per sensor and axis, synthesised chunk by chunk (pure,
carried, from its own seed stream).

What a multirotor's IMU feels besides the motion of the vehicle: motor and propeller vibration,
airframe modes, the shake of the control loop. Per sensor (accelerometer m/s², gyro rad/s) the
model holds

* a broadband part: a one-sided power spectral density ``psd`` (unit²/Hz) per axis on a frequency
  grid ``f_hz`` (0 above its last point), continuous-time, at the sensor: a Gaussian process
  with that spectrum, times an *envelope* ``g(t)`` common to the three axes:
  ``log g_j = beta_j · (z(t) - z0) + s_j(t)`` per axis j with ``z`` the motors' activity (the
  spread of the motor commands across the motors and the rate of their mean, :class:`MotorSignal`)
  and ``s_j`` a Gauss–Markov process (SD ``sigma_j``, correlation time ``tau_s``). The envelope makes the vibration grow where the motors work and gives it the
  heavy tails (kurtosis above 3) a real airframe shows; it is normalised so that the mean power
  over the flight the model came from is the fitted PSD (``norm`` = E[g²] there);
* narrow lines (motor and blade harmonics): ``sqrt(2) amp_j · cos(phi(t))``, a sinusoid of
  steady amplitude (RMS ``amp_j``; kurtosis 1.5, as a rotor harmonic shows in a steady hover)
  with the frequency ``phi'/2π = f0 + slope (u(t) - u0)`` following the throttle ``u`` (a fixed
  line: slope 0) and a random walk of its phase (the rotor speed's jitter: diffusion
  D = π ``width_hz`` rad/s, which gives the line a Lorentzian of -3 dB width ``width_hz``).

How the samples are made, so that the output is what the chip and host make of it
(:mod:`.frontend`): the broadband part is drawn at the *output* rate from the spectrum the
chain leaves, ``P_out(f) = Σ_m |H(f + m fs)|² P(|f + m fs|)`` (the aliasing sum of the chain's
closed-form response H: exact in distribution for a stationary Gaussian process, and the envelope
is slow beside the chain's milliseconds), as white noise through a zero-phase FIR by block FFT;
the noise of block b comes from ``SeedSequence(seed, spawn_key=(key, stream, b + 1))``, so any
chunking gives the same samples bit for bit. Lines are evaluated as exact averages over each ODR
period (or output interval without a front end) of the piecewise-linear phase and go through the
chain in the time domain with the truth: a tone above the output's Nyquist aliases as it does in
the sensor. Envelopes and the lines' phase walks are sequential draws (one per output sample)
from ``SeedSequence(seed, spawn_key=(key,))`` (``(key, stream)`` for IMU instance stream > 0),
carried.

Spawn keys 3000–3199 (:data:`VIB_KEYS`): IMU errors use 0–99, the GNSS 1000+, the other
sensors 2000+, so adding vibration shifts no other stream.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import UsageError
from .imu_errors import gauss_markov, spawn_key
from .jit import kernel, sincos

Array = np.ndarray
SENSORS = ("accel", "gyro")
#: SeedSequence spawn keys: broadband noise blocks, broadband envelope, line phase walks (+ index)
VIB_KEYS = {"accel_broadband": 3000, "gyro_broadband": 3001, "accel_envelope": 3002, "gyro_envelope": 3003,
            "accel_activity": 3004, "gyro_activity": 3005, "accel_lines": 3100, "gyro_lines": 3150}
MAX_LINES = 50
#: the envelope's regressors from the motors (:meth:`MotorSignal.features`)
FEATURES = ("spread", "throttle_rate")
#: the flight phase (:func:`flight_phase`): a multirotor hovers while its horizontal speed, climb
#: rate and angular-rate RMS all stay below these (m/s, m/s, rad/s); ``compare``'s hover statistics
#: use the same bounds
HOVER_SPEED_MPS = 1.0
HOVER_CLIMB_MPS = 0.5
HOVER_RATE_RPS = 0.5
#: s, time constant of the rate RMS and of the phase's transitions: a quad's attitude loop settles
#: in ~0.2-0.3 s, and the vibration's level follows a manoeuvre within that; a lag of 0.5-1 s put
#: 10-30 % of compare's hover samples (a centred 2 s window) in the moving phase on the shared
#: copter logs
PHASE_TAU_S = 0.25


def platform_rate_rps(C_b_n: Array, dt_s: float, C_last: Array | None) -> tuple[Array, Array]:
    """|omega_nb| (n,) rad/s of the platform between consecutive attitudes C_b_n (n, 3, 3) at
    ``dt_s`` spacing (the rotation angle of R = C_(k-1)ᵀ C_k, atan2(|vee(R - Rᵀ)| / 2, (tr R - 1) / 2),
    exact at small angles, over dt; the first against ``C_last``, without one the second's); and
    the last attitude (the carry)."""
    C = np.ascontiguousarray(C_b_n, dtype=float)
    if len(C) == 0:
        return np.zeros(0), (None if C_last is None else np.asarray(C_last, float))  # type: ignore[return-value]
    rate = np.empty(len(C))
    first = np.ascontiguousarray(C[0] if C_last is None else C_last, dtype=float)
    _rate_rows(C, first, 1.0 / dt_s, rate)
    if C_last is None and len(rate) > 1:
        rate[0] = rate[1]  # a segment that starts turning starts turning
    return rate, C[-1].copy()


@kernel
def _rate_rows(C, first, inv_dt, out):  # pragma: no cover - compiled
    """out[k] = angle(C[k-1]ᵀ C[k]) · inv_dt, C[-1] = first."""
    for k in range(C.shape[0]):
        tr = 0.0
        x = 0.0
        y = 0.0
        z = 0.0
        for i in range(3):
            p0 = first[i, 0] if k == 0 else C[k - 1, i, 0]
            p1 = first[i, 1] if k == 0 else C[k - 1, i, 1]
            p2 = first[i, 2] if k == 0 else C[k - 1, i, 2]
            c0, c1, c2 = C[k, i, 0], C[k, i, 1], C[k, i, 2]
            tr += p0 * c0 + p1 * c1 + p2 * c2
            x += p2 * c1 - p1 * c2  # R21 - R12, R = prevᵀ C
            y += p0 * c2 - p2 * c0  # R02 - R20
            z += p1 * c0 - p0 * c1  # R10 - R01
        out[k] = math.atan2(0.5 * math.sqrt(x * x + y * y + z * z), 0.5 * (tr - 1.0)) * inv_dt


def flight_phase(dt_s: float, speed_h_mps: Array, climb_mps: Array, rate_rps: Array,
                 carry: Array | None) -> tuple[Array, Array]:
    """The flight phase m (n,) in [0, 1], 0 hovering, 1 moving: the indicator "horizontal speed,
    |climb rate| or angular-rate RMS at or above its hover bound" (:data:`HOVER_SPEED_MPS` ...;
    the RMS a first-order mean of |omega|² over :data:`PHASE_TAU_S`) through a first-order lag
    of PHASE_TAU_S (both m_k = (1 - a) x_k + a m_(k-1), a = exp(-dt/tau)), sequential over samples
    ``dt_s`` apart; ``carry`` (2,) = (mean |omega|², m) before the first sample (None: started
    settled at the first sample). Returns (m, carry)."""
    w = np.ascontiguousarray(rate_rps, dtype=float)
    if len(w) == 0:
        return np.zeros(0), (np.array([np.nan, np.nan]) if carry is None else np.asarray(carry, float))
    state = np.array([np.nan, np.nan]) if carry is None else np.array(carry, float)
    m = np.empty(len(w))
    _phase_rows(np.ascontiguousarray(speed_h_mps, dtype=float), np.ascontiguousarray(climb_mps, dtype=float), w,
                math.exp(-dt_s / PHASE_TAU_S), HOVER_SPEED_MPS, HOVER_CLIMB_MPS, HOVER_RATE_RPS, state, m)
    return m, state


@kernel
def _phase_rows(speed, climb, w, a, v_max, c_max, r_max, state, out):  # pragma: no cover - compiled
    """The two first-order lags of :func:`flight_phase`; ``state`` (mean |omega|², m) in and out
    (NaN: settle at the first sample)."""
    ms, m = state[0], state[1]
    for k in range(w.shape[0]):
        w2 = w[k] * w[k]
        if k == 0 and ms != ms:
            ms = w2
        ms = (1.0 - a) * w2 + a * ms
        x = 1.0 if (speed[k] >= v_max or abs(climb[k]) >= c_max or math.sqrt(ms) >= r_max) else 0.0
        if k == 0 and m != m:
            m = x
        m = (1.0 - a) * x + a * m
        out[k] = m
    state[0], state[1] = ms, m


def _rng(seed: int, key: tuple[int, ...]) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=key)))


# ----------------------------------------------------------------------------- motor signal
@dataclass(frozen=True)
class MotorSignal:
    """The motors of a log: ``outputs`` (N, M) per motor at ``t_s`` (N,) s on the source's
    clock, normalised commands 0..1 (``kind`` "throttle": PWM or actuator outputs) or rotor
    speeds in rev/s (``kind`` "rpm": ESC telemetry); ``source`` names the log messages."""

    t_s: Array
    outputs: Array
    kind: str = "throttle"
    source: str = ""

    def __post_init__(self) -> None:
        t = np.asarray(self.t_s, float)
        u = np.asarray(self.outputs, float)
        if u.ndim == 1:
            u = u[:, None]
        if t.ndim != 1 or len(t) < 2 or u.shape[0] != len(t) or not np.all(np.diff(t) > 0):
            raise UsageError("a motor signal needs >= 2 strictly increasing instants and one row of outputs per instant")
        if not np.all(np.isfinite(u)):
            raise UsageError("a motor signal must be finite")
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "outputs", u)
        # the envelope's regressors, each averaged over ~1 s: the spread of the motor commands
        # across the motors (attitude control at work) and the rate of their mean (climb control)
        mean = u.mean(axis=1)
        spread = u.std(axis=1) if u.shape[1] > 1 else np.zeros(len(t))
        rate = np.abs(np.gradient(mean, t))
        dt = float(np.median(np.diff(t)))
        w = max(1, int(round(1.0 / dt)))
        kern = np.ones(w) / w
        feats = np.column_stack([np.convolve(np.pad(x, (w // 2, w - 1 - w // 2), mode="edge"), kern, mode="valid")
                                 for x in (spread, rate)])
        object.__setattr__(self, "_features", feats)
        object.__setattr__(self, "_mean", mean)

    def throttle(self, t_s: Any) -> Array:
        """Mean of the motors at ``t_s`` (linear interpolation, ends held)."""
        return np.interp(np.asarray(t_s, float), self.t_s, self._mean)  # type: ignore[attr-defined]

    def features(self, t_s: Any) -> Array:
        """(n, 2) envelope regressors at ``t_s``: the motors' spread (SD across the motors) and the
        absolute rate of their mean (per s), both averaged over 1 s (:data:`FEATURES`)."""
        t = np.asarray(t_s, float)
        f = self._features  # type: ignore[attr-defined]
        return np.column_stack([np.interp(t, self.t_s, f[:, q]) for q in range(f.shape[1])])

    def window(self, t0: float, t1: float) -> MotorSignal:
        """The samples within [t0, t1] (at least the two nearest)."""
        i = max(0, int(np.searchsorted(self.t_s, t0)) - 1)
        j = min(len(self.t_s), int(np.searchsorted(self.t_s, t1, side="right")) + 1)
        j = max(j, i + 2)
        return MotorSignal(self.t_s[i:j], self.outputs[i:j], self.kind, self.source)


# ----------------------------------------------------------------------------- the model
@dataclass(frozen=True)
class Line:
    """A narrow line: frequency ``f0_hz + slope_hz (u - u0)`` with u the throttle (0..1, or rev/s),
    held within [``f_min_hz``, ``f_max_hz``] (the range a fit saw it in; None: no upper bound),
    RMS ``amp`` (3,) per axis, -3 dB width ``width_hz``."""

    f0_hz: float
    amp: Array
    width_hz: float = 0.5
    slope_hz: float = 0.0
    u0: float = 0.0
    f_min_hz: float = 0.0
    f_max_hz: float | None = None

    def __post_init__(self) -> None:
        a = np.broadcast_to(np.asarray(self.amp, float), (3,)).copy()
        hi = math.inf if self.f_max_hz is None else self.f_max_hz
        if not (math.isfinite(self.f0_hz) and self.f0_hz >= 0 and np.all(np.isfinite(a)) and np.all(a >= 0)
                and math.isfinite(self.width_hz) and self.width_hz > 0 and math.isfinite(self.slope_hz)
                and math.isfinite(self.u0) and math.isfinite(self.f_min_hz) and 0.0 <= self.f_min_hz <= hi
                and not math.isnan(hi)):
            raise UsageError(f"bad vibration line (f0 {self.f0_hz!r} Hz, amp {self.amp!r}, width {self.width_hz!r} Hz)")
        object.__setattr__(self, "amp", a)


@dataclass(frozen=True)
class Envelope:
    """Slow amplitude of the broadband part per axis j: log g_j = Σ_q beta[j, q] (z_q - z0_q)
    + gamma[j] m + s_j, with z (:data:`FEATURES`: the motors' spread and throttle rate, common to
    the axes), m the flight phase (:func:`flight_phase`: 0 hovering, 1 moving, from the platform's
    motion) and s_j Gauss–Markov (SD sigma[j] hovering, sigma_moving[j] moving, linear in m between;
    correlation time tau_s, independent per axis); moving_share: the mean of m over the flight
    fitted; norm[j] = E[g_j²]
    over the flight fitted; z_sd, z_tau_s describe the regressors there (each drawn as a
    Gauss–Markov process where a run has no motor signal); z_lo, z_hi: the range they covered
    there, to which a run's regressors are clipped (the fit says nothing beyond it: a crash's
    motor commands do not make the airframe shake e^20 times harder)."""

    beta: Any = 0.0
    z0: Any = 0.0
    sigma: Any = 0.0
    tau_s: float = 1.0
    norm: Any = 1.0
    z_sd: Any = 0.0
    z_tau_s: Any = 1.0
    z_lo: Any = -math.inf
    z_hi: Any = math.inf
    gamma: Any = 0.0
    sigma_moving: Any = None
    moving_share: float = 0.0

    def __post_init__(self) -> None:
        nq = len(FEATURES)
        if self.sigma_moving is None:
            object.__setattr__(self, "sigma_moving", self.sigma)
        try:
            beta = np.broadcast_to(np.asarray(self.beta, float), (3, nq)).copy()
            vec = {k: np.broadcast_to(np.asarray(getattr(self, k), float), (n,)).copy()
                   for k, n in (("z0", nq), ("sigma", 3), ("norm", 3), ("z_sd", nq), ("z_tau_s", nq),
                                ("z_lo", nq), ("z_hi", nq), ("gamma", 3), ("sigma_moving", 3))}
        except ValueError as err:
            raise UsageError(f"vibration envelope: bad shape ({err}; beta is 3 x {nq}, sigma and norm 3, "
                             f"z0, z_sd, z_tau_s {nq})") from err
        ok = (np.all(np.isfinite(beta)) and all(np.all(np.isfinite(v)) for k, v in vec.items() if k not in ("z_lo", "z_hi"))
              and not np.any(np.isnan(vec["z_lo"])) and not np.any(np.isnan(vec["z_hi"])) and np.all(vec["z_lo"] <= vec["z_hi"])
              and math.isfinite(self.tau_s) and self.tau_s > 0 and np.all(vec["sigma"] >= 0)
              and np.all(vec["sigma_moving"] >= 0) and 0.0 <= self.moving_share <= 1.0
              and np.all(vec["norm"] > 0) and np.all(vec["z_sd"] >= 0) and np.all(vec["z_tau_s"] > 0))
        if not ok:
            raise UsageError(f"bad vibration envelope {self!r}")
        object.__setattr__(self, "beta", beta)
        for k, v in vec.items():
            object.__setattr__(self, k, v)

    @property
    def is_flat(self) -> bool:
        return not np.any(self.beta) and not np.any(self.sigma) and not self.by_phase

    @property
    def by_phase(self) -> bool:
        """True when the level or the spread differs between hover and moving flight."""
        return bool(np.any(self.gamma) or np.any(self.sigma_moving != self.sigma))

    def phase_power(self) -> Array:
        """E[exp(2 gamma m + 2 sigma(m)²)] (3,) over a flight that moves ``moving_share`` of its time."""
        p = self.moving_share
        return (1.0 - p) * np.exp(2.0 * self.sigma ** 2) + p * np.exp(2.0 * self.gamma + 2.0 * self.sigma_moving ** 2)


@dataclass(frozen=True)
class SensorVibration:
    """The vibration of one sensor (see the module docstring): broadband ``psd`` (M, 3) on
    ``f_hz`` (M,), lines, envelope."""

    f_hz: Array
    psd: Array
    lines: tuple[Line, ...] = ()
    envelope: Envelope = field(default_factory=Envelope)

    def __post_init__(self) -> None:
        f = np.asarray(self.f_hz, float)
        p = np.asarray(self.psd, float)
        if p.ndim == 1:
            p = np.repeat(p[:, None], 3, axis=1)
        if f.ndim != 1 or len(f) < 2 or p.shape != (len(f), 3) or not np.all(np.diff(f) > 0) or f[0] < 0 \
                or not np.all(np.isfinite(p)) or np.any(p < 0):
            raise UsageError("a vibration PSD needs >= 2 increasing non-negative frequencies and 3 finite "
                             "non-negative PSD values per frequency")
        if len(self.lines) > MAX_LINES:
            raise UsageError(f"at most {MAX_LINES} vibration lines per sensor")
        object.__setattr__(self, "f_hz", f)
        object.__setattr__(self, "psd", p)
        object.__setattr__(self, "lines", tuple(self.lines))

    def psd_at(self, f_hz: Array) -> Array:
        """Broadband PSD (K, 3) at ``f_hz`` (linear interpolation, 0 outside the grid)."""
        f = np.abs(np.asarray(f_hz, float))
        return np.column_stack([np.interp(f, self.f_hz, self.psd[:, j], left=0.0, right=0.0) for j in range(3)])

    def variance(self) -> Array:
        """Variance per axis (3,): broadband plus lines."""
        return np.trapezoid(self.psd, self.f_hz, axis=0) + sum((ln.amp ** 2 for ln in self.lines), np.zeros(3))


@dataclass(frozen=True)
class VibrationModel:
    """Vibration of the accelerometer and the gyro (either may be None: none) and its provenance."""

    accel: SensorVibration | None = None
    gyro: SensorVibration | None = None
    source: str = ""

    def sensor(self, name: str) -> SensorVibration | None:
        return self.accel if name == "accel" else self.gyro

    def to_dict(self) -> dict[str, Any]:
        """Plain TOML/JSON-able form (read back by :func:`model_from_dict`)."""
        out: dict[str, Any] = {"source": self.source}
        for name in SENSORS:
            sv = self.sensor(name)
            if sv is None:
                continue
            e = sv.envelope
            out[name] = {
                "f_hz": sv.f_hz.tolist(), "psd": sv.psd.tolist(),
                "envelope": {"beta": e.beta.tolist(), "z0": e.z0.tolist(), "sigma": e.sigma.tolist(),
                             "tau_s": e.tau_s, "norm": e.norm.tolist(), "z_sd": e.z_sd.tolist(),
                             "z_tau_s": e.z_tau_s.tolist(), "z_lo": e.z_lo.tolist(), "z_hi": e.z_hi.tolist(),
                             "gamma": e.gamma.tolist(), "sigma_moving": e.sigma_moving.tolist(),
                             "moving_share": e.moving_share},
                "lines": [{"f0_hz": ln.f0_hz, "amp": ln.amp.tolist(), "width_hz": ln.width_hz,
                           "slope_hz": ln.slope_hz, "u0": ln.u0, "f_min_hz": ln.f_min_hz,
                           **({} if ln.f_max_hz is None else {"f_max_hz": ln.f_max_hz})} for ln in sv.lines],
            }
        return out


def model_from_dict(data: dict[str, Any], what: str = "vibration model") -> VibrationModel:
    """A :class:`VibrationModel` from :meth:`VibrationModel.to_dict`'s form; UsageError naming the
    bad entry."""
    if not isinstance(data, dict):
        raise UsageError(f"{what} must be a table")
    unknown = sorted(set(data) - {"source", *SENSORS})
    if unknown:
        raise UsageError(f"{what}: unknown key(s) {', '.join(unknown)} (known: source, accel, gyro)")
    parts: dict[str, SensorVibration | None] = {}
    for name in SENSORS:
        tab = data.get(name)
        if tab is None:
            parts[name] = None
            continue
        try:
            env = Envelope(**tab.get("envelope", {}))
            lines = tuple(Line(**ln) for ln in tab.get("lines", []))
            parts[name] = SensorVibration(np.asarray(tab["f_hz"], float), np.asarray(tab["psd"], float), lines, env)
        except (KeyError, TypeError, ValueError) as err:
            raise UsageError(f"{what}: bad [{name}] table ({err})") from err
    if parts["accel"] is None and parts["gyro"] is None:
        raise UsageError(f"{what}: needs an [accel] or a [gyro] table")
    return VibrationModel(parts["accel"], parts["gyro"], str(data.get("source", "")))


# ----------------------------------------------------------------------------- synthesis
def output_psd(sv: SensorVibration, f_hz: Array, response: Any, out_rate_hz: float) -> Array:
    """One-sided PSD (K, 3) of the broadband part in the output sequence at ``out_rate_hz``, at
    ``f_hz`` in [0, out_rate/2]: the aliasing sum of |H|² P over the images f + m fs;
    ``response(f)`` is the chain's complex response (:func:`.frontend.chain_response`)."""
    f = np.asarray(f_hz, float)
    fs = float(out_rate_hz)
    m_max = int(math.ceil(sv.f_hz[-1] / fs)) + 1
    out = np.zeros((len(f), 3))
    for m in range(-m_max, m_max + 1):
        fm = f + m * fs
        P = sv.psd_at(fm)
        if not P.any():
            continue
        out += (np.abs(response(fm)) ** 2)[:, None] * P
    return out


class _BlockNoise:
    """Stationary Gaussian noise (3 axes) at one rate with a given one-sided PSD, as unit white
    noise through a zero-phase FIR (length L, overlap-save FFT of length nfft >= 8 L, blocks of
    B = nfft - L + 1 samples). The
    white noise of block b (B samples, b >= -1: the block before the first fills the filter's
    memory, so the first samples are stationary too) comes from ``SeedSequence(seed,
    spawn_key=(key, stream, b + 1))``: every sample depends only on its index."""

    NFFT = 8192  #: at least this FFT length; and at least 8 L, so that a block keeps 7/8 of it

    def __init__(self, P_out: Array, fs: float, L: int, seed: int, key: int, stream: int) -> None:
        self.L, self.seed, self.key, self.stream = L, seed, key, stream
        self.nfft = max(self.NFFT, 8 * L)
        self.B = self.nfft - L + 1
        # |G|² = P fs / 2 (unit white noise at fs has one-sided PSD 2 / fs)
        G = np.sqrt(np.maximum(P_out, 0.0) * fs / 2.0)  # (L/2 + 1, 3)
        g = np.fft.irfft(G, n=L, axis=0)  # zero-phase, circularly symmetric
        g = np.roll(g, L // 2, axis=0) * np.hanning(L)[:, None]  # causal (delay L/2), tapered
        df = fs / L
        w = np.full(G.shape[0], df)
        w[0] = w[-1] = df / 2.0
        target = (P_out * w[:, None]).sum(axis=0)  # the variance the spectrum asks for
        have = (g ** 2).sum(axis=0)
        g *= np.sqrt(np.where(have > 0, target / np.where(have > 0, have, 1.0), 0.0))[None, :]
        self.Gf = np.ascontiguousarray(np.fft.rfft(g, n=self.nfft, axis=0).T)  # (3, nfft/2 + 1)
        self.silent = not np.any(target > 0)
        self.index = 0  # next sample index
        self._blocks: dict[int, Array] = {}  # white-noise blocks kept for the next call
        self._out: tuple[int, Array] | None = None  # last output block computed

    def _white(self, b: int) -> Array:
        blk = self._blocks.get(b)
        if blk is None:
            blk = _rng(self.seed, (self.key, self.stream, b + 1)).standard_normal((3, self.B))
            self._blocks = {k: v for k, v in self._blocks.items() if k >= b - 1}
            self._blocks[b] = blk
        return blk

    def _block(self, b: int) -> Array:
        if self._out is not None and self._out[0] == b:
            return self._out[1]
        L, B = self.L, self.B
        x = np.concatenate([self._white(b - 1)[:, B - (L - 1):], self._white(b)], axis=1) if L > 1 else self._white(b)
        y = np.fft.irfft(np.fft.rfft(x, n=self.nfft) * self.Gf, n=self.nfft)[:, L - 1:L - 1 + B].T  # (B, 3)
        self._out = (b, y)
        return y

    def take(self, n: int) -> Array:
        """The next ``n`` samples (n, 3)."""
        out = np.empty((n, 3))
        if self.silent:
            out[:] = 0.0
            self.index += n
            return out
        i = 0
        while i < n:
            b, off = divmod(self.index, self.B)
            k = min(n - i, self.B - off)
            out[i:i + k] = self._block(b)[off:off + k]
            i += k
            self.index += k
        return out


class SensorVibrationStream:
    """The vibration of one sensor for one IMU: broadband at the output rate (through the chain's
    closed form), lines as averages over each ODR period (or output interval)."""

    def __init__(self, name: str, sv: SensorVibration, out_rate_hz: float, response: Any, sub_ratio: int,
                 seed: int, stream: int, motor: MotorSignal | None) -> None:
        self.name, self.sv, self.motor = name, sv, motor
        self.fs = float(out_rate_hz)
        self.R = int(sub_ratio)
        # broadband: FIR length from the model's resolution (4 points per grid step), 2^k in [256, 65536]
        df = float(np.min(np.diff(sv.f_hz))) if len(sv.f_hz) > 1 else 1.0
        L = int(2 ** min(16, max(8, math.ceil(math.log2(4.0 * self.fs / max(df, 1e-6))))))
        f = np.arange(L // 2 + 1) * (self.fs / L)
        self.P_out = output_psd(sv, f, response, self.fs)
        self.f_out = f
        self.noise = _BlockNoise(self.P_out, self.fs, L, seed, VIB_KEYS[f"{name}_broadband"], stream)
        env = sv.envelope
        self.env = env
        self.rng_env = _rng(seed, spawn_key(VIB_KEYS[f"{name}_envelope"], stream))
        self.rng_act = _rng(seed, spawn_key(VIB_KEYS[f"{name}_activity"], stream))
        dt = 1.0 / self.fs
        u0 = self.rng_env.standard_normal(3)
        self.s_last = env.sigma * u0  # the random log-amplitude (a phase-free envelope)
        self.u_last = u0  # its unit process (an envelope by phase: scaled by sigma(m))
        self.za_last = env.z_sd * self.rng_act.standard_normal(len(FEATURES))
        if motor is None:  # the regressors are drawn as random processes with the fitted flight's statistics
            z_part = 2.0 * ((env.beta * env.z_sd[None, :]) ** 2).sum(axis=1)
            self.norm = (env.phase_power() * np.exp(z_part) if env.by_phase
                         else np.exp(2.0 * env.sigma ** 2 + z_part))
        else:
            self.norm = env.norm
        self._dt = dt
        # lines: each its own phase-walk stream; the response at the line frequency is applied in the chain
        self.line_rngs = [_rng(seed, spawn_key(VIB_KEYS[f"{name}_lines"] + i, stream)) for i in range(len(sv.lines))]
        self.line_state = []
        for r in self.line_rngs:  # a random start phase
            ph = 2.0 * math.pi * float(r.random())
            self.line_state.append(_LineState(np.array([math.cos(ph), math.sin(ph)])))

    # -- broadband at the output instants t_end (n,), flight phase ``phase`` (n,) there (:func:`flight_phase`)
    def broadband(self, t_end: Array, phase: Array | None = None) -> Array:
        n = len(t_end)
        x = self.noise.take(n)
        env = self.env
        if env.is_flat:
            return x / np.sqrt(self.norm) if np.any(self.norm != 1.0) else x
        logg = np.zeros((n, 3))
        if env.by_phase:  # level and spread follow the phase
            if phase is None:  # no platform to tell it: the fitted flight's mean phase, at its mean power
                p = env.moving_share
                sig = env.sigma + (env.sigma_moving - env.sigma) * p
                m, dsig, gain = np.ones(n), np.zeros(3), 0.5 * np.log(env.phase_power()) - sig ** 2  # m = 1: the constant
            else:
                m, sig, dsig, gain = np.ascontiguousarray(phase, dtype=float), env.sigma, env.sigma_moving - env.sigma, env.gamma
            phi = math.exp(-self._dt / env.tau_s)
            _phase_log_gain(self.rng_env.standard_normal((n, 3)), m, sig, dsig, gain, phi, math.sqrt(1.0 - phi * phi),
                            self.u_last, logg)
        elif np.any(env.sigma):
            s, self.s_last = gauss_markov(self.rng_env.standard_normal((n, 3)), env.sigma,
                                           np.full(3, env.tau_s), self._dt, self.s_last)
            logg += s
        if np.any(env.beta):
            if self.motor is not None:
                z = np.clip(self.motor.features(t_end), env.z_lo[None, :], env.z_hi[None, :])
                logg += (z - env.z0[None, :]) @ env.beta.T
            elif np.any(env.z_sd):
                z, self.za_last = gauss_markov(self.rng_act.standard_normal((n, len(FEATURES))), env.z_sd,
                                                env.z_tau_s, self._dt, self.za_last)
                logg += z @ env.beta.T
        return x * np.exp(logg) / np.sqrt(self.norm)[None, :]

    # -- lines averaged over sub-intervals ending at t_sub (n·R,), each of length dt_sub
    def lines(self, t_sub: Array, dt_sub: float) -> Array | None:
        if not self.sv.lines:
            return None
        n = len(t_sub)
        out = np.zeros((n, 3))
        n_out = n // self.R
        tracked = self.motor is not None and any(ln.slope_hz != 0.0 for ln in self.sv.lines)
        u = self.motor.throttle(t_sub) if tracked and self.motor is not None else np.zeros(0)
        for ln, st, rng in zip(self.sv.lines, self.line_state, self.line_rngs, strict=True):
            # the phase's random walk (D = pi width_hz rad/s: a Lorentzian of -3 dB width width_hz),
            # one step per output sample, spread evenly over its sub-intervals
            step = math.sqrt(2.0 * math.pi * ln.width_hz * self._dt)
            walk = np.repeat(rng.standard_normal(n_out) * (step / self.R), self.R)
            if tracked and ln.slope_hz != 0.0:
                freq = np.clip(ln.f0_hz + ln.slope_hz * (u - ln.u0), ln.f_min_hz,
                               math.inf if ln.f_max_hz is None else ln.f_max_hz)
                f_prev = np.concatenate([[st.f_last if st.f_last is not None else freq[0]], freq[:-1]])
                d = np.pi * (f_prev + freq) * dt_sub + walk  # phase advance per sub-interval (trapezoid)
                st.f_last = float(freq[-1])
            else:
                d = 2.0 * np.pi * ln.f0_hz * dt_sub + walk
            sd, cd = sincos(d)
            _line_rows(st.P, d, sd, cd, ln.amp * math.sqrt(2.0), out)
        return out


@kernel
def _phase_log_gain(w, m, sig, dsig, gain, phi, q, u_last, out):  # pragma: no cover - compiled
    """out[k] += u_k (sig + dsig m_k) + gain m_k per axis, u the unit Gauss–Markov process
    u_k = q w_k + phi u_(k-1) from the unit normals w (n, 3), after ``u_last`` (3,), updated."""
    for j in range(3):
        u = u_last[j]
        for k in range(w.shape[0]):
            u = q * w[k, j] + phi * u
            out[k, j] += u * (sig[j] + dsig[j] * m[k]) + gain[j] * m[k]
        u_last[j] = u


@dataclass
class _LineState:
    """A line's carry: the phasor exp(i phi) at the last sub-interval end, the last frequency."""

    P: Array
    f_last: float | None = None


@kernel
def _line_rows(P, d, sd, cd, amp, out):  # pragma: no cover - compiled
    """out[k] += amp · the average over sub-interval k of Re{exp(i phi(t))}, phi linear over it
    (advance d[k]): Re{P_start (e^{i d} - 1) / (i d)}; P rotates by e^{i d} (sequential: chunking
    does not change a bit)."""
    for k in range(d.shape[0]):
        dd, s, c = d[k], sd[k], cd[k]
        if abs(dd) > 1e-4:
            fr, fi = s / dd, (1.0 - c) / dd  # (e^{i d} - 1) / (i d)
        else:
            fr, fi = 1.0 - dd * dd / 6.0, dd / 2.0
        pr, pi = P[0], P[1]
        v = pr * fr - pi * fi  # Re{P (e^{i d} - 1)/(i d)}
        for c3 in range(3):
            out[k, c3] += amp[c3] * v
        P[0] = pr * c - pi * s
        P[1] = pr * s + pi * c


__all__ = ["FEATURES", "MotorSignal", "flight_phase", "platform_rate_rps", "HOVER_SPEED_MPS", "HOVER_CLIMB_MPS",
           "HOVER_RATE_RPS", "PHASE_TAU_S", "Line", "Envelope", "SensorVibration", "VibrationModel", "SensorVibrationStream",
           "model_from_dict", "output_psd", "VIB_KEYS", "SENSORS"]
