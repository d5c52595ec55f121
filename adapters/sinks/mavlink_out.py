"""MAVLink IMU sink: RAW_IMU, SCALED_IMU/2/3, HIGHRES_IMU, HIL_SENSOR and a 1 Hz HEARTBEAT.

Targets (query parameters may be appended to any of them, e.g. ``?messages=RAW_IMU:400``)::

    mavlink+udpout://HOST:PORT   send UDP datagrams to HOST:PORT (one packet per datagram)
    mavlink+udpin://HOST:PORT    bind HOST:PORT, send to whoever sent us a datagram last
    mavlink+tcp://HOST:PORT      connect to a TCP server
    mavlink+tcpin://HOST:PORT    listen, serve the first client that connects
    mavlink+serial:///dev/ttyX?baud=N
    out.tlog                     pymavlink telemetry log (8-byte big-endian µs stamp + packet)

Conventions at this edge (DESIGN §3): axes are the IMU body frame b_I, FRD, as MAVLink and
ArduPilot use them. Accelerations are *specific force* (what an accelerometer reads): a
level IMU at rest reports z ≈ -1000 mG (ArduPilot's ``AP_InertialSensor`` reads
(0, 0, -GRAVITY_MSS) at rest and its RAW_IMU is ``accel * 1000 / GRAVITY_MSS``).

Integer messages (RAW_IMU, SCALED_IMU*) use mG = f / 9.80665 m/s² * 1000 and mrad/s, rounded
to nearest with ``np.rint`` (ties to even; ArduPilot itself truncates toward zero, so values
may differ from a real ArduPilot by up to 1 LSB) and clamped to the int16 range
[-32768, 32767] (±32.8 g, ±32.8 rad/s). Float messages (HIGHRES_IMU, HIL_SENSOR) carry
m/s² and rad/s as float32. Magnetometer and pressure fields are zero and not flagged in
``fields_updated``. ``time_usec`` is the stream clock (t0_ns + t_s, rounded to the µs);
``time_boot_ms`` is t_s in ms (time since the stream epoch). A message sent at a rate
below the IMU rate carries the average over its own interval (sum of dv, dtheta over
sum of dt; ``decimation=last`` sends the latest sample instead).
"""

from __future__ import annotations

import errno
import logging
import os
import select
import socket
import struct
from dataclasses import dataclass
from typing import Any
from urllib.parse import parse_qsl, urlsplit

import numpy as np

from agisim_replay.errors import PluginError, SinkError, UsageError
from agisim_replay.pacing import Decimator, Ticker
from agisim_replay.plugins import ImuSink, split_scheme
from agisim_replay.records import ImuChunk, RunInfo

from ._options import as_float, as_int

log = logging.getLogger("agisim_replay")

G0 = 9.80665  # m/s² per g (standard gravity, ArduPilot's GRAVITY_MSS)
MAV_COMP_ID_IMU = 200
MAV_TYPE_IMU = 40
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
#: fields_updated bits (HIGHRES_IMU_UPDATED_FLAGS / HIL_SENSOR_UPDATED_FLAGS)
UPDATED_ACC_GYRO = 0x3F
UPDATED_TEMPERATURE = 0x1000

