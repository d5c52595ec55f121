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
from .core.jit import kernel
from .core.kinematics import exact_rates, integrate_lobatto, interior_node_times, paper_kinematics
from .core.sensing import SensingStage
from .core.sensor_presets import sensor_setup
from .core.sensors import SensorStream
from .core.trajectory import HeldTrajectory
from .errors import AgisimError, InputError, SinkError, UsageError, did_you_mean
from .instances import ImuInstance, Plan, plan_run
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
                         "imu_range_mps2", "thrust_axis", "nav_point_m"}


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
    #: IMU instances (``[[imu]]`` tables, see agisim_replay.instances); [] = the default ones
    imus: list[dict[str, Any]] = field(default_factory=list)
    #: what an output that feeds an autopilot (SITL bridge) gets without ``[[imu]]`` tables:
    #: "body" (its own airframe-fixed IMU, the run's preset), "body:PRESET", or "gimbal"
    autopilot_imu: str = "body"
    #: seconds of the first state held before the flight (None: 30 s with a SITL bridge, else 0)
    lead_in_s: float | None = None
    #: magnetometer, barometer, airspeed: {"mag": {"preset": ..., options}, "baro": ..., "airspeed":
    #: ...}; a table enables its sensor on every IMU instance (core.sensors, core.sensor_presets)
    sensors: dict[str, Any] = field(default_factory=dict)
    #: airframe vibration (agisim_replay.sensing_config): "none", "fit", "psd:FILE.csv",
    #: "model:FILE.toml", or an inline model table; on every IMU instance
    vibration: str | dict[str, Any] = "none"
    #: the sensor's front end (core.frontend): "none" (ideal interval averages), "icm-42688-p", "bmi088"
    front_end: str = "none"
    #: how the host reads the front end: "integrate" (PX4 sensor_combined) or "sample"
    front_end_mode: str = "integrate"
    #: options of the front-end preset (e.g. odr_hz, ui_bw_div, ui_order)
    front_end_options: dict[str, Any] = field(default_factory=dict)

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
        if self.lead_in_s is not None and not (
                isinstance(self.lead_in_s, int | float) and math.isfinite(self.lead_in_s) and self.lead_in_s >= 0):
            raise UsageError(f"lead_in_s must be a non-negative number of seconds, got {self.lead_in_s!r}")
        if not isinstance(self.imus, list):
            raise UsageError("imus ([[imu]] tables) must be a list of tables")
        if not isinstance(self.sensors, dict):
            raise UsageError("sensors must be a table ([sensors.mag], [sensors.baro], [sensors.airspeed])")
        if self.front_end_mode not in ("integrate", "sample"):
            raise UsageError(f"front_end_mode must be 'integrate' or 'sample', got {self.front_end_mode!r}")
        if not isinstance(self.front_end_options, dict):
            raise UsageError("front_end_options must be a table")

    def to_dict(self) -> dict[str, Any]:
        """Plain, TOML/JSON-able dict of the effective configuration. Keys added after the first
        release (imus, autopilot_imu, lead_in_s, sensors, vibration, front_end, front_end_mode,
        front_end_options) appear only when set away from their defaults, so the record of a run that does not use them is what it always was."""
        out = dataclasses.asdict(self)
        for key, default in _LATER_DEFAULTS.items():
            if out.get(key) == default:
                out.pop(key, None)
        return out


#: RunConfig fields added later, with the defaults that to_dict() leaves out
_LATER_DEFAULTS: dict[str, Any] = {"imus": [], "autopilot_imu": "body", "lead_in_s": None, "sensors": {},
                                   "vibration": "none", "front_end": "none", "front_end_mode": "integrate",
                                   "front_end_options": {}}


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


def make_error_model(name: str, overrides: dict[str, Any], seed: int, stream: int = 0) -> ImuErrorModel:
    """The IMU error model of preset ``name`` with ``overrides`` and the seed-drawn parts (from
    seed stream ``stream``, see core.imu_errors)."""
    from .units import to_si

    return build_model(preset(name).with_overrides({k: to_si(k, v) for k, v in overrides.items()}), seed, stream)


def run_source_options(config: RunConfig, params: Any = None, rate_hz: float | None = None) -> dict[str, Any]:
    """The options a run's source gets: the IMU grid rate (``rate_hz``; default the highest rate
    of the run's IMU instances), the accelerometer range of the simulated IMUs (``params``: one
    ImuParams or every instance's, the narrowest counts; default each instance's preset with its
    overrides: log sources name the stretches of truth beyond it, the plausibility gate), then
    ``config.source_options``. The defaults are those of ``config``'s instances without outputs."""
    if params is None or rate_hz is None:
        from .units import to_si

        plan = plan_run(config)
        if params is None:
            params = [preset(i.preset).with_overrides({k: to_si(k, v) for k, v in i.options.items()})
                      for i in plan.active]
        if rate_hz is None:
            rate_hz = plan.grid_rate_hz
    ranges = params if isinstance(params, list | tuple) else [params]
    rng = min(float(np.min(np.broadcast_to(p.accel_range_mps2, 3))) for p in ranges)
    return {"imu_rate_hz": float(rate_hz), "imu_range_mps2": rng, **config.source_options}


