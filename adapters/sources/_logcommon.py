"""Shared parts of the autopilot-log sources (.tlog, .bin, .ulg).

Each log source parses its file into timed streams on one clock (the log's own clock, seconds
``t_s`` relative to an integer epoch ``t0_ns``):

* position  (Np,) times, geodetic ``lat_rad``, ``lon_rad`` and ellipsoidal ``h_m``
* velocity  (Nv,) times, NED velocity ``v_n`` (Nv, 3) m/s
* attitude  (Na,) times, DCMs body -> NED ``C_bc_n`` (Na, 3, 3)
* gimbal    (Ng,) times, joint angles (pan, tilt, roll) rad (optional)

and hands them to :func:`build_segments`, which

1. splits every stream into *epochs* at backward time jumps (a log restart) and drops exact
   duplicate time stamps,
2. puts all streams of an epoch on one time base — the attitude's own sample times (the
   angular rate comes from the attitude spline, so its samples are kept as logged), inside
   the span that all streams cover; velocity, position and gimbal angles are interpolated
   linearly onto it (the velocity is low-passed by the resampler afterwards),
3. cuts the base wherever it or any other stream has a hole longer than ``max_gap_s``
   (one ``logging`` line per cut; with ``strict`` a cut is an :class:`InputError`),
4. makes the position agree with the velocity's integral above a very low corner
   (:func:`consistent_position`) and fits each clean stretch with the core resampler
   :func:`agisim_replay.core.resample.fit_trajectory` (one consistent continuous-time fit in
   which the acceleration comes from the logged velocity, DESIGN §4).

Also here: option parsing common to the log sources, the recorded-IMU record that ``compare``
reads, and small helpers (file hashing, UTC from GPS week/ms).
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from agisim_replay.errors import InputError, SourceError, UsageError
from agisim_replay.plugins import Segment, Trajectory, TruthSource

Array = np.ndarray

log = logging.getLogger("agisim_replay")

#: Option keys the pipeline passes to every source; log sources read truth, max_gap_s,
#: strict, smoothing, origin, imu_range_mps2 and thrust_axis.
COMMON_KEYS = frozenset(
    {"truth", "max_gap_s", "strict", "smoothing", "imu_rate_hz", "jsbsim_root", "gimbal", "origin",
     "imu_range_mps2", "thrust_axis", "nav_point_m"}
)

#: GPS epoch (1980-01-06) in Unix seconds.
GPS_EPOCH_UNIX_S = 315964800
#: (Unix time from which it holds, GPS - UTC leap seconds); newest first.
_LEAP_SECONDS = (
    (1483228800, 18),  # 2017-01-01
    (1435708800, 17),  # 2015-07-01
    (1341100800, 16),  # 2012-07-01
    (1230768000, 15),  # 2009-01-01
    (1136073600, 14),  # 2006-01-01
    (0, 13),
)


# ------------------------------------------------------------------ options
#: Corner (Hz) below which the logged position may pull the integral of the logged velocity
#: (see :func:`consistent_position`): a 30 s time constant.
POSITION_BLEND_HZ = 0.005
#: Default low-pass (Hz) of the logged velocity in the resampler: EKF velocities are smooth
#: already; 5 Hz keeps manoeuvre dynamics and is a no-op for streams at <= 10 Hz.
DEFAULT_SMOOTHING_HZ = 5.0

@dataclass(frozen=True)
class LogOptions:
    """Validated options of a log source.

    truth: "nav" (the autopilot's navigation solution) or "sim" (simulator truth in SITL logs);
    max_gap_s: a hole longer than this (s) in any stream splits the run; strict: a split, an
    invalid-data fallback or an implausible stretch is an error instead; smoothing_hz: low-pass
    of the velocity in the resampler (option ``smoothing``: absent -> DEFAULT_SMOOTHING_HZ,
    0/"off" -> None = exact interpolation of every sample); extra: the source's own keys.
    """

    truth: str = "nav"
    max_gap_s: float = 1.0
    strict: bool = False
    smoothing_hz: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    #: geodetic reference (lat_deg, lon_deg, alt_m AMSL) of a log's local position where the log
    #: has none (option ``origin``, CLI ``--origin LAT,LON,ALT``)
    origin: tuple[float, float, float] | None = None
    #: accelerometer range (m/s²) of the IMU the run simulates (plausibility gate), inf = none
    imu_range_mps2: float = math.inf
    #: "auto" (a multirotor's log: on), "on" or "off": above the velocity's low-pass the
    #: acceleration follows the thrust axis (core.resample, ``thrust_axis``)
    thrust_axis: str = "auto"
    #: where the log's navigation solution refers to, from the centre of gravity, body FRD (m):
    #: the thrust-axis model adds that point's motion about the CG (option ``nav_point_m``)
    nav_point_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


def _as_bool(name: str, value: Any) -> bool:
    if isinstance(value, bool):
        return value
    if isinstance(value, (int, np.integer)) and value in (0, 1):
        return bool(value)
    if isinstance(value, str) and value.lower() in ("1", "true", "yes", "on", "0", "false", "no", "off"):
        return value.lower() in ("1", "true", "yes", "on")
    raise UsageError(f"source option {name} must be true or false, got {value!r}")


def _as_pos_float(name: str, value: Any, allow_none: bool = False) -> float | None:
    if value is None or (isinstance(value, str) and value.lower() in ("none", "off", "")):
        if allow_none:
            return None
        raise UsageError(f"source option {name} needs a positive number, got {value!r}")
    try:
        out = float(value)
    except (TypeError, ValueError) as err:
        raise UsageError(f"source option {name} needs a positive number, got {value!r}") from err
    if not math.isfinite(out) or out <= 0.0:
        raise UsageError(f"source option {name} needs a positive number, got {value!r}")
    return out


def parse_options(options: dict[str, Any] | None, own: dict[str, Any]) -> LogOptions:
    """Validate the common keys and the source's ``own`` keys (name -> default).

    Keys that belong to other sources are ignored (the pipeline passes common keys to every
    source); a value of a key we read that is out of range is a :class:`UsageError`.
    """
    opts = dict(options or {})
    truth = str(opts.get("truth", "nav") or "nav").lower()
    if truth not in ("nav", "sim"):
        raise UsageError(f"source option truth must be 'nav' or 'sim', got {opts.get('truth')!r}")
    max_gap = _as_pos_float("max_gap_s", opts.get("max_gap_s", 1.0))
    strict = _as_bool("strict", opts.get("strict", False))
    raw = opts.get("smoothing")
    if raw is None:
        smoothing: float | None = DEFAULT_SMOOTHING_HZ
    elif isinstance(raw, str) and raw.lower() in ("off", "none", "0", ""):
        smoothing = None
    elif isinstance(raw, (int, float)) and not isinstance(raw, bool) and raw == 0:
        smoothing = None
    else:
        smoothing = _as_pos_float("smoothing", raw)
    extra = {k: opts.get(k, default) for k, default in own.items()}
    assert max_gap is not None
    rng = opts.get("imu_range_mps2")
    imu_range = math.inf if rng is None else float(rng)
    thrust = opts.get("thrust_axis", "auto")
    thrust = "auto" if thrust is None else ("on" if thrust is True else "off" if thrust is False else str(thrust).lower())
    if thrust not in THRUST_AXIS_CHOICES:
        raise UsageError(f"source option thrust_axis must be auto, on or off, got {opts.get('thrust_axis')!r}")
    return LogOptions(truth, max_gap, strict, smoothing, extra, parse_origin(opts.get("origin")),
                      imu_range if imu_range > 0 else math.inf, thrust, parse_vector_m("nav_point_m", opts.get("nav_point_m")))


def parse_vector_m(name: str, value: Any) -> tuple[float, float, float]:
    """Option ``name``: "X,Y,Z" (m, body FRD) or a sequence of 3 numbers, each within ±10 m
    (a point on the airframe); None = (0, 0, 0)."""
    if value is None or (isinstance(value, str) and not value.strip()):
        return (0.0, 0.0, 0.0)
    x, y, z = _three_floats(value, f"source option {name} needs X,Y,Z in metres (body FRD), got {value!r}")
    if not all(math.isfinite(v) and abs(v) <= 10.0 for v in (x, y, z)):
        raise UsageError(f"source option {name} needs X,Y,Z within ±10 m (a point on the airframe), got {value!r}")
    return (x, y, z)


#: values of the source option ``thrust_axis``
THRUST_AXIS_CHOICES = ("auto", "on", "off")


def _three_floats(value: Any, error: str) -> tuple[float, float, float]:
    """"A,B,C" or a sequence of 3 numbers as floats; a :class:`UsageError` ``error`` otherwise."""
    parts: Any = value.split(",") if isinstance(value, str) else value
    try:
        a, b, c = (float(x) for x in parts)
    except (TypeError, ValueError):
        raise UsageError(error) from None
    return a, b, c


def parse_origin(value: Any) -> tuple[float, float, float] | None:
    """Option ``origin``: "LAT,LON,ALT" (deg, deg, m AMSL) or a sequence of 3 numbers; None = unset."""
    if value is None or (isinstance(value, str) and not value.strip()):
        return None
    lat, lon, alt = _three_floats(value, f"origin must be LAT,LON,ALT (degrees, degrees, metres), got {value!r}")
    if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(alt)) or abs(lat) > 90 or abs(lon) > 180:
        raise UsageError(f"origin must be LAT,LON,ALT with |LAT| <= 90 and |LON| <= 180, got {value!r}")
    return lat, lon, alt


# ------------------------------------------------------------------ small helpers
def file_sha256(path: str) -> str:
    """SHA-256 (hex) of a file, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def check_file(path: str, kind: str) -> int:
    """Size of ``path`` in bytes; a missing, unreadable or empty file is an :class:`InputError`."""
    try:
        size = os.path.getsize(path)
        with open(path, "rb"):
            pass
    except OSError as err:
        raise InputError(f"cannot read {kind} {path!r}: {err.strerror or err}") from err
    if size == 0:
        raise InputError(f"{kind} {path!r} is empty")
    return size


def gps_to_unix_s(week: Array, ms: Array) -> Array:
    """GPS week and time-of-week (ms) -> Unix time (s, UTC) with the leap-second table above."""
    gps_s = GPS_EPOCH_UNIX_S + np.asarray(week, float) * 604800.0 + np.asarray(ms, float) / 1e3
    out = gps_s - _LEAP_SECONDS[-1][1]
    for since, leap in reversed(_LEAP_SECONDS):  # oldest first, newer entries override
        out = np.where(gps_s - leap >= since, gps_s - leap, out)
    return np.asarray(out)


def euler_deg_to_dcm(roll_deg: Array, pitch_deg: Array, yaw_deg: Array) -> Array:
    """Groves Euler angles in degrees (N,) each -> C_b_n (N, 3, 3)."""
    from agisim_replay.core.rotation import euler_to_dcm

    rpy = np.radians(np.column_stack([roll_deg, pitch_deg, yaw_deg]).astype(float))
    return np.asarray(euler_to_dcm(rpy))


# ------------------------------------------------------------------ streams
@dataclass
class Stream:
    """A timed series on the log's clock: ``t_s`` (N,) s and ``values`` (N, ...)."""

    name: str
    t_s: Array
    values: Array

    def __post_init__(self) -> None:
        self.t_s = np.asarray(self.t_s, dtype=float)
        self.values = np.asarray(self.values, dtype=float)
        if self.values.shape[0] != self.t_s.shape[0]:
            raise ValueError(f"{self.name}: {self.t_s.shape[0]} times but {self.values.shape[0]} values")
        ok = np.isfinite(self.t_s) & np.all(np.isfinite(self.values.reshape(len(self.t_s), -1)), axis=1)
        if not np.all(ok):
            self.t_s = self.t_s[ok]
            self.values = self.values[ok]

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def epochs(self) -> list[Stream]:
        """Split at backward time jumps (log restarts); drop repeated time stamps."""
        t = self.t_s
        if len(t) == 0:
            return []
        cuts = np.flatnonzero(np.diff(t) < 0.0) + 1
        out = []
        for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(t)], strict=True):
            tt, vv = t[a:b], self.values[a:b]
            keep = np.r_[True, np.diff(tt) > 0.0]
            out.append(Stream(self.name, tt[keep], vv[keep]))
        return out


