"""MAVLink sink: pymavlink decodes every message type and gives back the run's values."""

from __future__ import annotations

import os
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agisim_replay.errors import SinkError, UsageError
from agisim_replay.plugins import make_sink
from agisim_replay.records import (
    GimbalGeometry,
    ImuChunk,
    ImuSignals,
    PoseTruth,
    RunInfo,
    concat_chunks,
)

from helpers.net import free_port

pymavlink = pytest.importorskip("pymavlink")
from pymavlink.dialects.v10 import common as mav1  # noqa: E402
from pymavlink.dialects.v20 import common as mav2  # noqa: E402

G0 = 9.80665
T0_NS = 1_700_000_000_123_456_789


def _pose(n: int) -> PoseTruth:
    z = np.zeros(n)
    return PoseTruth(z, z, z, np.zeros((n, 3)), np.broadcast_to(np.eye(3), (n, 3, 3)).copy(),
                     np.zeros((n, 3)))


def make_chunk(n: int, rate: float, k0: int = 0, seed: int = 0, segment: int = 0,
               t_offset: float = 0.0, big: bool = False) -> ImuChunk:
    """A level IMU at rest plus oscillations and noise (FRD: z reads about -g)."""
    rng = np.random.default_rng(seed + k0)
    dt = np.full(n, 1.0 / rate)
    t = t_offset + (k0 + 1 + np.arange(n)) / rate
    f = np.column_stack([0.3 * np.sin(2 * np.pi * 1.3 * t), 0.2 * np.cos(2 * np.pi * 0.7 * t),
                         -G0 + 0.05 * np.sin(2 * np.pi * 3 * t)]) + rng.normal(0, 0.02, (n, 3))
    w = np.column_stack([0.4 * np.sin(2 * np.pi * 0.25 * t), 0.2 * np.sin(2 * np.pi * t / 6),
                         0.1 * np.sin(2 * np.pi * t / 10)]) + rng.normal(0, 0.003, (n, 3))
    if big:  # beyond int16 in mG / mrad s^-1: must clamp, not wrap
        f[::7, 0] = 400.0
        f[1::7, 1] = -400.0
        w[::5, 2] = 40.0
        w[1::5, 2] = -40.0
    meas = ImuSignals(f, w, f * dt[:, None], w * dt[:, None])
    true = ImuSignals(f * 0.5, w * 0.5, f * 0.5 * dt[:, None], w * 0.5 * dt[:, None])
    return ImuChunk(T0_NS, t, dt, meas, true, _pose(n), _pose(n), np.zeros((n, 3)), segment)


def make_info(rate: float) -> RunInfo:
    return RunInfo(T0_NS, rate, GimbalGeometry(), {}, 0, {"name": "test"},
                   np.full(3, 0.02), np.full(3, 0.003), "test")


def run_sink(target: str, chunks: list[ImuChunk], rate: float, **opts: object) -> str | None:
    sink = make_sink(target, {"overwrite": False, "quiet": True, **opts})
    sink.open(make_info(rate))
    try:
        for c in chunks:
            sink.write(c)
    except BaseException:
        sink.close("failed")
        raise
    return sink.close("ok")


def read_tlog(path: Path, dialect=mav2) -> list[tuple[int, object]]:
    """Parse a tlog with pymavlink's own tlog reader: (timestamp µs, message)."""
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    while True:
        m = mlog.recv_match()
        if m is None:
            break
        out.append((round(m._timestamp * 1e6), m))
    return out


def raw_tlog(path: Path) -> list[tuple[int, bytes]]:
    """Independent split of a tlog: 8-byte big-endian µs stamp, then one MAVLink packet."""
    data = path.read_bytes()
    out, i = [], 0
    while i < len(data):
        stamp = int.from_bytes(data[i:i + 8], "big")
        i += 8
        magic = data[i]
        if magic == 0xFD:
            n = 10 + data[i + 1] + 2
        else:
            assert magic == 0xFE
            n = 6 + data[i + 1] + 2
        out.append((stamp, data[i:i + n]))
        i += n
    return out


def expected_ints(chunk: ImuChunk) -> tuple[np.ndarray, np.ndarray]:
    """mG and mrad/s as documented: round to nearest, clamp to int16 (computed here anew)."""
    f = chunk.meas.f_ibI_bI * 1000.0 / G0
    w = chunk.meas.omega_ibI_bI * 1000.0
    return (np.clip(np.round(f), -32768, 32767).astype(int),
            np.clip(np.round(w), -32768, 32767).astype(int))


