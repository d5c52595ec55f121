"""ArduPilot SITL JSON bridge against a peer that plays SITL as published (tests/peers)."""

from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from agisim_replay.adapters.sinks.sitl_ardupilot import (
    ArdupilotJsonBridge,
    dcm_to_quat,
    decode_servo_packet,
)
from hypothesis import given, settings
from hypothesis import strategies as st

from agisim_replay.errors import SinkError, UsageError
from agisim_replay.plugins import make_sink
from agisim_replay.records import GimbalGeometry, RunInfo, concat_chunks

from helpers.background import run_in_background
from helpers.net import free_port
from peers.ardupilot_sitl import ArduPilotSitlPeer, SimJsonReceiver, parse_sensors
from peers.chunks import make_chunk

# SIM_JSON stores gyro, accel, velocity and quaternion as float32: relative rounding 6e-8.
F32 = 2.0**-23


def run_info(rate: float = 200.0) -> RunInfo:
    return RunInfo(0, rate, GimbalGeometry(), {}, 0, {"name": "test"}, np.zeros(3), np.zeros(3),
                   "test")


def open_bridge(**opts: object) -> ArdupilotJsonBridge:
    query = "&".join(f"{k}={v}" for k, v in opts.items())
    bridge = ArdupilotJsonBridge(f"sitl+ardupilot://127.0.0.1:0?{query}", {"quiet": True})
    bridge.open(run_info())
    return bridge


def serve_in_thread(bridge: ArdupilotJsonBridge, chunks: list) -> tuple[threading.Thread, list]:
    errors: list[BaseException] = []

    def target() -> None:
        try:
            for c in chunks:
                bridge.write(c)
        except BaseException as err:  # noqa: BLE001 - handed to the test thread
            errors.append(err)

    th = threading.Thread(target=target, daemon=True)
    th.start()
    return th, errors


def fly(config: object, port: int, frames: int, **peer: object) -> tuple[dict, ArduPilotSitlPeer]:
    """Run the pipeline in the background against a SITL peer on ``port`` that steps ``frames``
    frames (re-sending until the bridge listens); the run's result (checked ok) and the peer."""
    th, result = run_in_background(config)
    sitl = ArduPilotSitlPeer(("127.0.0.1", port), **peer)  # type: ignore[arg-type]
    try:
        assert sitl.run(frames, timeout=30.0, resend_s=0.2) == frames
        th.join(30)
    finally:
        sitl.close()
    assert result.get("status") == "ok", result.get("error")
    return result, sitl


