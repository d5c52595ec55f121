"""ArduPilot SITL JSON physics backend: ``sitl+ardupilot://HOST:PORT`` (default 127.0.0.1:9002).

agisim-replay plays the physics simulator of ArduPilot's ``--model JSON`` backend
(``libraries/SITL/SIM_JSON.cpp``, protocol in ``libraries/SITL/examples/JSON/readme.md``):

* SITL sends binary servo packets over UDP to HOST:PORT, little endian, no padding:
  ``uint16 magic (18458), uint16 frame_rate, uint32 frame_count, uint16 pwm[16]`` (40 bytes)
  or, with ``SERVO_32_ENABLE = 1``, magic 29569 and ``pwm[32]`` (72 bytes).
* The bridge answers every packet, to the address it came from, with one JSON object framed
  as ``"\\n{...}\\n"``. SIM_JSON turns every newline into a NUL and parses the text between the
  *last two* NULs of its buffer, so a reply without the leading newline is not parsed until
  the next one arrives. Its parser is ``strstr`` based: a key is found by its first occurrence
  and the value must follow ``"key":`` directly, so keys are written without spaces and
  ``velocity`` precedes ``velocity_wind``.
* Lockstep: SITL increments ``frame_count`` only after it parsed a reply, and re-sends the
  same ``frame_count`` when no reply came within about a second. Each new ``frame_count``
  therefore advances the stream by one IMU sample; a repeated one is answered again with the
  identical reply; a ``frame_count`` that goes backwards means SITL restarted: the physics
  clock is re-based so the new instance sees time start again (SIM_JSON treats a backwards
  timestamp as a physics reset), and the stream continues with the next sample.

Reply fields (all from the IMU body frame b_I, FRD, and its truth):

* ``timestamp`` s, physics time: ``chunk.time_ns()`` minus the start of the first interval
  served to the current SITL instance, so the first reply says ``dt`` and SITL's frame time
  locks to the IMU rate.
* ``imu.gyro`` rad/s and ``imu.accel_body`` m/s² in b_I: interval-average angular rate and
  specific force (an accelerometer at rest reads about [0, 0, -9.8]); ``signals=meas``
  (default, with IMU errors) or ``signals=true``.
* ``position`` m [N, E, D] of b_I from the home point (first served sample, or
  ``home=LAT_DEG,LON_DEG,H_M``), in SIM_JSON's own flat-earth arithmetic (:func:`simjson_position`,
  the inverse of ``Location::offset_latlng`` on ArduPilot's 6378100 m sphere), so the lat/lon
  SITL derives are the truth to its 1e-7 deg; ``D = -(h - h0)``. Start SITL at the same home
  (``--custom-location=LAT,LON,ALT,YAW``); the bridge prints it, written so that SITL's
  ``parse_home`` truncation lands on the home it uses.
* ``velocity`` m/s NED (w.r.t. the earth) and ``quaternion`` [w, x, y, z] of C_bI_n
  (body -> NED, the convention of ArduPilot's ``Quaternion::rotation_matrix``).
* ``airspeed`` (``airspeed=1``): the pitot's forward air-relative speed along the airframe x
  axis, with ``wind=N,E,D`` m/s (core.sensors); every SIM_JSON reads it and feeds its airspeed
  sensor with it.
* Version-dependent (SIM_JSON's key table differs between releases): ``latitude``/``longitude``/
  ``altitude`` (``geodetic=1``) and ``velocity_wind`` (``wind=``) are read only by SIM_JSON
  whose ``SIM_JSON.h`` key table has them (``keytable[36]``); the tables of ArduPilot 4.x up to
  the V4.7.0-dev of July 2025 (``position`` required, no such keys) ignore them. Neither is
  needed: ``position`` is exact, and ``airspeed=1`` carries the wind's effect on the pitot.

Options (URL query or ``[sink_options.ardupilot]``): ``timeout_s`` (default 10: longest wait
for the next new frame once SITL is connected), ``connect_timeout_s`` (default 60: wait for
the first servo packet), ``signals``, ``home``, ``geodetic``, ``wind``, ``airspeed``,
``on_restart`` (``continue`` | ``error``), ``resend_guard_s`` (default 0.5: a repeated
``frame_count`` arriving sooner than this after our reply crossed it in flight and is not
answered again, since SITL re-sends only after about a second without a reply and takes each
datagram in its queue as the answer to its next frame).
"""