RATE = 400.0


@pytest.fixture
def chunks() -> list[ImuChunk]:
    # 3 s in uneven chunks (chunk boundaries must not matter)
    sizes = [1, 399, 250, 350, 200]
    out, k = [], 0
    for s in sizes:
        out.append(make_chunk(s, RATE, k0=k))
        k += s
    return out


def test_tlog_all_message_types_values(tmp_path: Path, chunks: list[ImuChunk]) -> None:
    path = tmp_path / "imu.tlog"
    msg = run_sink(f"{path}?messages=RAW_IMU,SCALED_IMU,SCALED_IMU2,SCALED_IMU3,HIGHRES_IMU,"
                   "HIL_SENSOR&temperature=36.5&imu_id=2&sysid=7&compid=201", chunks, RATE)
    assert msg and str(path) in msg
    assert not (tmp_path / "imu.tlog.partial").exists()
    all_ = concat_chunks(chunks)
    n = len(all_)
    acc, gyr = expected_ints(all_)
    t_us = (T0_NS + np.round(all_.t_s * 1e9).astype(np.int64) + 500) // 1000
    msgs = read_tlog(path)
    by_type: dict[str, list] = {}
    for stamp, m in msgs:
        by_type.setdefault(m.get_type(), []).append((stamp, m))
        assert m.get_srcSystem() == 7 and m.get_srcComponent() == 201
        assert m.get_msgbuf()[0] == 0xFD  # MAVLink 2 by default
    for name in ("RAW_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3"):
        got = by_type[name]
        assert len(got) == n
        ax = np.array([[m.xacc, m.yacc, m.zacc] for _, m in got])
        gx = np.array([[m.xgyro, m.ygyro, m.zgyro] for _, m in got])
        np.testing.assert_array_equal(ax, acc)
        np.testing.assert_array_equal(gx, gyr)
        assert all(m.temperature == 3650 for _, m in got)
        # at rest, level, FRD: accelerometer z reads about -1 g = -1000 mG
        assert abs(np.median(ax[:, 2]) + 1000) < 10
        if name == "RAW_IMU":
            assert [m.id for _, m in got] == [2] * n
            np.testing.assert_array_equal([m.time_usec for _, m in got], t_us)
        else:
            np.testing.assert_array_equal([m.time_boot_ms for _, m in got],
                                          np.round(all_.t_s * 1000).astype(int))
    for name in ("HIGHRES_IMU", "HIL_SENSOR"):
        got = by_type[name]
        assert len(got) == n
        fx = np.array([[m.xacc, m.yacc, m.zacc] for _, m in got])
        wx = np.array([[m.xgyro, m.ygyro, m.zgyro] for _, m in got])
        # float32 on the wire: relative rounding 2^-24
        np.testing.assert_allclose(fx, all_.meas.f_ibI_bI, rtol=2**-23, atol=0)
        np.testing.assert_allclose(wx, all_.meas.omega_ibI_bI, rtol=2**-23, atol=1e-30)
        assert all(m.fields_updated == 0x3F | 0x1000 for _, m in got)
        assert all(m.id == 2 for _, m in got)
        assert all(abs(m.temperature - 36.5) < 1e-5 for _, m in got)
        np.testing.assert_array_equal([m.time_usec for _, m in got], t_us)
    # tlog stamps are the stream clock of each packet's sample
    np.testing.assert_array_equal([s for s, _ in by_type["RAW_IMU"]], t_us)
    # HEARTBEAT at 1 Hz of stream time: first sample, then each whole second (t = 1, 2, 3 s)
    hb = by_type["HEARTBEAT"]
    assert len(hb) == 1 + int(np.floor(all_.t_s[-1] + 1e-9))
    assert all(m.type == mav2.MAV_TYPE_IMU and m.autopilot == mav2.MAV_AUTOPILOT_INVALID
               for _, m in hb)
    # sequence numbers increase by one per packet across the whole stream
    seqs = [m.get_seq() for _, m in msgs]
    assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:], strict=False))
    # our independent splitter agrees with pymavlink on packet count and time order
    raw = raw_tlog(path)
    assert len(raw) == len(msgs)
    assert all(a[0] <= b[0] for a, b in zip(raw, raw[1:], strict=False))