def rot_from_quat(q: np.ndarray) -> np.ndarray:
    """Quaternion [w, x, y, z] -> body->NED DCM, written as ArduPilot's rotation_matrix()."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def ecef(lat: np.ndarray, lon: np.ndarray, h: np.ndarray) -> np.ndarray:
    a, e2 = 6378137.0, 6.69437999014e-3
    rn = a / np.sqrt(1 - e2 * np.sin(lat) ** 2)
    return np.stack([(rn + h) * np.cos(lat) * np.cos(lon), (rn + h) * np.cos(lat) * np.sin(lon),
                     (rn * (1 - e2) + h) * np.sin(lat)], -1)


@pytest.mark.parametrize("channels", [16, 32])
def test_lockstep_values_match_the_served_chunk(channels: int) -> None:
    chunks = [make_chunk(25, start=0), make_chunk(25, start=25)]
    whole = concat_chunks(chunks)
    bridge = open_bridge(timeout_s=5, connect_timeout_s=5)
    th, errors = serve_in_thread(bridge, chunks)
    peer = ArduPilotSitlPeer(bridge.address, channels=channels)
    try:
        assert peer.run(len(whole), timeout=3.0) == len(whole)
        th.join(5)
        assert not errors and not th.is_alive()
        # one more servo packet: the stream is over, nothing answers a new frame
        assert peer.step(timeout=0.3) is None
    finally:
        peer.close()
        msg = bridge.close("ok")
    assert not peer.rejected
    assert msg and f"served {len(whole)} samples" in msg and f"{channels}-channel" in msg
    t_ns = whole.time_ns()
    base = t_ns[0] - round(whole.dt_s[0] * 1e9)
    for k, frame in enumerate(peer.frames):
        v = frame.values
        # physics time from the chunk's own clock, starting at the first interval's start
        assert v["timestamp"] == pytest.approx((t_ns[k] - base) * 1e-9, abs=1e-12)
        np.testing.assert_allclose(v["gyro"], whole.meas.omega_ibI_bI[k], rtol=4 * F32, atol=1e-12)
        np.testing.assert_allclose(v["accel_body"], whole.meas.f_ibI_bI[k], rtol=4 * F32)
        np.testing.assert_allclose(v["velocity"], whole.imu.v_n[k], rtol=4 * F32)
        C = rot_from_quat(np.array(v["quaternion"]))
        np.testing.assert_allclose(C, whole.imu.C_b_n[k], atol=8 * F32)
        required = {"timestamp", "gyro", "accel_body", "position", "velocity", "quaternion"}
        assert required <= frame.found
    # positions: from the first sample (the bridge's home), in SIM_JSON's flat-earth metres: the
    # lat/lon SITL makes of them (the peer's SitlLocation, as SIM_JSON.cpp/Location.cpp do it)
    # are the truth to ArduPilot's 1e-7 deg (1.1 cm)
    from peers.ardupilot_sitl import SitlLocation

    sim = SitlLocation(bridge._home)
    loc = np.array([sim.update(f.values["timestamp"], f.values["position"]) for f in peer.frames], dtype=float)
    np.testing.assert_allclose(np.radians(loc[:, 0] * 1e-7), whole.imu.lat_rad, rtol=0, atol=2e-9)
    np.testing.assert_allclose(np.radians(loc[:, 1] * 1e-7), whole.imu.lon_rad, rtol=0, atol=2e-9 / 0.67)
    np.testing.assert_allclose(loc[:, 2] * 1e-2, whole.imu.h_m, rtol=0, atol=0.011)
    pos = np.array([f.values["position"] for f in peer.frames])
    assert np.linalg.norm(pos[-1]) > 5.0  # the test would be empty if nothing moved


def test_reply_framing_and_strict_json() -> None:
    chunk = make_chunk(3)
    bridge = open_bridge(connect_timeout_s=5)
    th, errors = serve_in_thread(bridge, [chunk])
    peer = ArduPilotSitlPeer(bridge.address)
    try:
        assert peer.run(3) == 3
        th.join(5)
    finally:
        peer.close()
        bridge.close("ok")
    assert not errors
    for frame in peer.frames:
        # the datagram is "\n{...}\n": a parser taking text between the last two newlines
        assert frame.raw.startswith(b"\n{") and frame.raw.endswith(b"}\n")
        assert frame.raw.count(b"\n") == 2
        obj = json.loads(frame.raw)  # also strict JSON
        assert set(obj) == {"timestamp", "imu", "position", "velocity", "quaternion"}
        assert set(obj["imu"]) == {"gyro", "accel_body"}
        assert b": " not in frame.raw and b", " not in frame.raw


def test_receiver_needs_leading_newline() -> None:
    # the framing rule the bridge depends on: one trailing newline alone is not parsed
    rx = SimJsonReceiver()
    body = b'{"timestamp":1,"imu":{"gyro":[0,0,0],"accel_body":[0,0,0]},"position":[0,0,0],' \
           b'"velocity":[0,0,0],"quaternion":[1,0,0,0]}'
    assert rx.feed(body + b"\n") is None
    rx2 = SimJsonReceiver()
    text = rx2.feed(b"\n" + body + b"\n")
    assert text is not None and parse_sensors(text) is not None


def test_resend_is_answered_without_advancing() -> None:
    chunk = make_chunk(4)
    bridge = open_bridge(connect_timeout_s=5, timeout_s=5, resend_guard_s=0.1)
    th, errors = serve_in_thread(bridge, [chunk])
    peer = ArduPilotSitlPeer(bridge.address)
    try:
        first = peer.step()
        assert first is not None
        # the reply "got lost": SITL re-sends the same frame_count after a silence (twice)
        time.sleep(0.15)
        peer.send_servos(frame_count=0)
        again = peer.recv_frame()
        time.sleep(0.15)
        peer.send_servos(frame_count=0)
        again2 = peer.recv_frame()
        assert again is not None and again2 is not None
        assert again.raw == first.raw == again2.raw
        second = peer.step()
        assert second is not None
        assert second.values["timestamp"] == pytest.approx(2 * chunk.dt_s[0], abs=1e-12)
        np.testing.assert_allclose(second.values["gyro"], chunk.meas.omega_ibI_bI[1], rtol=4 * F32)
        assert peer.run(2) == 4
        th.join(5)
    finally:
        peer.close()
        bridge.close("ok")
    assert not errors
    assert bridge.resends == 2 and bridge.served == 4


def test_restart_rebases_physics_time_and_continues() -> None:
    chunk = make_chunk(8)
    bridge = open_bridge(connect_timeout_s=5, timeout_s=5)
    th, errors = serve_in_thread(bridge, [chunk])
    peer = ArduPilotSitlPeer(bridge.address)
    try:
        assert peer.run(5) == 5
        peer.close()
        # SITL restarted: new socket (new source port), frame_count from 0 again
        peer = ArduPilotSitlPeer(bridge.address)
        assert peer.run(3) == 3
        th.join(5)
    finally:
        peer.close()
        bridge.close("ok")
    assert not errors and bridge.restarts == 1
    dt = chunk.dt_s[0]
    ts = [f.values["timestamp"] for f in peer.frames]
    np.testing.assert_allclose(ts, dt * np.arange(1, 4), atol=1e-12)
    # the stream does not rewind: the restarted SITL gets samples 5, 6, 7
    for j, f in enumerate(peer.frames):
        np.testing.assert_allclose(f.values["gyro"], chunk.meas.omega_ibI_bI[5 + j], rtol=4 * F32)


def test_restart_can_be_an_error() -> None:
    bridge = open_bridge(connect_timeout_s=5, timeout_s=5, on_restart="error")
    th, errors = serve_in_thread(bridge, [make_chunk(6)])
    peer = ArduPilotSitlPeer(bridge.address)
    try:
        assert peer.run(3) == 3
        peer.send_servos(frame_count=0)
        th.join(5)
    finally:
        peer.close()
        bridge.close("failed")
    assert len(errors) == 1 and isinstance(errors[0], SinkError)
    assert "restarted" in str(errors[0]) and "\n" not in str(errors[0])


def test_stray_datagrams_are_ignored() -> None:
    bridge = open_bridge(connect_timeout_s=5)
    th, errors = serve_in_thread(bridge, [make_chunk(2)])
    peer = ArduPilotSitlPeer(bridge.address)
    try:
        bad_magic = bytearray(peer.packet(0))
        bad_magic[0] ^= 0xFF
        peer.sock.sendto(bytes(bad_magic), bridge.address)
        peer.sock.sendto(b"hello", bridge.address)
        peer.sock.sendto(peer.packet(0)[:-2], bridge.address)  # truncated
        assert peer.run(2) == 2
        th.join(5)
    finally:
        peer.close()
        bridge.close("ok")
    assert not errors and bridge.ignored >= 3


def test_optional_fields_parse_with_sim_json_rules() -> None:
    chunk = make_chunk(3)
    wind = np.array([3.25, -1.5, 0.5])
    bridge = open_bridge(connect_timeout_s=5, geodetic=1, airspeed=1, wind="3.25,-1.5,0.5",
                         signals="true", home="47.3977,8.5456,480")
    th, errors = serve_in_thread(bridge, [chunk])
    peer = ArduPilotSitlPeer(bridge.address)
    try:
        assert peer.run(3) == 3
        th.join(5)
    finally:
        peer.close()
        bridge.close("ok")
    assert not errors
    for k, f in enumerate(peer.frames):
        v = f.values
        # "velocity" must be found before "velocity_wind" by a first-match parser
        np.testing.assert_allclose(v["velocity"], chunk.imu.v_n[k], rtol=4 * F32)
        np.testing.assert_allclose(v["velocity_wind"], wind)
        # the pitot along the airframe's x axis: forward air-relative speed, float32 in SIM_JSON
        u = (chunk.platform.C_b_n[k].T @ (chunk.imu.v_n[k] - wind))[0]
        assert v["airspeed"] == pytest.approx(u, rel=1e-12)
        assert v["latitude"] == pytest.approx(np.degrees(chunk.imu.lat_rad[k]), abs=1e-12)
        assert v["longitude"] == pytest.approx(np.degrees(chunk.imu.lon_rad[k]), abs=1e-12)
        assert v["altitude"] == pytest.approx(chunk.imu.h_m[k], abs=1e-9)
        np.testing.assert_allclose(v["gyro"], chunk.true.omega_ibI_bI[k], rtol=4 * F32)
        # explicit home 480 m: D = -(h - 480)
        assert v["position"][2] == pytest.approx(-(chunk.imu.h_m[k] - 480.0), abs=1e-9)


def test_no_autopilot_is_one_clear_error() -> None:
    bridge = open_bridge(connect_timeout_s=0.3)
    try:
        with pytest.raises(SinkError) as info:
            bridge.write(make_chunk(2))
    finally:
        assert bridge.close("failed") is None
    text = str(info.value)
    assert "no servo packet" in text and "udp 127.0.0.1:" in text and "--model JSON" in text
    assert "\n" not in text


def test_autopilot_that_stops_is_one_clear_error() -> None:
    bridge = open_bridge(connect_timeout_s=5, timeout_s=0.3)
    th, errors = serve_in_thread(bridge, [make_chunk(10)])
    peer = ArduPilotSitlPeer(bridge.address)
    try:
        assert peer.run(4) == 4
        peer.close()  # SITL exits
        th.join(5)
    finally:
        bridge.close("failed")
    assert len(errors) == 1 and isinstance(errors[0], SinkError)
    assert "after 4 samples" in str(errors[0]) and "\n" not in str(errors[0])


def test_port_in_use_is_one_clear_error() -> None:
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind(("127.0.0.1", 0))
    port = holder.getsockname()[1]
    try:
        bridge = ArdupilotJsonBridge(f"sitl+ardupilot://127.0.0.1:{port}", {})
        with pytest.raises(SinkError) as info:
            bridge.open(run_info())
    finally:
        holder.close()
    assert f"127.0.0.1:{port}" in str(info.value) and "in use" in str(info.value)


@pytest.mark.parametrize(
    "target",
    [
        "sitl+ardupilot://127.0.0.1:9002?bogus=1",
        "sitl+ardupilot://127.0.0.1:9002?timeout_s=-1",
        "sitl+ardupilot://127.0.0.1:9002?signals=raw",
        "sitl+ardupilot://127.0.0.1:9002?home=1,2",
        "sitl+ardupilot://127.0.0.1:notaport",
    ],
)
def test_bad_options_are_usage_errors(target: str) -> None:
    with pytest.raises(UsageError):
        ArdupilotJsonBridge(target, {})


def test_config_options_and_registry() -> None:
    sink = make_sink("sitl+ardupilot://127.0.0.1:0", {"timeout_s": 2.5, "overwrite": False,
                                                       "quiet": True})
    assert isinstance(sink, ArdupilotJsonBridge)
    assert sink.section == "ardupilot" and sink.lockstep is True
    assert sink.opts["timeout_s"] == 2.5
    default = ArdupilotJsonBridge("sitl+ardupilot:", {})
    assert (default.host, default.port) == ("127.0.0.1", 9002)
    with pytest.raises(UsageError):
        make_sink("sitl+ardupilot://127.0.0.1:0", {"nope": 1})


def test_servo_packet_decoding() -> None:
    peer16 = ArduPilotSitlPeer(("127.0.0.1", 9), channels=16)
    peer32 = ArduPilotSitlPeer(("127.0.0.1", 9), channels=32)
    try:
        p16 = decode_servo_packet(peer16.packet(77))
        p32 = decode_servo_packet(peer32.packet(78))
    finally:
        peer16.close()
        peer32.close()
    assert p16 is not None and p16.frame_count == 77 and len(p16.pwm) == 16
    assert p32 is not None and p32.frame_count == 78 and len(p32.pwm) == 32
    assert p16.frame_rate == 400 and p16.pwm[1] == 1000 + (7 + 77) % 1000
    assert decode_servo_packet(b"\x00" * 40) is None


def test_dcm_to_quat_round_trip_all_branches() -> None:
    rng = np.random.default_rng(5)
    q = rng.normal(size=(400, 4))
    # include the four near-axis cases that pick each Shepperd branch
    q[:4] = np.eye(4) + 1e-3
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    C = np.array([rot_from_quat(x) for x in q])
    back = dcm_to_quat(C)
    q_pos = np.where(q[:, :1] < 0, -q, q)
    np.testing.assert_allclose(back, q_pos, atol=1e-12)


def test_end_to_end_pipeline_with_a_file_written_by_the_same_run(tmp_path: Path) -> None:
    from agisim_replay.pipeline import RunConfig

    port = free_port(socket.SOCK_DGRAM)
    npz = tmp_path / "run.npz"
    config = RunConfig(
        source="synthetic:turn", outputs=[f"sitl+ardupilot://127.0.0.1:{port}", str(npz)],
        imu_rate_hz=200.0, duration_s=1.0, chunk_s=0.25, quiet=True, seed=3, lead_in_s=0,
        sink_options={"ardupilot": {"connect_timeout_s": 20, "timeout_s": 10}},
        # the file carries the IMU the bridge sends (by default it would get the payload's)
        imus=[{"name": "autopilot", "mount": "body", "outputs": [f"sitl+ardupilot://127.0.0.1:{port}", str(npz)]}],
    )
    th, result = run_in_background(config)
    peer = ArduPilotSitlPeer(("127.0.0.1", port), channels=32)
    try:
        # the bridge binds when the first chunk is ready: SITL's resends cover the wait
        served = peer.run(200, timeout=20.0, resend_s=0.2)
        th.join(20)
        extra = peer.step(timeout=0.5)  # the stream is over: nothing answers a new frame
    finally:
        peer.close()
    assert "error" not in result, result.get("error")
    assert result["status"] == "ok"
    data = np.load(npz)
    n = len(data["t_s"])
    assert n == 200 and served == n and extra is None
    assert any("served 200 samples" in m for m in result["messages"])
    gyro = np.array([f.values["gyro"] for f in peer.frames])
    accel = np.array([f.values["accel_body"] for f in peer.frames])
    vel = np.array([f.values["velocity"] for f in peer.frames])
    ts = np.array([f.values["timestamp"] for f in peer.frames])
    np.testing.assert_allclose(gyro, np.stack([data[f"w_{a}"] for a in "xyz"], 1), rtol=4 * F32,
                               atol=1e-9)
    np.testing.assert_allclose(accel, np.stack([data[f"f_{a}"] for a in "xyz"], 1), rtol=4 * F32)
    np.testing.assert_allclose(vel, np.stack([data[f"imu_v{a}_mps"] for a in "ned"], 1),
                               rtol=4 * F32, atol=1e-6)
    # physics time: the run's own clock, first interval starting at 0 (1 ns rounding of t_s)
    np.testing.assert_allclose(ts, data["t_s"] - data["t_s"][0] + 1 / 200, atol=2e-9)


def test_resend_that_crossed_the_reply_is_not_answered_twice() -> None:
    chunk = make_chunk(3)
    bridge = open_bridge(connect_timeout_s=5, timeout_s=5)  # default guard 0.5 s
    th, errors = serve_in_thread(bridge, [chunk])
    peer = ArduPilotSitlPeer(bridge.address)
    try:
        assert peer.step() is not None
        # SITL's 1 s timer fired just before our reply arrived: the re-send crosses it
        peer.send_servos(frame_count=0)
        assert peer.recv_frame(timeout=0.3) is None  # no duplicate left in SITL's queue
        # the next frame is answered with the next sample, not with a stale duplicate
        nxt = peer.step()
        assert nxt is not None
        np.testing.assert_allclose(nxt.values["gyro"], chunk.meas.omega_ibI_bI[1], rtol=4 * F32)
        assert peer.run(1) == 3
        th.join(5)
    finally:
        peer.close()
        bridge.close("ok")
    assert not errors and bridge.crossed == 1 and bridge.resends == 0


finite = st.floats(min_value=-1e9, max_value=1e9, allow_nan=False, allow_infinity=False,
                   allow_subnormal=True, width=64)


@settings(max_examples=150, deadline=None)
@given(gyro=st.lists(finite, min_size=3, max_size=3),
       accel=st.lists(finite, min_size=3, max_size=3),
       vel=st.lists(finite, min_size=3, max_size=3))
def test_any_finite_values_survive_both_sim_json_readers(gyro, accel, vel) -> None:  # noqa: ANN001
    # the text encoding alone: whatever finite values a chunk carries, SIM_JSON's readers
    # (and a strict JSON parser) get exactly the same doubles back
    chunk = make_chunk(1)
    chunk.meas.omega_ibI_bI[0] = gyro
    chunk.meas.f_ibI_bI[0] = accel
    chunk.imu.v_n[0] = vel
    bridge = ArdupilotJsonBridge("sitl+ardupilot://127.0.0.1:0", {"quiet": True})
    bridge._home = (float(chunk.imu.lat_rad[0]), float(chunk.imu.lon_rad[0]),
                    float(chunk.imu.h_m[0]))
    body = bridge._bodies(chunk)[0]
    raw = ('\n{"timestamp":' + repr(0.005) + "," + body).encode()
    text = SimJsonReceiver().feed(raw)
    assert text is not None
    parsed = parse_sensors(text)
    assert parsed is not None
    values, _ = parsed
    assert values["gyro"] == gyro and values["accel_body"] == accel and values["velocity"] == vel
    obj = json.loads(raw)
    assert obj["imu"]["gyro"] == gyro and obj["velocity"] == vel


def mcap_messages(path: Path) -> dict[str, list[bytes]]:
    from mcap.reader import make_reader

    out: dict[str, list[bytes]] = {}
    with open(path, "rb") as fh:
        for _, channel, message in make_reader(fh).iter_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append(message.data)
    return out


def test_the_autopilot_gets_its_own_body_imu_and_the_mcap_both(tmp_path: Path) -> None:
    """By default the bridge sends the autopilot's body-mounted IMU: bit for bit the IMU of a run
    whose gimbal is off (at the b_c origin, seed stream 1); the MCAP beside it holds the payload
    IMU of the gimbal bit for bit as a single-IMU run writes it, and the autopilot's."""
    from agisim_replay.pipeline import RunConfig, run, simulate

    port = free_port(socket.SOCK_DGRAM)
    mcap = tmp_path / "run.mcap"
    common = dict(source="synthetic:turn", imu_rate_hz=200.0, duration_s=1.0, seed=3, quiet=True)
    config = RunConfig(outputs=[f"sitl+ardupilot://127.0.0.1:{port}", str(mcap)], chunk_s=0.25, lead_in_s=0,
                       sink_options={"ardupilot": {"connect_timeout_s": 20, "timeout_s": 10}}, **common)
    result, peer = fly(config, port, 200)
    off = simulate("synthetic:turn", imu_rate_hz=200.0, duration_s=1.0, seed=3, gimbal="off",
                   geometry={"l_gPgT_gP": [0, 0, 0], "l_gTgR_gT": [0, 0, 0]}, imus=[{"name": "x", "stream": 1}])
    # the JSON carries repr() of each double: what SIM_JSON reads is the same double
    np.testing.assert_array_equal([f.values["gyro"] for f in peer.frames], off.meas.omega_ibI_bI)
    np.testing.assert_array_equal([f.values["accel_body"] for f in peer.frames], off.meas.f_ibI_bI)
    np.testing.assert_array_equal([f.values["velocity"] for f in peer.frames], off.imu.v_n)
    single = tmp_path / "single.mcap"
    run(RunConfig(outputs=[str(single)], **common))
    both, one = mcap_messages(mcap), mcap_messages(single)
    for topic in ("data", "increments", "truth", "odom"):
        assert both[f"/imu/payload/{topic}"] == one[f"/imu/{topic}"], topic
    for topic in ("/tf", "/gimbal/joint_states", "/platform/odom"):
        assert both[topic] == one[topic], topic
    assert len(both["/imu/autopilot/data"]) == 200