@dataclass
class NavLog:
    """A log's navigation streams on one clock (see the module docstring).

    pos.values (Np, 3) = [lat_rad, lon_rad, h_m] (ellipsoidal); vel.values (Nv, 3) NED m/s;
    att.values (Na, 3, 3) C_bc_n; gimbal.values (Ng, 3) pan, tilt, roll rad or None.
    t0_ns: absolute time (ns since the Unix epoch) of t_s = 0, or 0 when unknown.
    """

    name: str
    t0_ns: int
    pos: Stream
    vel: Stream
    att: Stream
    gimbal: Stream | None = None
    notes: list[str] = field(default_factory=list)
    #: the estimator's own reset records (the parser fills them; :func:`repair` applies them)
    resets: list[Reset] = field(default_factory=list)
    #: every event removed from the streams, recorded or detected (:func:`repair` fills it)
    events: list[NavEvent] = field(default_factory=list)
    #: what flew, from the log's own vehicle type (:data:`AIRFRAMES`), and the record that says so
    airframe: str = "unknown"
    airframe_how: str = ""
    #: the thrust-axis crossover (Hz) of each segment fitted so far (:func:`build_segments`)
    thrust_axis_hz: list[float] = field(default_factory=list)


#: airframe classes a log source names (NavLog.airframe); a "multirotor" pushes along its body z
#: axis only (fixed rotors, no cyclic or thrust vectoring): core.resample's ``thrust_axis`` model
AIRFRAMES = ("multirotor", "helicopter", "fixed-wing", "vtol", "ground", "other", "unknown")
#: MAVLink MAV_TYPE (HEARTBEAT.type, PX4's MAV_TYPE parameter) -> airframe (common.xml)
MAV_TYPE_AIRFRAME = {2: "multirotor", 13: "multirotor", 14: "multirotor", 15: "multirotor", 29: "multirotor",
                     35: "multirotor", 43: "multirotor", 3: "helicopter", 4: "helicopter", 1: "fixed-wing",
                     16: "other", 7: "other", 8: "other", 9: "other", 17: "other", 28: "other",
                     **{k: "vtol" for k in (19, 20, 21, 22, 23, 24, 25, 47)},
                     10: "ground", 11: "ground", 12: "ground", 46: "ground"}