def test_default_raw_imu_at_imu_rate_and_clamping(tmp_path: Path) -> None:
    chunk = make_chunk(400, RATE, big=True)
    path = tmp_path / "big.tlog"
    run_sink(str(path), [chunk], RATE)
    msgs = read_tlog(path)
    types = {m.get_type() for _, m in msgs}
    assert types == {"RAW_IMU", "HEARTBEAT"}
    raw = [m for _, m in msgs if m.get_type() == "RAW_IMU"]
    assert len(raw) == 400
    ax = np.array([[m.xacc, m.yacc, m.zacc] for m in raw])
    gz = np.array([m.zgyro for m in raw])
    assert ax[::7, 0].min() == 32767 and ax[1::7, 1].max() == -32768
    assert gz[::5].min() == 32767 and gz[1::5].max() == -32768
    assert all(m.temperature == 0 for m in raw)  # not provided by default
    acc, gyr = expected_ints(chunk)
    np.testing.assert_array_equal(ax, acc)


def test_decimated_rates_average_over_interval(tmp_path: Path, chunks: list[ImuChunk]) -> None:
    path = tmp_path / "dec.tlog"
    run_sink(f"{path}?messages=RAW_IMU:100,HIGHRES_IMU:50", chunks, RATE)
    all_ = concat_chunks(chunks)
    by = {}
    for _, m in read_tlog(path):
        by.setdefault(m.get_type(), []).append(m)
    for name, hz in (("RAW_IMU", 100), ("HIGHRES_IMU", 50)):
        got = by[name]
        # a sample is due at each new multiple of 1/hz: samples 1..1200 at 400 Hz -> t=k/400
        b = np.floor(all_.t_s * hz + 1e-6)
        due = np.flatnonzero(np.r_[True, b[1:] != b[:-1]])
        assert len(got) == len(due)
        starts = np.r_[0, due[:-1] + 1]
        f = np.array([all_.meas.dv_ibI_bI[s:e + 1].sum(0) / all_.dt_s[s:e + 1].sum()
                      for s, e in zip(starts, due, strict=True)])
        if name == "RAW_IMU":
            got_f = np.array([[m.xacc, m.yacc, m.zacc] for m in got]) * G0 / 1000
            # integer mG: within half an LSB (plus fp slack)
            assert np.abs(got_f - f).max() <= 0.5 * G0 / 1000 + 1e-9
        else:
            got_f = np.array([[m.xacc, m.yacc, m.zacc] for m in got])
            np.testing.assert_allclose(got_f, f, rtol=2**-23)


def test_mavlink1_drops_extension_fields(tmp_path: Path, chunks: list[ImuChunk]) -> None:
    path = tmp_path / "v1.tlog"
    run_sink(f"{path}?version=1&messages=RAW_IMU,HIGHRES_IMU", chunks[:2], RATE)
    raw = raw_tlog(path)
    assert all(p[0] == 0xFE for _, p in raw)
    # v1 payloads are exactly the base fields, no extensions, no trimming: RAW_IMU
    # uint64 + 9 int16 = 26 bytes (without id/temperature), HIGHRES_IMU uint64 + 13 float +
    # uint16 = 62 bytes (without id)
    lens = {p[5]: p[1] for _, p in raw}
    assert lens[27] == 8 + 9 * 2 and lens[105] == 8 + 13 * 4 + 2
    mav = mav1.MAVLink(None)
    msgs = [mav.decode(bytearray(p)) for _, p in raw]
    acc, _ = expected_ints(concat_chunks(chunks[:2]))
    got = np.array([[m.xacc, m.yacc, m.zacc] for m in msgs if m.get_type() == "RAW_IMU"])
    np.testing.assert_array_equal(got, acc)


def test_tlog_refuses_overwrite_and_failed_leaves_nothing(tmp_path: Path) -> None:
    path = tmp_path / "x.tlog"
    path.write_bytes(b"old")
    sink = make_sink(str(path), {"overwrite": False, "quiet": True})
    with pytest.raises(SinkError, match="exists"):
        sink.open(make_info(RATE))
    assert path.read_bytes() == b"old"
    sink = make_sink(str(path), {"overwrite": True, "quiet": True})
    sink.open(make_info(RATE))
    sink.write(make_chunk(10, RATE))
    assert sink.close("failed") is None
    assert path.read_bytes() == b"old" and not Path(str(path) + ".partial").exists()
    sink = make_sink(str(path), {"overwrite": True, "quiet": True})
    sink.open(make_info(RATE))
    sink.write(make_chunk(10, RATE))
    sink.close("interrupted")  # Ctrl-C still finalises a valid file
    assert len(read_tlog(path)) == 11


