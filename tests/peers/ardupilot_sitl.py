"""ArduPilot SITL's side of the JSON physics-backend protocol, written from the published
protocol (``libraries/SITL/examples/JSON/readme.md``) and the rules of SIM_JSON's receiver:

* output: ``uint16 magic (18458 | 29569), uint16 frame_rate, uint32 frame_count,
  uint16 pwm[16 | 32]``, little endian, sent to the backend's UDP port;
* input: every ``'\\n'`` of the receive buffer becomes a NUL; the text between the last two
  NULs is parsed; nothing is parsed while the buffer has fewer than two NULs;
* parser (``parse_sensors``): for each key of the key table, ``strstr(json, section)`` then
  ``strstr(p + len(section) + 1, key)``; the value starts ``len(key) + 2`` characters after
  the key's first occurrence; required keys missing -> the packet is rejected; either
  ``attitude`` or ``quaternion`` must be present;
* arrays as the newer ``parse_array`` reads them (skip to '-' or a digit, atof, then to
  ',' or ']'), and as the older ``sscanf("[%f, %f, %f]")`` reads them (strict: the value
  must start with '['), both checked;
* lockstep: ``frame_count`` increments only after a reply was parsed; no reply within the
  resend interval -> the same frame is sent again;
* location: ``position`` [N, E, D] m from home becomes a lat/lon/alt as ``JSON::recv_fdm``
  (SIM_JSON.cpp: ``position.xy() += origin.get_distance_NE_double(home)``) and
  ``Aircraft::update_position`` (SIM_Aircraft.cpp: ``location = origin;
  location.offset(position.x, position.y); location.alt = home.alt - position.z * 100``, and the
  origin moved to the location once a second) compute it, with ``Location::offset_latlng``,
  ``get_distance_NE_double`` and ``longitude_scale`` (libraries/AP_Common/Location.cpp) and
  ``LATLON_TO_M`` (libraries/AP_Math/definitions.h): :class:`SitlLocation`.

Everything is bounded: sockets on 127.0.0.1, finite loops, timeouts.
"""

from __future__ import annotations

import math
import re
import socket
import struct
import time
from dataclasses import dataclass, field
from typing import Any

MAGIC_16 = 18458
MAGIC_32 = 29569

# (section, key, kind, required) in SIM_JSON.h's key-table order (newer 36-entry table).
KEYTABLE: list[tuple[str, str, str, bool]] = [
    ("", "timestamp", "double", True),
    ("", "latitude", "double", False),
    ("", "longitude", "double", False),
    ("", "altitude", "double", False),
    ("imu", "gyro", "vec3", True),
    ("imu", "accel_body", "vec3", True),
    ("", "position", "vec3", False),
    ("", "attitude", "vec3", False),
    ("", "quaternion", "vec4", False),
    ("", "velocity", "vec3", True),
    ("", "rng_1", "float", False),
    ("", "velocity_wind", "vec3", False),
    ("", "airspeed", "float", False),
    ("", "no_time_sync", "bool", False),
    ("", "no_lockstep", "bool", False),
]
# the older table (18 entries) also required "position"
LEGACY_REQUIRED = {"timestamp", "gyro", "accel_body", "position", "velocity"}

_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def _atof(text: str) -> float:
    m = _NUMBER.match(text.lstrip())
    return float(m.group(0)) if m else 0.0


def _parse_array(text: str, count: int) -> list[float] | None:
    """SIM_JSON parse_array(): skip to '-' or digit, atof, move to ',' or ']'."""
    p = 0
    out: list[float] = []
    for i in range(count):
        while p < len(text) and text[p] != "-" and not text[p].isdigit():
            p += 1
        if p >= len(text):
            return None
        out.append(_atof(text[p:]))
        while p < len(text) and text[p] not in ",]":
            p += 1
        if i < count - 1:
            if p >= len(text) or text[p] != ",":
                return None
            p += 1
    return out


def _sscanf_array(text: str, count: int) -> list[float] | None:
    """The older sscanf("[%f, %f, %f]"): '[' must be the first character."""
    if not text.startswith("["):
        return None
    rest = text[1:]
    out: list[float] = []
    for i in range(count):
        rest = rest.lstrip()
        m = _NUMBER.match(rest)
        if not m:
            return None
        out.append(float(m.group(0)))
        rest = rest[m.end():]
        if i < count - 1:
            if not rest.startswith(","):
                return None
            rest = rest[1:]
    return out