def make_run_source(config: RunConfig, params: Any = None, rate_hz: float | None = None) -> TruthSource:
    """The truth source of a run: ``config.source`` with :func:`run_source_options`."""
    return make_source(config.source, run_source_options(config, params, rate_hz))


def _geo_to_ecef(p: Any) -> tuple[Array, Array]:
    """(r_e, v_e) (N, 3) of a paper-chain GeoPose (LLA, NED velocity)."""
    return earth.ecef_position_velocity(p.lat_rad, p.lon_rad, p.h_m, p.v_n)


@dataclass
class _PaperCarry:
    chain: Array  # memorised C_b1_e per junction (4, 3, 3)
    imu_C_e: Array
    imu_v_e: Array
    imu_r_e: Array


class _Mount:
    """One kinematic chain of the run: the gimbal chain (the run's profile and geometry) or a body
    mount (zero joint angles through a one-link geometry); its carries across blocks."""

    def __init__(self, key: tuple[Any, ...], geometry: GimbalGeometry, profile: GimbalProfile | None) -> None:
        self.key = key
        self.geometry = geometry
        self.profile = profile  # None: a body mount
        self.exact: tuple[Array, Array] | None = None  # (f, omega) at the last interval end
        self.paper: _PaperCarry | None = None
        self.held: Array | None = None  # joint angles (3,) held during a lead-in

    def angles(self, t_s: Array, st: PlatformState, piece: Trajectory, stream_t0: float) -> GimbalAngles:
        n = len(t_s)
        if self.profile is None:
            return GimbalAngles.zeros(n)
        if self.held is not None:
            z = np.zeros((n, 3))
            return GimbalAngles(np.repeat(self.held[None], n, axis=0), z, z.copy())
        ang = self.profile.angles(t_s - stream_t0, st, piece)
        if ang.theta_rad.shape != (n, 3):
            raise InputError(f"gimbal profile returned shape {ang.theta_rad.shape}, expected {(n, 3)}")
        return ang


class _Imu:
    """One active IMU instance: its mount, error model, rate ratio to the grid and carries."""

    def __init__(self, spec: ImuInstance, mount: _Mount, ratio: int, grid_dt: float, gnss: Any,
                 sensors: Any = None) -> None:
        self.spec = spec
        self.name = spec.name
        self.mount = mount
        self.ratio = ratio
        self.dt_s = ratio * grid_dt
        self.model = make_error_model(spec.preset, dict(spec.options), spec.seed, spec.stream)
        self.err = initial_carry(self.model)
        self.gnss = gnss
        self.sensors: SensorStream | None = None if sensors is None else SensorStream(sensors, spec.seed, spec.stream)
        #: vibration and front end (core.sensing), after kinematics and before the error model
        self.sensing: SensingStage | None = None
        self.acc: Array = np.zeros(7)  # decimation: base samples summed, then dv (3), dtheta (3)
        self.samples = 0

    def restart_groups(self) -> None:
        self.acc = np.zeros(7)