@pytest.mark.parametrize("query,match", [
    ("foo=1", "unknown mavlink option 'foo'"),
    ("messages=RAW_IMU:abc", "must be a number"),
    ("messages=ATTITUDE", "unknown MAVLink IMU message"),
    ("sysid=0", r"sysid must be in 1\.\.255"),
    ("version=3", "version must be in"),
    ("decimation=median", "decimation"),
])
def test_bad_options(tmp_path: Path, query: str, match: str) -> None:
    with pytest.raises(UsageError, match=match):
        make_sink(f"{tmp_path / 'a.tlog'}?{query}", {"overwrite": False, "quiet": True})


def test_rate_above_imu_rate_is_usage_error(tmp_path: Path) -> None:
    sink = make_sink(f"{tmp_path / 'a.tlog'}?messages=RAW_IMU:1000", {"overwrite": False,
                                                                      "quiet": True})
    with pytest.raises(UsageError, match="exceeds the IMU rate"):
        sink.open(make_info(RATE))


def test_config_options_table(tmp_path: Path) -> None:
    # options may come from the config section instead of the URL, as lists/dicts
    path = tmp_path / "c.tlog"
    run_sink(str(path), [make_chunk(40, RATE)], RATE, messages={"SCALED_IMU2": None},
             heartbeat=0)
    assert {m.get_type() for _, m in read_tlog(path)} == {"SCALED_IMU2"}


# ---------------------------------------------------------------- network
def _decode_stream(data: bytes) -> list:
    mav = mav2.MAVLink(None)
    mav.robust_parsing = False
    msgs = mav.parse_buffer(data) or []
    return msgs


def _check_values(msgs: list, chunks: list[ImuChunk]) -> None:
    raw = [m for m in msgs if m.get_type() == "RAW_IMU"]
    hr = [m for m in msgs if m.get_type() == "HIGHRES_IMU"]
    all_ = concat_chunks(chunks)
    acc, gyr = expected_ints(all_)
    np.testing.assert_array_equal([[m.xacc, m.yacc, m.zacc] for m in raw], acc)
    np.testing.assert_array_equal([[m.xgyro, m.ygyro, m.zgyro] for m in raw], gyr)
    np.testing.assert_allclose([[m.xgyro, m.ygyro, m.zgyro] for m in hr],
                               all_.meas.omega_ibI_bI, rtol=2**-23)
    assert sum(m.get_type() == "HEARTBEAT" for m in msgs) >= 1


def test_udpout_listener_decodes(chunks: list[ImuChunk]) -> None:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    rx.bind(("127.0.0.1", 0))
    port = rx.getsockname()[1]
    rx.settimeout(0.2)
    got: list[bytes] = []
    stop = threading.Event()

    def reader() -> None:
        while not stop.is_set():
            try:
                got.append(rx.recv(65536))
            except TimeoutError:
                continue

    th = threading.Thread(target=reader)
    th.start()
    try:
        run_sink(f"mavlink+udpout://127.0.0.1:{port}?messages=RAW_IMU,HIGHRES_IMU", chunks, RATE)
        time.sleep(0.3)
    finally:
        stop.set()
        th.join()
        rx.close()
    msgs = []
    for d in got:  # one packet per datagram
        ms = _decode_stream(d)
        assert len(ms) == 1
        msgs += ms
    _check_values(msgs, chunks)


def _tcp_reader(sock: socket.socket, out: list[bytes]) -> None:
    while True:
        d = sock.recv(65536)
        if not d:
            return
        out.append(d)


def test_tcp_client_to_listener(chunks: list[ImuChunk]) -> None:
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    data: list[bytes] = []

    def serve() -> None:
        conn, _ = srv.accept()
        _tcp_reader(conn, data)
        conn.close()

    th = threading.Thread(target=serve)
    th.start()
    run_sink(f"mavlink+tcp://127.0.0.1:{port}?messages=RAW_IMU,HIGHRES_IMU", chunks, RATE)
    th.join(5)
    srv.close()
    _check_values(_decode_stream(b"".join(data)), chunks)


def test_tcpin_serves_client(chunks: list[ImuChunk]) -> None:
    port = free_port(socket.SOCK_STREAM)
    data: list[bytes] = []

    def client() -> None:
        for _ in range(100):
            try:
                c = socket.create_connection(("127.0.0.1", port))
                break
            except ConnectionRefusedError:
                time.sleep(0.02)
        _tcp_reader(c, data)
        c.close()

    th = threading.Thread(target=client)
    th.start()
    run_sink(f"mavlink+tcpin://127.0.0.1:{port}?messages=RAW_IMU,HIGHRES_IMU&wait=5", chunks,
             RATE)
    th.join(5)
    _check_values(_decode_stream(b"".join(data)), chunks)