def parse_sensors(json_text: str) -> tuple[dict[str, Any], set[str]] | None:
    """Apply SIM_JSON's parse rules. Returns (values, found keys) or None if rejected."""
    values: dict[str, Any] = {}
    found: set[str] = set()
    for section, key, kind, required in KEYTABLE:
        p = json_text.find(section)
        if p < 0:
            if required:
                return None
            continue
        p += len(section) + 1
        q = json_text.find(key, p)
        if q < 0:
            if required:
                return None
            continue
        found.add(key)
        text = json_text[q + len(key) + 2:]
        if kind in ("double", "float"):
            values[key] = _atof(text)
        elif kind == "bool":
            values[key] = text[:4].lower() == "true" or (text[:1].isdigit() and _atof(text) != 0)
        else:
            n = 3 if kind == "vec3" else 4
            arr = _parse_array(text, n)
            legacy = _sscanf_array(text, n)
            if arr is None or legacy is None or arr != legacy:
                return None
            values[key] = arr
    if not found & {"attitude", "quaternion"}:
        return None
    return values, found


@dataclass
class SimJsonReceiver:
    """SIM_JSON's receive buffer and framing rule (last two NULs)."""

    buffer: bytearray = field(default_factory=bytearray)

    def feed(self, datagram: bytes) -> str | None:
        self.buffer += datagram.replace(b"\n", b"\0")
        p2 = self.buffer.rfind(b"\0")
        if p2 <= 0:  # none, or only at the very start
            return None
        p1 = self.buffer.rfind(b"\0", 0, p2)
        if p1 < 0:
            return None
        text = self.buffer[p1 + 1:p2].decode()
        del self.buffer[:p2]  # keep from the last NUL on, as memmove does
        return text


LATLON_TO_M = 0.011131884502145034  # AP_Math/definitions.h: 1e-7 deg in m at RADIUS_OF_EARTH 6378100 m
LATLON_TO_M_INV = 89.83204953368922
DEG_TO_RAD = math.pi / 180.0


def _longitude_scale(lat_e7: int) -> float:
    """Location::longitude_scale: MAX(cosF(lat * (1.0e-7 * DEG_TO_RAD)), 0.01)."""
    return max(math.cos(lat_e7 * (1.0e-7 * DEG_TO_RAD)), 0.01)


def _c_div(a: int, b: int) -> int:
    """C integer division (truncates toward zero)."""
    q = abs(a) // abs(b)
    return q if (a >= 0) == (b > 0) else -q


def _diff_longitude(lon1: int, lon2: int) -> int:
    """Location::diff_longitude: lon1 - lon2, wrapped at +-180e7."""
    if (lon1 & 0x80000000) == (lon2 & 0x80000000):
        return lon1 - lon2
    d = lon1 - lon2
    if d > 1800000000:
        d -= 3600000000
    elif d < -1800000000:
        d += 3600000000
    return d


def _wrap_longitude(lon: int) -> int:
    """Location::wrap_longitude."""
    if lon > 1800000000:
        lon = int(lon - 3600000000)
    elif lon < -1800000000:
        lon = int(lon + 3600000000)
    return lon


