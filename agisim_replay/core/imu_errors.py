"""IMU error model (paper eqs 17–18, DESIGN §5), vectorised over chunks with an explicit carry.

    omega~ = b_g(t) + (I + M_g) omega + G_g f + w_g
    f~     = b_a(t) + (I + M_a) f + w_a

b(t) = fixed bias + turn-on bias (drawn once from the seed) + first-order Gauss–Markov
bias instability + random walk (rate random walk for gyros, acceleration random walk for
accelerometers). White noise from root-PSDs (m/s^1.5, rad/s^0.5) scaled by 1/sqrt(dt).
Then saturation (measurement range), then quantisation of the increments with residual
carry (Groves): the quantised increments sum to the quantised running sum of the true ones.

Chunk invariance is bitwise: running sums (random walks, the quantiser's running sum) are
carried as the last partial sum and continued with ``np.cumsum`` (a sequential sum), so a
chunked run performs exactly the additions of a one-shot run.

Random numbers: each process draws from its own ``SeedSequence(seed, spawn_key=(k,))``
with a fixed k per process (:data:`PROCESS_KEYS`), so adding a process never shifts the
others, and the carry holds each generator, so chunked draws equal one-shot draws. An IMU
*instance* of a run (DESIGN §1: several IMUs from one truth) draws from its own seed stream
s: ``spawn_key=(k, s)`` for s > 0 (stream 0 is the 1-tuple above, the single-IMU draws), so
two IMUs of one run never share their noise.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from functools import cached_property
from typing import Any

import numpy as np

from ..errors import UsageError, did_you_mean
from ..records import ImuSignals
from .jit import inline_kernel, kernel

Array = np.ndarray

PROCESS_KEYS = {
    "matrices": 0, "accel_white": 1, "gyro_white": 2, "accel_gm": 3, "gyro_gm": 4,
    "accel_rw": 5, "gyro_rw": 6, "turn_on": 7,
}

_VEC = (
    "b_a", "b_g", "b_a_sd", "b_g_sd", "accel_vrw", "gyro_arw", "accel_bi_sd", "gyro_bi_sd",
    "accel_bi_tau_s", "gyro_bi_tau_s", "accel_rw", "gyro_rrw", "accel_lsb_mps2", "gyro_lsb_rps",
    "accel_range_mps2", "gyro_range_rps",
)
_MAT = ("M_a", "M_g", "G_g")


@dataclass(frozen=True)
class ImuErrorParams:
    """Error parameters; every vector field broadcasts a float to (3,) (per-axis values).

    b_a m/s², b_g rad/s: fixed biases; b_a_sd, b_g_sd: turn-on bias SDs (drawn once per seed);
    M_a, M_g: scale factor and cross-coupling (3, 3); G_g rad·s/m: g-dependent gyro bias (3, 3);
    accel_vrw m/s^1.5, gyro_arw rad/s^0.5: white-noise root-PSDs;
    accel_bi_sd m/s², gyro_bi_sd rad/s with *_bi_tau_s s: Gauss–Markov bias instability;
    accel_rw m/s^2.5, gyro_rrw rad/s^1.5: bias random walk root-PSDs;
    accel_lsb_mps2, gyro_lsb_rps: output resolution (0 = none);
    accel_range_mps2, gyro_range_rps: measurement range (inf = none);
    random_matrices: {"M_a": (scale, "full"|"upper"), ...} drawn uniform [0, 1) x scale from
    the seed (MATLAB ``rand`` as the paper's Table 2 says), added to the fixed matrices.
    """

    b_a: Any = 0.0
    b_g: Any = 0.0
    b_a_sd: Any = 0.0
    b_g_sd: Any = 0.0
    M_a: Any = None
    M_g: Any = None
    G_g: Any = None
    accel_vrw: Any = 0.0
    gyro_arw: Any = 0.0
    accel_bi_sd: Any = 0.0
    gyro_bi_sd: Any = 0.0
    accel_bi_tau_s: Any = 100.0
    gyro_bi_tau_s: Any = 100.0
    accel_rw: Any = 0.0
    gyro_rrw: Any = 0.0
    accel_lsb_mps2: Any = 0.0
    gyro_lsb_rps: Any = 0.0
    accel_range_mps2: Any = np.inf
    gyro_range_rps: Any = np.inf
    random_matrices: dict[str, tuple[float, str]] = field(default_factory=dict)
    source: str = ""

    def __post_init__(self) -> None:
        for name in _VEC:
            raw = getattr(self, name)
            try:
                v = np.broadcast_to(np.asarray(raw, dtype=float), (3,)).copy()
            except (ValueError, TypeError) as err:
                raise UsageError(f"IMU parameter {name} must be a number or 3 numbers, got {raw!r}") from err
            if np.any(np.isnan(v)) or np.any(v < 0) and name not in ("b_a", "b_g"):
                raise UsageError(f"IMU parameter {name} must be non-negative, got {raw!r}")
            if name.endswith("tau_s") and np.any(v <= 0):
                raise UsageError(f"IMU parameter {name} must be > 0, got {raw!r}")
            object.__setattr__(self, name, v)
        for name in _MAT:
            raw = getattr(self, name)
            m = np.zeros((3, 3)) if raw is None else np.asarray(raw, dtype=float)
            if m.shape != (3, 3) or not np.all(np.isfinite(m)):
                raise UsageError(f"IMU parameter {name} must be a finite 3x3 matrix")
            object.__setattr__(self, name, m)
        for name, (scale, kind) in self.random_matrices.items():
            if name not in _MAT or kind not in ("full", "upper"):
                raise UsageError(f"bad random matrix spec {name}: {scale}, {kind}")

    def with_overrides(self, overrides: dict[str, Any]) -> ImuErrorParams:
        """A copy with fields replaced (config ``[imu_options]``); unknown keys are UsageError."""
        known = {f.name for f in fields(self)} - {"source"}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise UsageError(f"unknown IMU option(s): {', '.join(unknown)}{did_you_mean(unknown[0], known)} "
                             f"(known: {', '.join(sorted(known))})")
        return replace(self, **overrides)


@dataclass(frozen=True)
class ImuErrorModel:
    """Parameters with the seed-drawn parts resolved (matrices, turn-on biases)."""

    params: ImuErrorParams
    seed: int
    M_a: Array
    M_g: Array
    G_g: Array
    b_a: Array
    b_g: Array
    stream: int = 0

    @cached_property
    def is_error_free(self) -> bool:
        p = self.params
        return not (
            np.any(self.M_a) or np.any(self.M_g) or np.any(self.G_g) or np.any(self.b_a) or np.any(self.b_g)
            or any(np.any(getattr(p, n)) for n in ("accel_vrw", "gyro_arw", "accel_bi_sd", "gyro_bi_sd",
                                                  "accel_rw", "gyro_rrw", "accel_lsb_mps2", "gyro_lsb_rps"))
            or np.any(np.isfinite(p.accel_range_mps2)) or np.any(np.isfinite(p.gyro_range_rps))
        )

    @cached_property
    def active(self) -> frozenset[str]:
        """The error processes that act (non-zero parameters): the random ones by process name,
        and "accel_quant" / "gyro_quant" for quantisation."""
        p = self.params
        sd = {"accel_gm": p.accel_bi_sd, "gyro_gm": p.gyro_bi_sd, "accel_rw": p.accel_rw, "gyro_rw": p.gyro_rrw,
              "accel_white": p.accel_vrw, "gyro_white": p.gyro_arw,
              "accel_quant": p.accel_lsb_mps2, "gyro_quant": p.gyro_lsb_rps}
        return frozenset(k for k, v in sd.items() if np.any(v))

    @cached_property
    def sensor_matrices(self) -> tuple[Array, Array, Array, Array, Array]:
        """(I + M_a, I + M_g, G_g, accelerometer range (3,), gyro range (3,)) as the kernel takes them."""
        p = self.params
        return (np.eye(3) + self.M_a, np.eye(3) + self.M_g, np.ascontiguousarray(self.G_g, dtype=float),
                np.broadcast_to(p.accel_range_mps2, 3).astype(float), np.broadcast_to(p.gyro_range_rps, 3).astype(float))


def spawn_key(key: int, stream: int = 0) -> tuple[int, ...]:
    """The ``SeedSequence`` spawn key of random process ``key`` in seed stream ``stream``
    (stream 0: ``(key,)``, the single-IMU draws; stream s > 0: ``(key, s)``)."""
    if not isinstance(stream, int) or isinstance(stream, bool) or stream < 0:
        raise UsageError(f"seed stream must be a non-negative integer, got {stream!r}")
    return (key,) if stream == 0 else (key, stream)


def _rng(seed: int, process: str, stream: int = 0) -> np.random.Generator:
    ss = np.random.SeedSequence(seed, spawn_key=spawn_key(PROCESS_KEYS[process], stream))
    return np.random.Generator(np.random.PCG64(ss))


def build_model(params: ImuErrorParams, seed: int, stream: int = 0) -> ImuErrorModel:
    """Resolve the seed-drawn parts: random matrices (process "matrices"), turn-on biases,
    from seed stream ``stream`` (see the module docstring)."""
    mats = {n: getattr(params, n).copy() for n in _MAT}
    rng = _rng(seed, "matrices", stream)
    for name in _MAT:  # fixed order so that each matrix's draw is reproducible
        if name in params.random_matrices:
            scale, kind = params.random_matrices[name]
            r = rng.random((3, 3)) * scale
            mats[name] += np.triu(r) if kind == "upper" else r
    turn = _rng(seed, "turn_on", stream).standard_normal((2, 3))
    return ImuErrorModel(
        params, seed, mats["M_a"], mats["M_g"], mats["G_g"],
        params.b_a + params.b_a_sd * turn[0], params.b_g + params.b_g_sd * turn[1], stream,
    )


@dataclass
class ErrorCarry:
    """State between chunks: the random generators, Gauss–Markov and random-walk biases,
    quantiser residuals. The generators advance in place as a chunk draws from them, so a
    carry is used once: pass the carry that :func:`apply_errors` returns to the next chunk."""

    rngs: dict[str, np.random.Generator]
    gm_a: Array
    gm_g: Array
    rw_a: Array
    rw_g: Array
    sum_dv: Array  # running sum of the unquantised increments and its last quantised level
    level_dv: Array
    sum_dth: Array
    level_dth: Array


def initial_carry(model: ImuErrorModel) -> ErrorCarry:
    """Start-of-run carry: GM biases drawn from their stationary distribution, residuals zero."""
    rngs = {}
    gm = {}
    for proc in ("accel_white", "gyro_white", "accel_gm", "gyro_gm", "accel_rw", "gyro_rw"):
        g = _rng(model.seed, proc, model.stream)
        if proc in ("accel_gm", "gyro_gm"):
            sd = model.params.accel_bi_sd if proc == "accel_gm" else model.params.gyro_bi_sd
            gm[proc] = sd * g.standard_normal(3)
        rngs[proc] = g
    z = np.zeros(3)
    return ErrorCarry(rngs, gm["accel_gm"], gm["gyro_gm"], z.copy(), z.copy(), z.copy(), z.copy(), z.copy(), z.copy())


def _draw(rngs: dict[str, np.random.Generator], proc: str, n: int) -> Array:
    """n × 3 unit normals from process ``proc``'s generator (sequential draws: chunked == one-shot)."""
    return rngs[proc].standard_normal((n, 3))


def gauss_markov(w: Array, sd: Array, tau: Array, dt: float, b0: Array) -> tuple[Array, Array]:
    """First-order Gauss–Markov bias b_k = phi b_(k-1) + q w_k per axis from unit white w (N, m),
    stationary SD ``sd`` and correlation time ``tau`` (m,), starting after ``b0`` (m,)."""
    phi = np.exp(-dt / tau)
    q = sd * np.sqrt(1.0 - phi * phi)
    out = np.empty_like(w)
    _gm_rows(np.ascontiguousarray(w), phi, q, np.asarray(b0, float), out)
    return out, out[-1].copy()


@kernel
def _gm_rows(w, phi, q, b0, out):  # pragma: no cover - compiled
    for j in range(w.shape[1]):
        b = b0[j]
        for k in range(w.shape[0]):
            b = q[j] * w[k, j] + phi[j] * b
            out[k, j] = b


def _running_sum(start: Array, inc: Array) -> Array:
    """start + cumulative sum of inc (N, 3), as one sequential sum continued from ``start``."""
    return np.cumsum(np.vstack([start[None, :], inc]), axis=0)[1:]


def _quantise(inc: Array, lsb: Array, total: Array, level: Array) -> tuple[Array, Array, Array]:
    """Quantise increments (N, 3) with residual carry (Groves); lsb (3,) (0 = pass through).

    Output k = Q(S_k) - Q(S_{k-1}) with S the running sum of the true increments and Q rounding
    to the LSB: the same as carrying the residual S - Q(S) from sample to sample.
    Returns (quantised increments, new running sum, new level).
    """
    if not np.any(lsb):
        return inc, total, level
    out, total, level = inc.copy(), np.array(total, dtype=float), np.array(level, dtype=float)
    _quantise_rows(out, np.asarray(lsb, dtype=float), total, level)
    return out, total, level


@kernel
def _quantise_rows(x, lsb, total, level):  # pragma: no cover - compiled
    """:func:`_quantise` in place on the rows of x (N, 3), continuing the running sum ``total``
    and its quantised level ``level`` (3,), which it updates: S_k = S_(k-1) + x_k (one
    sequential sum), Q_k = rint(S_k / lsb) lsb (S_k on an axis with lsb 0), x_k <- Q_k - Q_(k-1)."""
    for k in range(x.shape[0]):
        quantise_row(x, k, lsb, total, level)


@inline_kernel
def quantise_row(x, k, lsb, total, level):  # pragma: no cover - compiled
    """Row k of :func:`_quantise_rows` (callable from other kernels)."""
    for i in range(3):
        S = total[i] + x[k, i]
        Q = np.rint(S / lsb[i]) * lsb[i] if lsb[i] > 0 else S
        x[k, i] = Q - level[i]
        total[i], level[i] = S, Q


@dataclass
class ChunkDraws:
    """The part of one chunk's errors that does not depend on the signal, drawn up front:
    per-row biases (N, 3) m/s², rad/s where a random process moves them (else (0, 3): the
    model's constant ones) and the white noise's unit normals (N, 3) (else (0, 3): none)."""

    bias_a: Array
    bias_g: Array
    z_a: Array
    z_g: Array


def draw_chunk(model: ImuErrorModel, carry: ErrorCarry, n: int, dt_s: float) -> tuple[ChunkDraws, ErrorCarry]:
    """Draw the random processes of the next ``n`` samples (length ``dt_s``) from the carry's
    streams: Gauss–Markov and random-walk biases, white-noise normals. Returns the draws and
    the carry advanced past them (the quantiser's part unchanged). Drawing a chunk at once
    equals drawing it sample by sample (sequential draws and sums)."""
    p = model.params
    st = carry.rngs
    none = np.zeros((0, 3))  # "no rows": the kernel's constant bias, or no white noise
    gm_a, gm_g, rw_a, rw_g = carry.gm_a, carry.gm_g, carry.rw_a, carry.rw_g
    on = model.active
    bias_a = bias_g = none  # per-row biases, only where a random process moves them
    if on & {"accel_gm", "accel_rw"}:
        bias_a = np.broadcast_to(model.b_a, (n, 3)).copy()
    if on & {"gyro_gm", "gyro_rw"}:
        bias_g = np.broadcast_to(model.b_g, (n, 3)).copy()
    if "accel_gm" in on:
        b, gm_a = gauss_markov(_draw(st, "accel_gm", n), p.accel_bi_sd, p.accel_bi_tau_s, dt_s, gm_a)
        bias_a += b
    if "gyro_gm" in on:
        b, gm_g = gauss_markov(_draw(st, "gyro_gm", n), p.gyro_bi_sd, p.gyro_bi_tau_s, dt_s, gm_g)
        bias_g += b
    if "accel_rw" in on:
        b = _running_sum(rw_a, _draw(st, "accel_rw", n) * (p.accel_rw * np.sqrt(dt_s)))
        rw_a = b[-1].copy()
        bias_a += b
    if "gyro_rw" in on:
        b = _running_sum(rw_g, _draw(st, "gyro_rw", n) * (p.gyro_rrw * np.sqrt(dt_s)))
        rw_g = b[-1].copy()
        bias_g += b
    z_a = _draw(st, "accel_white", n) if "accel_white" in on else none
    z_g = _draw(st, "gyro_white", n) if "gyro_white" in on else none
    return ChunkDraws(bias_a, bias_g, z_a, z_g), replace(carry, gm_a=gm_a, gm_g=gm_g, rw_a=rw_a, rw_g=rw_g)


def sensor_arguments(model: ImuErrorModel, draws: ChunkDraws, dt_s: float) -> tuple[Any, ...]:
    """The arguments of :func:`sensor_row` between the signals (and row index) and the outputs."""
    sd_a, sd_g = white_noise_sd(model, dt_s)
    return (model.b_a, model.b_g, draws.bias_a, draws.bias_g, *model.sensor_matrices, draws.z_a, draws.z_g,
            sd_a, sd_g, float(dt_s))


def quantiser_lsb(model: ImuErrorModel, dt_s: float) -> tuple[Array, Array]:
    """The quantisers' steps (3,) on dv (m/s) and dtheta (rad); all zero where none acts."""
    p, on = model.params, model.active
    z = np.zeros(3)
    return (p.accel_lsb_mps2 * dt_s if "accel_quant" in on else z), (p.gyro_lsb_rps * dt_s if "gyro_quant" in on else z)


def apply_errors(true: ImuSignals, dt_s: float, model: ImuErrorModel, carry: ErrorCarry) -> tuple[ImuSignals, ErrorCarry]:
    """Simulated signals from the error-free ones for one chunk (N samples of length ``dt_s``)."""
    if model.is_error_free:
        return true, carry  # "none": the emitted signals are the truth, bit for bit
    n = true.f_ibI_bI.shape[0]
    draws, carry = draw_chunk(model, carry, n, dt_s)
    f, w = true.f_ibI_bI, true.omega_ibI_bI
    dv_m, dth_m = np.empty((n, 3)), np.empty((n, 3))
    _sensor_rows(np.ascontiguousarray(f, dtype=float), np.ascontiguousarray(w, dtype=float),
                 *sensor_arguments(model, draws, dt_s), dv_m, dth_m)
    lsb_dv, lsb_dth = quantiser_lsb(model, dt_s)
    dv, sum_dv, lev_dv = _quantise(dv_m, lsb_dv, carry.sum_dv, carry.level_dv)
    dth, sum_dth, lev_dth = _quantise(dth_m, lsb_dth, carry.sum_dth, carry.level_dth)
    meas = ImuSignals(dv / dt_s, dth / dt_s, dv, dth)
    return meas, replace(carry, sum_dv=sum_dv, level_dv=lev_dv, sum_dth=sum_dth, level_dth=lev_dth)


@kernel
def _sensor_rows(f, w, b_a, b_g, bias_a, bias_g, A, G, Gg, range_a, range_g, z_a, z_g, sd_a, sd_g, dt_s,
                 dv, dth):  # pragma: no cover - compiled
    """Eqs (17)–(18) per row, saturated, as increments: dv = clip(b_a + A f + w_a) dt,
    dth = clip(b_g + G omega + G_g f + w_g) dt. The biases are b_a, b_g (3,) or, where they
    have rows, bias_a, bias_g (N, 3); white noise w = sd z from unit normals z (N, 3) (zero
    rows: none)."""
    for k in range(f.shape[0]):
        sensor_row(f, w, k, b_a, b_g, bias_a, bias_g, A, G, Gg, range_a, range_g, z_a, z_g, sd_a, sd_g, dt_s, dv, dth)


@inline_kernel
def sensor_row(f, w, k, b_a, b_g, bias_a, bias_g, A, G, Gg, range_a, range_g, z_a, z_g, sd_a, sd_g, dt_s,
               dv, dth):  # pragma: no cover - compiled
    """Row k of :func:`_sensor_rows` (callable from other kernels)."""
    rows_a, rows_g = bias_a.shape[0] > 0, bias_g.shape[0] > 0
    white_a, white_g = z_a.shape[0] > 0, z_g.shape[0] > 0
    f0, f1, f2 = f[k, 0], f[k, 1], f[k, 2]
    o0, o1, o2 = w[k, 0], w[k, 1], w[k, 2]
    for i in range(3):
        fa = (bias_a[k, i] if rows_a else b_a[i]) + (A[i, 0] * f0 + A[i, 1] * f1 + A[i, 2] * f2)
        wg = ((bias_g[k, i] if rows_g else b_g[i]) + (G[i, 0] * o0 + G[i, 1] * o1 + G[i, 2] * o2)
              + (Gg[i, 0] * f0 + Gg[i, 1] * f1 + Gg[i, 2] * f2))
        if white_a:
            fa += z_a[k, i] * sd_a[i]
        if white_g:
            wg += z_g[k, i] * sd_g[i]
        dv[k, i] = min(max(fa, -range_a[i]), range_a[i]) * dt_s
        dth[k, i] = min(max(wg, -range_g[i]), range_g[i]) * dt_s


def white_noise_sd(model: ImuErrorModel, dt_s: float) -> tuple[Array, Array]:
    """Per-sample SDs of the white noise on f (m/s²) and omega (rad/s) (for covariances)."""
    return model.params.accel_vrw / np.sqrt(dt_s), model.params.gyro_arw / np.sqrt(dt_s)