def test_udpin_answers_peer(chunks: list[ImuChunk]) -> None:
    port = free_port(socket.SOCK_DGRAM)
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    peer.bind(("127.0.0.1", 0))
    sink = make_sink(f"mavlink+udpin://127.0.0.1:{port}?messages=RAW_IMU,HIGHRES_IMU&wait=5",
                     {"overwrite": False, "quiet": True})

    def hello() -> None:  # a GCS announces itself with a heartbeat
        time.sleep(0.1)
        gcs = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
        peer.sendto(gcs.heartbeat_encode(6, 8, 0, 0, 0).pack(gcs), ("127.0.0.1", port))

    th = threading.Thread(target=hello)
    th.start()
    sink.open(make_info(RATE))
    th.join()
    for c in chunks:
        sink.write(c)
    sink.close("ok")
    peer.settimeout(0.5)
    msgs = []
    try:
        while True:
            msgs += _decode_stream(peer.recv(65536))
    except TimeoutError:
        pass
    peer.close()
    _check_values(msgs, chunks)


def test_serial_pty(chunks: list[ImuChunk]) -> None:
    pytest.importorskip("serial")
    master, slave = os.openpty()
    data: list[bytes] = []
    stop = threading.Event()

    def reader() -> None:
        import select as sel
        while not stop.is_set() or sel.select([master], [], [], 0)[0]:
            r, _, _ = sel.select([master], [], [], 0.1)
            if r:
                data.append(os.read(master, 65536))

    th = threading.Thread(target=reader)
    th.start()
    try:
        run_sink(f"mavlink+serial://{os.ttyname(slave)}?baud=921600&messages=RAW_IMU,HIGHRES_IMU",
                 chunks[:2], RATE)
        time.sleep(0.2)
    finally:
        stop.set()
        th.join()
        os.close(slave)
        os.close(master)
    _check_values(_decode_stream(b"".join(data)), chunks[:2])


# ---------------------------------------------------------------- bad peers
def test_tcp_connection_refused_one_line() -> None:
    port = free_port(socket.SOCK_STREAM)
    sink = make_sink(f"mavlink+tcp://127.0.0.1:{port}", {"overwrite": False, "quiet": True})
    with pytest.raises(SinkError, match="connection refused") as ei:
        sink.open(make_info(RATE))
    assert "\n" not in str(ei.value)


@pytest.mark.parametrize("kind", ["udpout", "tcp"])
def test_unresolvable_host(monkeypatch: pytest.MonkeyPatch, kind: str) -> None:
    # no DNS traffic in tests: the resolver's failure is simulated
    def fail(*args: object, **kw: object) -> None:
        raise socket.gaierror(socket.EAI_NONAME, "Name or service not known")

    monkeypatch.setattr(socket, "getaddrinfo", fail)
    sink = make_sink(f"mavlink+{kind}://no-such-host.invalid:14550",
                     {"overwrite": False, "quiet": True})
    with pytest.raises(SinkError, match="cannot resolve host 'no-such-host.invalid'") as ei:
        sink.open(make_info(RATE))
    assert "\n" not in str(ei.value)


@pytest.mark.parametrize("kind,st", [("udpin", socket.SOCK_DGRAM), ("tcpin", socket.SOCK_STREAM)])
def test_port_in_use(kind: str, st: int) -> None:
    busy = socket.socket(socket.AF_INET, st)
    busy.bind(("127.0.0.1", 0))
    if st == socket.SOCK_STREAM:
        busy.listen(1)
    port = busy.getsockname()[1]
    try:
        sink = make_sink(f"mavlink+{kind}://127.0.0.1:{port}?wait=0",
                         {"overwrite": False, "quiet": True})
        with pytest.raises(SinkError, match=f"port {port} is already in use"):
            sink.open(make_info(RATE))
    finally:
        busy.close()


def test_peer_closes_tcp() -> None:
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    sink = make_sink(f"mavlink+tcp://127.0.0.1:{port}", {"overwrite": False, "quiet": True})
    sink.open(make_info(RATE))
    conn, _ = srv.accept()
    sink.write(make_chunk(10, RATE))
    conn.close()
    srv.close()
    time.sleep(0.05)
    with pytest.raises(SinkError, match="closed the connection") as ei:
        for k in range(50):
            sink.write(make_chunk(10, RATE, k0=10 * (k + 1)))
    assert "\n" not in str(ei.value)
    assert sink.close("failed") is None


