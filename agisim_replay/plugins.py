"""Plug-in roles (ABCs) and registries keyed by URI scheme or file suffix.

Adapters are imported only when used. Third parties extend the registries through the
entry-point groups ``agisim_replay.sources``, ``agisim_replay.gimbals`` and
``agisim_replay.sinks`` (entry-point name = scheme such as ``myfdm:`` or suffix such as ``.xyz``).
"""

from __future__ import annotations

import importlib
import os
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any

from .errors import PluginError, UsageError, did_you_mean
from .records import GimbalAngles, ImuChunk, PlatformState, RunInfo


class Trajectory(ABC):
    """A continuous-time platform trajectory, valid on ``[t_start_s, t_end_s]``.

    ``state(t_s)`` returns the platform body frame b_c state (ECEF) at any instants in that
    window; ``gimbal(t_s)`` returns the gimbal angles the source carries, or None.
    """

    t_start_s: float
    t_end_s: float

    @abstractmethod
    def state(self, t_s: Any) -> PlatformState:
        """Platform state at ``t_s`` (N,) s, all inside the validity window."""

    def gimbal(self, t_s: Any) -> GimbalAngles | None:
        """Gimbal angles the source carries at ``t_s``, or None when it carries none."""
        return None


@dataclass
class Segment:
    """A clean, gap-free stretch of a source.

    ``pieces`` yields consecutive trajectories whose windows join end to start (a file source
    gives one piece; a live simulator gives one per chunk it has stepped). ``t0_ns`` is the
    epoch that every ``t_s`` of the run is relative to (same for all segments of a source).
    """

    t0_ns: int
    pieces: Iterator[Trajectory]
    label: str = ""


class TruthSource(ABC):
    """A platform truth source. Constructed from the spec string and an options dict.

    Common options every source accepts (ignore what does not apply): ``truth`` ("nav" or
    "sim"), ``max_gap_s`` (float, default 1.0), ``strict`` (bool), ``smoothing`` (float or
    None), ``jsbsim_root`` (str or None), ``imu_rate_hz`` (float), plus source-specific ones
    from the spec's query string (``synthetic:turn?speed=60``).
    """

    def __init__(self, spec: str, options: dict[str, Any]) -> None:
        self.spec = spec
        self.options = options

    @abstractmethod
    def segments(self) -> Iterator[Segment]:
        """Yield the clean segments of the source in time order."""

    def describe(self) -> dict[str, Any]:
        """Provenance for metadata: at least ``name``; files add ``sha256``."""
        return {"name": self.spec}

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release files, sockets or simulators."""


class GimbalProfile(ABC):
    """Where the gimbal joint angles come from (pan, tilt, roll)."""

    @abstractmethod
    def angles(
        self, t_rel_s: Any, platform: PlatformState, trajectory: Trajectory
    ) -> GimbalAngles:
        """Angles at ``t_rel_s`` (s from the start of the stream) for the given platform state."""


class ImuSink(ABC):
    """Receives simulated signals and truth. ``open`` once, ``write`` per chunk, ``close`` once.

    ``close(status)`` with status "ok", "interrupted" (Ctrl-C: finalise what was written) or
    "failed" (error: leave nothing half-written). It may return a one-line message for the user.
    """

    #: True for sinks whose peer steps with each sample (SITL lockstep): ``--realtime`` paces
    #: them sample by sample, and on an error the other outputs keep what they sent (see run()).
    lockstep: bool = False
    #: Name of this sink's table in the config (``[sink_options.<section>]``), e.g. "mcap".
    section: str = ""
    #: The IMU mount this output takes when no ``[[imu]]`` instance names it: "gimbal" (the
    #: payload IMU of the chain) or "body" (an autopilot's own IMU: the SITL bridges).
    imu_mount: str = "gimbal"
    #: True for outputs that hold several IMU instances at once (each under its own name):
    #: they receive ``write_set`` instead of ``write``.
    multi_imu: bool = False
    #: False for outputs that only store (files): they receive each piece of the stream after
    #: the live ones (links, peers) have been sent it (so an error keeps in them what was sent).
    live: bool = True
    #: Seconds of held first state this output asks for when the run does not set ``--lead-in``
    #: (an autopilot's estimator aligns and its sensors calibrate while the vehicle is still).
    lead_in_s: float = 0.0

    def sensor_needs(self) -> dict[str, dict[str, Any]]:
        """The sensor models (``mag``, ``baro``, ``airspeed``) this output reads from the chunks'
        ``extra`` columns, with the options it sets on them; {} for none."""
        return {}

    def write_set(self, chunks: list[ImuChunk]) -> None:
        """Consume one stretch of time of several IMU instances (``multi_imu`` outputs): one
        chunk per instance, in the run's instance order, each named by ``ImuChunk.name``."""
        for chunk in chunks:
            self.write(chunk)

    #: True for lockstep sinks that take a pacer (``set_pacer``) and wait, before each sample
    #: they send, for its wall-clock deadline: a paced run then gives them whole chunks.
    paces_itself: bool = False

    def set_pacer(self, pacer: Any) -> None:  # noqa: B027 - optional hook
        """``pacer(t_s)`` blocks until the wall-clock deadline of stream time ``t_s`` (None: no
        pacing). Called by the pipeline before writing, for sinks with ``paces_itself``."""

    def samples_sent(self) -> int:
        """Lockstep sinks: how many samples the peer has been sent in total (the pipeline
        keeps the other outputs to exactly those when this sink fails)."""
        return 0

    def __init__(self, target: str, options: dict[str, Any]) -> None:
        # options: the config table [sink_options.<section>] plus "overwrite" and "quiet";
        # query parameters of the target URL are the sink's own to parse. Unknown keys are a
        # UsageError raised by the sink.
        self.target = target
        self.options = options

    @abstractmethod
    def open(self, info: RunInfo) -> None:
        """Prepare the output (create ``*.partial`` files, bind sockets)."""

    @abstractmethod
    def write(self, chunk: ImuChunk) -> None:
        """Consume one chunk."""

    @abstractmethod
    def close(self, status: str) -> str | None:
        """Finalise; see the class docstring."""