#: ArduCopter FRAME_CLASS (AP_Motors motor_frame_class) -> airframe: quad, hexa, octa, octaquad, Y6,
#: tri, dodecahexa, heli-quad (four fixed-axis variable-pitch rotors), deca are multirotors; heli,
#: heli-dual, single and coax (thrust-vectoring vanes) and tailsitter are not
AP_FRAME_CLASS_AIRFRAME = {1: "multirotor", 2: "multirotor", 3: "multirotor", 4: "multirotor", 5: "multirotor",
                           7: "multirotor", 12: "multirotor", 13: "multirotor", 14: "multirotor",
                           6: "helicopter", 11: "helicopter", 8: "helicopter", 9: "helicopter", 10: "vtol"}


#: the first word of ArduCopter's "Frame: ..." message -> FRAME_CLASS (before 3.5 there is no
#: FRAME_CLASS parameter; newer messages read e.g. "Frame: QUAD/X")
AP_FRAME_WORD_CLASS = {"QUAD": 1, "HEXA": 2, "OCTA": 3, "OCTA_QUAD": 4, "OCTAQUAD": 4, "Y6": 5, "HELI": 6, "TRI": 7,
                       "SINGLE": 8, "COAX": 9, "TAILSITTER": 10, "HELI_DUAL": 11, "DODECA_HEXA": 12,
                       "DODECAHEXA": 12, "HELI_QUAD": 13, "DECA": 14}


def mav_type_airframe(mav_type: int | None) -> str:
    """The airframe class of a MAVLink MAV_TYPE (None or unlisted: "unknown")."""
    return "unknown" if mav_type is None else MAV_TYPE_AIRFRAME.get(int(mav_type), "unknown")


def is_quadplane(params: dict[str, float]) -> bool:
    """An ArduPlane with its VTOL motors enabled (Q_ENABLE), which reports itself a fixed wing."""
    return float(params.get("Q_ENABLE", 0.0) or 0.0) > 0


def ardupilot_airframe(messages: list[str], params: dict[str, float]) -> tuple[str, str]:
    """(airframe, the record that says so) of an ArduPilot DataFlash log from its text messages
    (the firmware line, "Frame: ...") and parameters (FRAME_CLASS, Q_ENABLE)."""
    firmware = next((m for m in messages if m.startswith(("Ardu", "APM:", "APMrover", "AntennaTracker", "Blimp"))), "")
    if "Copter" in firmware:
        if params.get("FRAME_CLASS") is not None:
            cls = int(params["FRAME_CLASS"])
            return AP_FRAME_CLASS_AIRFRAME.get(cls, "unknown"), f"FRAME_CLASS {cls}"
        frame = next((m[7:].strip() for m in messages if m.startswith("Frame: ")), "")
        word = frame.replace("/", " ").split()[0].upper() if frame.strip() else ""
        if word in AP_FRAME_WORD_CLASS:
            return AP_FRAME_CLASS_AIRFRAME.get(AP_FRAME_WORD_CLASS[word], "unknown"), f"Frame: {frame}"
        return "unknown", firmware.split(" (")[0]
    if "Plane" in firmware:
        return ("vtol", "Q_ENABLE 1") if is_quadplane(params) else ("fixed-wing", firmware.split(" (")[0])
    if any(w in firmware for w in ("Rover", "APMrover", "Sub")):
        return "ground", firmware.split(" (")[0]
    if firmware:
        return "other", firmware.split(" (")[0]
    return "unknown", ""


@dataclass
class Reset:
    """A jump of the navigation solution that the estimator itself recorded.

    stream: "att", "pos" or "vel"; t_s: time of the first sample after the reset on that
    stream's clock; delta: att — C_delta_n (3, 3) with ``C_after = C_delta_n @ C_before``;
    pos — [Δlat rad, Δlon rad, Δh m]; vel — Δv_n (3,) m/s; what/how: words for the note line.
    """

    stream: str
    t_s: float
    delta: Array
    what: str
    how: str


@dataclass
class NavEvent:
    """One event removed from the replayed truth (a note line and a ``describe()`` record)."""

    t_s: float
    kind: str  # heading, attitude, position, height, velocity, reference
    what: str  # e.g. "yaw reset of 21.0°"
    how: str  # the record it came from, or what the detector saw
    t_end_s: float | None = None  # several detected steps in a row: the last one

    def line(self) -> str:
        at = f"t = {self.t_s:.2f} s" if self.t_end_s is None else f"t = {self.t_s:.2f} to {self.t_end_s:.2f} s"
        return f"{at}: {self.what} removed ({self.how})"

    def record(self) -> dict[str, Any]:
        return {"t_s": round(self.t_s, 6), "t_end_s": None if self.t_end_s is None else round(self.t_end_s, 6),
                "kind": self.kind, "what": self.what, "how": self.how}


@dataclass
class RecordedImu:
    """An IMU the vehicle recorded, on the same clock as the source's segments.

    t_s (N,) s; gyro (N, 3) rad/s and accel (N, 3) m/s² in the IMU's FRD axes;
    lpf_gyro_hz / lpf_accel_hz: the low-pass the vehicle applied before logging (2-pole,
    None when the logged values are not low-passed); offset_m (3,): IMU position in the body
    frame from the log's parameters; name: e.g. "IMU[0]".
    """

    name: str
    t_s: Array
    gyro: Array
    accel: Array
    lpf_gyro_hz: float | None
    lpf_accel_hz: float | None
    offset_m: Array = field(default_factory=lambda: np.zeros(3))


# ------------------------------------------------------------------ motor outputs
#: ArduPilot SERVOn_FUNCTION values of the motors: Motor1..8 = 33..40, Motor9..12 = 82..85;
#: a plane's throttle (70) and left/right throttles (73, 74) when it has no motors
AP_MOTOR_FUNCTIONS = (*range(33, 41), *range(82, 86))
AP_THROTTLE_FUNCTIONS = (70, 73, 74)
#: "Frame: ..." in an ArduCopter's messages -> number of motors (before SERVOn_FUNCTION, 3.5)
AP_FRAME_MOTORS = {"QUAD": 4, "HEXA": 6, "OCTA": 8, "OCTA_QUAD": 8, "Y6": 6, "TRI": 3, "DODECA_HEXA": 12,
                   "DECA": 10, "SINGLE": 1, "COAX": 2}