def test_tcpin_no_client_times_out() -> None:
    port = free_port(socket.SOCK_STREAM)
    sink = make_sink(f"mavlink+tcpin://127.0.0.1:{port}?wait=0.2",
                     {"overwrite": False, "quiet": True})
    with pytest.raises(SinkError, match="no client connected within 0.2 s"):
        sink.open(make_info(RATE))


def test_serial_missing_device() -> None:
    pytest.importorskip("serial")
    sink = make_sink("mavlink+serial:///dev/does-not-exist?baud=57600",
                     {"overwrite": False, "quiet": True})
    with pytest.raises(SinkError, match="cannot open /dev/does-not-exist"):
        sink.open(make_info(RATE))


# ---------------------------------------------------------------- end to end (pipeline)
pipeline = pytest.importorskip("agisim_replay.pipeline")
EPOCH_NS = 1_700_000_000_000_000_000
ALL_TYPES = "RAW_IMU,SCALED_IMU,SCALED_IMU2,SCALED_IMU3,HIGHRES_IMU,HIL_SENSOR"


def _csv_columns(path: Path) -> dict[str, np.ndarray]:
    head = path.read_text().split("\n", 1)[0].split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {name: data[:, k] for k, name in enumerate(head)}


def _udp_listener() -> tuple[socket.socket, list[bytes], threading.Event, threading.Thread]:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.1)
    got: list[tuple[float, bytes]] = []
    stop = threading.Event()

    def reader() -> None:
        while not stop.is_set():
            try:
                d = rx.recv(65536)
                got.append((time.monotonic(), d))
            except TimeoutError:
                continue

    th = threading.Thread(target=reader)
    th.start()
    return rx, got, stop, th


def test_pipeline_udp_listener_matches_csv(tmp_path: Path) -> None:
    rx, got, stop, th = _udp_listener()
    port = rx.getsockname()[1]
    csv = tmp_path / "run.csv"
    try:
        cfg = pipeline.RunConfig(
            source=f"synthetic:turn?duration=2&epoch_ns={EPOCH_NS}",
            outputs=[str(csv), f"mavlink+udpout://127.0.0.1:{port}?messages={ALL_TYPES}"],
            imu_rate_hz=400.0, seed=3, chunk_s=0.5)
        res = pipeline.run(cfg)
        time.sleep(0.3)
    finally:
        stop.set()
        th.join()
        rx.close()
    assert res["status"] == "ok"
    col = _csv_columns(csv)
    n = len(col["t_s"])
    f = np.column_stack([col["f_x"], col["f_y"], col["f_z"]])
    w = np.column_stack([col["w_x"], col["w_y"], col["w_z"]])
    msgs = [m for _, d in got for m in _decode_stream(d)]
    by: dict[str, list] = {}
    for m in msgs:
        by.setdefault(m.get_type(), []).append(m)
    acc = np.clip(np.round(f * 1000 / G0), -32768, 32767)
    gyr = np.clip(np.round(w * 1000), -32768, 32767)
    t_us = (EPOCH_NS + np.round(col["t_s"] * 1e9).astype(np.int64) + 500) // 1000
    for name in ("RAW_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3"):
        ms = by[name]
        assert len(ms) == n
        np.testing.assert_array_equal([[m.xacc, m.yacc, m.zacc] for m in ms], acc)
        np.testing.assert_array_equal([[m.xgyro, m.ygyro, m.zgyro] for m in ms], gyr)
    np.testing.assert_array_equal([m.time_usec for m in by["RAW_IMU"]], t_us)
    for name in ("HIGHRES_IMU", "HIL_SENSOR"):
        ms = by[name]
        assert len(ms) == n
        np.testing.assert_allclose([[m.xacc, m.yacc, m.zacc] for m in ms], f, rtol=2**-23)
        np.testing.assert_allclose([[m.xgyro, m.ygyro, m.zgyro] for m in ms], w, rtol=2**-23)
        assert {m.fields_updated for m in ms} == {0x3F}
    assert len(by["HEARTBEAT"]) == 1 + int(np.floor(col["t_s"][-1] + 1e-9))