class Simulation:
    """One run: a source, a gimbal profile, a geometry and the run's IMU instances (one unless
    ``[[imu]]`` tables or an autopilot output define more); yields ImuChunks."""

    def __init__(self, config: RunConfig, source: TruthSource | None = None, plan: Plan | None = None) -> None:
        config.validate()
        self.config = config
        self.plan = plan if plan is not None else plan_run(config)
        self.dt_s = 1.0 / float(self.plan.grid_rate_hz)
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
        mounts: dict[tuple[Any, ...], _Mount] = {}
        self.imus: list[_Imu] = []
        for spec in self.plan.active:
            key = spec.mount_key()
            if key not in mounts:
                gimbal = spec.mount == "gimbal"
                mounts[key] = _Mount(key, self.geometry if gimbal else spec.body_geometry(),
                                     self.profile if gimbal else None)
            ratio = int(round(self.plan.grid_rate_hz / spec.rate_hz))
            setup = sensor_setup(config.sensors, self.plan.needs.get(spec.name, []))
            self.imus.append(_Imu(spec, mounts[key], ratio, self.dt_s, make_gnss(config.gnss, config.seed), setup))
        self.mounts = list(mounts.values())
        self.model = self.imus[0].model  # the primary instance's (single-IMU API)
        # the closed loop reads the gyro of the first gimbal IMU, at the grid rate
        self._loop_imu = next((i for i in self.imus if i.mount.profile is not None), None) if self.closed_loop else None
        if self._loop_imu is not None and self._loop_imu.ratio != 1:
            raise UsageError(f"IMU {self._loop_imu.name!r} closes the {config.gimbal} loop and must run at the "
                             f"grid rate {self.plan.grid_rate_hz:g} Hz")
        self.lead_in_n = int(round(float(config.lead_in_s or 0.0) / self.dt_s))
        coarsest = max(i.ratio for i in self.imus)
        self.lead_in_n = -(-self.lead_in_n // coarsest) * coarsest  # whole periods of every IMU
        self.lead_in_s = self.lead_in_n * self.dt_s
        self.lead_in_state = ""  # "rest" or "straight flight" once the lead-in has run
        own_source = source is None
        if source is None:
            source = make_run_source(config, [i.model.params for i in self.imus], self.plan.grid_rate_hz)
        self.source = source
        self.samples = 0
        #: facts learnt while the run goes (RunInfo.report): the gimbal's limit counts
        self.report: dict[str, Any] = {}
        # vibration and the sensor's front end: one model (a fit is made once), a stage per IMU
        # instance in its own seed stream at its own rate
        from .sensing_config import sensing_stages

        try:
            stages = sensing_stages(config, source, [(i.spec.rate_hz, i.spec.seed, i.spec.stream) for i in self.imus])
            for imu, stage in zip(self.imus, stages, strict=True):
                imu.sensing = stage
                if stage is None:
                    continue
                if self.closed_loop:
                    raise UsageError(f"gimbal profile {config.gimbal!r} is closed-loop: vibration and a sensor front "
                                     "end are not modelled inside its control loop (use an open-loop profile)")
                if stage.needs_nodes and config.kinematics != "exact":
                    raise UsageError("the sensor front end needs kinematics 'exact' (it evaluates the truth inside "
                                     "each interval)")
                if stage.needs_nodes and imu.ratio != 1:
                    raise UsageError(f"IMU {imu.name!r}: the sensor front end needs the IMU at the run's grid rate "
                                     f"{self.plan.grid_rate_hz:g} Hz (it is at {imu.spec.rate_hz:g} Hz)")
        except BaseException:
            if own_source:  # a source the caller passed in is the caller's to close
                source.close()
            raise
        self._needs_nodes = any(i.sensing is not None and i.sensing.needs_nodes for i in self.imus)

    def run_info(self, t0_ns: int, name: str | None = None) -> RunInfo:
        """The RunInfo of instance ``name`` (default: the primary) for a stream of epoch ``t0_ns``
        (the epoch the chunks carry: a lead-in moves it back by its length)."""
        imu = self.imus[0] if name is None else next(i for i in self.imus if i.name == name)
        sd_f, sd_w = white_noise_sd(imu.model, imu.dt_s)
        gimbal = imu.mount.profile is not None
        return RunInfo(
            t0_ns=int(t0_ns), imu_rate_hz=float(imu.spec.rate_hz), geometry=self.geometry,
            config=self.config.to_dict(), seed=int(imu.spec.seed), source=self.source.describe(),
            noise_f_sd=sd_f, noise_omega_sd=sd_w, version=__version__,
            extra_fields={**(dict(GNSS_FIELDS) if imu.gnss is not None else {}),
                          **(getattr(self.profile, "extra_fields", {}) if gimbal else {}),
                          **(imu.sensors.setup.extra_fields if imu.sensors is not None else {})},
            imu_name=imu.name, imu=imu.spec.describe(), lead_in_s=self.lead_in_s, report=self.report,
        )

    # ------------------------------------------------------------------ chunk loop
    def chunks(self) -> Iterator[ImuChunk]:
        """Stream the primary IMU instance chunk by chunk over every clean segment of the source."""
        first = self.imus[0].name
        for group in self.chunk_sets():
            for c in group:
                if c.name == first:
                    yield c

    def chunk_sets(self) -> Iterator[list[ImuChunk]]:
        """Stream every active IMU instance: one list of chunks (one per instance that has samples
        in the stretch, in instance order) per stretch of at most ``chunk_s`` of the grid."""
        cfg = self.config
        dt = self.dt_s
        chunk_n = max(1, int(round(cfg.chunk_s / dt)))
        stream_t0: float | None = None
        lead_in_due = self.lead_in_n > 0
        shift = (self.lead_in_s, int(round(self.lead_in_s * 1e9))) if lead_in_due else None
        for seg_index, segment in enumerate(self.source.segments()):
            for m in self.mounts:
                m.exact = m.paper = None
            for imu in self.imus:
                imu.restart_groups()
                if imu.sensing is not None:
                    imu.sensing.restart()
            started = False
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
                if not started and k_first <= k_last:
                    t_start = t_a + (k_first - 1) * dt
                    if lead_in_due:
                        lead_in_due = False
                        yield from self._lead_in(piece, t_start, k_first - 1, stream_t0, seg_index, segment.t0_ns, shift)
                    self._start(piece, t_start, stream_t0)
                    started = True
                for k0 in range(k_first, k_last + 1, chunk_n):
                    ks = np.arange(k0, min(k0 + chunk_n, k_last + 1))
                    t_end = t_a + ks * dt
                    if t_end[-1] > piece.t_end_s + tol:
                        raise InputError("internal: IMU grid outside the source window")
                    yield self._block(piece, t_end, ks, stream_t0, seg_index, segment.t0_ns, shift)
                k_done = max(k_done, k_last)
                if stop:
                    return

    def _start(self, piece: Trajectory, t0: float, stream_t0: float) -> None:
        """Carries of every open chain at the start of the first interval (``t0``)."""
        for m in self.mounts:
            if self.closed_loop and m.profile is not None and m.exact is not None:
                continue  # the loop has run through a lead-in: it continues (step_block carries it)
            if self.config.kinematics == "exact":
                m.exact = self._exact_start(m, piece, t0, stream_t0)
            else:
                m.paper = self._paper_start(m, piece, t0, stream_t0)

    def _lead_in(self, piece: Trajectory, t0: float, k0: int, stream_t0: float, seg: int, t0_ns: int,
                 shift: tuple[float, int] | None) -> Iterator[list[ImuChunk]]:
        """``--lead-in``: the state at ``t0`` (start of the first interval, grid index k0) held for
        lead_in_n samples before it, on the same grid; joint angles held at their t0 values."""
        dt = self.dt_s
        n = self.lead_in_n
        t_begin = t0 - n * dt
        st0 = piece.state(np.array([t0]))
        held = HeldTrajectory(st0, t0, t_begin, t0, piece.gimbal(np.array([t0])))
        self.lead_in_state = "rest" if held.at_rest else "straight flight"
        for m in self.mounts:
            if m.profile is not None and not self.closed_loop:
                m.held = m.angles(np.array([t0]), st0, piece, stream_t0).theta_rad[0].copy()
        self._start(held, t_begin, stream_t0)
        chunk_n = max(1, int(round(self.config.chunk_s / dt)))
        ks_all = np.arange(k0 - n + 1, k0 + 1)
        for j in range(0, n, chunk_n):
            ks = ks_all[j:j + chunk_n]
            t_end = t0 + (ks - k0) * dt
            yield self._block(held, t_end, ks, stream_t0, seg, t0_ns, shift)
        for m in self.mounts:
            m.held = None

    def _block(self, piece: Trajectory, t_end: Array, ks: Array, stream_t0: float, seg: int, t0_ns: int,
               shift: tuple[float, int] | None) -> list[ImuChunk]:
        """Every instance's chunk for the grid intervals ending at ``t_end`` (grid indices ``ks``)."""
        results = self._mount_blocks(piece, t_end, stream_t0)
        # a lead-in of S s puts the flight S later on the stream clock (t_s + S); with an epoch (a
        # log's UTC) the epoch moves S back, so the flight keeps its absolute times (a stream
        # without one, epoch 0, starts at the lead-in instead: times may not be negative)
        t_out, epoch = (t_end, t0_ns) if shift is None else (
            t_end + shift[0], t0_ns - shift[1] if t0_ns >= shift[1] else t0_ns)
        out: list[ImuChunk] = []
        for imu in self.imus:
            true, imu_truth, plat, ang, extra, closed, nodes = results[id(imu.mount)]
            if imu.ratio == 1:
                rows: Any = slice(None)
                if closed is not None and imu is self._loop_imu:
                    meas, imu.err = closed
                else:
                    sensed = true if imu.sensing is None else imu.sensing.apply(t_end, true, nodes, plat)
                    meas, imu.err = apply_errors(sensed, imu.dt_s, imu.model, imu.err)
                t_s = t_out
            else:
                rows, true = self._decimate(imu, ks, true)
                if len(rows) == 0:
                    continue
                imu_truth, plat, ang = _take_pose(imu_truth, rows), _take_pose(plat, rows), ang[rows]
                sensed = true if imu.sensing is None else imu.sensing.apply(t_end[rows], true, None, plat)
                meas, imu.err = apply_errors(sensed, imu.dt_s, imu.model, imu.err)
                t_s = t_out[rows]
                extra = {k: v[rows] for k, v in extra.items()}
            chunk = ImuChunk(
                t0_ns=epoch, t_s=t_s, dt_s=np.full(len(t_s), imu.dt_s), meas=meas, true=true,
                imu=imu_truth, platform=plat, gimbal_rad=ang, segment=seg, extra=dict(extra), name=imu.name,
            )
            if imu.mount.profile is not None and hasattr(self.profile, "chunk_extra"):
                chunk.extra.update(self.profile.chunk_extra(chunk))  # gimbal-control hook: commanded angles, errors
            self._check_finite(chunk)
            if imu.gnss is not None:
                chunk.extra.update(imu.gnss.extra(chunk))
            if imu.sensors is not None:
                chunk.extra.update(imu.sensors.extra(chunk))
            imu.samples += len(t_s)
            out.append(chunk)
        if hasattr(self.profile, "report"):  # gimbal-control hook: limit counts so far
            self.report["gimbal"] = self.profile.report()
        self.samples = self.imus[0].samples
        return out

    def _mount_blocks(self, piece: Trajectory, t_end: Array, stream_t0: float) -> dict[int, tuple[Any, ...]]:
        """(true, IMU truth, platform truth, angles, extra, closed-loop (meas, carry) or None, the truth
        at the Lobatto nodes ((start, interior, end) of f and of omega, with a front end) or None) per
        chain."""
        dt = self.dt_s
        res: dict[int, tuple[Any, ...]] = {}
        open_mounts = []
        for m in self.mounts:
            if self.closed_loop and m.profile is not None and m.held is None:
                loop = self._loop_imu
                assert loop is not None
                true, imu, plat, ang, meas, loop_err, extra = self.profile.step_block(  # type: ignore[attr-defined]
                    piece, t_end, stream_t0, dt, loop.model, loop.err)
                res[id(m)] = (true, imu, plat, ang, extra, (meas, loop_err), None)
            else:
                open_mounts.append(m)
        if not open_mounts:
            return res
        if self.config.kinematics == "exact":
            n = len(t_end)
            t_all = np.concatenate([interior_node_times(t_end, dt).ravel(), t_end])
            st = piece.state(t_all)
            end = slice(2 * n, 3 * n)
            plat_truth: PoseTruth | None = None
            for m in open_mounts:
                assert m.exact is not None
                ang = m.angles(t_all, st, piece, stream_t0)
                imu = exact_chain(st, ang, m.geometry)
                f, w = exact_rates(imu)
                f_end, w_end = f[end], w[end]
                f_start = np.concatenate([m.exact[0][None], f_end[:-1]])
                w_start = np.concatenate([m.exact[1][None], w_end[:-1]])
                dv = integrate_lobatto(f_start, f[: 2 * n].reshape(n, 2, 3), f_end, dt)
                dth = integrate_lobatto(w_start, w[: 2 * n].reshape(n, 2, 3), w_end, dt)
                m.exact = (f_end[-1].copy(), w_end[-1].copy())
                if plat_truth is None:
                    plat_truth = earth.state_pose_truth(st.take(end))
                nodes = ((f_start, f[: 2 * n], f_end), (w_start, w[: 2 * n], w_end)) if self._needs_nodes else None
                res[id(m)] = (ImuSignals(dv / dt, dth / dt, dv, dth), earth.state_pose_truth(imu.take(end)),
                              plat_truth, ang.theta_rad[end], {}, None, nodes)
        else:
            st = piece.state(t_end)
            plat = geo_pose_from_state(st)
            plat_truth = earth.pose_truth(*plat.as_tuple())
            for m in open_mounts:
                pc = m.paper
                assert pc is not None
                ang = m.angles(t_end, st, piece, stream_t0).theta_rad
                imu_geo, carry = paper_chain(plat, ang, m.geometry, pc.chain, dt)
                r, v = _geo_to_ecef(imu_geo)
                f, w = paper_kinematics(imu_geo.C_b_e, v, r, (pc.imu_C_e, pc.imu_v_e, pc.imu_r_e), dt)
                m.paper = _PaperCarry(carry, imu_geo.C_b_e[-1], v[-1], r[-1])
                res[id(m)] = (ImuSignals(f, w, f * dt, w * dt), earth.pose_truth(*imu_geo.as_tuple()), plat_truth,
                              ang, {}, None, None)
        return res

    def _decimate(self, imu: _Imu, ks: Array, true: ImuSignals) -> tuple[Array, ImuSignals]:
        """Rows of the grid block that end an interval of ``imu`` (grid index a multiple of its
        ratio) and its increments there: the sums of the grid increments over its interval,
        summed in sample order across blocks (so chunking does not change a bit). An interval
        that began before the start of the stream's window is dropped."""
        inc = np.ascontiguousarray(np.concatenate([true.dv_ibI_bI, true.dtheta_ibI_bI], axis=1), dtype=float)
        ends = np.ascontiguousarray(ks % imu.ratio == 0)
        sums = np.empty((int(ends.sum()), 7))
        _group_sums(inc, ends, imu.acc, sums)
        valid = sums[:, 0] == imu.ratio
        rows = np.flatnonzero(ends)[valid]
        dv, dth = sums[valid, 1:4], sums[valid, 4:7]
        return rows, ImuSignals(dv / imu.dt_s, dth / imu.dt_s, dv, dth)

    def _exact_start(self, m: _Mount, piece: Trajectory, t0: float, stream_t0: float) -> tuple[Array, Array]:
        t = np.array([t0])
        st = piece.state(t)
        f, w = exact_rates(exact_chain(st, m.angles(t, st, piece, stream_t0), m.geometry))
        return f[-1], w[-1]

    def _paper_start(self, m: _Mount, piece: Trajectory, t0: float, stream_t0: float) -> _PaperCarry:
        t = np.array([t0])
        st = piece.state(t)
        imu, carry = paper_chain(geo_pose_from_state(st), m.angles(t, st, piece, stream_t0).theta_rad,
                                 m.geometry, None, self.dt_s)
        r, v = _geo_to_ecef(imu)
        return _PaperCarry(carry, imu.C_b_e[-1], v[-1], r[-1])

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


def _take_pose(p: PoseTruth, rows: Array) -> PoseTruth:
    return PoseTruth(p.lat_rad[rows], p.lon_rad[rows], p.h_m[rows], p.v_n[rows], p.C_b_n[rows], p.rpy_rad[rows])


@kernel
def _group_sums(inc, ends, acc, out):  # pragma: no cover - compiled
    """Sequential sums of the rows of ``inc`` (N, 6) over groups closed at the rows where ``ends``
    is True; ``acc`` (7,) = [count, sums] carries the open group in and out; out (n_ends, 7)."""
    j = 0
    for k in range(inc.shape[0]):
        acc[0] += 1.0
        for c in range(6):
            acc[c + 1] += inc[k, c]
        if ends[k]:
            for c in range(7):
                out[j, c] = acc[c]
                acc[c] = 0.0
            j += 1


def simulate(source: str | TruthSource, *, keep_open: bool = False, **config_fields: Any) -> ImuChunk:
    """Run the whole pipeline in memory and return every sample concatenated (tests, notebooks);
    ``keep_open``: leave a source object open for the caller (who simulates it again)."""
    spec = source if isinstance(source, str) else getattr(source, "spec", "<source>")
    cfg = RunConfig(source=spec, **config_fields)
    sim = Simulation(cfg, None if isinstance(source, str) else source)
    try:
        chunks = list(sim.chunks())
    finally:
        if isinstance(source, str) or not keep_open:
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


def run_outputs(config: RunConfig) -> list[str]:
    """Every output target of the run: ``outputs`` and, after them, the ones only ``[[imu]]``
    tables name (in order, each once)."""
    out = list(config.outputs)
    for table in config.imus or []:
        listed = table.get("outputs", []) if isinstance(table, dict) else []
        for target in [listed] if isinstance(listed, str) else list(listed or []):
            if isinstance(target, str) and target not in out:
                out.append(target)
    return out


def make_sinks(config: RunConfig) -> list[ImuSink]:
    """Construct every output of the run (validates targets and options before any work)."""
    sinks = []
    for target in run_outputs(config):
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
    thrust = desc.get("thrust_axis_hz")
    if isinstance(thrust, list) and thrust:  # a multirotor's log: where the thrust axis took over
        notes.append("multirotor: acceleration from the thrust axis above "
                     + ", ".join(f"{float(f):.2f}" for f in thrust) + " Hz")
    report = getattr(sim.profile, "run_warnings", None)
    if callable(report):
        limits = list(report())
        warnings += limits
        if limits:
            notes.append(f"gimbal limits met on {len(limits)} {'axes' if len(limits) > 1 else 'axis'} (see warning)")
    return notes, warnings


def effective_config(config: RunConfig, sinks: list[ImuSink]) -> RunConfig:
    """``config`` with what the outputs decide when the run leaves it open: the lead-in
    (``lead_in_s`` None -> the longest an output asks for: 30 s with a SITL bridge, else 0)."""
    if config.lead_in_s is not None:
        return config
    asked = max((float(getattr(s, "lead_in_s", 0.0) or 0.0) for s in sinks), default=0.0)
    return dataclasses.replace(config, lead_in_s=asked) if asked > 0 else config


def _group_end(group: list[ImuChunk]) -> float:
    return float(max(c.t_s[-1] for c in group))


def _window(group: list[ImuChunk], after_s: float | None, upto_s: float | None) -> list[ImuChunk]:
    """The samples of ``group`` with stream time in (after_s, upto_s] (None: unbounded below; an
    upper bound of None: none at all)."""
    if upto_s is None:
        return []
    out = []
    for c in group:
        tol = 1e-9 * max(1.0, abs(upto_s))
        i = 0 if after_s is None else int(np.searchsorted(c.t_s, after_s + tol, side="right"))
        j = int(np.searchsorted(c.t_s, upto_s + tol, side="right"))
        if j > i:
            out.append(c if (i == 0 and j == len(c)) else c.take(slice(i, j)))
    return out


def _seconds(group: list[ImuChunk], span_s: float = 1.0) -> Iterator[list[ImuChunk]]:
    """``group`` cut at each whole ``span_s`` of the stream clock (one piece when it is in one)."""
    t_all = np.unique(np.concatenate([c.t_s for c in group]))
    slot = np.floor(t_all / span_s)
    cuts = t_all[np.nonzero(slot[1:] != slot[:-1])[0]].tolist()
    if not cuts:
        yield group
        return
    lo: float | None = None
    for hi in [*cuts, float(t_all[-1])]:
        yield _window(group, lo, hi)
        lo = hi


def _release_pieces(group: list[ImuChunk], sched: Any) -> Iterator[list[ImuChunk]]:
    """--realtime: the group sample by sample of the grid, each piece when its time is due."""
    t_all = np.unique(np.concatenate([c.t_s for c in group]))
    deadlines = sched.deadlines(t_all, min(float(c.dt_s[0]) for c in group))
    ends = [np.searchsorted(c.t_s, t_all, side="right") for c in group]
    starts = [np.concatenate(([0], e[:-1])) for e in ends]
    for k in range(len(t_all)):
        piece = [c.take(slice(int(s[k]), int(e[k]))) for c, s, e in zip(group, starts, ends, strict=True) if e[k] > s[k]]
        sched.wait(float(deadlines[k]), 1)
        yield piece
        sched.consumed()


class _SampleClock:
    """The pacer a lockstep sink calls before each sample it sends (``ImuSink.set_pacer``): waits
    for the sample's deadline in the run's Schedule; the first release's set-up (the peer
    connecting) is taken out of the schedule when the second sample is asked for."""

    def __init__(self, sched: Any) -> None:
        self.sched = sched
        self.t: Array = np.zeros(0)
        self.due: Array = np.zeros(0)
        self.calls = 0

    def group(self, group: list[ImuChunk]) -> None:
        self.t = np.unique(np.concatenate([c.t_s for c in group]))
        self.due = self.sched.deadlines(self.t, min(float(c.dt_s[0]) for c in group))

    def __call__(self, t_s: float) -> None:
        if self.calls == 1:
            self.sched.consumed()
        self.calls += 1
        k = min(int(np.searchsorted(self.t, t_s - 1e-9 * max(1.0, abs(t_s)))), len(self.t) - 1)
        self.sched.wait(float(self.due[k]), 1)


def run(config: RunConfig, progress: Any = None, sinks: list[ImuSink] | None = None,
        source: TruthSource | None = None) -> dict[str, Any]:
    """Run source -> core -> every sink. Returns a summary dict (samples, messages from sinks).

    ``source``: the run's truth source when the caller made it (a campaign worker reuses a
    parsed log); default :func:`make_run_source`. It is closed at the end either way.

    Each output carries the IMU instances the run's plan gives it (agisim_replay.instances).
    Sinks open at the first chunk (when the stream epoch is known). Each piece of the stream goes
    to the live outputs first (lockstep peers, then links: ``ImuSink.live``), then to the files;
    with ``--realtime``/``--speed`` the pieces are single samples released at wall-clock deadlines
    (lockstep peers included: never faster than asked; a slower peer sets the pace), with a
    lockstep peer pacing itself they are a second of the stream each, else whole chunks.

    What an error keeps: when a live output fails (its peer stopped, stalled or closed, a link
    was lost) after samples were sent, every other output is finalised ("interrupted") with
    exactly the samples sent (to the lockstep peers up to their last sample sent; else the
    stretches delivered before the failure) and nothing else, the failing one is closed
    "failed", and the error is raised with one line naming what was kept. Any other error, or a
    peer that failed before anything was sent (SITL never connected), leaves no output behind
    (every output closed "failed"). Ctrl-C finalises every output the same way and propagates.
    """
    if not run_outputs(config) and not sinks:
        raise UsageError("no output given (use --out TARGET)")
    sinks = make_sinks(config) if sinks is None else sinks
    config = effective_config(config, sinks)
    plan = plan_run(config, sinks)
    sim = Simulation(config, source, plan=plan)
    if progress is not None:
        hint = getattr(sim.source, "duration_hint_s", None)
        total = (hint() if callable(hint) else None) or math.inf
        total = min(total - (config.start_s or 0.0), config.duration_s or math.inf)
        progress.total_s = max(total, 1e-9) if math.isfinite(total) else None
        if hasattr(progress, "start"):
            progress.start()
    carried = {id(s): plan.carried.get(s.target, [sim.imus[0].name]) for s in sinks}
    lockstep = [s for s in sinks if getattr(s, "live", True) and s.lockstep]
    live = lockstep + [s for s in sinks if getattr(s, "live", True) and not s.lockstep]
    files = [s for s in sinks if not getattr(s, "live", True)]
    has: dict[int, float | None] = {id(s): None for s in sinks}  # stream time each output holds up to
    tallies = {id(s): RunTally() for s in sinks}  # what each output received, for its summary line
    details: dict[int, str | None] = {}
    opened: list[ImuSink] = []
    messages: list[str] = []
    status = "failed"
    failure: tuple[BaseException, ImuSink, float | None] | None = None
    sched: Any = None
    clock: _SampleClock | None = None
    pacing_stats: Any = None
    stream: Iterator[list[ImuChunk]] | None = None
    group: list[ImuChunk] = []

    def deliver(s: ImuSink, chunks: list[ImuChunk]) -> None:
        names = carried[id(s)]
        mine = [c for c in chunks if c.name in names]
        if mine:
            if s.multi_imu and len(names) > 1:
                s.write_set(mine)
            else:
                s.write(mine[0])
            tallies[id(s)].add(mine[0])
        if chunks:
            has[id(s)] = _group_end(chunks)

    def sent_upto(s: ImuSink, before: int, prior: float | None) -> float | None:
        """Stream time of the last sample lockstep output ``s`` has been sent."""
        n = s.samples_sent() - before
        mine = next((c for c in group if c.name in carried[id(s)]), None)
        if mine is not None and n > 0:
            return float(mine.t_s[min(n, len(mine)) - 1])
        return prior

    try:
        stream = sim.chunk_sets()
        if config.realtime or config.speed is not None:
            from .pacing import PacingStats, Schedule, prefetched

            # the core computes a chunk ahead in a thread while samples are released on time
            pacing_stats = PacingStats()
            sched = Schedule(config.speed or 1.0, stats=pacing_stats)
            stream = prefetched(stream, 1)
            if live and all(getattr(s, "paces_itself", False) for s in live):
                # lockstep bridges alone: they wait for each sample's deadline themselves and are
                # given a second of the stream at a time (no per-sample split or encoding)
                clock = _SampleClock(sched)
                for s in live:
                    s.set_pacer(clock)
        last_segment = -1
        for group in stream:
            if not group:
                continue
            if not opened:
                for s in sinks:
                    names = carried[id(s)]
                    info = sim.run_info(group[0].t0_ns, names[0])
                    if len(names) > 1:
                        info.imus = [sim.run_info(group[0].t0_ns, n) for n in names]
                    s.open(info)
                    opened.append(s)
                if sim.lead_in_n and not config.quiet:
                    log.info("lead-in: %.1f s at %s before the flight", sim.lead_in_s, sim.lead_in_state)
            primary = group[0]
            if primary.segment != last_segment:
                if last_segment >= 0:
                    log.info("segment %d starts at t = %.3f s", primary.segment, primary.t_s[0])
                last_segment = primary.segment
            before = {id(s): (s.samples_sent(), has[id(s)]) for s in lockstep}
            if clock is not None:
                clock.group(group)
            # paced: sample by sample; lockstep peers pacing themselves (lockstep, or --realtime with
            # only self-pacing bridges): a second of the stream at a time, so that the files (MCAP:
            # chunks of 1 s in live runs) keep up with the peers
            pieces = (_release_pieces(group, sched) if sched is not None and clock is None
                      else _seconds(group) if lockstep else [group])
            for piece in pieces:
                for s in live:
                    try:
                        deliver(s, piece)
                    except (SinkError, KeyboardInterrupt) as err:
                        keep = sent_upto(s, *before[id(s)]) if s in lockstep else has[id(s)]
                        for o in lockstep:  # what the other peers were sent is kept too
                            if o is not s:
                                t_o = sent_upto(o, *before[id(o)])
                                keep = t_o if keep is None or (t_o is not None and t_o > keep) else keep
                        failure = (err, s, keep)
                        raise
                for s in files:
                    deliver(s, piece)
            if progress is not None:
                progress.update(primary)
        if not opened:
            raise InputError("the source produced no IMU samples (too short, or outside --start/--duration)")
        status = "ok"
    except KeyboardInterrupt:
        status = "interrupted"
        if failure is None:
            raise
    except SinkError:
        if failure is None:
            raise
    finally:
        stop = getattr(stream, "close", None)
        if stop is not None:
            stop()  # join the prefetch thread before the source closes
        keep_t = failure[2] if failure is not None else None
        if failure is not None and keep_t is not None:
            for s in opened:  # the others receive what the peers were sent and they have not
                held = has[id(s)]
                if s is not failure[1] and (held is None or held < keep_t):
                    try:
                        deliver(s, _window(group, has[id(s)], keep_t))
                    except AgisimError:
                        pass
        kept: list[str] = []
        for s in opened:
            if failure is not None:
                st = "interrupted" if keep_t is not None and s is not failure[1] else "failed"
            else:
                st = status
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
            if msg and status != "ok" and failure is None:  # the summary is not returned then: say it now
                log.warning("%s", msg)
            if st == "interrupted":
                kept.append(s.target)
        sim.source.close()
    if failure is not None:
        error = failure[0]
        what = (f"{', '.join(kept)} hold{'s' if len(kept) == 1 else ''} every sample sent, up to t = {keep_t:.3f} s"
                if kept and keep_t is not None else "no output was written")
        if isinstance(error, KeyboardInterrupt):
            error.agisim_kept = what  # type: ignore[attr-defined]
            raise error
        raise type(error)(f"{error}; {what}") from error
    notes, warnings = run_notes(sim)
    for w in warnings:
        log.warning("%s", w)
    for s in opened:  # one line per output: what, how many samples, span, notable events
        what = OUTPUT_KINDS.get(s.section, s.section or type(s).__name__)
        messages.append(tallies[id(s)].line(s.target, what, notes, details.get(id(s))))
    if hasattr(sim.profile, "report_lines"):  # gimbal-control hook: the loop's limit counts
        messages.extend(sim.profile.report_lines())
    if pacing_stats is not None and pacing_stats.releases:
        messages.append(pacing_stats.line())
    # the source's provenance after the run (a live source learns its events as it flies)
    return {"samples": sim.samples, "messages": messages, "status": status, "source": sim.source.describe(),
            "lead_in_s": sim.lead_in_s, "pacing": pacing_stats.summary() if pacing_stats is not None else None,
            "gimbal": sim.report.get("gimbal"), "warnings": warnings}


__all__ = ["RunConfig", "Simulation", "simulate", "run", "make_sinks", "make_geometry", "make_run_source",
           "run_outputs", "make_error_model", "effective_config", "COMMON_SOURCE_OPTIONS", "Segment"]
