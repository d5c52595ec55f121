"""Source -> gimbal chain -> kinematics -> IMU errors -> sinks: the chunk loop and its carries.

The IMU clock on each clean segment is ``t_k = t_a + k / imu_rate_hz`` (t_a = the segment's
first instant); sample k is the interval [t_{k-1}, t_k], labelled by its end. Chunks hold at
most ``chunk_s`` seconds of samples; every stage carries its state across chunks, so the
output does not depend on the chunking.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import __version__
from .core import earth
from .core.gimbal import exact_chain, geo_pose_from_state, paper_chain
from .core.imu_errors import ImuErrorModel, apply_errors, build_model, initial_carry, white_noise_sd
from .core.imu_presets import preset
from .core.kinematics import exact_rates, integrate_lobatto, interior_node_times, paper_kinematics
from .errors import AgisimError, InputError, SinkError, UsageError, did_you_mean
from .plugins import (
    GimbalProfile,
    ImuSink,
    Segment,
    Trajectory,
    TruthSource,
    make_gimbal_profile,
    make_source,
    sink_class,
)
from .records import (
    GimbalAngles,
    GimbalGeometry,
    ImuChunk,
    ImuSignals,
    PlatformState,
    PoseTruth,
    RunInfo,
    concat_chunks,
)

log = logging.getLogger("agisim_replay")
Array = np.ndarray

#: keys every source may receive in ``source_options``
COMMON_SOURCE_OPTIONS = {"truth", "max_gap_s", "strict", "smoothing", "jsbsim_root", "imu_rate_hz", "origin",
                         "imu_range_mps2"}


@dataclass
class RunConfig:
    """Everything a run needs; every field is settable from the CLI or a TOML config."""

    source: str = ""
    outputs: list[str] = field(default_factory=list)
    imu_rate_hz: float = 200.0
    kinematics: str = "exact"
    gimbal: str = "sine"
    imu: str = "paper-table2"
    seed: int = 0
    start_s: float | None = None
    duration_s: float | None = None
    chunk_s: float = 20.0  # measured fastest (10 s: -5 to -9 %, 40 s: slower again, cache misses)
    overwrite: bool = False
    quiet: bool = False
    realtime: bool = False
    speed: float | None = None
    source_options: dict[str, Any] = field(default_factory=dict)
    gimbal_options: dict[str, Any] = field(default_factory=dict)
    geometry: dict[str, Any] = field(default_factory=dict)
    imu_options: dict[str, Any] = field(default_factory=dict)
    sink_options: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: virtual GNSS (paper Fig. 2): {} = off; {"enabled": True, ...GnssConfig fields} = on
    gnss: dict[str, Any] = field(default_factory=dict)

    def validate(self) -> None:
        """Check values; raise UsageError naming the offending field."""
        if not (isinstance(self.imu_rate_hz, int | float) and math.isfinite(self.imu_rate_hz) and self.imu_rate_hz > 0):
            raise UsageError(f"imu_rate_hz must be a positive number, got {self.imu_rate_hz!r}")
        if self.kinematics not in ("exact", "paper"):
            raise UsageError(f"kinematics must be 'exact' or 'paper', got {self.kinematics!r}")
        if not (self.chunk_s > 0):
            raise UsageError(f"chunk_s must be > 0, got {self.chunk_s!r}")
        for name in ("start_s", "duration_s"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v >= 0):
                raise UsageError(f"{name} must be a non-negative number, got {v!r}")
        if self.speed is not None and not (math.isfinite(self.speed) and self.speed > 0):
            raise UsageError(f"speed must be > 0, got {self.speed!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise UsageError(f"seed must be a non-negative integer, got {self.seed!r}")

    def to_dict(self) -> dict[str, Any]:
        """Plain, TOML/JSON-able dict of the effective configuration."""
        return dataclasses.asdict(self)


def make_geometry(opts: dict[str, Any]) -> GimbalGeometry:
    """GimbalGeometry from config ``[geometry]`` (lever arms as 3 numbers, C_bI_gR as 3x3)."""
    allowed = {f.name for f in dataclasses.fields(GimbalGeometry)}
    unknown = sorted(set(opts) - allowed)
    if unknown:
        raise UsageError(f"unknown geometry key(s): {', '.join(unknown)}{did_you_mean(unknown[0], allowed)} "
                         f"(known: {', '.join(sorted(allowed))})")
    try:
        return GimbalGeometry(**{k: np.asarray(v, dtype=float) for k, v in opts.items()})
    except (ValueError, TypeError) as err:
        raise UsageError(f"bad gimbal geometry: {err}") from err


#: ImuChunk.extra columns of the virtual GNSS (name -> width)
GNSS_FIELDS = {"gnss_valid": 1, "gnss_t_valid_s": 1, "gnss_lat_rad": 1, "gnss_lon_rad": 1,
               "gnss_h_m": 1, "gnss_v_n": 3, "gnss_n_sat": 1, "gnss_pos_var_n": 3}


def make_gnss(opts: dict[str, Any], seed: int) -> Any:
    """The virtual GNSS stream of config ``[gnss]`` (None when off)."""
    opts = dict(opts)
    if not opts.pop("enabled", bool(opts)):
        return None
    from .validation.gnss import GnssConfig, GnssStream

    allowed = {f.name for f in dataclasses.fields(GnssConfig)}
    unknown = sorted(set(opts) - allowed)
    if unknown:
        raise UsageError(f"unknown gnss option(s): {', '.join(unknown)} (known: {', '.join(sorted(allowed))})")
    try:
        return GnssStream(GnssConfig(**opts), seed)
    except (ValueError, TypeError) as err:
        raise UsageError(str(err)) from err


def make_error_model(name: str, overrides: dict[str, Any], seed: int) -> ImuErrorModel:
    """The IMU error model of preset ``name`` with ``overrides`` and the seed-drawn parts."""
    from .units import to_si

    return build_model(preset(name).with_overrides({k: to_si(k, v) for k, v in overrides.items()}), seed)


def run_source_options(config: RunConfig, params: Any = None) -> dict[str, Any]:
    """The options a run's source gets: the IMU rate, the accelerometer range of the simulated
    IMU (``params``, default the config's preset with its overrides: log sources name the
    stretches of truth beyond it, the plausibility gate), then ``config.source_options``."""
    if params is None:
        params = preset(config.imu).with_overrides(dict(config.imu_options))
    rng = float(np.min(np.broadcast_to(params.accel_range_mps2, 3)))
    return {"imu_rate_hz": float(config.imu_rate_hz), "imu_range_mps2": rng, **config.source_options}


def make_run_source(config: RunConfig, params: Any = None) -> TruthSource:
    """The truth source of a run: ``config.source`` with :func:`run_source_options`."""
    return make_source(config.source, run_source_options(config, params))


def _geo_to_ecef(p: Any) -> tuple[Array, Array]:
    """(r_e, v_e) (N, 3) of a paper-chain GeoPose (LLA, NED velocity)."""
    return earth.ecef_position_velocity(p.lat_rad, p.lon_rad, p.h_m, p.v_n)


@dataclass
class _PaperCarry:
    chain: Array  # memorised C_b1_e per junction (4, 3, 3)
    imu_C_e: Array
    imu_v_e: Array
    imu_r_e: Array


class Simulation:
    """One run: a source, a gimbal profile, a geometry, an error model; yields ImuChunks."""

    def __init__(self, config: RunConfig, source: TruthSource | None = None) -> None:
        config.validate()
        self.config = config
        self.dt_s = 1.0 / float(config.imu_rate_hz)
        self.geometry = make_geometry(config.geometry)
        self.profile: GimbalProfile = make_gimbal_profile(config.gimbal, dict(config.gimbal_options))
        # --- gimbal-control hook (issue 8, docs/gimbal-control.md): profiles that need the geometry
        # get it through bind(); closed-loop profiles (closed_loop = True) run the exact-mode block
        # themselves (step_block) so their control loop reads the emitted, error-laden gyro.
        if hasattr(self.profile, "bind"):
            self.profile.bind(self.geometry)
        self.closed_loop = bool(getattr(self.profile, "closed_loop", False))
        if self.closed_loop and config.kinematics != "exact":
            raise UsageError(f"gimbal profile {config.gimbal!r} is closed-loop and needs kinematics 'exact'")
        # --- end of the gimbal-control hook
        self.model = make_error_model(config.imu, dict(config.imu_options), config.seed)
        self.source = make_run_source(config, self.model.params) if source is None else source
        self.samples = 0
        self.gnss = make_gnss(config.gnss, config.seed)
        #: facts learnt while the run goes (RunInfo.report): the gimbal's limit counts
        self.report: dict[str, Any] = {}

    def run_info(self, t0_ns: int) -> RunInfo:
        sd_f, sd_w = white_noise_sd(self.model, self.dt_s)
        return RunInfo(
            t0_ns=int(t0_ns), imu_rate_hz=float(self.config.imu_rate_hz), geometry=self.geometry,
            config=self.config.to_dict(), seed=int(self.config.seed), source=self.source.describe(),
            noise_f_sd=sd_f, noise_omega_sd=sd_w, version=__version__,
            extra_fields={**(dict(GNSS_FIELDS) if self.gnss is not None else {}),
                          **getattr(self.profile, "extra_fields", {})},
            report=self.report,
        )

    # ------------------------------------------------------------------ chunk loop
    def chunks(self) -> Iterator[ImuChunk]:
        """Stream the simulated IMU chunk by chunk over every clean segment of the source."""
        cfg = self.config
        dt = self.dt_s
        chunk_n = max(1, int(round(cfg.chunk_s / dt)))
        err_carry = initial_carry(self.model)
        stream_t0: float | None = None
        for seg_index, segment in enumerate(self.source.segments()):
            paper: _PaperCarry | None = None
            exact: tuple[Array, Array] | None = None  # (f, omega) at the last interval end
            t_a: float | None = None
            k_done = 0  # last grid index whose interval has been emitted (0 = none)
            for piece in segment.pieces:
                if t_a is None:
                    t_a = piece.t_start_s
                    if stream_t0 is None:
                        stream_t0 = t_a
                assert t_a is not None and stream_t0 is not None
                tol = 1e-9 * max(1.0, abs(piece.t_end_s))
                k_last = int(math.floor((piece.t_end_s - t_a) / dt + 1e-6))
                k_first = max(k_done + 1, int(math.ceil((piece.t_start_s - t_a) / dt - 1e-6)) + 1)
                # window selection (--start / --duration, relative to the stream start)
                lo = stream_t0 + (cfg.start_s or 0.0)
                k_first = max(k_first, int(math.ceil((lo - t_a) / dt - 1e-6)) + 1)
                stop = False
                if cfg.duration_s is not None:
                    hi = lo + cfg.duration_s
                    k_hi = int(math.floor((hi - t_a) / dt + 1e-6))
                    if k_hi < k_last:
                        k_last, stop = k_hi, True
                if paper is None and cfg.kinematics == "paper" and k_first <= k_last:
                    paper = self._paper_start(piece, t_a + (k_first - 1) * dt, stream_t0)
                if exact is None and cfg.kinematics == "exact" and k_first <= k_last:
                    exact = self._exact_start(piece, t_a + (k_first - 1) * dt, stream_t0)
                for k0 in range(k_first, k_last + 1, chunk_n):
                    ks = np.arange(k0, min(k0 + chunk_n, k_last + 1))
                    t_end = t_a + ks * dt
                    if t_end[-1] > piece.t_end_s + tol:
                        raise InputError("internal: IMU grid outside the source window")
                    extra: dict[str, Array] = {}
                    if self.closed_loop:  # gimbal-control hook: the profile runs the block sample by sample
                        true, imu, plat, ang, meas, err_carry, extra = self.profile.step_block(  # type: ignore[attr-defined]
                            piece, t_end, stream_t0, dt, self.model, err_carry)
                    else:
                        if cfg.kinematics == "exact":
                            assert exact is not None
                            true, imu, plat, ang, exact = self._exact_block(piece, t_end, stream_t0, exact)
                        else:
                            assert paper is not None
                            true, imu, plat, ang, paper = self._paper_block(piece, t_end, stream_t0, paper)
                        meas, err_carry = apply_errors(true, dt, self.model, err_carry)
                    chunk = ImuChunk(
                        t0_ns=segment.t0_ns, t_s=t_end, dt_s=np.full(len(t_end), dt), meas=meas,
                        true=true, imu=imu, platform=plat, gimbal_rad=ang, segment=seg_index, extra=extra,
                    )
                    if hasattr(self.profile, "chunk_extra"):  # gimbal-control hook: commanded angles, errors
                        chunk.extra.update(self.profile.chunk_extra(chunk))
                    if hasattr(self.profile, "report"):  # gimbal-control hook: limit counts so far
                        self.report["gimbal"] = self.profile.report()
                    self._check_finite(chunk)
                    if self.gnss is not None:
                        chunk.extra.update(self.gnss.extra(chunk))
                    self.samples += len(t_end)
                    yield chunk
                k_done = max(k_done, k_last)
                if stop:
                    return

    def _angles(self, t_s: Array, st: PlatformState, piece: Trajectory, stream_t0: float) -> GimbalAngles:
        ang = self.profile.angles(t_s - stream_t0, st, piece)
        if ang.theta_rad.shape != (len(t_s), 3):
            raise InputError(f"gimbal profile returned shape {ang.theta_rad.shape}, expected {(len(t_s), 3)}")
        return ang

    def _exact_rates_at(self, piece: Trajectory, t_s: Array, stream_t0: float) -> tuple[PlatformState, PlatformState, GimbalAngles, Array, Array]:
        st = piece.state(t_s)
        ang = self._angles(t_s, st, piece, stream_t0)
        imu = exact_chain(st, ang, self.geometry)
        f, w = exact_rates(imu)
        return st, imu, ang, f, w

    def _exact_start(self, piece: Trajectory, t0: float, stream_t0: float) -> tuple[Array, Array]:
        *_, f, w = self._exact_rates_at(piece, np.array([t0]), stream_t0)
        return f[-1], w[-1]

    def _exact_block(self, piece: Trajectory, t_end: Array, stream_t0: float, prev: tuple[Array, Array]) -> tuple[ImuSignals, PoseTruth, PoseTruth, Array, tuple[Array, Array]]:
        """Exact mode: f and omega at the interval ends and two interior Lobatto nodes, integrated."""
        n = len(t_end)
        dt = self.dt_s
        t_all = np.concatenate([interior_node_times(t_end, dt).ravel(), t_end])
        st, imu, ang, f, w = self._exact_rates_at(piece, t_all, stream_t0)
        end = slice(2 * n, 3 * n)
        f_end, w_end = f[end], w[end]
        f_start = np.concatenate([prev[0][None], f_end[:-1]])
        w_start = np.concatenate([prev[1][None], w_end[:-1]])
        dv = integrate_lobatto(f_start, f[: 2 * n].reshape(n, 2, 3), f_end, dt)
        dth = integrate_lobatto(w_start, w[: 2 * n].reshape(n, 2, 3), w_end, dt)
        true = ImuSignals(dv / dt, dth / dt, dv, dth)
        truth = (earth.state_pose_truth(imu.take(end)), earth.state_pose_truth(st.take(end)), ang.theta_rad[end])
        return true, *truth, (f_end[-1].copy(), w_end[-1].copy())

    def _paper_chain(self, piece: Trajectory, t: Array, stream_t0: float, chain_carry: Array | None) -> tuple[Any, Any, Array, Array, PlatformState]:
        st = piece.state(t)
        ang = self._angles(t, st, piece, stream_t0)
        plat = geo_pose_from_state(st)
        imu, carry = paper_chain(plat, ang.theta_rad, self.geometry, chain_carry, self.dt_s)
        return imu, plat, carry, ang.theta_rad, st

    def _paper_start(self, piece: Trajectory, t0: float, stream_t0: float) -> _PaperCarry:
        imu, _, carry, _, _ = self._paper_chain(piece, np.array([t0]), stream_t0, None)
        r, v = _geo_to_ecef(imu)
        return _PaperCarry(carry, imu.C_b_e[-1], v[-1], r[-1])

    def _paper_block(self, piece: Trajectory, t_end: Array, stream_t0: float, pc: _PaperCarry) -> tuple[ImuSignals, PoseTruth, PoseTruth, Array, _PaperCarry]:
        dt = self.dt_s
        imu, plat, carry, ang, _ = self._paper_chain(piece, t_end, stream_t0, pc.chain)
        r, v = _geo_to_ecef(imu)
        f, w = paper_kinematics(imu.C_b_e, v, r, (pc.imu_C_e, pc.imu_v_e, pc.imu_r_e), dt)
        true = ImuSignals(f, w, f * dt, w * dt)
        imu_truth = earth.pose_truth(*imu.as_tuple())
        plat_truth = earth.pose_truth(*plat.as_tuple())
        return true, imu_truth, plat_truth, ang, _PaperCarry(carry, imu.C_b_e[-1], v[-1], r[-1])

    @staticmethod
    def _check_finite(chunk: ImuChunk) -> None:
        for name, arr in (("specific force", chunk.true.f_ibI_bI), ("angular rate", chunk.true.omega_ibI_bI),
                          ("IMU position", chunk.imu.h_m)):
            finite = np.isfinite(arr)
            if finite.all():
                continue
            bad = ~finite.reshape(len(chunk), -1).all(axis=1)
            t = chunk.t_s[int(np.flatnonzero(bad)[0])]
            raise InputError(f"{name} is not finite at t = {t:.6f} s (NaN or infinite truth in the source)")


def simulate(source: str | TruthSource, **config_fields: Any) -> ImuChunk:
    """Run the whole pipeline in memory and return every sample concatenated (tests, notebooks)."""
    spec = source if isinstance(source, str) else getattr(source, "spec", "<source>")
    cfg = RunConfig(source=spec, **config_fields)
    sim = Simulation(cfg, None if isinstance(source, str) else source)
    try:
        chunks = list(sim.chunks())
    finally:
        sim.source.close()
    if not chunks:
        raise InputError("the source produced no IMU samples (too short, or outside --start/--duration)")
    return concat_chunks(chunks)


def sink_options_for(cls: type[ImuSink], config: RunConfig) -> dict[str, Any]:
    """The options dict a sink class receives (see ImuSink)."""
    section = getattr(cls, "section", "")
    opts = dict(config.sink_options.get(section, {})) if section else {}
    opts.setdefault("overwrite", config.overwrite)
    opts.setdefault("quiet", config.quiet)
    return opts


def make_sinks(config: RunConfig) -> list[ImuSink]:
    """Construct every output of the run (validates targets and options before any work)."""
    sinks = []
    for target in config.outputs:
        cls = sink_class(target)
        sinks.append(cls(target, sink_options_for(cls, config)))
    return sinks


@dataclass
class RunTally:
    """What went through the outputs: sample count, stream times, segments (for the summary)."""

    samples: int = 0
    t_start_s: float | None = None  # start of the first interval
    t_end_s: float | None = None  # end of the last interval
    segments: int = 0
    rate_hz: float = 0.0
    _last_segment: int = -1

    def add(self, chunk: ImuChunk) -> None:
        if self.t_start_s is None:
            self.t_start_s = float(chunk.t_s[0] - chunk.dt_s[0])
        self.t_end_s = float(chunk.t_s[-1])
        self.samples += len(chunk)
        self.rate_hz = 1.0 / float(chunk.dt_s[-1])
        if chunk.segment != self._last_segment:
            self.segments += 1
            self._last_segment = chunk.segment

    def line(self, target: str, what: str, notes: list[str], detail: str | None) -> str:
        """``TARGET: WHAT, N samples at R Hz, t = a–b s (span); notes; the sink's own detail``."""
        span = "" if self.t_start_s is None or self.t_end_s is None else (
            f", t = {self.t_start_s:.3f}–{self.t_end_s:.3f} s ({self.t_end_s - self.t_start_s:.1f} s)")
        seg = f", {self.segments} clean segments" if self.segments > 1 else ""
        text = f"{target}: {what}, {self.samples:,d} samples at {self.rate_hz:g} Hz{span}{seg}"
        if notes:
            text += "; " + "; ".join(notes)
        return text + (f" [{detail}]" if detail else "")