def test_sim_json_turns_position_into_the_true_lat_lon_over_10_km(tmp_path: Path) -> None:
    """Over a 10 km flight north-east at 32° N, the lat/lon SITL derives from ``position`` (the
    peer computes it as SIM_JSON.cpp JSON::recv_fdm, SIM_Aircraft.cpp Aircraft::update_position
    and Location.cpp Location::offset_latlng do, moving origin included) equals the truth within
    0.1 m; the WGS84 curvilinear metres the bridge used to send would be off by tens of metres."""
    from agisim_replay.adapters.sinks.sitl_ardupilot import home_e7, simjson_position

    from agisim_replay.core.earth import radii
    from agisim_replay.pipeline import RunConfig

    port = free_port(socket.SOCK_DGRAM)
    npz = tmp_path / "truth.npz"
    n = 50 * 170  # 170 s at 50 Hz (ArduPlane's loop rate): 10.2 km at 60 m/s
    home_deg = (32.0, 52.0, 1500.0)  # synthetic: the flight's start
    config = RunConfig(
        source="synthetic:straight?duration=170&heading=45&climb=2", imu="none", imu_rate_hz=50.0, lead_in_s=0,
        outputs=[f"sitl+ardupilot://127.0.0.1:{port}?home={','.join(map(str, home_deg))}", str(npz)],
        quiet=True, chunk_s=5.0, sink_options={"ardupilot": {"connect_timeout_s": 20, "timeout_s": 10}})
    home = home_e7(*home_deg)
    result, peer = fly(config, port, n, frame_rate=50, home=home)
    data = np.load(npz)
    lat, lon, h = data["plat_lat_rad"], data["plat_lon_rad"], data["plat_h_m"]
    loc = np.array([f.location for f in peer.frames], dtype=float)
    R_N, R_E = radii(lat)
    err_n = (np.radians(loc[:, 0] * 1e-7) - lat) * (R_N + h)
    err_e = (np.radians(loc[:, 1] * 1e-7) - lon) * (R_E + h) * np.cos(lat)
    err_d = loc[:, 2] * 1e-2 - h
    dist = np.hypot((lat - lat[0]) * R_N, (lon - lon[0]) * R_E * np.cos(lat))
    assert dist[-1] > 10_000.0
    # ArduPilot keeps 1e-7 deg (1.1 cm) and cm; its moving origin re-bases the east scale (mm)
    assert np.max(np.hypot(err_n, err_e)) < 0.1 and np.max(np.abs(err_d)) < 0.011
    # what the old WGS84 curvilinear position would have made of the same flight
    old = SimJsonCheck(home)
    R_N0, R_E0 = radii(np.radians(home_deg[0]))
    lat0, lon0 = np.radians(home_deg[0]), np.radians(home_deg[1])
    curvilinear = np.stack([(lat - lat0) * (R_N + h), (lon - lon0) * (R_E + h) * np.cos(lat), -(h - home_deg[2])], 1)
    assert old.max_error_m(curvilinear, lat, lon) > 10.0
    assert old.max_error_m(simjson_position(lat, lon, h, home), lat, lon) < 0.1