# ---------------------------------------------------------------- registries
# key -> ("module:Class", extra needed, one-line description)
SOURCES: dict[str, tuple[str, str, str]] = {
    "synthetic:": ("agisim_replay.adapters.sources.synthetic:SyntheticSource", "",
                   "built-in analytic motions: static, straight, turn (?lat=&lon=&h=&speed=...)"),
    "motion:": ("agisim_replay.adapters.sources.motion:MotionSource", "",
                "scripted flight: motion:FILE.toml (or .csv) of an initial state and command segments"),
    ".csv": ("agisim_replay.adapters.sources.csv_truth:CsvTruthSource", "",
             "CSV platform truth (t_s, lat_rad, lon_rad, h_m, vn/ve/vd_mps, roll/pitch/yaw_rad)"),
    ".tlog": ("agisim_replay.adapters.sources.tlog:TlogSource", "pymavlink",
              "MAVLink telemetry log (GLOBAL_POSITION_INT + ATTITUDE[_QUATERNION])"),
    ".bin": ("agisim_replay.adapters.sources.dataflash:DataflashSource", "pymavlink",
             "ArduPilot DataFlash log (POS/ATT, XKF1/NKF1, SIM/SIM2)"),
    ".ulg": ("agisim_replay.adapters.sources.ulog:UlogSource", "pyulog",
             "PX4 ULog (vehicle_global/local_position, vehicle_attitude)"),
    "jsbsim:": ("agisim_replay.adapters.sources.jsbsim_live:JsbsimSource", "jsbsim",
                "live JSBSim flight (jsbsim:c310, jsbsim:c310-paper, jsbsim:path/script.xml)"),
}

SINKS: dict[str, tuple[str, str, str]] = {
    ".csv": ("agisim_replay.adapters.sinks.csv_out:CsvSink", "", "CSV, one row per IMU sample"),
    ".npz": ("agisim_replay.adapters.sinks.npz_out:NpzSink", "", "NumPy .npz of every column"),
    "null:": ("agisim_replay.adapters.sinks.null:NullSink", "", "discard (benchmarks)"),
    "foxglove+ws:": ("agisim_replay.adapters.sinks.foxglove_ws:FoxgloveWsSink", "foxglove-sdk",
                     "live view in the Foxglove app (WebSocket server, 127.0.0.1:8765 by default)"),
    ".mcap": ("agisim_replay.adapters.sinks.mcap_out:McapSink", "mcap",
              "MCAP for ROS 2 / Foxglove (?profile=ros2|foxglove)"),
    ".tlog": ("agisim_replay.adapters.sinks.mavlink_out:MavlinkSink", "pymavlink",
              "MAVLink telemetry log of RAW_IMU/SCALED_IMU*/HIGHRES_IMU/HIL_SENSOR"),
    "mavlink+udpout:": ("agisim_replay.adapters.sinks.mavlink_out:MavlinkSink", "pymavlink",
                        "MAVLink over UDP to HOST:PORT"),
    "mavlink+udpin:": ("agisim_replay.adapters.sinks.mavlink_out:MavlinkSink", "pymavlink",
                       "MAVLink over UDP, listening on HOST:PORT"),
    "mavlink+tcp:": ("agisim_replay.adapters.sinks.mavlink_out:MavlinkSink", "pymavlink",
                     "MAVLink over TCP to HOST:PORT"),
    "mavlink+tcpin:": ("agisim_replay.adapters.sinks.mavlink_out:MavlinkSink", "pymavlink",
                       "MAVLink over TCP, listening on HOST:PORT"),
    "mavlink+serial:": ("agisim_replay.adapters.sinks.mavlink_out:MavlinkSink", "pymavlink",
                        "MAVLink over a serial port (?baud=N)"),
    "can:": ("agisim_replay.adapters.sinks.can_out:CanSink", "python-can",
             "DroneCAN RawIMU on a python-can bus (can:INTERFACE:CHANNEL)"),
    ".log": ("agisim_replay.adapters.sinks.can_out:CanSink", "python-can",
             "DroneCAN frames into a candump .log file"),
    ".asc": ("agisim_replay.adapters.sinks.can_out:CanSink", "python-can",
             "DroneCAN frames into a Vector .asc file"),
    ".blf": ("agisim_replay.adapters.sinks.can_out:CanSink", "python-can",
             "DroneCAN frames into a Vector .blf file"),
    "sitl+ardupilot:": ("agisim_replay.adapters.sinks.sitl_ardupilot:ArdupilotJsonBridge", "",
                        "ArduPilot SITL JSON physics backend (UDP, lockstep)"),
    "sitl+px4:": ("agisim_replay.adapters.sinks.sitl_px4:Px4SimulatorBridge", "pymavlink",
                  "PX4 SITL simulator MAVLink interface (TCP 4560, lockstep)"),
}