def test_pipeline_tlog_deterministic(tmp_path: Path) -> None:
    outs = []
    for k in range(2):
        p = tmp_path / f"r{k}.tlog"
        pipeline.run(pipeline.RunConfig(source="synthetic:straight?duration=1", outputs=[str(p)],
                                        imu_rate_hz=200.0, seed=5,
                                        sink_options={"mavlink": {"messages": "RAW_IMU,HIL_SENSOR"}}))
        outs.append(p.read_bytes())
    assert outs[0] == outs[1] and len(outs[0]) > 0


def test_pipeline_realtime_pacing_400hz() -> None:
    rx, got, stop, th = _udp_listener()
    port = rx.getsockname()[1]
    try:
        cfg = pipeline.RunConfig(source="synthetic:static?duration=0.5",
                                 outputs=[f"mavlink+udpout://127.0.0.1:{port}?heartbeat=0"],
                                 imu_rate_hz=400.0, realtime=True, imu="none")
        t0 = time.monotonic()
        pipeline.run(cfg)
        elapsed = time.monotonic() - t0
        time.sleep(0.1)
    finally:
        stop.set()
        th.join()
        rx.close()
    arrivals = np.array([t for t, _ in got])
    assert len(arrivals) == 200
    # 200 samples at 400 Hz are spread over 199 periods = 0.4975 s of wall time (a shared CI
    # machine may add scheduling delay, never remove time)
    span = arrivals[-1] - arrivals[0]
    assert 0.4975 - 2e-3 <= span <= 0.4975 + 0.1
    assert elapsed >= 0.49
    # each sample goes out on its own absolute deadline (k x 2.5 ms after the first): never
    # before it (2 ms for the receiving thread's own wake-up jitter), and never drifting behind
    # it by more than a loaded machine's scheduling (100 ms; a late sample is followed by the
    # ones whose deadlines passed meanwhile, so inter-arrival times alone say nothing on a
    # loaded machine)
    lateness = (arrivals - arrivals[0]) - 0.0025 * np.arange(len(arrivals))
    assert lateness.min() >= -2e-3 and lateness.max() <= 0.1, (lateness.min(), lateness.max())


def test_pipeline_peer_closes_one_line_and_other_outputs_are_finalised(tmp_path: Path) -> None:
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]

    def close_soon() -> None:
        conn, _ = srv.accept()
        conn.recv(100)
        conn.close()
        srv.close()

    th = threading.Thread(target=close_soon)
    th.start()
    csv = tmp_path / "also.csv"
    cfg = pipeline.RunConfig(source="synthetic:static?duration=30", imu="none",
                             outputs=[str(csv), f"mavlink+tcp://127.0.0.1:{port}"],
                             imu_rate_hz=100.0, chunk_s=0.1, speed=20.0)
    with pytest.raises(SinkError, match="closed the connection") as ei:
        pipeline.run(cfg)
    th.join()
    assert "\n" not in str(ei.value)
    assert not Path(str(csv) + ".partial").exists()  # nothing half-written
    assert csv.exists() and len(_csv_columns(csv)["t_s"]) > 0  # the CSV kept what it wrote


# ---------------------------------------------------------------- fast encoder vs pymavlink
@pytest.mark.parametrize("version", [1, 2])
def test_fast_encoder_byte_identical_to_pymavlink(tmp_path: Path, version: int) -> None:
    chunks = [make_chunk(300, RATE, big=True), make_chunk(500, RATE, k0=300)]
    # zero signals exercise MAVLink 2 payload trimming
    z = make_chunk(20, RATE, k0=800)
    zero = ImuSignals(*(np.zeros_like(a) for a in (z.meas.f_ibI_bI, z.meas.omega_ibI_bI,
                                                   z.meas.dv_ibI_bI, z.meas.dtheta_ibI_bI)))
    chunks.append(ImuChunk(z.t0_ns, z.t_s, z.dt_s, zero, zero, z.imu, z.platform,
                           z.gimbal_rad))
    out = {}
    for enc in ("fast", "pymavlink"):
        p = tmp_path / f"{enc}.tlog"
        run_sink(f"{p}?version={version}&encoder={enc}&messages={ALL_TYPES}:200&"
                 "temperature=-0.001", chunks, RATE)
        out[enc] = p.read_bytes()
    assert out["fast"] == out["pymavlink"]


@settings(max_examples=40, deadline=None)
@given(name=st.sampled_from(["raw_imu", "scaled_imu3", "highres_imu", "hil_sensor", "heartbeat"]),
       version=st.sampled_from([1, 2]), seed=st.integers(0, 2**32 - 1),
       zero_frac=st.floats(0, 1), seq0=st.integers(0, 255), m=st.integers(1, 16))