class SimJsonCheck:
    """Runs positions through the peer's SitlLocation (1 s origin moves at 50 Hz) offline."""

    def __init__(self, home: tuple[int, int, int]) -> None:
        self.home = home

    def max_error_m(self, positions: np.ndarray, lat: np.ndarray, lon: np.ndarray) -> float:
        from agisim_replay.core.earth import radii

        from peers.ardupilot_sitl import SitlLocation

        sim = SitlLocation(self.home)
        loc = np.array([sim.update(0.02 * (k + 1), list(p)) for k, p in enumerate(positions)], dtype=float)
        R_N, R_E = radii(lat)
        e_n = (np.radians(loc[:, 0] * 1e-7) - lat) * R_N
        e_e = (np.radians(loc[:, 1] * 1e-7) - lon) * R_E * np.cos(lat)
        return float(np.max(np.hypot(e_n, e_e)))


def test_realtime_paces_the_lockstep_bridge_without_drift() -> None:
    """--speed 4 over 60 s of stream (15 s of wall time, a CI-friendly stand-in for --realtime
    over 60 s: the schedule is the same, divided by the speed): every reply leaves within a few
    ms of its wall-clock deadline, never early, and the lag does not grow over the run. (25 Hz:
    the test's Python peer, which parses each reply in ~1 ms and shares the GIL with the bridge,
    keeps up with 100 replies a second with room to spare; a real SITL is another process.)"""
    from agisim_replay.pipeline import RunConfig

    port = free_port(socket.SOCK_DGRAM)
    speed, rate, n = 4.0, 25.0, 1500
    config = RunConfig(source="synthetic:straight?duration=60", imu="none", imu_rate_hz=rate, lead_in_s=0,
                       outputs=[f"sitl+ardupilot://127.0.0.1:{port}"], speed=speed, quiet=True,
                       sink_options={"ardupilot": {"connect_timeout_s": 20, "timeout_s": 10}})
    result, peer = fly(config, port, n, frame_rate=25)
    ts = np.array([f.values["timestamp"] for f in peer.frames])
    wall = np.array([f.arrival_s for f in peer.frames])
    # the wall time each reply arrived, against the time it was due (stream time / speed, from
    # the first reply)
    lag = (wall - wall[0]) - (ts - ts[0]) / speed
    # never early: a reply leaves no sooner than its deadline (less the first reply's own
    # latency over loopback, ~0.1-1 ms, by which the anchor is late)
    assert lag.min() > -1e-3
    # the bridge releases the samples within 5 ms of their deadlines (its own lateness record;
    # on a shared 2-core machine under load some are later: the median)
    pacing = result["pacing"]
    assert pacing["samples"] == n and pacing["p50_us"] < 5000
    # at the peer (a thread of this process: its wake-up adds a few ms under load)
    assert np.percentile(lag, 50) < 10e-3
    # no drift: deadlines are absolute, so the best lag of the last 10 s of stream (a sample that
    # met no load) is that of the first 10 s; an error that accumulated per sample (a sleep
    # instead of a deadline: ~0.1 ms each) would have added 150 ms by the end
    k = int(10 * rate)
    assert abs(lag[-k:].min() - lag[1:k].min()) < 2e-3