MESSAGES = ("RAW_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "HIGHRES_IMU", "HIL_SENSOR")
SCHEMES = ("udpout", "udpin", "tcp", "tcpin", "serial")

_OPTIONS = {
    "messages": "comma list NAME[:HZ] (default RAW_IMU at the IMU rate)",
    "sysid": "system id 1..255 (default 1)",
    "compid": "component id 0..255 (default 200 = MAV_COMP_ID_IMU)",
    "version": "MAVLink wire version 1 or 2 (default 2)",
    "heartbeat": "HEARTBEAT rate in Hz on the stream clock (default 1, 0 = none)",
    "imu_id": "'id' field of RAW_IMU/HIGHRES_IMU/HIL_SENSOR (default 0 = IMU1)",
    "temperature": "IMU temperature in degC, or 'none' (default: none = not provided)",
    "decimation": "'mean' (default) or 'last' for messages slower than the IMU",
    "signal": "'meas' (default, with IMU errors) or 'true' (error-free)",
    "wait": "udpin/tcpin: seconds to wait for the first peer (default: forever; 0 = don't)",
    "timeout": "tcp connect / serial write timeout in s (default 5)",
    "baud": "serial baud rate (default 115200)",
    "encoder": "'fast' (default, vectorised) or 'pymavlink' (reference, one object per message)",
    "overwrite": "", "quiet": "",
}


# ---------------------------------------------------------------- option parsing
def _split_target(target: str) -> tuple[str | None, str, dict[str, str]]:
    """-> (kind or None for .tlog, address part, query dict)."""
    scheme = split_scheme(target)
    if scheme is None or not scheme.startswith("mavlink+"):
        path, _, query = target.partition("?")
        return None, path, dict(parse_qsl(query, keep_blank_values=True))
    kind = scheme[len("mavlink+"):-1]
    if kind not in SCHEMES:
        raise UsageError(f"unknown MAVLink transport {scheme!r} "
                         f"(known: {', '.join('mavlink+' + s + ':' for s in SCHEMES)})")
    rest = target[len(scheme):]
    rest, _, query = rest.partition("?")
    return kind, rest, dict(parse_qsl(query, keep_blank_values=True))


def _host_port(kind: str, rest: str, target: str) -> tuple[str, int]:
    parts = urlsplit("x:" + rest if rest.startswith("//") else "x://" + rest)
    try:
        host, port = parts.hostname, parts.port
    except ValueError as err:
        raise UsageError(f"bad port in {target!r}: {err}") from err
    if not host or port is None:
        raise UsageError(f"{target!r}: expected mavlink+{kind}://HOST:PORT")
    return host, port


def _as_int(name: str, v: Any, lo: int, hi: int) -> int:
    return as_int("mavlink", name, v, lo, hi)


def _as_float(name: str, v: Any, lo: float = 0.0) -> float:
    return as_float("mavlink", name, v, lo)


def parse_messages(spec: Any) -> list[tuple[str, float | None]]:
    """``"RAW_IMU:400,HIGHRES_IMU"`` (or a list, or a {name: hz} dict) -> [(name, hz|None)]."""
    if isinstance(spec, dict):
        items = [f"{k}:{v}" if v not in (None, "") else str(k) for k, v in spec.items()]
    elif isinstance(spec, (list, tuple)):
        items = [str(s) for s in spec]
    else:
        items = [s for s in str(spec).split(",")]
    out: list[tuple[str, float | None]] = []
    for item in items:
        item = item.strip()
        if not item:
            continue
        name, _, rate = item.partition(":")
        name = name.strip().upper()
        if name not in MESSAGES:
            raise UsageError(f"unknown MAVLink IMU message {name!r} (known: {', '.join(MESSAGES)})")
        if any(n == name for n, _ in out):
            raise UsageError(f"MAVLink message {name} listed twice")
        hz = None if not rate.strip() else _as_float(f"rate of {name}", rate)
        if hz is not None and hz <= 0:
            raise UsageError(f"rate of {name} must be > 0 Hz, got {rate!r}")
        out.append((name, hz))
    if not out:
        raise UsageError("mavlink option messages is empty")
    return out


def _load_dialect(version: int) -> Any:
    try:
        if version == 2:
            from pymavlink.dialects.v20 import common as dialect
        else:
            from pymavlink.dialects.v10 import common as dialect
    except ModuleNotFoundError as err:
        raise PluginError("MAVLink output needs the missing module 'pymavlink' "
                          "(pip install pymavlink)") from err
    return dialect


# ---------------------------------------------------------------- scaling (whole arrays)
def to_mg(f_mps2: np.ndarray) -> np.ndarray:
    """Specific force (N, 3) m/s² -> int16 mG: rint(f / 9.80665 * 1000), clamped to int16."""
    return np.clip(np.rint(np.asarray(f_mps2) * (1000.0 / G0)), -32768, 32767).astype(np.int16)


def to_mrad(omega_rps: np.ndarray) -> np.ndarray:
    """Angular rate (N, 3) rad/s -> int16 mrad/s: rint(omega * 1000), clamped to int16."""
    return np.clip(np.rint(np.asarray(omega_rps) * 1000.0), -32768, 32767).astype(np.int16)


def to_cdegc(temperature_c: float | None) -> int:
    """Temperature degC -> int16 cdegC as RAW_IMU/SCALED_IMU define it (0 = not provided;
    exactly 0 degC is sent as 1)."""
    if temperature_c is None:
        return 0
    v = int(np.clip(np.rint(temperature_c * 100.0), -32768, 32767))
    return v if v != 0 else 1



def gps_velocity_fields(v_n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """MAVLink's GPS velocity fields (GPS_RAW_INT, HIL_GPS) from NED velocity (N, 3) m/s:
    ground speed cm/s (0..65534) and course over ground cdeg (0..35999; 65535, unknown, below
    0.1 m/s), as int64."""
    speed = np.hypot(v_n[:, 0], v_n[:, 1])
    cog = np.round((np.degrees(np.arctan2(v_n[:, 1], v_n[:, 0])) % 360.0) * 100).astype(np.int64) % 36000
    return np.clip(np.round(speed * 100), 0, 65534).astype(np.int64), np.where(speed >= 0.1, cog, 65535)

# ---------------------------------------------------------------- transports
class _Transport:
    label = ""

    def open(self) -> None: ...

    def send(self, packets: list[bytes], stamps_us: list[int]) -> None:
        raise NotImplementedError

    def close(self, status: str) -> str | None:
        return None


class _TlogFile(_Transport):
    def __init__(self, path: str, overwrite: bool) -> None:
        self.path, self.overwrite = path, overwrite
        self.partial = path + ".partial"
        self.label = path
        self.fh: Any = None

    def open(self) -> None:
        if os.path.exists(self.path) and not self.overwrite:
            raise SinkError(f"{self.path} exists (use --overwrite to replace it)")
        try:
            self.fh = open(self.partial, "wb")  # noqa: SIM115 - closed in close()
        except OSError as err:
            raise SinkError(f"cannot write {self.partial}: {err.strerror or err}") from err

    def send(self, packets: list[bytes], stamps_us: list[int]) -> None:
        buf = bytearray()
        for p, t in zip(packets, stamps_us, strict=True):
            buf += t.to_bytes(8, "big")
            buf += p
        try:
            self.fh.write(buf)
        except OSError as err:
            raise SinkError(f"cannot write {self.partial}: {err.strerror or err}") from err

    def close(self, status: str) -> str | None:
        if self.fh is None:
            return None
        fh, self.fh = self.fh, None
        try:
            fh.close()
            if status == "failed":
                os.unlink(self.partial)
                return None
            os.replace(self.partial, self.path)
        except OSError as err:
            raise SinkError(f"cannot finalise {self.path}: {err.strerror or err}") from err
        return self.path


def _resolve(host: str, port: int, kind: int, target: str) -> tuple[Any, ...]:
    try:
        infos = socket.getaddrinfo(host, port, type=kind)
    except socket.gaierror as err:
        raise SinkError(f"{target}: cannot resolve host {host!r}: {err.strerror}") from err
    return infos[0]


def link_lost(message: str) -> SinkError:
    """The SinkError for a link that failed mid-stream (peer closed, device gone): the run
    stops with this one line and the pipeline finalises the other outputs."""
    return SinkError(message)


def _oserror_line(err: OSError) -> str:
    return err.strerror or str(err) or type(err).__name__


class _SocketTransport(_Transport):
    sock: socket.socket | None = None

    def close(self, status: str) -> str | None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None
        return None


class _UdpOut(_SocketTransport):
    def __init__(self, host: str, port: int, target: str) -> None:
        self.host, self.port, self.target = host, port, target
        self.label = f"udpout {host}:{port}"
        self.sock: socket.socket | None = None
        self.refused = 0

    def open(self) -> None:
        fam, typ, proto, _, addr = _resolve(self.host, self.port, socket.SOCK_DGRAM, self.target)
        self.sock = socket.socket(fam, typ, proto)
        if fam == socket.AF_INET:
            # allow a broadcast destination (192.168.1.255:14550), as GCS setups often use
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        try:
            self.sock.connect(addr)
        except OSError as err:
            self.sock.close()
            raise SinkError(f"{self.target}: host unreachable: {_oserror_line(err)}") from err

    def send(self, packets: list[bytes], stamps_us: list[int]) -> None:
        assert self.sock is not None
        send = self.sock.send
        for p in packets:
            try:
                send(p)
            except ConnectionRefusedError:
                # UDP is fire-and-forget: nobody listening (yet) on the port is not an error,
                # the same as for a GCS started after the stream
                self.refused += 1
            except OSError as err:
                raise link_lost(f"{self.target}: cannot send: {_oserror_line(err)}") from err



def _bind(fam: int, typ: int, addr: Any, target: str) -> socket.socket:
    sock = socket.socket(fam, typ)
    if typ == socket.SOCK_STREAM:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind(addr)
    except OSError as err:
        sock.close()
        if err.errno == errno.EADDRINUSE:
            raise SinkError(f"{target}: port {addr[1]} is already in use") from err
        raise SinkError(f"{target}: cannot bind: {_oserror_line(err)}") from err
    return sock


class _UdpIn(_SocketTransport):
    def __init__(self, host: str, port: int, target: str, wait: float | None) -> None:
        self.host, self.port, self.target, self.wait = host, port, target, wait
        self.label = f"udpin {host}:{port}"
        self.sock: socket.socket | None = None
        self.peer: Any = None
        self.dropped = 0

    def open(self) -> None:
        fam, typ, _, _, addr = _resolve(self.host, self.port, socket.SOCK_DGRAM, self.target)
        self.sock = _bind(fam, typ, addr, self.target)
        if self.wait != 0:
            log.info("%s: waiting for a peer to send a datagram%s", self.target,
                     "" if self.wait is None else f" (up to {self.wait:g} s)")
            self.sock.settimeout(self.wait)
            try:
                _, self.peer = self.sock.recvfrom(65536)
            except TimeoutError as err:
                self.sock.close()
                raise SinkError(f"{self.target}: no peer sent a datagram within "
                                f"{self.wait:g} s") from err
        self.sock.setblocking(False)

    def _poll_peer(self) -> None:
        assert self.sock is not None
        while True:
            try:
                _, self.peer = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return

    def send(self, packets: list[bytes], stamps_us: list[int]) -> None:
        assert self.sock is not None
        self._poll_peer()
        if self.peer is None:
            self.dropped += len(packets)
            return
        for p in packets:
            try:
                self.sock.sendto(p, self.peer)
            except BlockingIOError:
                self.dropped += 1
            except ConnectionRefusedError:
                self.dropped += 1
            except OSError as err:
                raise link_lost(f"{self.target}: cannot send: {_oserror_line(err)}") from err



class _TcpBase(_SocketTransport):
    peer_label = ""
    target = ""

    def send(self, packets: list[bytes], stamps_us: list[int]) -> None:
        assert self.sock is not None
        # a peer that closed its end shows up as a readable socket returning b""
        r, _, _ = select.select([self.sock], [], [], 0)
        if r:
            try:
                data = self.sock.recv(65536, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                data = b"x"
            except OSError as err:
                raise link_lost(f"{self.target}: peer {self.peer_label} closed the "
                                f"connection ({_oserror_line(err)})") from err
            if not data:
                raise link_lost(f"{self.target}: peer {self.peer_label} closed the connection")
        try:
            self.sock.sendall(b"".join(packets))
        except OSError as err:
            raise link_lost(f"{self.target}: peer {self.peer_label} closed the connection "
                            f"({_oserror_line(err)})") from err

    def close(self, status: str) -> str | None:
        if self.sock is not None:
            try:
                self.sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            self.sock.close()
            self.sock = None
        return None


class _TcpOut(_TcpBase):
    def __init__(self, host: str, port: int, target: str, timeout: float) -> None:
        self.host, self.port, self.target, self.timeout = host, port, target, timeout
        self.label = self.peer_label = f"tcp {host}:{port}"

    def open(self) -> None:
        fam, typ, proto, _, addr = _resolve(self.host, self.port, socket.SOCK_STREAM, self.target)
        sock = socket.socket(fam, typ, proto)
        sock.settimeout(self.timeout)
        try:
            sock.connect(addr)
        except ConnectionRefusedError as err:
            sock.close()
            raise SinkError(f"{self.target}: connection refused (nothing listens on "
                            f"{self.host}:{self.port})") from err
        except TimeoutError as err:
            sock.close()
            raise SinkError(f"{self.target}: host unreachable (no answer within "
                            f"{self.timeout:g} s)") from err
        except OSError as err:
            sock.close()
            raise SinkError(f"{self.target}: host unreachable: {_oserror_line(err)}") from err
        sock.settimeout(None)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock = sock


class _TcpIn(_TcpBase):
    def __init__(self, host: str, port: int, target: str, wait: float | None) -> None:
        self.host, self.port, self.target, self.wait = host, port, target, wait
        self.label = f"tcpin {host}:{port}"
        self.server: socket.socket | None = None
        self.dropped = 0

    def open(self) -> None:
        fam, typ, _, _, addr = _resolve(self.host, self.port, socket.SOCK_STREAM, self.target)
        self.server = _bind(fam, typ, addr, self.target)
        self.server.listen(1)
        if self.wait != 0:
            log.info("%s: waiting for a client to connect%s", self.target,
                     "" if self.wait is None else f" (up to {self.wait:g} s)")
            self.server.settimeout(self.wait)
            try:
                self._accept()
            except TimeoutError as err:
                self.server.close()
                self.server = None
                raise SinkError(f"{self.target}: no client connected within "
                                f"{self.wait:g} s") from err
        if self.server is not None:
            self.server.setblocking(False)

    def _accept(self) -> None:
        assert self.server is not None
        conn, addr = self.server.accept()
        conn.setblocking(True)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock, self.peer_label = conn, f"{addr[0]}:{addr[1]}"

    def send(self, packets: list[bytes], stamps_us: list[int]) -> None:
        if self.sock is None:
            try:
                self._accept()
            except (BlockingIOError, InterruptedError):
                self.dropped += len(packets)
                return
        super().send(packets, stamps_us)

    def close(self, status: str) -> str | None:
        super().close(status)
        if self.server is not None:
            self.server.close()
            self.server = None
        return None


class _Serial(_Transport):
    def __init__(self, device: str, baud: int, timeout: float, target: str) -> None:
        self.device, self.baud, self.timeout, self.target = device, baud, timeout, target
        self.label = f"serial {device}@{baud}"
        self.port: Any = None

    def open(self) -> None:
        try:
            import serial  # pyserial
        except ModuleNotFoundError as err:
            raise PluginError("mavlink+serial needs the missing module 'serial' "
                              "(pip install pyserial)") from err
        self._serial = serial
        try:
            self.port = serial.serial_for_url(self.device, baudrate=self.baud,
                                              write_timeout=self.timeout)
        except (serial.SerialException, OSError, ValueError) as err:
            raise SinkError(f"{self.target}: cannot open {self.device}: {err}") from err

    def send(self, packets: list[bytes], stamps_us: list[int]) -> None:
        try:
            self.port.write(b"".join(packets))
        except self._serial.SerialTimeoutException as err:
            raise link_lost(f"{self.target}: write timed out after {self.timeout:g} s "
                            "(is the other end reading?)") from err
        except (self._serial.SerialException, OSError) as err:
            raise link_lost(f"{self.target}: cannot write to {self.device}: {err}") from err

    def close(self, status: str) -> str | None:
        if self.port is not None:
            try:
                if status != "failed":
                    self.port.flush()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
            self.port.close()
            self.port = None
        return None


# ---------------------------------------------------------------- vectorised encoder
try:
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - pymavlink normally brings fastcrc
    _mcrf4xx = None

_HDR2 = struct.Struct("<BBBBBBBHB")
_HDR1 = struct.Struct("<BBBBBB")
_FMT = {"Q": "<u8", "q": "<i8", "I": "<u4", "i": "<i4", "H": "<u2", "h": "<i2", "B": "u1",
        "b": "i1", "f": "<f4", "d": "<f8"}


def x25_crc(data: np.ndarray, extra: int) -> np.ndarray:
    """MAVLink's CRC-16/MCRF4XX (X.25) of each row of ``data`` (M, L) uint8, then the
    message's CRC_EXTRA byte -> (M,) uint32."""
    crc = np.full(data.shape[0], 0xFFFF, dtype=np.uint32)

    def step(crc: np.ndarray, b: Any) -> np.ndarray:
        tmp = (np.asarray(b, dtype=np.uint32) ^ (crc & 0xFF)) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        return ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF

    for j in range(data.shape[1]):
        crc = step(crc, data[:, j])
    return step(crc, extra)


class _FastCodec:
    """Packs many messages of one type at once, byte-identical to pymavlink's ``pack``.

    The payload is a numpy structured array in wire order (pymavlink's ``ordered_fieldnames``
    and struct format); MAVLink 2 trims trailing zero bytes of the payload (keeping at least
    one) as the reference implementation does; the X.25 CRC covers the header after the magic
    byte, the payload and CRC_EXTRA. Unsigned packets only.
    """

    def __init__(self, cls: Any, version: int, sysid: int, compid: int) -> None:
        chars = cls.unpacker.format.lstrip("<")
        if len(chars) != len(cls.ordered_fieldnames) or any(cls.array_lengths):
            raise ValueError(f"{cls.msgname}: array fields are not supported")
        self.cls = cls
        self.name = cls.msgname
        self.dtype = np.dtype([(n, _FMT[c]) for n, c in zip(cls.ordered_fieldnames, chars,
                                                              strict=True)])
        self.msgid, self.crc_extra = int(cls.id), int(cls.crc_extra)
        self.version, self.sysid, self.compid = version, sysid, compid

    def records(self, m: int) -> np.ndarray:
        return np.zeros(m, dtype=self.dtype)

    def encode(self, rec: np.ndarray, seq: np.ndarray) -> list[bytes]:
        m = rec.shape[0]
        size = self.dtype.itemsize
        pay = rec.view(np.uint8).reshape(m, size)
        if self.version == 2:
            nz = pay != 0
            last = size - np.argmax(nz[:, ::-1], axis=1)
            lens = np.where(nz.any(axis=1), last, 1)
            hl = 10
        else:
            lens = np.full(m, size)
            hl = 6
        out: list[bytes] = [b""] * m
        extra = bytes([self.crc_extra])
        if _mcrf4xx is not None and m <= 8:
            # few packets (real-time pacing hands one sample at a time): plain bytes work
            # beats numpy's per-call overhead
            raw = pay.tobytes()
            v2 = self.version == 2
            for k in range(m):
                body = raw[k * size:(k + 1) * size]
                if v2:
                    body = body.rstrip(b"\x00") or body[:1]
                    head = _HDR2.pack(0xFD, len(body), 0, 0, int(seq[k]), self.sysid,
                                      self.compid, self.msgid & 0xFFFF, self.msgid >> 16)
                else:
                    head = _HDR1.pack(0xFE, size, int(seq[k]), self.sysid, self.compid,
                                      self.msgid)
                pkt = head + body
                out[k] = pkt + _mcrf4xx(pkt[1:] + extra, 0xFFFF).to_bytes(2, "little")
            return out
        for ln in np.unique(lens).tolist():
            rows = np.flatnonzero(lens == ln)
            g = rows.size
            w = hl + ln
            buf = np.zeros((g, w), dtype=np.uint8)
            if self.version == 2:
                buf[:, 0] = 0xFD
                buf[:, 1] = ln
                buf[:, 4] = seq[rows]
                buf[:, 5] = self.sysid
                buf[:, 6] = self.compid
                buf[:, 7] = self.msgid & 0xFF
                buf[:, 8] = (self.msgid >> 8) & 0xFF
                buf[:, 9] = self.msgid >> 16
            else:
                buf[:, 0] = 0xFE
                buf[:, 1] = ln
                buf[:, 2] = seq[rows]
                buf[:, 3] = self.sysid
                buf[:, 4] = self.compid
                buf[:, 5] = self.msgid
            buf[:, hl:] = pay[rows, :ln]
            raw = buf.tobytes()
            if _mcrf4xx is not None:
                # one C call per packet (fastcrc, a pymavlink dependency)
                for k, r in enumerate(rows.tolist()):
                    pkt = raw[k * w:(k + 1) * w]
                    crc = _mcrf4xx(pkt[1:] + extra, 0xFFFF)
                    out[r] = pkt + crc.to_bytes(2, "little")
            else:
                crc = x25_crc(buf[:, 1:], self.crc_extra)
                lo, hi = (crc & 0xFF).tolist(), (crc >> 8).tolist()
                for k, r in enumerate(rows.tolist()):
                    out[r] = raw[k * w:(k + 1) * w] + bytes((lo[k], hi[k]))
        return out


class _PymavlinkCodec(_FastCodec):
    """Reference path: one pymavlink message object and ``pack`` per message (slow)."""

    def __init__(self, cls: Any, version: int, sysid: int, compid: int, mav: Any) -> None:
        super().__init__(cls, version, sysid, compid)
        self.mav = mav

    def encode(self, rec: np.ndarray, seq: np.ndarray) -> list[bytes]:
        names = self.cls.fieldnames
        out = []
        for row, sq in zip(rec.tolist(), seq.tolist(), strict=True):
            values = dict(zip(self.dtype.names, row, strict=True))
            self.mav.seq = sq
            out.append(self.cls(*[values[n] for n in names]).pack(self.mav))
        return out


# ---------------------------------------------------------------- the sink
@dataclass
class _Stream:
    name: str
    rate_hz: float | None
    decimator: Decimator
    codec: _FastCodec
    order: int


class MavlinkSink(ImuSink):
    """Emulates a MAVLink IMU component. See the module docstring for targets and units."""

    section = "mavlink"

    def __init__(self, target: str, options: dict[str, Any]) -> None:
        super().__init__(target, options)
        kind, rest, query = _split_target(target)
        opts: dict[str, Any] = {k: v for k, v in options.items()}
        opts.update(query)
        unknown = sorted(set(opts) - set(_OPTIONS))
        if unknown:
            raise UsageError(f"unknown mavlink option {unknown[0]!r} "
                             f"(known: {', '.join(k for k in _OPTIONS if _OPTIONS[k])})")
        self.kind = kind or "tlog"
        self.message_spec = parse_messages(opts.get("messages", "RAW_IMU"))
        self.sysid = _as_int("sysid", opts.get("sysid", 1), 1, 255)
        self.compid = _as_int("compid", opts.get("compid", MAV_COMP_ID_IMU), 0, 255)
        self.version = _as_int("version", opts.get("version", 2), 1, 2)
        self.heartbeat_hz = _as_float("heartbeat", opts.get("heartbeat", 1.0))
        self.imu_id = _as_int("imu_id", opts.get("imu_id", 0), 0, 255)
        temp = opts.get("temperature", None)
        self.temperature_c = (None if temp is None or str(temp).lower() in ("", "none")
                              else _as_float("temperature", temp, lo=-273.15))
        self.decimation = str(opts.get("decimation", "mean")).lower()
        if self.decimation not in ("mean", "last"):
            raise UsageError(f"mavlink option decimation must be 'mean' or 'last', "
                             f"got {self.decimation!r}")
        self.signal = str(opts.get("signal", "meas")).lower()
        if self.signal not in ("meas", "true"):
            raise UsageError(f"mavlink option signal must be 'meas' or 'true', got {self.signal!r}")
        wait = opts.get("wait", None)
        wait_s = None if wait is None or str(wait).lower() in ("", "none", "forever") \
            else _as_float("wait", wait)
        timeout = _as_float("timeout", opts.get("timeout", 5.0))
        if timeout <= 0:
            raise UsageError("mavlink option timeout must be > 0 s")
        baud = _as_int("baud", opts.get("baud", 115200), 50, 100_000_000)
        self.encoder = str(opts.get("encoder", "fast")).lower()
        if self.encoder not in ("fast", "pymavlink"):
            raise UsageError(f"mavlink option encoder must be 'fast' or 'pymavlink', "
                             f"got {self.encoder!r}")
        overwrite = bool(options.get("overwrite", False))
        if self.kind == "tlog":
            if not rest:
                raise UsageError(f"{target!r}: empty file name")
            self.transport: _Transport = _TlogFile(rest, overwrite)
        elif self.kind == "serial":
            device = rest[2:] if rest.startswith("//") else rest
            if not device:
                raise UsageError(f"{target!r}: expected mavlink+serial:///dev/ttyX?baud=N")
            self.transport = _Serial(device, baud, timeout, target)
        else:
            host, port = _host_port(self.kind, rest, target)
            if self.kind == "udpout":
                self.transport = _UdpOut(host, port, target)
            elif self.kind == "udpin":
                self.transport = _UdpIn(host, port, target, wait_s)
            elif self.kind == "tcp":
                self.transport = _TcpOut(host, port, target, timeout)
            else:
                self.transport = _TcpIn(host, port, target, wait_s)
        self.dialect: Any = None
        self.sent: dict[str, int] = {}
        self._opened = False

    # -------------------------------------------------------------- ImuSink
    def open(self, info: RunInfo) -> None:
        d = self.dialect = _load_dialect(self.version)
        mav = d.MAVLink(None, srcSystem=self.sysid, srcComponent=self.compid)

        def codec(cls: Any) -> _FastCodec:
            if self.encoder == "pymavlink":
                return _PymavlinkCodec(cls, self.version, self.sysid, self.compid, mav)
            return _FastCodec(cls, self.version, self.sysid, self.compid)

        classes = {
            "RAW_IMU": d.MAVLink_raw_imu_message,
            "SCALED_IMU": d.MAVLink_scaled_imu_message,
            "SCALED_IMU2": d.MAVLink_scaled_imu2_message,
            "SCALED_IMU3": d.MAVLink_scaled_imu3_message,
            "HIGHRES_IMU": d.MAVLink_highres_imu_message,
            "HIL_SENSOR": d.MAVLink_hil_sensor_message,
        }
        self.imu_rate_hz = float(info.imu_rate_hz)
        self.streams: list[_Stream] = []
        for order, (name, hz) in enumerate(self.message_spec):
            if hz is not None and hz > self.imu_rate_hz * (1 + 1e-9):
                raise UsageError(f"rate {hz:g} Hz for {name} exceeds the IMU rate "
                                 f"{self.imu_rate_hz:g} Hz")
            rate = None if hz is None or abs(hz - self.imu_rate_hz) <= 1e-9 * hz else hz
            self.streams.append(_Stream(name, rate, Decimator(rate, 7), codec(classes[name]),
                                        order))
        self._any_decimated = any(st.rate_hz is not None for st in self.streams)
        self.heartbeat = Ticker(self.heartbeat_hz) if self.heartbeat_hz > 0 else None
        self.hb_codec = codec(d.MAVLink_heartbeat_message)
        # the run's virtual GNSS (--gnss), one GPS_RAW_INT per fix
        self.gps_codec = codec(d.MAVLink_gps_raw_int_message) if "gnss_valid" in info.extra_fields else None
        self.sent = {s.name: 0 for s in self.streams}
        self.sent["HEARTBEAT"] = 0
        if self.gps_codec is not None:
            self.sent["GPS_RAW_INT"] = 0
        self._seq = 0
        self._temp_c = to_cdegc(self.temperature_c)
        self._fields = UPDATED_ACC_GYRO | (UPDATED_TEMPERATURE if self.temperature_c is not None
                                           else 0)
        if isinstance(self.transport, _Serial):
            self._check_serial_capacity()
        self.transport.open()
        self._opened = True

    def _check_serial_capacity(self) -> None:
        """Warn when the chosen messages need more than the serial link carries (8N1: 10 bits
        per byte); the writes would then fall behind and time out."""
        hdr = 12 if self.version == 2 else 8
        need = sum((hdr + st.codec.dtype.itemsize) * (st.rate_hz or self.imu_rate_hz)
                   for st in self.streams)
        need += (hdr + self.hb_codec.dtype.itemsize) * self.heartbeat_hz
        cap = self.transport.baud / 10.0  # type: ignore[attr-defined]
        if need > 0.9 * cap:
            log.warning("%s: the messages need about %.0f bytes/s but %d baud carries %.0f "
                        "bytes/s; lower the rates (messages=NAME:HZ) or raise the baud rate",
                        self.target, need, self.transport.baud, cap)  # type: ignore[attr-defined]

    def write(self, chunk: ImuChunk) -> None:
        n = len(chunk)
        if n == 0:
            return
        sig = chunk.meas if self.signal == "meas" else chunk.true
        if not (np.all(np.isfinite(sig.f_ibI_bI)) and np.all(np.isfinite(sig.omega_ibI_bI))):
            bad = int(np.flatnonzero(~np.isfinite(sig.f_ibI_bI).all(1)
                                     | ~np.isfinite(sig.omega_ibI_bI).all(1))[0])
            raise SinkError(f"mavlink: non-finite IMU value at t = {chunk.t_s[bad]:.6f} s")
        t_s = np.asarray(chunk.t_s, dtype=float)
        t_us = (chunk.time_ns() + 500) // 1000
        values = (np.concatenate([sig.dv_ibI_bI, sig.dtheta_ibI_bI, chunk.dt_s[:, None]], axis=1)
                  if self._any_decimated else None)
        # (codec, records, sample indices, order within a sample)
        groups: list[tuple[_FastCodec, np.ndarray, np.ndarray, int]] = []
        if self.heartbeat is not None:
            hb_idx = self.heartbeat.due(t_s, chunk.segment)
            if hb_idx.size:
                rec = self.hb_codec.records(hb_idx.size)
                rec["type"] = MAV_TYPE_IMU
                rec["autopilot"] = MAV_AUTOPILOT_INVALID
                rec["system_status"] = MAV_STATE_ACTIVE
                rec["mavlink_version"] = 3
                groups.append((self.hb_codec, rec, hb_idx, -1))
        if self.gps_codec is not None and "gnss_valid" in chunk.extra:
            gps_idx = np.flatnonzero(np.asarray(chunk.extra["gnss_valid"], dtype=bool))
            if gps_idx.size:
                groups.append((self.gps_codec, self._gps_records(chunk, gps_idx), gps_idx, len(self.streams)))
        every = np.arange(n)
        cache: dict[str, Any] = {}  # scaled values shared by the full-rate streams
        for st in self.streams:
            if st.rate_hz is None:  # every sample: no decimation work
                idx, f, w = every, sig.f_ibI_bI, sig.omega_ibI_bI
                shared = cache
            else:
                assert values is not None
                idx, sums = st.decimator.step(t_s, values, chunk.segment)
                if idx.size == 0:
                    continue
                if self.decimation == "last":
                    f, w = sig.f_ibI_bI[idx], sig.omega_ibI_bI[idx]
                else:
                    dt = sums[:, 6:7]
                    f, w = sums[:, 0:3] / dt, sums[:, 3:6] / dt
                shared = {}
            groups.append((st.codec, self._records(st, idx, f, w, t_s, t_us, shared), idx,
                           st.order))
        if not groups:
            return
        all_idx = np.concatenate([g[2] for g in groups])
        all_ord = np.concatenate([np.full(g[2].size, g[3]) for g in groups])
        perm = np.lexsort((all_ord, all_idx))  # time order, then the configured order
        total = perm.size
        rank = np.empty(total, dtype=np.int64)
        rank[perm] = np.arange(total)
        seq = ((self._seq + rank) & 0xFF).astype(np.uint8)
        self._seq = (self._seq + total) & 0xFF
        packets: list[bytes] = []
        off = 0
        for cdc, rec, idx, _ in groups:
            packets += cdc.encode(rec, seq[off:off + idx.size])
            off += idx.size
            self.sent[cdc.name] += int(idx.size)
        ordered = [packets[p] for p in perm.tolist()]
        self.transport.send(ordered, t_us[all_idx[perm]].tolist())

    def _gps_records(self, chunk: ImuChunk, idx: np.ndarray) -> np.ndarray:
        """GPS_RAW_INT of the virtual fixes delivered at samples ``idx``: time of validity,
        lat/lon 1e7 deg, alt and alt_ellipsoid mm (heights are ellipsoidal: no geoid model),
        ground speed cm/s, course cdeg (UINT16_MAX below 0.1 m/s), eph/epv unknown."""
        assert self.gps_codec is not None
        ex = chunk.extra
        rec = self.gps_codec.records(idx.size)
        t_valid = np.asarray(ex["gnss_t_valid_s"], dtype=float)[idx]
        rec["time_usec"] = (np.int64(chunk.t0_ns) + np.round(t_valid * 1e9).astype(np.int64) + 500) // 1000
        rec["fix_type"] = 3
        rec["lat"] = np.round(np.degrees(np.asarray(ex["gnss_lat_rad"])[idx]) * 1e7)
        rec["lon"] = np.round(np.degrees(np.asarray(ex["gnss_lon_rad"])[idx]) * 1e7)
        alt_mm = np.round(np.asarray(ex["gnss_h_m"], dtype=float)[idx] * 1e3)
        rec["alt"] = alt_mm
        rec["alt_ellipsoid"] = alt_mm
        rec["vel"], rec["cog"] = gps_velocity_fields(np.asarray(ex["gnss_v_n"], dtype=float)[idx])
        rec["eph"] = 65535
        rec["epv"] = 65535
        rec["satellites_visible"] = np.clip(np.asarray(ex["gnss_n_sat"])[idx], 0, 254)
        return rec

    def _records(self, st: _Stream, idx: np.ndarray, f: np.ndarray, w: np.ndarray,
                 t_s: np.ndarray, t_us: np.ndarray, shared: dict[str, Any]) -> np.ndarray:
        """Fill the message records of one stream; ``shared`` caches the scaled integers and
        stamps between streams that use the same samples."""
        rec = st.codec.records(idx.size)
        names = rec.dtype.names or ()
        if st.name in ("RAW_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3"):
            if "ints" not in shared:
                shared["ints"] = (to_mg(f), to_mrad(w))
            acc, gyr = shared["ints"]
            if st.name == "RAW_IMU":
                rec["time_usec"] = t_us[idx]
            else:
                if "ms" not in shared:
                    shared["ms"] = (np.clip(np.rint(t_s[idx] * 1000.0), 0, 2**63 - 1)
                                    .astype(np.int64) & 0xFFFFFFFF)
                rec["time_boot_ms"] = shared["ms"]
            if "temperature" in names:
                rec["temperature"] = self._temp_c
        else:
            acc, gyr = f, w
            rec["time_usec"] = t_us[idx]
            rec["temperature"] = (float(self.temperature_c) if self.temperature_c is not None
                                  else 0.0)
            rec["fields_updated"] = self._fields
        for k, ax in enumerate("xyz"):
            rec[f"{ax}acc"] = acc[:, k]
            rec[f"{ax}gyro"] = gyr[:, k]
        if "id" in names:
            rec["id"] = self.imu_id
        return rec

    def close(self, status: str) -> str | None:
        if not self._opened:
            return None
        self._opened = False
        where = self.transport.close(status)
        if status == "failed":
            return None
        total = sum(self.sent.values())
        detail = ", ".join(f"{k} {v}" for k, v in self.sent.items() if v)
        note = ""
        dropped = int(getattr(self.transport, "dropped", 0))
        refused = int(getattr(self.transport, "refused", 0))
        if dropped:
            note += f"; {dropped} dropped while no peer was connected"
        if refused:
            note += f"; {refused} refused (nothing listening on the port)"
        return f"mavlink: {total} messages ({detail}) to {where or self.transport.label}{note}"