def test_codec_property(name: str, version: int, seed: int, zero_frac: float, seq0: int,
                        m: int) -> None:
    # m <= 8 takes the per-packet bytes path, larger m the vectorised one
    from agisim_replay.adapters.sinks.mavlink_out import _FastCodec, _PymavlinkCodec

    d = mav2 if version == 2 else mav1
    cls = getattr(d, f"MAVLink_{name}_message")
    mav = d.MAVLink(None, srcSystem=42, srcComponent=200)
    fast = _FastCodec(cls, version, 42, 200)
    ref = _PymavlinkCodec(cls, version, 42, 200, mav)
    rng = np.random.default_rng(seed)
    rec = fast.records(m)
    for fname in rec.dtype.names:
        dt = rec.dtype[fname]
        if dt.kind == "f":
            v = rng.normal(0, 100, m).astype(np.float32)
        else:
            info = np.iinfo(dt)
            v = rng.integers(info.min, info.max, m, endpoint=True, dtype=np.int64 if
                             info.max < 2**63 else np.uint64)
        v[rng.random(m) < zero_frac] = 0  # trailing zeros get trimmed in MAVLink 2
        rec[fname] = v
    seq = ((seq0 + np.arange(m)) & 0xFF).astype(np.uint8)
    assert fast.encode(rec, seq) == ref.encode(rec, seq)


def test_udpin_without_peer_drops_and_says_so() -> None:
    port = free_port(socket.SOCK_DGRAM)
    msg = run_sink(f"mavlink+udpin://127.0.0.1:{port}?wait=0", [make_chunk(10, RATE)], RATE)
    assert msg is not None and "11 dropped while no peer was connected" in msg


def test_numpy_crc_fallback_matches(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import agisim_replay.adapters.sinks.mavlink_out as mo

    chunks = [make_chunk(50, RATE)]
    p1, p2 = tmp_path / "c.tlog", tmp_path / "n.tlog"
    run_sink(f"{p1}?messages={ALL_TYPES}", chunks, RATE)
    monkeypatch.setattr(mo, "_mcrf4xx", None)
    run_sink(f"{p2}?messages={ALL_TYPES}", chunks, RATE)
    assert p1.read_bytes() == p2.read_bytes()


def test_serial_capacity_warning(caplog: pytest.LogCaptureFixture) -> None:
    pytest.importorskip("serial")
    master, slave = os.openpty()
    try:
        sink = make_sink(f"mavlink+serial://{os.ttyname(slave)}?baud=57600&messages={ALL_TYPES}",
                         {"overwrite": False, "quiet": True})
        with caplog.at_level("WARNING", logger="agisim_replay"):
            sink.open(make_info(RATE))
        sink.close("ok")
    finally:
        os.close(slave)
        os.close(master)
    # six messages at 400 Hz are ~100 kB/s; 57600 baud carries 5760 B/s
    assert "raise the baud rate" in caplog.text


def test_virtual_gnss_goes_out_as_gps_raw_int(tmp_path: Path) -> None:
    """With --gnss every virtual fix is one GPS_RAW_INT, stamped at its time of validity."""
    from pymavlink import mavutil

    out, npz = tmp_path / "g.tlog", tmp_path / "g.npz"
    pipeline.run(pipeline.RunConfig(source="synthetic:turn?duration=4", outputs=[str(out), str(npz)],
                                    gnss={"rate_hz": 2.0}, quiet=True))
    conn = mavutil.mavlink_connection(str(out), dialect="common")
    fixes = []
    while (m := conn.recv_match()) is not None:
        assert m.get_type() != "BAD_DATA"
        if m.get_type() == "GPS_RAW_INT":
            fixes.append(m)
    d = np.load(npz)
    v = d["gnss_valid"] > 0
    assert len(fixes) == v.sum() == 8
    np.testing.assert_array_equal([m.lat for m in fixes], np.round(np.degrees(d["gnss_lat_rad"][v]) * 1e7))
    np.testing.assert_array_equal([m.lon for m in fixes], np.round(np.degrees(d["gnss_lon_rad"][v]) * 1e7))
    np.testing.assert_array_equal([m.alt_ellipsoid for m in fixes], np.round(d["gnss_h_m"][v] * 1e3))
    np.testing.assert_array_equal([m.time_usec for m in fixes], np.round(d["gnss_t_valid_s"][v] * 1e6))
    assert all(m.fix_type == 3 for m in fixes)