def test_a_new_bridge_resumes_where_the_stream_was() -> None:
    """A SITL that an earlier bridge flew 300 frames asks a new bridge (same source and options)
    for frame 300: the new bridge skips to sample 300 of the stream, bit for bit the sample the
    earlier run would have served next, with its physics time going on (no jump back to the start,
    no "physics reset")."""
    from agisim_replay.pipeline import RunConfig, simulate

    port = free_port(socket.SOCK_DGRAM)
    common = dict(source="synthetic:turn?duration=60", imu_rate_hz=100.0, seed=6, lead_in_s=1.0, quiet=True)
    target = f"sitl+ardupilot://127.0.0.1:{port}?connect_timeout_s=20&timeout_s=10"
    peer = ArduPilotSitlPeer(("127.0.0.1", port), frame_rate=100)
    try:
        th, first = run_in_background(RunConfig(outputs=[target], duration_s=2.0, **common))
        assert peer.run(300, timeout=20.0, resend_s=0.2) == 300  # 1 s of lead-in, 2 s of flight
        th.join(20)
        assert first.get("status") == "ok", first.get("error")
        th, second = run_in_background(RunConfig(outputs=[target], duration_s=4.0, **common))
        assert peer.run(200, timeout=20.0, resend_s=0.2) == 500  # SITL goes on: frames 300..499
        th.join(20)
    finally:
        peer.close()
    assert second.get("status") == "ok", second.get("error")
    assert any("resumed at sample 300" in m for m in second["messages"])
    full = simulate(common["source"], imu_rate_hz=100.0, seed=6, lead_in_s=1.0, duration_s=4.0,
                    imus=[{"name": "autopilot", "mount": "body", "stream": 1}], gimbal="off",
                    geometry={"l_gPgT_gP": [0, 0, 0], "l_gTgR_gT": [0, 0, 0]})
    gyro = np.array([f.values["gyro"] for f in peer.frames])
    np.testing.assert_array_equal(gyro, full.meas.omega_ibI_bI[:500])
    ts = np.array([f.values["timestamp"] for f in peer.frames])
    np.testing.assert_allclose(ts, 0.01 * np.arange(1, 501), atol=2e-9)  # one clock throughout