def ardupilot_motor_pwm(params: dict[str, float], frame: str | None
                        ) -> tuple[list[int], list[tuple[float, float]]] | None:
    """The output channels (1-based) of an ArduPilot vehicle's motors and each one's PWM range:
    channels whose ``SERVOn_FUNCTION`` is a motor (else a throttle); before 3.5 (no SERVOn_FUNCTION)
    channels 1..N of the "Frame: ..." message. The range: MOT_PWM_MIN/MAX (a quadplane's
    Q_M_PWM_MIN/MAX) when set, else the
    throttle stick's RC3_MIN/MAX (what ArduCopter's motors use then), else SERVOn_MIN/MAX, else
    1000..2000 µs. None when nothing says which channels drive motors."""
    funcs = {int(k[5:-9]): int(v) for k, v in params.items()
             if k.startswith("SERVO") and k.endswith("_FUNCTION") and k[5:-9].isdigit()}
    chans = sorted(c for c, f in funcs.items() if f in AP_MOTOR_FUNCTIONS)
    if not chans:
        chans = sorted(c for c, f in funcs.items() if f in AP_THROTTLE_FUNCTIONS)
    if not chans and not funcs and frame:
        n = AP_FRAME_MOTORS.get(frame.strip().split()[0].upper())
        chans = list(range(1, n + 1)) if n else []
    if not chans:
        return None
    lo, hi = float(params.get("MOT_PWM_MIN", 0.0) or 0.0), float(params.get("MOT_PWM_MAX", 0.0) or 0.0)
    if not hi > lo > 0:  # a quadplane's lift motors
        lo, hi = float(params.get("Q_M_PWM_MIN", 0.0) or 0.0), float(params.get("Q_M_PWM_MAX", 0.0) or 0.0)
    ranges = []
    for c in chans:
        if hi > lo > 0:
            ranges.append((lo, hi))
        elif float(params.get("RC3_MAX", 0.0) or 0.0) > float(params.get("RC3_MIN", 0.0) or 0.0) > 0:
            ranges.append((float(params["RC3_MIN"]), float(params["RC3_MAX"])))
        elif float(params.get(f"SERVO{c}_MAX", 0.0) or 0.0) > float(params.get(f"SERVO{c}_MIN", 0.0) or 0.0) > 0:
            ranges.append((float(params[f"SERVO{c}_MIN"]), float(params[f"SERVO{c}_MAX"])))
        else:
            ranges.append((1000.0, 2000.0))
    return chans, ranges


def motor_signal_from(t_s: Array, values: Array, ranges: list[tuple[float, float]] | None, kind: str,
                      what: str, labels: list[str]) -> Any:
    """A :class:`agisim_replay.core.vibration.MotorSignal` from (N,) times and (N, M) values
    (PWM with ``ranges`` -> 0..1, or already normalised / rev/s with ``ranges`` None), time-ordered,
    duplicates and non-finite rows dropped, channels never driven (all <= 0) left out; None with
    fewer than two rows or no channel left. Its ``source`` names the message ``what`` and the
    channels kept (``labels``, one per column)."""
    from agisim_replay.core.vibration import MotorSignal

    t = np.asarray(t_s, float)
    v = np.asarray(values, float).reshape(len(t), -1)
    driven = np.any(v > 0, axis=0)  # a channel that is never driven (0 µs, 0 rpm) is no motor
    if not driven.any():
        return None
    v = v[:, driven]
    kept = [lab for lab, d in zip(labels, driven, strict=True) if d]
    if ranges is not None:
        ranges = [r for r, d in zip(ranges, driven, strict=True) if d]
        lo = np.array([r[0] for r in ranges])
        hi = np.array([r[1] for r in ranges])
        v = np.clip((v - lo) / (hi - lo), 0.0, 1.0)
    ok = np.isfinite(t) & np.all(np.isfinite(v), axis=1)
    t, v = t[ok], v[ok]
    o = np.argsort(t, kind="stable")
    t, v = t[o], v[o]
    keep = np.r_[True, np.diff(t) > 0]
    t, v = t[keep], v[keep]
    if len(t) < 2:
        return None
    span = f" (PWM {ranges[0][0]:g}..{ranges[0][1]:g} µs)" if ranges else (" (rev/s)" if kind == "rev_s" else "")
    return MotorSignal(t, v, kind, f"{what} {', '.join(kept)}{span}")


# ------------------------------------------------------------------ local positions
def local_origin(name: str, stream: str, opts: LogOptions, notes: list[str]) -> tuple[float, float, float]:
    """The reference (lat deg, lon deg, alt m AMSL) of a log whose position is local only: the
    ``origin`` option, else 0°N 0°E 0 m with a warning (an :class:`InputError` with ``strict``)."""
    if opts.origin is not None:
        lat, lon, alt = opts.origin
        notes.append(f"reference: origin {lat:.7f}, {lon:.7f}, {alt:.1f} m given by the user (the log has none)")
        log.info("%s: %s has no global reference; placed at the given origin", name, stream)
        return opts.origin
    msg = f"{name}: {stream} has no global reference"
    if opts.strict:
        raise InputError(msg + " (strict; give --origin LAT,LON,ALT)")
    log.warning("%s: replaying at 0°N 0°E 0 m, whose gravity and earth rate the IMU then feels "
                "(give --origin LAT,LON,ALT for the real place)", msg)
    notes.append("reference: none in the log; placed at 0°N 0°E 0 m (no --origin)")
    return 0.0, 0.0, 0.0


def local_to_geodetic(origin: tuple[float, float, float], ned_m: Array, dh_m: float = 0.0) -> Array:
    """NED positions (N, 3) m from ``origin`` (lat deg, lon deg, alt m; ``dh_m`` added to make the
    height ellipsoidal) -> [lat_rad, lon_rad, h_m] (N, 3)."""
    from agisim_replay.core import earth

    lat0, lon0 = np.radians([origin[0]]), np.radians([origin[1]])
    r0 = earth.geodetic_to_ecef(lat0, lon0, np.array([origin[2] + dh_m]))[0]
    C = earth.C_n_e(lat0, lon0)[0]
    lat, lon, h = earth.ecef_to_geodetic(r0 + np.asarray(ned_m, float) @ C.T)
    return np.column_stack([lat, lon, h])


# ------------------------------------------------------------------ resets
_KIND_OF_STREAM = {"att": "attitude", "pos": "position", "vel": "velocity"}


def _epoch_slices(t: Array) -> list[slice]:
    """Index ranges of a stream between backward time jumps (log restarts)."""
    cuts = np.flatnonzero(np.diff(t) < 0.0) + 1
    return [slice(int(a), int(b)) for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(t)], strict=True)]


def _apply(stream: Stream, events: list[tuple[float, Array]], attitude: bool) -> None:
    """Remove ``events`` (t, delta) from ``stream`` in place, epoch by epoch."""
    from agisim_replay.core import resets as rs

    if not events:
        return
    vals = stream.values.copy()
    for sl in _epoch_slices(stream.t_s):
        t = stream.t_s[sl]
        if len(t) == 0:
            continue
        mine = [e for e in events if t[0] < e[0] <= t[-1]]
        if mine:
            fn = rs.remove_attitude_steps if attitude else rs.remove_offsets
            vals[sl] = fn(t, vals[sl], mine)
    stream.values = vals


def _group(steps: list[Any], t: Array, join_s: float = 1.0) -> list[list[Any]]:
    """Detected steps in runs whose consecutive members are at most ``join_s`` apart."""
    runs: list[list[Any]] = []
    for s in steps:
        if runs and t[s.index] - t[runs[-1][-1].index] <= join_s:
            runs[-1].append(s)
        else:
            runs.append([s])
    return runs