class SitlLocation:
    """Where SITL puts the vehicle from the ``position`` it is sent (see the module docstring):
    home and origin as 1e-7 deg integers, alt in cm, all in double precision as SITL builds
    (ftype double) compute it."""

    def __init__(self, home: tuple[int, int, int]) -> None:
        self.home = home
        self.origin = [home[0], home[1]]
        self.time_now_us = 0.0
        self.last_timestamp_s: float | None = None
        self.last_one_hz_ms = 0

    def _distance_ne(self, a: tuple[int, int] | list[int], b: tuple[int, int] | list[int]) -> tuple[float, float]:
        """a.get_distance_NE_double(b): from a to b, m."""
        return ((b[0] - a[0]) * LATLON_TO_M,
                _diff_longitude(b[1], a[1]) * LATLON_TO_M * _longitude_scale(_c_div(a[0] + b[0], 2)))

    def _offset(self, lat: int, lng: int, north: float, east: float) -> tuple[int, int]:
        """Location::offset_latlng (int32 and int64 truncation of the scaled offsets)."""
        dlat = int(north * LATLON_TO_M_INV)
        dlng = int((east * LATLON_TO_M_INV) / _longitude_scale(lat + _c_div(dlat, 2)))
        return max(-900000000, min(900000000, lat + dlat)), _wrap_longitude(dlng + lng)

    def update(self, timestamp_s: float, position: list[float]) -> tuple[int, int, int]:
        """(lat 1e-7 deg, lon 1e-7 deg, alt cm) of one received packet."""
        millis = int(self.time_now_us // 1000)
        if self.last_timestamp_s is not None and timestamp_s >= self.last_timestamp_s:
            self.time_now_us += (timestamp_s - self.last_timestamp_s) * 1e6
        self.last_timestamp_s = timestamp_s
        dn, de = self._distance_ne(self.origin, self.home[:2])
        north, east = position[0] + dn, position[1] + de
        lat, lng = self._offset(self.origin[0], self.origin[1], north, east)
        alt = int(self.home[2] - position[2] * 100.0)
        if millis - self.last_one_hz_ms >= 1000:  # update_position: move the origin at 1 Hz
            self.last_one_hz_ms = millis
            self.origin = [lat, lng]
        return lat, lng, alt


@dataclass
class Frame:
    frame_count: int
    raw: bytes
    text: str
    values: dict[str, Any]
    found: set[str]
    location: tuple[int, int, int] | None = None  # where SITL puts the vehicle (with a home)
    arrival_s: float = 0.0  # time.monotonic() when the reply's datagram was received


class ArduPilotSitlPeer:
    """Plays SITL: sends servo packets to the backend and parses its replies."""

    def __init__(self, backend: tuple[str, int], channels: int = 16, frame_rate: int = 400,
                 home: tuple[int, int, int] | None = None) -> None:
        assert channels in (16, 32)
        self.backend = backend
        self.location = SitlLocation(home) if home is not None else None
        self.channels = channels
        self.frame_rate = frame_rate
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.receiver = SimJsonReceiver()
        self.frame_counter = 0
        self.frames: list[Frame] = []
        self.rejected: list[str] = []

    def close(self) -> None:
        self.sock.close()

    def packet(self, frame_count: int) -> bytes:
        pwm = [1000 + (7 * i + frame_count) % 1000 for i in range(self.channels)]
        if self.channels == 16:
            return struct.pack("<HHI16H", MAGIC_16, self.frame_rate, frame_count, *pwm)
        return struct.pack("<HHI32H", MAGIC_32, self.frame_rate, frame_count, *pwm)

    def send_servos(self, frame_count: int | None = None) -> None:
        fc = self.frame_counter if frame_count is None else frame_count
        self.sock.sendto(self.packet(fc), self.backend)

    def recv_frame(self, timeout: float = 2.0) -> Frame | None:
        """Receive datagrams until one completes a parsed frame, or None after ``timeout``."""
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            self.sock.settimeout(remaining)
            try:
                data, _ = self.sock.recvfrom(65000)
            except (TimeoutError, ConnectionRefusedError):
                return None
            arrival = time.monotonic()
            text = self.receiver.feed(data)
            if text is None:
                continue
            parsed = parse_sensors(text)
            if parsed is None:
                self.rejected.append(text)
                continue
            values = parsed[0]
            loc = None
            if self.location is not None and "position" in values:
                loc = self.location.update(values["timestamp"], values["position"])
            return Frame(self.frame_counter, data, text, values, parsed[1], loc, arrival)

    def step(self, timeout: float = 2.0, resend_s: float | None = None) -> Frame | None:
        """One SITL update: output servos, receive the reply, advance frame_counter on success.

        With ``resend_s``, the same frame is sent again after each ``resend_s`` without a reply
        (SIM_JSON does so about every second), until ``timeout``.
        """
        deadline = time.monotonic() + timeout
        while True:
            self.send_servos()
            remaining = deadline - time.monotonic()
            wait = remaining if resend_s is None else min(resend_s, remaining)
            frame = self.recv_frame(max(wait, 0.0))
            if frame is not None:
                self.frames.append(frame)
                self.frame_counter += 1
                return frame
            if resend_s is None or time.monotonic() >= deadline:
                return None

    def run(self, frames: int, timeout: float = 2.0, resend_s: float | None = None) -> int:
        """Up to ``frames`` lockstep updates; stops at the first missing reply."""
        for _ in range(frames):
            if self.step(timeout, resend_s) is None:
                break
        return len(self.frames)