from __future__ import annotations

import errno
import math
import socket
import struct
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any
from urllib.parse import parse_qsl, urlsplit

import numpy as np

from agisim_replay.core.rotation import dcm_to_quat
from agisim_replay.core.sensors import forward_airspeed
from agisim_replay.errors import SinkError, UsageError
from agisim_replay.plugins import ImuSink
from agisim_replay.records import ImuChunk, RunInfo

from ._options import as_bool, as_choice, as_nonnegative_float, as_positive_float, as_vector, collect_options

MAGIC_16 = 18458
MAGIC_32 = 29569
SERVO_PACKET_16 = struct.Struct("<HHI16H")  # 40 bytes: the C struct has no padding
SERVO_PACKET_32 = struct.Struct("<HHI32H")  # 72 bytes


Array = np.ndarray


# ----------------------------------------------------------------- shared helpers (SITL)
def parse_endpoint(target: str, default_port: int) -> tuple[str, int, dict[str, str]]:
    """``scheme://HOST:PORT?k=v`` -> (host, port, query). Host defaults to 127.0.0.1."""
    parts = urlsplit(target)
    try:
        host = parts.hostname or "127.0.0.1"
        port = parts.port if parts.port is not None else default_port
    except ValueError as err:
        raise UsageError(f"bad SITL address in {target!r}: {err}") from err
    if parts.path not in ("", "/"):
        raise UsageError(f"bad SITL address {target!r}: expected scheme://HOST:PORT")
    query: dict[str, str] = {}
    for key, value in parse_qsl(parts.query, keep_blank_values=True):
        if key in query:
            raise UsageError(f"option {key!r} given twice in {target!r}")
        query[key] = value
    return host, port, query