def _position_words(d: Array, lat: float) -> tuple[str, str]:
    """(kind, words) of a geodetic step [Δlat, Δlon, Δh] at latitude ``lat``."""
    from agisim_replay.core import earth

    R_N, R_E = earth.radii(np.array([lat]))
    dn, de = float(d[0] * R_N[0]), float(d[1] * R_E[0] * math.cos(lat))
    horiz = math.hypot(dn, de)
    if horiz < 1e-3 * max(abs(float(d[2])), 1e-9):
        return "height", f"height step of {float(d[2]):+.1f} m"
    if abs(float(d[2])) < 1e-3 * horiz:
        return "position", f"horizontal position jump of {horiz:.1f} m"
    return "position", f"position jump of {horiz:.1f} m horizontally and {float(d[2]):+.1f} m in height"


def _deg(rad: float) -> str:
    d = math.degrees(rad)
    return f"{d:.2f}°" if d >= 0.01 else "< 0.01°"


def repair(nav: NavLog, gyro: tuple[Array, Array] | None, violent_t: Array, opts: LogOptions) -> None:
    """Remove the estimator's resets from ``nav`` (in place): first the ones the log records
    (``nav.resets``), then those its own sensors expose (:mod:`agisim_replay.core.resets`):
    heading jumps that ``gyro`` = (t_s, omega_b rad/s in the attitude's body axes) does not
    explain (nothing is detected within -1/+2 s of ``violent_t``), position jumps that the
    logged velocity does not explain. One warning line and one ``nav.events`` record per event."""
    from agisim_replay.core import resets as rs
    from agisim_replay.core.rotation import rotvec_to_dcm

    found: list[NavEvent] = []
    for stream, key, attitude in ((nav.att, "att", True), (nav.pos, "pos", False), (nav.vel, "vel", False)):
        mine = sorted((r for r in nav.resets if r.stream == key), key=lambda r: r.t_s)
        _apply(stream, [(r.t_s, r.delta) for r in mine], attitude)
        found += [NavEvent(r.t_s, _KIND_OF_STREAM[key], r.what, r.how) for r in mine]
    if gyro is not None and len(gyro[0]) > 1:
        for sl in _epoch_slices(nav.att.t_s):
            t, C = nav.att.t_s[sl], nav.att.values[sl]
            bad = rs.gyro_disagreement(t, C, gyro[0], gyro[1], opts.max_gap_s)
            if bad is not None and bad > rs.GYRO_AGREEMENT:
                log.warning("%s: the logged gyro does not follow %s (%.0f %% of its rotation unexplained): "
                            "no heading resets detected", nav.name, nav.att.name, 100 * bad)
                nav.notes.append(f"resets: gyro and {nav.att.name} disagree ({100 * bad:.0f} %); no heading detection")
                continue
            steps = rs.heading_steps(t, C, gyro[0], gyro[1], opts.max_gap_s, violent_t)
            if steps:
                _apply(nav.att, [(float(t[s.index]), rotvec_to_dcm(s.delta)) for s in steps], True)
                for run in _group(steps, t):
                    total = math.degrees(sum(float(s.delta[2]) for s in run))
                    n = f" in {len(run)} steps" if len(run) > 1 else ""
                    found.append(NavEvent(
                        float(t[run[0].index]), "heading", f"heading jump of {total:+.1f}°{n}",
                        f"{nav.att.name}: not in the logged gyro; local noise {_deg(max(s.noise for s in run))}",
                        float(t[run[-1].index]) if len(run) > 1 else None))
            drifts = rs.heading_drifts(t, nav.att.values[sl], gyro[0], gyro[1], opts.max_gap_s, violent_t)
            if drifts:
                _apply(nav.att, [(float(t[s.index]), rotvec_to_dcm(s.delta)) for run in drifts for s in run], True)
                for run in drifts:
                    total = math.degrees(sum(float(s.delta[2]) for s in run))
                    found.append(NavEvent(
                        float(t[run[0].index - 1]), "heading", f"heading drift of {total:+.1f}°",
                        f"{nav.att.name}: the logged gyro does not turn with it", float(t[run[-1].index])))
    for sl in _epoch_slices(nav.pos.t_s):
        t, llh = nav.pos.t_s[sl], nav.pos.values[sl]
        vsel = (nav.vel.t_s >= t[0] - opts.max_gap_s) & (nav.vel.t_s <= t[-1] + opts.max_gap_s)
        tv, vv = nav.vel.t_s[vsel], nav.vel.values[vsel]
        if len(tv) < 2 or np.any(np.diff(tv) <= 0):
            continue
        psteps = rs.position_steps(t, llh, tv, vv, opts.max_gap_s)
        if not psteps:
            continue
        _apply(nav.pos, [(float(t[s.index]), s.delta) for s in psteps], False)
        for s in psteps:
            kind, words = _position_words(s.delta, float(llh[s.index, 0]))
            found.append(NavEvent(float(t[s.index]), kind, words,
                                  f"{nav.pos.name}: not in the logged velocity; local noise {s.noise:.2f} m"))
    found.sort(key=lambda e: e.t_s)
    for ev in found:
        log.warning("%s: %s", nav.name, ev.line())
    nav.events.extend(found)
    if found:
        nav.notes.append(f"resets: {len(found)} estimator event(s) removed from the truth (see events)")


# ------------------------------------------------------------------ interpolation
def interp_linear(t: Array, y: Array, tq: Array) -> Array:
    """Linear interpolation of ``y`` (N, ...) at ``t`` onto ``tq`` (M,), column by column."""
    y2 = y.reshape(len(t), -1)
    out = np.empty((len(tq), y2.shape[1]))
    for j in range(y2.shape[1]):
        out[:, j] = np.interp(tq, t, y2[:, j])
    return out.reshape((len(tq),) + y.shape[1:])


def interp_angles(t: Array, ang: Array, tq: Array) -> Array:
    """Linear interpolation of angles (N, k) rad, unwrapped first (no jump at ±pi)."""
    return interp_linear(t, np.unwrap(ang, axis=0), tq)


def slerp_dcm(t: Array, C: Array, tq: Array) -> Array:
    """Spherical linear interpolation of DCMs ``C`` (N, 3, 3) at ``t`` onto ``tq`` (M,)."""
    if len(t) == 1:
        return np.repeat(C[:1], len(tq), axis=0)
    rot = Rotation.from_matrix(C)
    return np.asarray(Slerp(t, rot)(np.clip(tq, t[0], t[-1])).as_matrix())


def bracket_length(t: Array, tq: Array) -> Array:
    """Length of the interval of ``t`` that brackets each ``tq``; 0 on a sample, inf outside."""
    i = np.searchsorted(t, tq, side="left")
    on = (i < len(t)) & (t[np.minimum(i, len(t) - 1)] == tq)
    lo = np.clip(i - 1, 0, len(t) - 1)
    hi = np.clip(i, 0, len(t) - 1)
    length = np.where((i == 0) | (i == len(t)), np.inf, t[hi] - t[lo])
    return np.where(on, 0.0, length)


def geodetic_interp(t: Array, llh: Array, tq: Array) -> Array:
    """Linear interpolation of [lat_rad, lon_rad, h_m] with longitude unwrapped."""
    y = llh.copy()
    y[:, 1] = np.unwrap(y[:, 1])
    out = interp_linear(t, y, tq)
    out[:, 1] = (out[:, 1] + np.pi) % (2.0 * np.pi) - np.pi
    return out


# ------------------------------------------------------------------ segments
@dataclass
class Piece:
    """One clean stretch on a common time base, ready for the resampler."""

    t_s: Array
    llh: Array
    v_n: Array
    C_bc_n: Array
    gimbal_rad: Array | None