GIMBALS: dict[str, tuple[str, str, str]] = {
    "sine": ("agisim_replay.core.gimbal_profiles:SineProfile", "",
             "paper Table 3 sinusoids (configurable periods, amplitudes, offsets)"),
    "fixed": ("agisim_replay.core.gimbal_profiles:FixedProfile", "",
              "fixed:PAN,TILT,ROLL in degrees"),
    "off": ("agisim_replay.core.gimbal_profiles:OffProfile", "", "zero angles (body-mounted IMU)"),
    "source": ("agisim_replay.core.gimbal_profiles:SourceProfile", "",
               "angles the source carries (MOUNT_STATUS, MNT, CSV columns)"),
    "point": ("agisim_replay.core.pointing:PointProfile", "",
              "point:LAT,LON,ALT (deg, deg, m): the sensor axis stares at a geographic target"),
    "stabilize": ("agisim_replay.core.stabilize:StabilizeProfile", "",
                  "closed-loop stabilised gimbal on the simulated gyro (stabilize or stabilize:LAT,LON,ALT)"),
}


#: (role, registry key) -> a short example for ``--help`` (a key without one shows none)
EXAMPLES: dict[tuple[str, str], str] = {
    ("source", "synthetic:"): "synthetic:turn?duration=60&speed=50 (static, straight, turn; 60 s by default)",
    ("source", ".csv"): "truth.csv (columns in README 'CSV formats')",
    ("source", ".tlog"): "samples/c310_paper.tlog",
    ("source", ".bin"): "00000042.BIN --truth sim (SITL: simulator state)",
    ("source", ".ulg"): "log.ulg --imu-rate 250",
    ("source", "jsbsim:"): "jsbsim:c310-paper, jsbsim:c310?h=1000&speed=60&duration=120",
    ("output", ".csv"): "--out run.csv",
    ("output", ".npz"): "--out run.npz",
    ("output", "null:"): "--out null:",
    ("output", ".mcap"): "--out sim.mcap (--mcap-profile foxglove)",
    ("output", ".tlog"): "--out imu.tlog",
    ("output", "mavlink+udpout:"): "--out mavlink+udpout://127.0.0.1:14550 --realtime",
    ("output", "can:"): "--out can:virtual:bus0",
    ("output", "sitl+ardupilot:"): "--out sitl+ardupilot://127.0.0.1:9002",
    ("output", "sitl+px4:"): "--out sitl+px4://127.0.0.1:4560",
    ("gimbal", "sine"): "--gimbal sine --gimbal-opt pan_amp_deg=45",
    ("gimbal", "fixed"): "--gimbal fixed:0,-30,0",
    ("gimbal", "off"): "--gimbal off",
    ("gimbal", "source"): "samples/c310_paper.tlog --gimbal source",
    ("gimbal", "point"): "synthetic:turn --gimbal point:32.0,52.04,0",
    ("gimbal", "stabilize"): "--gimbal stabilize --gimbal-opt bandwidth_hz=5",
}


def _entry_point_table(group: str) -> dict[str, tuple[str, str, str]]:
    out: dict[str, tuple[str, str, str]] = {}
    for ep in entry_points(group=group):
        out[ep.name] = (ep.value, "", f"plug-in from {ep.value}")
    return out