def listen_socket(kind: str, host: str, port: int, peer: str) -> socket.socket:
    """A bound UDP socket, or a listening TCP socket, on host:port; SinkError (one line) if the
    address cannot be had (port in use: another simulator or bridge running?)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_DGRAM if kind == "udp" else socket.SOCK_STREAM)
    try:
        if kind == "tcp":
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT only
        sock.bind((host, port))
        if kind == "tcp":
            sock.listen(1)
    except OSError as err:
        sock.close()
        why = err.strerror or str(err)
        hint = " (another simulator or bridge running?)" if err.errno == errno.EADDRINUSE else ""
        raise SinkError(f"cannot listen for {peer} on {kind.upper()} {host}:{port}: {why}{hint}") from err
    return sock


# ArduPilot's flat-earth location arithmetic (libraries/AP_Math/definitions.h: LATLON_TO_M, the
# metres of 1e-7 deg on a sphere of RADIUS_OF_EARTH 6378100 m, and LATLON_TO_M_INV)
LATLON_TO_M = 0.011131884502145034
LATLON_TO_M_INV = 89.83204953368922


def home_e7(lat_deg: float, lon_deg: float, h_m: float) -> tuple[int, int, int]:
    """SITL's home from ``--custom-location=LAT,LON,ALT,YAW``: ``SITL_State::parse_home``
    (libraries/AP_HAL_SITL/SITL_cmdline.cpp) stores ``static_cast<int32_t>(strtod(s) * 1.0e7)``
    (truncation) and the altitude in cm likewise."""
    return int(lat_deg * 1e7), int(lon_deg * 1e7), int(h_m * 1e2)


def home_text(home: tuple[int, int, int]) -> str:
    """``LAT,LON,ALT`` text that SITL parses back to exactly ``home`` (1e-7 deg, cm): half a unit
    away from zero, so its truncation lands on the integer."""
    def half(v: int, scale: float, places: int) -> str:
        return f"{(v + (0.5 if v >= 0 else -0.5)) / scale:.{places}f}"

    return f"{half(home[0], 1e7, 8)},{half(home[1], 1e7, 8)},{half(home[2], 1e2, 3)}"


def longitude_scale(lat_e7: Array) -> Array:
    """``Location::longitude_scale`` (libraries/AP_Common/Location.cpp): cos of the latitude
    (1e-7 deg), not below 0.01."""
    return np.maximum(np.cos(np.asarray(lat_e7, dtype=float) * (1.0e-7 * math.pi / 180.0)), 0.01)


def simjson_position(lat_rad: Array, lon_rad: Array, h_m: Array, home: tuple[int, int, int]) -> Array:
    """``position`` [N, E, D] m that SIM_JSON turns into exactly the given lat/lon/height.

    SIM_JSON (``JSON::recv_fdm``, libraries/SITL/SIM_JSON.cpp) takes ``position`` as metres from
    home, and ``Aircraft::update_position`` (libraries/SITL/SIM_Aircraft.cpp) makes the location
    ``origin.offset(N, E)`` (origin = home, or where SITL moved it, to the position's own
    reference) and ``alt = home.alt - D * 100`` (cm). ``Location::offset_latlng``
    (Location.cpp) adds ``dlat = int32(N * LATLON_TO_M_INV)`` and
    ``dlng = int64(E * LATLON_TO_M_INV / longitude_scale(lat + dlat / 2))`` to home's 1e-7 deg:
    a sphere of radius 6378100 m scaled by the cosine of the mid latitude, with no height term.
    This is its inverse, so ArduPilot's lat/lon are the truth (to its 1e-7 deg, 1.1 cm); the
    WGS84 curvilinear metres sent before put it 0.37 % of the distance north behind at 32° N.
    """
    lat_e7 = np.degrees(np.asarray(lat_rad, dtype=float)) * 1e7
    lon_e7 = np.degrees(np.asarray(lon_rad, dtype=float)) * 1e7
    d_lat = lat_e7 - home[0]
    d_lon = (lon_e7 - home[1] + 1.8e9) % 3.6e9 - 1.8e9
    north = d_lat * LATLON_TO_M
    # the latitude offset_latlng scales the east offset at: home + dlat / 2 in C's integer maths
    dlat_i = np.trunc(north * LATLON_TO_M_INV)
    mid = home[0] + np.trunc(dlat_i / 2)
    east = d_lon * LATLON_TO_M * longitude_scale(mid)
    down = -(np.asarray(h_m, dtype=float) - home[2] * 1e-2)
    return np.stack([north, east, down], axis=1)


def check_finite(chunk: ImuChunk, arrays: dict[str, Array], where: str) -> None:
    for name, arr in arrays.items():
        bad = ~np.all(np.isfinite(arr.reshape(len(chunk), -1)), axis=1)
        if np.any(bad):
            k = int(np.argmax(bad))
            raise SinkError(f"{where}: non-finite {name} at t_s={float(chunk.t_s[k]):.6f}")


# ----------------------------------------------------------------- the bridge
@dataclass(frozen=True)
class ServoPacket:
    """One decoded SITL output packet."""

    magic: int
    frame_rate: int
    frame_count: int
    pwm: tuple[int, ...]


def decode_servo_packet(data: bytes) -> ServoPacket | None:
    """A 16- or 32-channel servo packet, or None for anything else (stray datagrams)."""
    if len(data) == SERVO_PACKET_16.size:
        fields = SERVO_PACKET_16.unpack(data)
        expect = MAGIC_16
    elif len(data) == SERVO_PACKET_32.size:
        fields = SERVO_PACKET_32.unpack(data)
        expect = MAGIC_32
    else:
        return None
    if fields[0] != expect:
        return None
    return ServoPacket(fields[0], fields[1], fields[2], tuple(fields[3:]))


def _fmt(values: list[float]) -> str:
    # repr() is the shortest text that round-trips the double; valid JSON for finite values
    # ('1e-05', '-0.0'), and parsed by SIM_JSON's atof/sscanf('%f') alike.
    return ",".join(map(repr, values))


class ArdupilotJsonBridge(ImuSink):
    """ArduPilot SITL JSON backend over UDP: one IMU sample per servo packet (lockstep)."""

    lockstep = True
    section = "ardupilot"
    imu_mount = "body"  # an autopilot's own IMU is fixed to the airframe (the gimbal IMU is a payload's)
    paces_itself = True  # --realtime: waits for each sample's deadline before sending it
    lead_in_s = 30.0  # the estimator aligns and the sensors calibrate while the vehicle is still

    OPTIONS: dict[str, tuple[Callable[[Any, str], Any], Any]] = {
        "timeout_s": (as_positive_float, 10.0),
        "connect_timeout_s": (as_positive_float, 60.0),
        "signals": (as_choice(("meas", "true")), "meas"),
        "home": (as_vector, None),
        "geodetic": (as_bool, False),
        "wind": (as_vector, None),
        "airspeed": (as_bool, False),
        "on_restart": (as_choice(("continue", "error")), "continue"),
        "resend_guard_s": (as_nonnegative_float, 0.5),
        "resume": (as_bool, True),
    }

    def __init__(self, target: str, options: dict[str, Any]) -> None:
        super().__init__(target, options)
        self.host, self.port, query = parse_endpoint(target, 9002)
        self.opts = collect_options(self.OPTIONS, query, options, "sitl+ardupilot")
        self.quiet = bool(options.get("quiet", False))
        self._pacer: Any = None
        self._sock: socket.socket | None = None
        self._peer: tuple[str, int] | None = None
        self._last_fc: int | None = None
        self._last_reply: bytes | None = None
        self._last_reply_at = -math.inf
        self._base_ns: int | None = None
        self._home: tuple[int, int, int] | None = None  # SITL's home: 1e-7 deg, 1e-7 deg, cm
        if self.opts["home"] is not None:
            self._home = home_e7(*(float(x) for x in self.opts["home"]))
        self.served = 0
        self.skipped = 0
        self._skip: int | None = None  # samples to skip (None: SITL not heard from yet)
        self._held: tuple[ServoPacket, Any] | None = None  # the first packet, answered by the first sample
        self.resends = 0
        self.restarts = 0
        self.ignored = 0
        self.crossed = 0
        self.frame_rate_hz: int | None = None
        self.channels: int | None = None

    # ------------------------------------------------------------- ImuSink
    def set_pacer(self, pacer: Any) -> None:
        self._pacer = pacer

    def sensor_needs(self) -> dict[str, dict[str, Any]]:
        """``airspeed=1``: the run's airspeed truth along the airframe x axis (with ``wind``)."""
        if not self.opts["airspeed"]:
            return {}
        wind = self.opts["wind"]
        return {"airspeed": {} if wind is None else {"wind_n_mps": np.asarray(wind, dtype=float)}}

    def samples_sent(self) -> int:
        return self.served

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port); useful with port 0."""
        if self._sock is None:
            return (self.host, self.port)
        host, port = self._sock.getsockname()[:2]
        return (host, port)

    def open(self, info: RunInfo) -> None:
        self._sock = listen_socket("udp", self.host, self.port, "ArduPilot SITL")

    def write(self, chunk: ImuChunk) -> None:
        n = len(chunk)
        if n == 0:
            return
        if self._sock is None:
            raise SinkError("sitl+ardupilot: write() before open()")
        if self._home is None:  # the first sample, to SITL's resolution
            self._home = (int(round(math.degrees(float(chunk.imu.lat_rad[0])) * 1e7)),
                          int(round(math.degrees(float(chunk.imu.lon_rad[0])) * 1e7)),
                          int(round(float(chunk.imu.h_m[0]) * 1e2)))
        bodies = self._bodies(chunk)
        time_ns = chunk.time_ns()
        dt_ns = np.round(chunk.dt_s * 1e9).astype(np.int64)
        if self.served == 0 and self._peer is None and self._skip is None:
            self._announce()
        for k in range(n):
            if self._skip is None:
                self._first_contact()
            if self._skip:  # a new bridge for a SITL that is running: resume where its stream was
                self._skip -= 1
                self.skipped += 1
                continue
            if self._pacer is not None:
                self._pacer(float(chunk.t_s[k]))  # --realtime/--speed: the sample's deadline
            self._serve(bodies[k], int(time_ns[k]), int(dt_ns[k]))

    def close(self, status: str) -> str | None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        if self.served == 0 and self._peer is None:
            return None
        peer = f"{self._peer[0]}:{self._peer[1]}" if self._peer else "?"
        extra = f", autopilot frame rate {self.frame_rate_hz} Hz" if self.frame_rate_hz else ""
        if self.skipped:
            extra += f", resumed at sample {self.skipped}"
        return (
            f"ArduPilot SITL {peer}: served {self.served} samples ({self.channels}-channel "
            f"packets, {self.resends} resends answered, {self.restarts} restarts{extra})"
        )

    # ------------------------------------------------------------- internals
    def _announce(self) -> None:
        if self.quiet or self._home is None:
            return
        host, port = self.address
        host = "THIS_HOST_IP" if host in ("0.0.0.0", "::") else host
        print(
            f"agisim-replay: ArduPilot JSON backend listening on udp {host}:{port}; start SITL "
            f"with --model JSON:{host} --custom-location={self.home_location()},0",
            file=sys.stderr,
        )
        late = [k for k, key in (("geodetic=1", "latitude/longitude/altitude"), ("wind=", "velocity_wind"))
                if self.opts["geodetic" if k == "geodetic=1" else "wind"]]
        if late:
            print(f"agisim-replay: note: {' and '.join(late)} add keys that only newer SIM_JSON reads "
                  "(its key table of 36 keys); older ones use position (exact) and airspeed", file=sys.stderr)

    def home_location(self) -> str:
        """The ``LAT,LON,ALT`` of ``--custom-location`` that gives SITL this bridge's home."""
        assert self._home is not None
        return home_text(self._home)

    def _bodies(self, chunk: ImuChunk) -> list[str]:
        """Per-sample JSON text after the timestamp (vectorised maths, one format per row)."""
        sig = chunk.meas if self.opts["signals"] == "meas" else chunk.true
        imu = chunk.imu
        gyro = np.asarray(sig.omega_ibI_bI, dtype=float)
        accel = np.asarray(sig.f_ibI_bI, dtype=float)
        vel = np.asarray(imu.v_n, dtype=float)
        quat = dcm_to_quat(imu.C_b_n)
        assert self._home is not None
        pos = simjson_position(imu.lat_rad, imu.lon_rad, imu.h_m, self._home)
        check_finite(
            chunk,
            {"gyro": gyro, "accel": accel, "velocity": vel, "attitude": quat, "position": pos},
            "sitl+ardupilot",
        )
        cols = [gyro, accel, pos, vel, quat]
        tmpl = ('"imu":{"gyro":[%s],"accel_body":[%s]},"position":[%s],'
                '"velocity":[%s],"quaternion":[%s]')
        extra: list[Array] = []
        extra_tmpl = ""
        if self.opts["geodetic"]:
            extra.append(
                np.stack([np.degrees(imu.lat_rad), np.degrees(imu.lon_rad), imu.h_m], axis=1)
            )
            extra_tmpl += ',"latitude":%r,"longitude":%r,"altitude":%r'
        wind = self.opts["wind"]
        if self.opts["airspeed"]:
            # the pitot's airspeed along the airframe x axis (core.sensors: the run's airspeed
            # truth, with the wind), not below zero as SIM_JSON's own pitot model (recv_fdm)
            plat = chunk.platform
            u = (np.asarray(chunk.extra["airspeed_mps"], dtype=float) if "airspeed_mps" in chunk.extra
                 else forward_airspeed(plat.C_b_n, plat.v_n, np.zeros(3) if wind is None else wind))
            extra.append(np.maximum(u, 0.0)[:, None])
            extra_tmpl += ',"airspeed":%r'
        if wind is not None:
            # after "velocity": SIM_JSON takes the first match of the key text
            extra.append(np.broadcast_to(wind, vel.shape))
            extra_tmpl += ',"velocity_wind":[%r,%r,%r]'
        rows = np.concatenate(cols + extra, axis=1).tolist()
        out: list[str] = []
        for row in rows:
            text = tmpl % (
                _fmt(row[0:3]), _fmt(row[3:6]), _fmt(row[6:9]), _fmt(row[9:12]), _fmt(row[12:16])
            )
            if extra_tmpl:
                text += extra_tmpl % tuple(row[16:])
            out.append(text + "}\n")
        return out

    def _first_contact(self) -> None:
        """Wait for SITL's first servo packet (kept: the first sample answers it). Its
        ``frame_count`` is the number of frames SITL has stepped: SIM_JSON (``JSON::recv_fdm``)
        counts one per sensor packet it accepted since it started, so a SITL that was flown by an
        earlier bridge asks for sample ``frame_count`` of the same stream: with ``resume=1`` this
        bridge skips to it (the physics time going on from there), so the vehicle goes on where
        it was instead of jumping back to the start."""
        pkt, addr = self._next_packet(self.opts["connect_timeout_s"])
        self._held = (pkt, addr)
        self._skip = pkt.frame_count if self.opts["resume"] else 0
        if self._skip and not self.quiet:
            print(f"agisim-replay: ArduPilot SITL at {addr[0]}:{addr[1]} has run {pkt.frame_count} frames: "
                  f"resuming the stream at sample {pkt.frame_count} (resume=0 starts it again)", file=sys.stderr)

    def _next_packet(self, wait: float, deadline: float | None = None) -> tuple[ServoPacket, Any]:
        """The next servo packet (the newest queued), waiting until ``deadline`` (default:
        ``wait`` s from now; the timeout's message names ``wait``)."""
        sock = self._sock
        assert sock is not None
        deadline = time.monotonic() + wait if deadline is None else deadline
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise SinkError(self._timeout_message(wait))
            sock.settimeout(remaining)
            try:
                data, addr = sock.recvfrom(4096)
            except TimeoutError:
                raise SinkError(self._timeout_message(wait)) from None
            except ConnectionRefusedError:
                continue  # ICMP from a SITL that went away; it may come back until the timeout
            data, addr = self._drain(data, addr)
            pkt = decode_servo_packet(data)
            if pkt is None:
                self.ignored += 1
                continue
            return pkt, addr

    def _serve(self, body: str, t_ns: int, dt_ns: int) -> None:
        """Wait for the next new frame (answering resends meanwhile), reply with this sample."""
        connected = self._peer is not None
        wait = self.opts["timeout_s"] if connected else self.opts["connect_timeout_s"]
        deadline = time.monotonic() + wait
        while True:
            if self._held is not None:
                (pkt, addr), self._held = self._held, None
            else:
                pkt, addr = self._next_packet(wait, deadline)
            fc = pkt.frame_count
            if self._last_fc is not None and fc == self._last_fc and self._last_reply is not None:
                if time.monotonic() - self._last_reply_at < self.opts["resend_guard_s"]:
                    # sent before our reply reached SITL (it re-sends only after ~1 s of
                    # silence): answering it would leave a duplicate reply in SITL's queue,
                    # which it would take as the answer to its next frame
                    self.crossed += 1
                    continue
                self._send(self._last_reply, addr)
                self._last_reply_at = time.monotonic()
                self._peer = addr
                self.resends += 1
                continue
            if self._last_fc is not None and fc < self._last_fc:
                if self.opts["on_restart"] == "error":
                    raise SinkError(
                        f"ArduPilot SITL restarted (frame_count {self._last_fc} -> {fc}) after "
                        f"{self.served} samples"
                    )
                self.restarts += 1
                self._base_ns = None
            if self._base_ns is None:
                # physics time from the start of the stream's first interval: a resumed stream
                # goes on with the timestamps the earlier bridge was sending
                self._base_ns = t_ns - (self.skipped + 1) * dt_ns if self.restarts == 0 else t_ns - dt_ns
            self._peer = addr
            self._last_fc = fc
            self.frame_rate_hz = pkt.frame_rate
            self.channels = len(pkt.pwm)
            reply = ('\n{"timestamp":%r,' % ((t_ns - self._base_ns) * 1e-9) + body).encode()
            self._send(reply, addr)
            self._last_reply = reply
            self._last_reply_at = time.monotonic()
            self.served += 1
            return

    def _drain(self, data: bytes, addr: Any) -> tuple[bytes, Any]:
        """Keep only the newest queued packet (a backlog of resends must not desynchronise)."""
        sock = self._sock
        assert sock is not None
        sock.setblocking(False)
        try:
            while True:
                try:
                    newer, newer_addr = sock.recvfrom(4096)
                except (BlockingIOError, InterruptedError):
                    break
                except ConnectionRefusedError:
                    continue
                if decode_servo_packet(newer) is not None:
                    if decode_servo_packet(data) is None:
                        self.ignored += 1
                    data, addr = newer, newer_addr
                else:
                    self.ignored += 1
        finally:
            sock.setblocking(True)
        return data, addr

    def _send(self, reply: bytes, addr: Any) -> None:
        assert self._sock is not None
        try:
            self._sock.sendto(reply, addr)
        except OSError as err:
            raise SinkError(
                f"cannot send to ArduPilot SITL at {addr[0]}:{addr[1]}: {err.strerror or err}"
            ) from err

    def _timeout_message(self, wait: float) -> str:
        host, port = self.address
        if self._peer is None:
            ip = "THIS_HOST_IP" if host in ("0.0.0.0", "::") else host
            return (
                f"no servo packet from ArduPilot SITL on udp {host}:{port} within {wait:g} s "
                f"(start it with: sim_vehicle.py -v ArduPlane --model JSON:{ip})"
            )
        return (
            f"ArduPilot SITL at {self._peer[0]}:{self._peer[1]} sent no new frame for {wait:g} s "
            f"after {self.served} samples (stopped, or not accepting the replies)"
        )