def consistent_position(t_s: Array, llh: Array, v_n: Array, blend_hz: float = POSITION_BLEND_HZ) -> Array:
    """Position that agrees with the velocity: ``r = r0 + ∫v_e dt + LPF(r_log - r0 - ∫v_e dt)``.

    Logs' positions and velocities never agree exactly (another estimator, GPS steps, EKF
    resets): differentiating the difference puts whole m/s² into the acceleration. So the
    position handed to the resampler is the velocity's integral (ECEF, trapezoid) pulled
    onto the logged position only below ``blend_hz`` (zero-phase 2-pole Butterworth): a
    disagreement of D metres then costs at most ~D (2 pi blend_hz)² m/s² (1e-3 m/s² per metre
    at 0.005 Hz) while the position truth stays on the logged track at low frequency.
    Returns [lat_rad, lon_rad, h_m] (N, 3).
    """
    from scipy.signal import butter, sosfiltfilt

    from agisim_replay.core import earth

    lat, lon, h = llh[:, 0], llh[:, 1], llh[:, 2]
    r_log, v_e = earth.ecef_position_velocity(lat, lon, h, v_n)
    dt = np.diff(t_s)[:, None]
    r_int = r_log[0] + np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (v_e[1:] + v_e[:-1]) * dt, axis=0)])
    d = r_log - r_int
    fs = (len(t_s) - 1) / (t_s[-1] - t_s[0])
    if len(t_s) >= 16 and blend_hz < 0.45 * fs:
        sos = butter(2, blend_hz / (0.5 * fs), output="sos")
        d_lp = sosfiltfilt(sos, d, axis=0, padlen=min(len(t_s) - 1, 3 * int(fs / blend_hz)))
    else:
        d_lp = np.repeat(np.mean(d, axis=0, keepdims=True), len(t_s), axis=0)
    lat2, lon2, h2 = earth.ecef_to_geodetic(r_int + d_lp)
    return np.column_stack([lat2, lon2, h2])


def _fmt_t(t: float) -> str:
    return f"{t:.3f} s"


def align_epoch(
    nav: NavLog,
    pos: Stream,
    vel: Stream,
    att: Stream,
    gim: Stream | None,
    opts: LogOptions,
    epoch_label: str,
) -> list[Piece]:
    """Common time base for one epoch (no backward jumps) and cuts at holes > max_gap_s."""
    from agisim_replay.core.resample import split_segments

    base_stream = att
    base = base_stream.t_s
    streams = [pos, vel, att] + ([gim] if gim is not None and len(gim) > 0 else [])
    lo = max(s.t_s[0] for s in streams)
    hi = min(s.t_s[-1] for s in streams)
    if not hi > lo:
        raise SourceError(
            f"{nav.name}: {epoch_label}position, velocity and attitude do not overlap in time"
        )
    tb = base[(base >= lo) & (base <= hi)]
    if len(tb) == 0:
        raise SourceError(f"{nav.name}: {epoch_label}no attitude sample inside the span of the other streams")
    # the span's ends join the base unless that would make a sliver of an interval
    dt_med = float(np.median(np.diff(base))) if len(base) > 1 else 0.0
    if tb[0] - lo > 0.25 * dt_med:
        tb = np.r_[lo, tb]
    if hi - tb[-1] > 0.25 * dt_med:
        tb = np.r_[tb, hi]
    # a base instant inside a hole of another stream is dropped, so the base itself has a gap
    bad = np.zeros(len(tb), dtype=bool)
    holes: list[tuple[str, Array]] = []
    for s in streams:
        gap = bracket_length(s.t_s, tb) > opts.max_gap_s
        holes.append((s.name, gap))
        bad |= gap
    t_all = tb
    tb = tb[~bad]
    if len(tb) < 2:
        return []
    pieces: list[Piece] = []
    slices = split_segments(tb, opts.max_gap_s)
    for k, sl in enumerate(slices):
        t = tb[sl]
        if k > 0:
            prev_end = tb[slices[k - 1]][-1]
            inside = (t_all > prev_end) & (t_all < t[0])
            who = sorted({name for name, gap in holes if np.any(gap & inside)}) or [base_stream.name]
            msg = (f"{nav.name}: {epoch_label}{t[0] - prev_end:.2f} s without {'/'.join(who)} "
                   f"data from t={_fmt_t(prev_end)} to t={_fmt_t(t[0])}")
            if opts.strict:
                raise InputError(msg + f" (longer than max_gap_s={opts.max_gap_s:g}; strict)")
            log.warning("%s: new segment", msg)
        if len(t) < 4:
            log.warning("%s: skipping %d samples at t=%s (too short to fit)", nav.name, len(t), _fmt_t(t[0]))
            continue
        v_n = interp_linear(vel.t_s, vel.values, t)
        pieces.append(
            Piece(
                t_s=t,
                llh=consistent_position(t, geodetic_interp(pos.t_s, pos.values, t), v_n),
                v_n=v_n,
                C_bc_n=slerp_dcm(att.t_s, att.values, t),
                gimbal_rad=None if gim is None or len(gim) == 0 else interp_angles(gim.t_s, gim.values, t),
            )
        )
    return pieces


def align(nav: NavLog, opts: LogOptions) -> list[Piece]:
    """All clean pieces of a log in time order (epochs split at backward jumps)."""
    for s, what in ((nav.pos, "position"), (nav.vel, "velocity"), (nav.att, "attitude")):
        if len(s) < 2:
            raise SourceError(f"{nav.name}: too few {what} samples ({s.name}: {len(s)})")
    eps = [s.epochs() for s in (nav.pos, nav.vel, nav.att)]
    geps = nav.gimbal.epochs() if nav.gimbal is not None else None
    n_ep = min(len(e) for e in eps)
    if max(len(e) for e in eps) > 1:
        t_jump = nav.att.t_s[np.flatnonzero(np.diff(nav.att.t_s) < 0)[:1] + 1]
        at = f" at t={_fmt_t(float(t_jump[0]))}" if len(t_jump) else ""
        msg = f"{nav.name}: time jumps backwards{at} (log restart)"
        if opts.strict:
            raise InputError(msg + " (strict)")
        log.warning("%s: %d epochs replayed as separate segments", msg, n_ep)
    pieces: list[Piece] = []
    for k in range(n_ep):
        gim = geps[k] if geps is not None and k < len(geps) else None
        label = f"restart {k}: " if n_ep > 1 else ""
        pieces.extend(align_epoch(nav, eps[0][k], eps[1][k], eps[2][k], gim, opts, label))
    if not pieces:
        raise SourceError(f"{nav.name}: no stretch of at least 4 samples without gaps")
    return pieces


def fit_piece(piece: Piece, opts: LogOptions, thrust_axis: bool = False) -> Trajectory:
    """Resample one clean piece with the core resampler (acceleration from the velocity; with
    ``thrust_axis`` above its low-pass from the thrust axis)."""
    from agisim_replay.core.resample import fit_trajectory

    return fit_trajectory(
        piece.t_s, piece.llh[:, 0], piece.llh[:, 1], piece.llh[:, 2], piece.v_n, piece.C_bc_n,
        gimbal_rad=piece.gimbal_rad, smoothing_hz=velocity_corner_hz(piece.t_s, opts.smoothing_hz),
        thrust_axis=thrust_axis, nav_point_b_m=np.array(opts.nav_point_m),
    )