#: how a summary line names an output, by the sink's config section (else the section itself)
OUTPUT_KINDS = {"csv": "CSV table", "npz": "NumPy arrays", "null": "discarded", "mcap": "MCAP"}


def run_notes(sim: Simulation) -> tuple[list[str], list[str]]:
    """(notable events for the summary lines, warnings to print) of a finished run: what the
    source reports (a log's estimator resets removed, a JSBSim trim that did not hold, an early
    stop) and the gimbal profile's own report (``run_warnings()``: travel or rate limits met)."""
    desc = sim.source.describe()
    notes: list[str] = []
    warnings: list[str] = []
    events = desc.get("nav_events")
    if isinstance(events, list) and events:  # a log's estimator resets, removed from the truth
        kinds = sorted({str(e.get("kind", "?")) for e in events if isinstance(e, dict)})
        notes.append(f"{len(events)} estimator reset{'s' if len(events) > 1 else ''} removed ({', '.join(kinds)})")
    if desc.get("trim"):
        notes.append(f"JSBSim trim {desc['trim']}")
    if desc.get("stop_reason"):
        notes.append(f"stopped: {desc['stop_reason']}")
    report = getattr(sim.profile, "run_warnings", None)
    if callable(report):
        limits = list(report())
        warnings += limits
        if limits:
            notes.append(f"gimbal limits met on {len(limits)} {'axes' if len(limits) > 1 else 'axis'} (see warning)")
    return notes, warnings