def _load(target: str, extra: str, what: str) -> Any:
    mod_name, _, cls_name = target.partition(":")
    try:
        mod = importlib.import_module(mod_name)
    except ModuleNotFoundError as err:
        if err.name and mod_name.startswith(err.name):
            raise PluginError(f"{what} is not available in this build ({mod_name})") from err
        need = f" (pip install {extra})" if extra else ""
        raise PluginError(f"{what} needs the missing module {err.name!r}{need}") from err
    return getattr(mod, cls_name)


def split_scheme(spec: str) -> str | None:
    """``'mavlink+udpout://h:p'`` -> ``'mavlink+udpout:'``; a plain path -> None."""
    head, sep, _ = spec.partition(":")
    if sep and head and len(head) > 1 and all(c.isalnum() or c in "+-_." for c in head):
        return head + ":"
    return None


def _key_for(spec: str, table: dict[str, tuple[str, str, str]]) -> str | None:
    scheme = split_scheme(spec)
    if scheme is not None and scheme in table:
        return scheme
    path = spec.split("?", 1)[0]
    suffix = os.path.splitext(path)[1].lower()
    if suffix in table:
        return suffix
    return None


def _lookup(spec: str, table: dict[str, tuple[str, str, str]], group: str, role: str) -> Any:
    full = {**table, **_entry_point_table(group)}
    key = _key_for(spec, full)
    if key is None:
        known = ", ".join(sorted(full))
        raise UsageError(f"unknown {role} {spec!r} (known: {known})")
    target, extra, _ = full[key]
    return _load(target, extra, f"{role} {key}")


def _check_content(spec: str, key: str | None, table: dict[str, tuple[str, str, str]]) -> None:
    """A log file's content must agree with its suffix (formats told by their first bytes)."""
    path = spec.split("?", 1)[0]
    if key is not None and not key.startswith("."):
        return  # a scheme, not a file
    if not os.path.isfile(path) or os.path.getsize(path) == 0:
        return  # the source reports a missing or empty file
    from .adapters.sources import sniff

    if key is not None:
        if key in sniff.SUFFIX_KIND and table[key] == SOURCES.get(key):  # built-in, not a plug-in's
            sniff.expect(path, sniff.SUFFIX_KIND[key])
        return
    fmt = sniff.FORMATS.get(sniff.sniff_file(path).kind or "")
    if fmt is not None and fmt.suffix:
        raise UsageError(f"unknown source {spec!r} (known: {', '.join(sorted(table))}); "
                         f"it looks like {fmt.name} (rename it {fmt.suffix})")


def make_source(spec: str, options: dict[str, Any]) -> TruthSource:
    """Build the truth source for ``spec`` (scheme or file suffix; a log file's content must
    agree with its suffix, see :mod:`agisim_replay.adapters.sources.sniff`)."""
    table = {**SOURCES, **_entry_point_table("agisim_replay.sources")}
    _check_content(spec, _key_for(spec, table), table)
    cls = _lookup(spec, SOURCES, "agisim_replay.sources", "source")
    return cls(spec, options)  # type: ignore[no-any-return]


def sink_class(target: str) -> type[ImuSink]:
    """The sink class for ``target`` (scheme or file suffix); UsageError naming the known ones."""
    return _lookup(target, SINKS, "agisim_replay.sinks", "output")  # type: ignore[no-any-return]


def make_sink(target: str, options: dict[str, Any]) -> ImuSink:
    """Build the sink for ``target`` (scheme or file suffix)."""
    return sink_class(target)(target, options)


def make_gimbal_profile(spec: str, options: dict[str, Any]) -> GimbalProfile:
    """Build the gimbal profile for ``spec`` (``sine``, ``fixed:0,30,0``, ``off``, ``source``)."""
    name, _, arg = spec.partition(":")
    full = {**GIMBALS, **_entry_point_table("agisim_replay.gimbals")}
    if name not in full:
        raise UsageError(f"unknown gimbal profile {spec!r}{did_you_mean(name, full)} (known: {', '.join(sorted(full))})")
    target, extra, _ = full[name]
    cls = _load(target, extra, f"gimbal profile {name}")
    return cls(arg, options)  # type: ignore[no-any-return]


def listing() -> list[tuple[str, str, str]]:
    """(role, key, description) of everything registered, for ``agisim-replay list``."""
    rows: list[tuple[str, str, str]] = []
    for role, table, group in (
        ("source", SOURCES, "agisim_replay.sources"),
        ("output", SINKS, "agisim_replay.sinks"),
        ("gimbal", GIMBALS, "agisim_replay.gimbals"),
    ):
        for key, (_, _, desc) in {**table, **_entry_point_table(group)}.items():
            rows.append((role, key, desc))
    return rows