def uses_thrust_axis(nav: NavLog, opts: LogOptions) -> bool:
    """Whether the replay takes a multirotor's acceleration above the velocity's low-pass from its
    thrust axis: option ``thrust_axis`` on, or auto and the log's vehicle is a multirotor; never
    without smoothing (exact interpolation of every sample)."""
    if opts.smoothing_hz is None:
        return False
    return opts.thrust_axis == "on" or (opts.thrust_axis == "auto" and nav.airframe == "multirotor")


def thrust_axis_note(nav: NavLog, opts: LogOptions) -> str:
    """The notes line that says where the replayed acceleration's high band comes from."""
    who = f"{nav.airframe}" + (f" ({nav.airframe_how})" if nav.airframe_how else "")
    if uses_thrust_axis(nav, opts):
        why = "thrust_axis=on" if opts.thrust_axis == "on" else who
        return f"acceleration: above the velocity's low-pass from the thrust axis (body z; {why})"
    if opts.smoothing_hz is None:
        return "acceleration: the velocity's spline (smoothing off)"
    why = "thrust_axis=off" if opts.thrust_axis == "off" else f"vehicle: {who}"
    return f"acceleration: the low-passed velocity's derivative ({why})"


def velocity_corner_hz(t_s: Array, smoothing_hz: float | None) -> float | None:
    """The velocity low-pass of a piece: ``smoothing_hz``, at most 0.4 × the piece's sample rate.

    A log's velocity is a series of snapshots of the estimator's state: next to the Nyquist
    frequency it carries only aliased vibration and quantisation steps (a 1 cm/s step of a 4 Hz
    ``GLOBAL_POSITION_INT`` reads as 0.05 m/s² through a spline), so the band above 0.4 × the
    rate is always removed (a 2-pole Butterworth there). None (smoothing off) stays None.
    """
    if smoothing_hz is None or len(t_s) < 2:
        return smoothing_hz
    fs = (len(t_s) - 1) / float(t_s[-1] - t_s[0])
    return min(smoothing_hz, 0.4 * fs)


# ------------------------------------------------------------------ plausibility
#: Specific force (m/s²) no flying vehicle's truth reaches: 30 g (aerobatic aircraft sustain
#: ~10 g; the shared SITL plane's truth peaks at 12.5 g); an impact lasts a few ms and a
#: navigation solution does not carry it.
F_CEILING_MPS2 = 30.0 * 9.80665
#: Speed (m/s) above which a logged vehicle's truth is implausible: ~Mach 1 at sea level.
SPEED_CEILING_MPS = 340.0
#: Ellipsoidal height range (m): the lowest land is ~-430 m AMSL (geoid -100...+85 m); the
#: highest autopilot-flown balloons stay below 50 km.
HEIGHT_RANGE_M = (-1000.0, 50000.0)
#: Implausible stretches closer than this (s) are reported as one.
_JOIN_S = 1.0


def stretches(t_s: Array, bad: Array, join_s: float = _JOIN_S) -> list[tuple[float, float]]:
    """[t_first, t_last] of the runs of ``bad`` (N,) bool, runs closer than ``join_s`` joined."""
    idx = np.flatnonzero(bad)
    if len(idx) == 0:
        return []
    out: list[list[float]] = [[float(t_s[idx[0]]), float(t_s[idx[0]])]]
    for i in idx[1:]:
        t = float(t_s[i])
        if t - out[-1][1] <= join_s:
            out[-1][1] = t
        else:
            out.append([t, t])
    return [(a, b) for a, b in out]


@dataclass
class Implausible:
    """A stretch of the replayed truth that is physically implausible, and why."""

    t0_s: float
    t1_s: float
    why: str

    def line(self) -> str:
        span = f"t = {self.t0_s:.2f} s" if self.t1_s == self.t0_s else f"t = {self.t0_s:.2f} to {self.t1_s:.2f} s"
        return f"{span}: {self.why}"


def physical_check(traj: Trajectory, t_s: Array, range_mps2: float) -> list[Implausible]:
    """Specific force, speed and height of a fitted trajectory at ``t_s`` against the ceilings
    above and the simulated IMU's accelerometer range ``range_mps2`` (inf = none)."""
    from agisim_replay.core import earth

    st = traj.state(t_s)
    f_e = st.a_e + 2.0 * np.cross(earth.OMEGA_IE_E, st.v_e) - earth.gravity_ecef(st.r_e)
    f = np.linalg.norm(f_e, axis=1)
    speed = np.linalg.norm(st.v_e, axis=1)
    _, _, h = earth.ecef_to_geodetic(st.r_e)
    tests = [
        (f > F_CEILING_MPS2, f, "implausible truth: |f| up to {:.0f} m/s² (> 30 g)"),
        (f > range_mps2, f, "the simulated IMU saturates: |f| up to {:.0f} m/s², beyond its range of "
         + f"{range_mps2:.0f} m/s²"),
        (speed > SPEED_CEILING_MPS, speed, "implausible truth: speed up to {:.0f} m/s (> " + f"{SPEED_CEILING_MPS:.0f} m/s)"),
        (h < HEIGHT_RANGE_M[0], -h, "implausible truth: height down to -{:.0f} m"),
        (h > HEIGHT_RANGE_M[1], h, "implausible truth: height up to {:.0f} m"),
    ]
    out = []
    for bad, value, words in tests:
        if range_mps2 == math.inf and "range" in words:
            continue
        for a, b in stretches(t_s, bad):
            sel = (t_s >= a) & (t_s <= b)
            out.append(Implausible(a, b, words.format(float(np.max(value[sel])))))
    return out


def report_implausible(name: str, found: list[Implausible], strict: bool) -> None:
    """One warning line per stretch; with ``strict`` the first one is an :class:`InputError`."""
    for imp in sorted(found, key=lambda x: x.t0_s):
        msg = f"{name}: {imp.line()}"
        if strict:
            raise InputError(msg + " (strict)")
        log.warning("%s", msg)


def build_segments(nav: NavLog, opts: LogOptions, status: list[Implausible] | None = None) -> Iterator[Segment]:
    """Segments of a log: align, cut at holes and restarts, fit each stretch (lazily), and name
    the stretches whose truth is implausible (:func:`physical_check`, and ``status``: where the
    log's own estimator says its solution is bad)."""
    pieces = align(nav, opts)
    thrust = uses_thrust_axis(nav, opts)
    for k, p in enumerate(pieces):
        label = f"{nav.name} [{p.t_s[0]:.3f}, {p.t_s[-1]:.3f}] s"
        if len(pieces) > 1:
            label += f" (segment {k + 1}/{len(pieces)})"
        traj = fit_piece(p, opts, thrust)
        if getattr(traj, "thrust_axis_hz", None) is not None:
            nav.thrust_axis_hz.append(float(traj.thrust_axis_hz))  # type: ignore[attr-defined]
        found = physical_check(traj, p.t_s, opts.imu_range_mps2)
        for st in status or []:
            a, b = max(st.t0_s, float(p.t_s[0])), min(st.t1_s, float(p.t_s[-1]))
            if b >= a:
                found.append(Implausible(a, b, st.why))
        report_implausible(nav.name, found, opts.strict)
        yield Segment(t0_ns=nav.t0_ns, pieces=iter([traj]), label=label)