def run(config: RunConfig, progress: Any = None, sinks: list[ImuSink] | None = None,
        source: TruthSource | None = None) -> dict[str, Any]:
    """Run source -> core -> every sink. Returns a summary dict (samples, messages from sinks).

    ``source``: the run's truth source when the caller made it (a campaign worker reuses a
    parsed log); default :func:`make_run_source`. It is closed at the end either way.

    Sinks open at the first chunk (when the stream epoch is known). On an error every opened
    sink is closed with "failed"; on KeyboardInterrupt with "interrupted" (outputs finalised),
    and the KeyboardInterrupt propagates. When one sink's write fails (SinkError: a peer that
    closes, a lost link), that sink is closed "failed" and the others "interrupted", so what
    they wrote is kept; the error propagates.
    """
    if not config.outputs and not sinks:
        raise UsageError("no output given (use --out TARGET)")
    sinks = make_sinks(config) if sinks is None else sinks
    sim = Simulation(config, source)
    if progress is not None:
        hint = getattr(sim.source, "duration_hint_s", None)
        total = (hint() if callable(hint) else None) or math.inf
        total = min(total - (config.start_s or 0.0), config.duration_s or math.inf)
        progress.total_s = max(total, 1e-9) if math.isfinite(total) else None
        if hasattr(progress, "start"):
            progress.start()
    opened: list[ImuSink] = []
    messages: list[str] = []
    status = "failed"
    broken: ImuSink | None = None  # a sink whose write failed (peer closed, link lost)
    pacing_stats: Any = None
    stream: Iterator[ImuChunk] | None = None
    tally = RunTally()
    details: dict[int, str | None] = {}
    try:
        stream = sim.chunks()
        if (config.realtime or config.speed is not None) and not all(s.lockstep for s in sinks):
            from .pacing import PacingStats, paced

            # the core computes a chunk ahead in a thread while samples are released on time
            pacing_stats = PacingStats()
            stream = paced(stream, config.speed or 1.0, stats=pacing_stats, prefetch=1)
        last_segment = -1
        for chunk in stream:
            if not opened:
                info = sim.run_info(chunk.t0_ns)
                for s in sinks:
                    s.open(info)
                    opened.append(s)
            if chunk.segment != last_segment:
                if last_segment >= 0:
                    log.info("segment %d starts at t = %.3f s", chunk.segment, chunk.t_s[0])
                last_segment = chunk.segment
            for s in sinks:
                try:
                    s.write(chunk)
                except SinkError:
                    broken = s
                    raise
            tally.add(chunk)
            if progress is not None:
                progress.update(chunk)
        if not opened:
            raise InputError("the source produced no IMU samples (too short, or outside --start/--duration)")
        status = "ok"
    except KeyboardInterrupt:
        status = "interrupted"
        raise
    finally:
        stop = getattr(stream, "close", None)
        if stop is not None:
            stop()  # join the prefetch thread before the source closes
        for s in opened:
            # when one output's peer or link fails, the others keep (finalise) what they wrote
            st = status if broken is None else ("failed" if s is broken else "interrupted")
            try:
                msg = s.close(st)
            except AgisimError as err:
                if status == "ok":
                    status = "failed"
                    raise
                msg = str(err)
            except Exception as err:  # a sink must never hide the original error
                raise SinkError(f"closing {s.target} failed: {err}") from err
            details[id(s)] = msg
            if msg and status != "ok":  # the summary is not returned then: say it now
                log.warning("%s", msg)
        sim.source.close()
    notes, warnings = run_notes(sim)
    for w in warnings:
        log.warning("%s", w)
    for s in opened:  # one line per output: what, how many samples, span, notable events
        what = OUTPUT_KINDS.get(s.section, s.section or type(s).__name__)
        messages.append(tally.line(s.target, what, notes, details.get(id(s))))
    if hasattr(sim.profile, "report_lines"):  # gimbal-control hook: the loop's limit counts
        messages.extend(sim.profile.report_lines())
    if pacing_stats is not None and pacing_stats.releases:
        messages.append(pacing_stats.line())
    # the source's provenance after the run (a live source learns its events as it flies)
    return {"samples": sim.samples, "messages": messages, "status": status, "source": sim.source.describe(),
            "gimbal": sim.report.get("gimbal"), "warnings": warnings}


__all__ = ["RunConfig", "Simulation", "simulate", "run", "make_sinks", "make_geometry", "make_run_source",
           "make_error_model", "COMMON_SOURCE_OPTIONS", "Segment"]