class LogSource(TruthSource):
    """What the log replays share as a TruthSource: the subclass parses ``path`` into ``nav``
    with ``opts`` and names its ``FORMAT``."""

    FORMAT = ""
    path: str
    opts: LogOptions
    nav: NavLog

    def segments(self) -> Iterator[Segment]:
        yield from build_segments(self.nav, self.opts, self.status_stretches())

    def status_stretches(self) -> list[Implausible]:
        """Stretches where the log's own estimator flags its solution bad (none by default)."""
        return []

    def duration_hint_s(self) -> float:
        """Span of the logged attitude (s): the run's length for the progress bar."""
        t = self.nav.att.t_s
        return float(t[-1] - t[0]) if len(t) > 1 else 0.0

    def describe(self) -> dict[str, Any]:
        return {"name": self.path, "sha256": file_sha256(self.path), "format": self.FORMAT,
                "truth": self.opts.truth, "airframe": self.nav.airframe,
                "thrust_axis_hz": [round(f, 3) for f in self.nav.thrust_axis_hz],
                "notes": [*self.nav.notes, thrust_axis_note(self.nav, self.opts)],
                "nav_events": [e.record() for e in self.nav.events]}

    # -- resets
    def detection_gyro(self) -> tuple[Array, Array] | None:
        """(t_s, omega_b) of the log's own gyro, in the attitude's body axes, for
        :func:`repair`; the first recorded IMU by default."""
        imus = self.recorded_imus()
        return (imus[0].t_s, imus[0].gyro) if imus else None

    def recorded_imus(self) -> list[RecordedImu]:
        return []

    def motor_signal(self) -> Any:
        """The log's motor outputs (:class:`agisim_replay.core.vibration.MotorSignal`) for the
        vibration model's lines and envelope, or None when the log has none (the default)."""
        return None

    def violent_instants(self) -> Array:
        """Instants where any recorded IMU saturates or feels an impact (no detection there)."""
        from agisim_replay.core.resets import violent_instants

        ts = [violent_instants(i.t_s, i.gyro, i.accel) for i in self.recorded_imus()]
        return np.concatenate(ts) if ts else np.zeros(0)

    def repair_nav(self) -> None:
        """Remove the estimator's resets from ``self.nav`` (see :func:`repair`); a simulator's
        state (``truth=sim``) has no estimator, so nothing is done to it."""
        if self.opts.truth == "sim":
            return
        repair(self.nav, self.detection_gyro(), self.violent_instants(), self.opts)


def one_line(err: BaseException, limit: int = 160) -> str:
    """A library's exception text as one printable line (garbage files make odd messages)."""
    text = " ".join(str(err).split()) or type(err).__name__
    text = text.encode("ascii", "backslashreplace").decode("ascii")
    return text if len(text) <= limit else text[: limit - 3] + "..."


def require(cond: bool, msg: str) -> None:
    """Raise a one-line :class:`SourceError` unless ``cond``."""
    if not cond:
        raise SourceError(msg)


def mount_to_joint(
    name: str, t_s: Array, C_m_h: Array, heading_relative: bool, att: Stream
) -> Stream:
    """Mount attitude -> gimbal joint angles (pan, tilt, roll) relative to the body.

    ``C_m_h`` (N, 3, 3): mount frame -> NED (``heading_relative=False``) or -> NED rotated by
    the vehicle's heading (``True``: roll/pitch horizon-relative, yaw relative to the nose, as
    ArduPilot's MOUNT_STATUS/MNT and GIMBAL_DEVICE_ATTITUDE_STATUS without the earth-frame
    flag report). Joint angles are the Groves Euler angles of ``C_bc_n^T C_m_n``, which match
    the gimbal chain ``C_bI_bc = Rz(pan) Ry(tilt) Rx(roll)``.
    """
    from agisim_replay.core.rotation import dcm_to_euler, rot_axis

    C_bc_n = slerp_dcm(att.t_s, att.values, t_s)
    C_m_n = C_m_h
    if heading_relative:
        psi = np.arctan2(C_bc_n[:, 1, 0], C_bc_n[:, 0, 0])
        C_m_n = np.asarray(rot_axis(2, psi)) @ C_m_h
    rpy = np.asarray(dcm_to_euler(np.swapaxes(C_bc_n, -1, -2) @ C_m_n))
    return Stream(name, t_s, np.column_stack([rpy[:, 2], rpy[:, 1], rpy[:, 0]]))


def gimbal_device_to_joint(name: str, t_s: Array, q: Array, flags: Array, att: Stream) -> Stream:
    """MAVLink GIMBAL_DEVICE_ATTITUDE_STATUS / PX4 gimbal_device_attitude_status -> joint angles.

    ``q`` (N, 4) [w, x, y, z]: the mount's attitude, relative to north when the flags say
    YAW_IN_EARTH_FRAME (64), or YAW_LOCK (16) without YAW_IN_VEHICLE_FRAME (32); otherwise
    relative to the vehicle's heading (roll/pitch horizon-relative either way).
    """
    from agisim_replay.core.rotation import quat_to_dcm

    f = np.asarray(flags).astype(int)
    earth_frame = (f & 64 != 0) | ((f & 32 == 0) & (f & 16 != 0))
    C = np.asarray(quat_to_dcm(np.asarray(q, dtype=float).reshape(-1, 4)))
    ja = mount_to_joint(name, t_s, C, False, att)
    jh = mount_to_joint(name, t_s, C, True, att)
    return Stream(name, t_s, np.where(earth_frame[:, None], ja.values, jh.values))


def status_from_flags(t_s: Array, solution: Array, faults: Array | None, what: str) -> list[Implausible]:
    """Bad-solution stretches from an estimator's status words, on its own clock.

    ``solution``: MAVLink ``EKF_STATUS_FLAGS`` / PX4 ``solution_status_flags`` / ArduPilot
    ``NKF4.SS`` (bit 0 = attitude valid; 1024 = not initialised in MAVLink); ``faults``: fault
    words (PX4 ``filter_fault_flags``, ArduPilot ``FS``), non-zero = fault. A log whose
    estimator never reports a valid attitude (an EKF running beside the AHRS that flies, as in
    SITL with ``AHRS_EKF_TYPE=10``) says nothing, and nothing is reported. The horizontal
    velocity bits are not used: estimators clear them without GPS, which the sources handle.
    """
    sol = np.asarray(solution).astype(np.int64)
    if len(sol) == 0 or not np.any(sol & 1):
        return []
    first = int(np.flatnonzero(sol & 1)[0])  # before the first valid attitude it is start-up
    out = []
    for bad, why in (((sol & 1) == 0, "attitude not valid"), ((sol & 1024) != 0, "not initialised")):
        bad = bad.copy()
        bad[:first] = False
        out += [Implausible(a, b, f"the log's estimator flags its solution bad ({what}: {why})")
                for a, b in stretches(t_s, bad)]
    if faults is not None:
        fl = np.asarray(faults).astype(np.int64)
        out += [Implausible(a, b, f"the log's estimator flags its solution bad ({what}: filter faults)")
                for a, b in stretches(t_s, fl != 0)]
    return out
