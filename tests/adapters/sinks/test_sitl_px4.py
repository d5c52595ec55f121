"""PX4 SITL simulator bridge against a peer that plays PX4's simulator_mavlink (tests/peers)."""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from agisim_replay.adapters.sinks.sitl_px4 import (
    ACCEL,
    BARO,
    DIFF_PRESS,
    GYRO,
    MAG,
    Px4SimulatorBridge,
)

from agisim_replay.core.sensors import dipole_field_ned, isa
from agisim_replay.errors import SinkError, UsageError
from agisim_replay.plugins import make_sink
from agisim_replay.records import GimbalGeometry, RunInfo, concat_chunks

from helpers.background import run_in_background
from helpers.net import free_port
from peers.chunks import make_chunk
from peers.px4_sitl import Px4SitlPeer

F32 = 2.0**-23  # MAVLink floats are float32
T0_NS = 1_700_000_000_000_000_000


def run_info(t0_ns: int = T0_NS) -> RunInfo:
    return RunInfo(t0_ns, 200.0, GimbalGeometry(), {}, 0, {"name": "test"}, np.zeros(3),
                   np.zeros(3), "test")


def open_bridge(**opts: object) -> Px4SimulatorBridge:
    opts.setdefault("mag", "dipole")
    query = "&".join(f"{k}={v}" for k, v in opts.items())
    bridge = Px4SimulatorBridge(f"sitl+px4://127.0.0.1:0?{query}", {"quiet": True})
    bridge.open(run_info())
    return bridge


def peer_in_thread(peer: Px4SitlPeer, max_sensors: int, timeout: float = 10.0,
                   close: bool = False):
    errors: list[BaseException] = []

    def target() -> None:
        try:
            peer.connect()
            peer.run(max_sensors, timeout=timeout)
            if close:
                peer.close()  # PX4 exits
        except BaseException as err:  # noqa: BLE001
            errors.append(err)

    th = threading.Thread(target=target, daemon=True)
    th.start()
    return th, errors


def run_against_peer(config: object, port: int, sensors: int) -> tuple[dict, Px4SitlPeer]:
    """Run the pipeline in the background against a PX4 peer that connects to ``port`` and
    steps ``sensors`` samples; returns the run's result (checked error-free) and the peer."""
    th, result = run_in_background(config)
    peer = Px4SitlPeer(("127.0.0.1", port), boot_sensors=10)
    try:
        peer.connect(timeout=20.0)  # PX4 retries until the simulator listens
        peer.run(sensors, timeout=20.0)
        th.join(20)
    finally:
        peer.close()
    assert "error" not in result, result.get("error")
    return result, peer


def test_lockstep_values_and_rates() -> None:
    chunks = [make_chunk(200, start=0), make_chunk(200, start=200)]  # 2 s at 200 Hz
    whole = concat_chunks(chunks)
    n = len(whole)
    bridge = open_bridge(timeout_s=5, connect_timeout_s=5, airspeed=1)
    peer = Px4SitlPeer(bridge.address, boot_sensors=5)
    th, errors = peer_in_thread(peer, n)
    t_start = time.monotonic()
    try:
        for c in chunks:
            bridge.write(c)
        elapsed = time.monotonic() - t_start
        th.join(10)
    finally:
        msg = bridge.close("ok")
        peer.close()
    assert not errors and not th.is_alive()
    rx = peer.rx
    assert len(rx.sensors) == n and peer.clock_errors == 0 and peer.crc_errors == 0
    assert not rx.other
    # lockstep took over after the boot samples: 2 s of data needs far less than 2 s of wall
    # time (the real-time phase is ~5 samples = 25 ms)
    assert bridge.lockstep_active and bridge.lockstep_from is not None
    assert bridge.lockstep_from <= peer.boot_sensors + 3
    assert elapsed < 1.5
    assert msg and f"sent {n} HIL_SENSOR" in msg
    # values: time from the chunk's clock, signals in b_I as float32
    t_ns = whole.time_ns()
    base = t_ns[0] - round(whole.dt_s[0] * 1e9)
    times = np.array([m.time_usec for m in rx.sensors])
    np.testing.assert_array_equal(times, (t_ns - base) // 1000)
    acc = np.array([[m.xacc, m.yacc, m.zacc] for m in rx.sensors])
    gyro = np.array([[m.xgyro, m.ygyro, m.zgyro] for m in rx.sensors])
    np.testing.assert_allclose(acc, whole.meas.f_ibI_bI, rtol=2 * F32)
    np.testing.assert_allclose(gyro, whole.meas.omega_ibI_bI, rtol=2 * F32, atol=1e-12)
    ids = {m.id for m in rx.sensors}
    assert ids == {0}
    bits = np.array([m.fields_updated for m in rx.sensors])
    assert np.all(bits & (ACCEL | GYRO) == ACCEL | GYRO)
    assert np.all(bits & DIFF_PRESS)
    # mag at 100 Hz and baro at 50 Hz of simulation time over 2 s
    assert int(np.sum(bits & MAG == MAG)) == 200
    assert int(np.sum(bits & BARO == BARO)) == 100
    # the magnetic field is the NED field rotated into b_I
    k = int(np.flatnonzero(bits & MAG)[10])
    B_n = dipole_field_ned(whole.imu.lat_rad[k], whole.imu.lon_rad[k], whole.imu.h_m[k]) * 1e-5
    B_b = whole.imu.C_b_n[k].T @ B_n
    m = rx.sensors[k]
    np.testing.assert_allclose([m.xmag, m.ymag, m.zmag], B_b, rtol=1e-6, atol=1e-7)
    p, T, rho = isa(whole.imu.h_m[k])
    assert m.abs_pressure == pytest.approx(p / 100, rel=2 * F32)
    assert m.temperature == pytest.approx(T - 273.15, rel=1e-6)
    assert m.pressure_alt == pytest.approx(whole.imu.h_m[k], rel=2 * F32)
    u = (whole.imu.C_b_n[k].T @ whole.imu.v_n[k])[0]
    assert m.diff_pressure == pytest.approx(0.5 * rho * u * abs(u) / 100, rel=1e-6)
    # HIL_GPS at 10 Hz: 20 in 2 s, values at the sample it was sent with
    assert len(rx.gps) == 20
    gps_idx, seen = [], 0
    for kind in rx.order:
        seen += kind == "HIL_SENSOR"
        if kind == "HIL_GPS":
            gps_idx.append(seen - 1)  # a HIL_GPS follows the HIL_SENSOR of its sample
    assert gps_idx == list(range(0, n, 20))  # every 100 ms of simulation time
    for g, s in zip(rx.gps, gps_idx, strict=True):
        # the default gps_delay_s 10 ms (PX4 SITL's EKF2_GPS_DELAY): two 5 ms samples before
        # the HIL_SENSOR it follows (the first holds the stream's first state)
        v = max(s - 2, 0)
        assert g.fix_type == 3 and g.satellites_visible == 10
        assert g.lat == round(np.degrees(whole.imu.lat_rad[v]) * 1e7)
        assert g.lon == round(np.degrees(whole.imu.lon_rad[v]) * 1e7)
        assert g.alt == round(whole.imu.h_m[v] * 1e3)
        np.testing.assert_array_equal([g.vn, g.ve, g.vd], np.round(whole.imu.v_n[v] * 100))
        cog = np.degrees(np.arctan2(whole.imu.v_n[v, 1], whole.imu.v_n[v, 0])) % 360
        assert g.cog == round(cog * 100) % 36000
        assert g.eph == 50 and g.epv == 80
        assert g.time_usec == t_ns[s] // 1000 - 10_000  # UTC of its validity: the stream has an epoch
    # ground truth at the interval PX4 asked for (5 ms = every sample), from the moment its
    # request was read (the first sample may race it)
    assert n - 2 <= len(rx.states) <= n
    st = rx.states[7]
    j = int(np.flatnonzero(times == st.time_usec)[0])  # the sample it was sent with
    q = np.array(st.attitude_quaternion)
    w, x, y, z = q
    C = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    np.testing.assert_allclose(C, whole.imu.C_b_n[j], atol=8 * F32)
    assert st.lat == round(np.degrees(whole.imu.lat_rad[j]) * 1e7)
    np.testing.assert_allclose([st.rollspeed, st.pitchspeed, st.yawspeed],
                               whole.true.omega_ibI_bI[j], rtol=2 * F32)
    # HEARTBEAT at 1 Hz of simulation time
    assert len(rx.heartbeats) == 2


def test_sends_nothing_while_waiting_for_the_actuator_reply() -> None:
    chunk = make_chunk(200)
    bridge = open_bridge(timeout_s=0.5, connect_timeout_s=5)
    # PX4 answers sensors 6..30, then stops (e.g. paused in a debugger)
    peer = Px4SitlPeer(bridge.address, boot_sensors=5, stop_replying_after=30)
    th, errors = peer_in_thread(peer, 200, timeout=5)
    try:
        with pytest.raises(SinkError) as info:
            bridge.write(chunk)
        th.join(5)
    finally:
        bridge.close("failed")
        peer.close()
    assert "lockstep stalled" in str(info.value) and "\n" not in str(info.value)
    # one sample per reply: besides the unanswered boot samples, at most the one in flight
    # when the first reply arrived (the real-time phase races it) plus the last unanswered one
    got = len(peer.rx.sensors)
    assert 30 <= got <= 30 + 2
    assert bridge.sent == got


def test_free_runs_at_real_time_before_the_first_actuator() -> None:
    chunk = make_chunk(40)  # 0.2 s at 200 Hz
    bridge = open_bridge(connect_timeout_s=5, lockstep=0)
    peer = Px4SitlPeer(bridge.address, boot_sensors=0)  # answers everything: ignored
    th, errors = peer_in_thread(peer, 40)
    try:
        bridge.write(chunk)
        th.join(5)
    finally:
        bridge.close("ok")
        peer.close()
    assert not errors and len(peer.rx.sensors) == 40 and not bridge.lockstep_active
    span = peer.rx.arrival_s[-1] - peer.rx.arrival_s[0]
    # 39 intervals of 5 ms = 0.195 s. Absolute deadlines: never early, so the span is at
    # least 0.195 s less the first message's latency; late only by scheduling delay on a
    # loaded 2-core machine (allow 0.4 s), while flooding would take a few ms.
    assert 0.15 < span < 0.6


def test_peer_that_closes_is_one_clear_error() -> None:
    bridge = open_bridge(timeout_s=5, connect_timeout_s=5)
    peer = Px4SitlPeer(bridge.address, boot_sensors=2)
    th, errors = peer_in_thread(peer, 10, close=True)
    try:
        with pytest.raises(SinkError) as info:
            bridge.write(make_chunk(400))
    finally:
        th.join(5)
        bridge.close("failed")
    text = str(info.value)
    # PX4 exited after 10 sensors: detected within the lockstep wait, long before timeout_s
    assert "closed the connection" in text and "\n" not in text
    assert bridge.sent <= 12


def test_no_px4_is_one_clear_error() -> None:
    bridge = open_bridge(connect_timeout_s=0.3)
    try:
        with pytest.raises(SinkError) as info:
            bridge.write(make_chunk(2))
    finally:
        assert bridge.close("failed") is None
    assert "no PX4 SITL connected" in str(info.value) and "none_iris" in str(info.value)


def test_port_in_use_is_one_clear_error() -> None:
    holder = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    holder.bind(("127.0.0.1", 0))
    holder.listen(1)
    port = holder.getsockname()[1]
    try:
        bridge = Px4SimulatorBridge(f"sitl+px4://127.0.0.1:{port}?mag=off", {})
        with pytest.raises(SinkError) as info:
            bridge.open(run_info())
    finally:
        holder.close()
    assert f"127.0.0.1:{port}" in str(info.value) and "in use" in str(info.value)


def test_mag_off_and_fixed_and_no_ground_truth_unless_asked() -> None:
    chunk = make_chunk(20)
    for mag, expect in (("off", None), ("0.2,0.01,0.4", np.array([0.2, 0.01, 0.4]))):
        bridge = open_bridge(connect_timeout_s=5, mag=mag, gps_rate_hz=5)
        peer = Px4SitlPeer(bridge.address, request_state_us=-1)
        th, errors = peer_in_thread(peer, 20)
        try:
            bridge.write(chunk)
            th.join(5)
        finally:
            bridge.close("ok")
            peer.close()
        assert not errors and len(peer.rx.sensors) == 20
        assert not peer.rx.states  # interval -1 disables HIL_STATE_QUATERNION
        assert len(peer.rx.gps) == 1  # 5 Hz over 0.1 s: only the first epoch
        bits = np.array([m.fields_updated for m in peer.rx.sensors])
        if expect is None:
            assert not np.any(bits & MAG)
        else:
            m = peer.rx.sensors[0]
            np.testing.assert_allclose([m.xmag, m.ymag, m.zmag], chunk.imu.C_b_n[0].T @ expect,
                                       rtol=1e-6)


def test_wmm_field_if_pygeomag_is_installed() -> None:
    pytest.importorskip("pygeomag")
    chunk = make_chunk(3)
    bridge = open_bridge(connect_timeout_s=5, mag="wmm", year=2026.0)
    peer = Px4SitlPeer(bridge.address)
    th, errors = peer_in_thread(peer, 3)
    try:
        bridge.write(chunk)
        th.join(5)
    finally:
        bridge.close("ok")
        peer.close()
    assert not errors
    m = peer.rx.sensors[0]
    B_n = chunk.imu.C_b_n[0] @ np.array([m.xmag, m.ymag, m.zmag])
    # Zurich: about 0.48 G total, inclination ~63-64 deg, declination ~3-4 deg east (WMM)
    total = np.linalg.norm(B_n)
    assert 0.45 < total < 0.51
    assert 60 < np.degrees(np.arctan2(B_n[2], np.hypot(B_n[0], B_n[1]))) < 67
    assert 1 < np.degrees(np.arctan2(B_n[1], B_n[0])) < 6
    # the dipole is within 20% of the strength and 5 deg of the inclination here
    D = dipole_field_ned(chunk.imu.lat_rad[0], chunk.imu.lon_rad[0], chunk.imu.h_m[0]) * 1e-5
    assert abs(np.linalg.norm(D) / total - 1) < 0.2
    inc_d = np.degrees(np.arctan2(D[2], np.hypot(D[0], D[1])))
    assert abs(inc_d - np.degrees(np.arctan2(B_n[2], np.hypot(B_n[0], B_n[1])))) < 5


def test_isa_sea_level_and_tropopause() -> None:
    p, T, rho = isa(np.array([0.0, 11000.0]))
    np.testing.assert_allclose(p, [101325.0, 22632.0], rtol=2e-4)
    np.testing.assert_allclose(T, [288.15, 216.65])
    assert rho[0] == pytest.approx(1.225, rel=1e-3)


@pytest.mark.parametrize(
    "target",
    [
        "sitl+px4://127.0.0.1:4560?bogus=1",
        "sitl+px4://127.0.0.1:4560?gps_rate_hz=0",
        "sitl+px4://127.0.0.1:4560?mag=strong",
        "sitl+px4://127.0.0.1:4560?sensor_id=300",
        "sitl+px4://127.0.0.1:4560?lockstep=maybe",
    ],
)
def test_bad_options_are_usage_errors(target: str) -> None:
    with pytest.raises(UsageError):
        Px4SimulatorBridge(target, {})


def test_registry_and_config_section() -> None:
    sink = make_sink("sitl+px4://127.0.0.1:0", {"mag": "off", "gps_rate_hz": 5, "quiet": True,
                                                 "overwrite": False})
    assert isinstance(sink, Px4SimulatorBridge)
    assert sink.section == "px4" and sink.lockstep is True and sink.opts["gps_rate_hz"] == 5.0
    default = Px4SimulatorBridge("sitl+px4:", {"mag": "off"})
    assert (default.host, default.port) == ("127.0.0.1", 4560)


def test_end_to_end_pipeline_with_a_file_written_by_the_same_run(tmp_path: Path) -> None:
    from agisim_replay.pipeline import RunConfig

    port = free_port()
    npz = tmp_path / "run.npz"
    config = RunConfig(
        source="synthetic:turn", outputs=[f"sitl+px4://127.0.0.1:{port}", str(npz)],
        imu_rate_hz=250.0, duration_s=1.0, chunk_s=0.3, quiet=True, seed=4, lead_in_s=0,
        sink_options={"px4": {"connect_timeout_s": 20, "timeout_s": 10, "mag": "dipole"}},
        imus=[{"name": "autopilot", "mount": "body", "outputs": [f"sitl+px4://127.0.0.1:{port}", str(npz)]}],
    )
    result, peer = run_against_peer(config, port, 250)
    assert result["status"] == "ok"
    data = np.load(npz)
    n = len(data["t_s"])
    assert n == 250 and len(peer.rx.sensors) == n and peer.clock_errors == 0
    assert any("lockstep from sample" in m for m in result["messages"])
    acc = np.array([[m.xacc, m.yacc, m.zacc] for m in peer.rx.sensors])
    gyro = np.array([[m.xgyro, m.ygyro, m.zgyro] for m in peer.rx.sensors])
    np.testing.assert_allclose(acc, np.stack([data[f"f_{a}"] for a in "xyz"], 1), rtol=2 * F32)
    np.testing.assert_allclose(gyro, np.stack([data[f"w_{a}"] for a in "xyz"], 1), rtol=2 * F32,
                               atol=1e-9)
    t_us = np.array([m.time_usec for m in peer.rx.sensors])
    # 4000 us steps at 250 Hz from 4000 us; integer-us truncation of ns times: +-1 us
    np.testing.assert_allclose(t_us, 4000 * np.arange(1, n + 1), atol=1)
    assert len(peer.rx.gps) == 10
    g = peer.rx.gps[3]
    # 0.3 s: the HIL_SENSOR of sample 75; the fix describes the vehicle 10 ms (gps_delay_s) before
    lat_valid = np.interp(data["t_s"][75] - 0.010, data["t_s"], data["imu_lat_rad"])
    assert abs(g.lat - np.degrees(lat_valid) * 1e7) <= 1


def test_config_values_may_be_typed() -> None:
    # a TOML config gives numbers, booleans and arrays rather than strings
    sink = Px4SimulatorBridge("sitl+px4://127.0.0.1:0", {
        "mag": [0.2, 0.0, 0.4], "lockstep": False, "gps_rate_hz": 5, "sensor_id": 1})
    np.testing.assert_array_equal(sink.opts["mag"], [0.2, 0.0, 0.4])
    assert sink.opts["lockstep"] is False and sink.opts["sensor_id"] == 1
    with pytest.raises(UsageError):
        Px4SimulatorBridge("sitl+px4://127.0.0.1:0", {"mag": [0.2, 0.0]})


def test_virtual_gnss_fixes_go_out_as_hil_gps(tmp_path: Path) -> None:
    """With --gnss the bridge sends the run's virtual fixes (one HIL_GPS per fix), not truth."""
    from agisim_replay.pipeline import RunConfig

    port = free_port()
    npz = tmp_path / "run.npz"
    config = RunConfig(
        source="synthetic:turn", outputs=[f"sitl+px4://127.0.0.1:{port}", str(npz)],
        imu_rate_hz=250.0, duration_s=2.0, chunk_s=0.3, quiet=True, seed=4, lead_in_s=0,
        gnss={"rate_hz": 5.0, "model": "white"},
        sink_options={"px4": {"connect_timeout_s": 20, "timeout_s": 10, "mag": "dipole"}},
        imus=[{"name": "autopilot", "mount": "body", "outputs": [f"sitl+px4://127.0.0.1:{port}", str(npz)]}],
    )
    result, peer = run_against_peer(config, port, 500)
    data = np.load(npz)
    valid = data["gnss_valid"] > 0
    assert valid.sum() == 10 and len(peer.rx.gps) == 10  # 2 s at 5 Hz
    lat = np.array([m.lat for m in peer.rx.gps])
    # the fixes are the virtual receiver's (1e-7 deg integers), metres off the truth (2.5 m SD)
    np.testing.assert_allclose(lat, np.round(np.degrees(data["gnss_lat_rad"][valid]) * 1e7), atol=1)
    off_m = (lat - np.degrees(data["imu_lat_rad"][valid]) * 1e7) * 1e-7 * np.pi / 180 * 6.37e6
    assert 0.1 < np.sqrt(np.mean(off_m**2)) < 15.0


def test_px4_gets_its_own_body_imu_by_default(tmp_path: Path) -> None:
    """HIL_SENSOR carries the autopilot's body-mounted IMU: the float32 of a gimbal-off run's
    (IMU at the b_c origin, seed stream 1), although the run's gimbal moves."""
    from agisim_replay.pipeline import RunConfig, simulate

    port = free_port()
    config = RunConfig(
        source="synthetic:turn", outputs=[f"sitl+px4://127.0.0.1:{port}", str(tmp_path / "payload.npz")],
        imu_rate_hz=250.0, duration_s=1.0, chunk_s=0.3, quiet=True, seed=4, lead_in_s=0,
        sink_options={"px4": {"connect_timeout_s": 20, "timeout_s": 10, "mag": "dipole"}},
    )
    result, peer = run_against_peer(config, port, 250)
    assert result["status"] == "ok" and len(peer.rx.sensors) == 250
    off = simulate("synthetic:turn", imu_rate_hz=250.0, duration_s=1.0, seed=4, gimbal="off",
                   geometry={"l_gPgT_gP": [0, 0, 0], "l_gTgR_gT": [0, 0, 0]}, imus=[{"name": "x", "stream": 1}])
    acc = np.array([[m.xacc, m.yacc, m.zacc] for m in peer.rx.sensors])
    gyro = np.array([[m.xgyro, m.ygyro, m.zgyro] for m in peer.rx.sensors])
    np.testing.assert_array_equal(acc, off.meas.f_ibI_bI.astype(np.float32))
    np.testing.assert_array_equal(gyro, off.meas.omega_ibI_bI.astype(np.float32))
    payload = np.load(tmp_path / "payload.npz")  # the file beside it holds the gimbal's IMU
    assert not np.allclose(np.stack([payload[f"w_{a}"] for a in "xyz"], 1), off.meas.omega_ibI_bI, atol=0.05)


@pytest.mark.parametrize("noise", [True, False])
def test_still_vehicle_sensors_pass_px4s_stale_check(noise: bool) -> None:
    """60 s at rest: PX4's DataValidator (as the peer follows it) never sees the magnetometer's or
    the barometer's value repeat more than 100 times; without noise they repeat at once: STALE,
    which is what a real PX4 printed before the sensors had their models."""
    from agisim_replay.pipeline import RunConfig

    from peers.px4_sitl import px4_sensor_view

    port = free_port()
    quiet = {"mag": {"preset": "none"}, "baro": {"preset": "none", "temp": {"white_sd": 0.0, "bias_sd": 0.0}}}
    config = RunConfig(
        source="synthetic:static?duration=60", outputs=[f"sitl+px4://127.0.0.1:{port}"], imu_rate_hz=100.0,
        quiet=True, seed=2, lead_in_s=0, gimbal="off", sensors={} if noise else quiet,
        sink_options={"px4": {"connect_timeout_s": 20, "timeout_s": 10, "mag": "dipole"}},
    )
    result, peer = run_against_peer(config, port, 6000)
    assert result["status"] == "ok" and len(peer.rx.sensors) == 6000
    view = px4_sensor_view(peer.rx.sensors)
    assert len(view["mag"]) == 6000 and len(view["baro_pa"]) == 3000  # 100 Hz and 50 Hz
    for name in ("mag", "baro_pa"):
        v = view[name + "_validator"]
        assert v.puts == len(view[name])
        if noise:
            # the models' doubles never repeat; HIL_SENSOR carries float32 hPa (6e-5 hPa steps at
            # 1013 hPa against 0.027 hPa of noise): one value in ~1000 equals its predecessor. A
            # scalar puts two zeros, so a changed value counts 2, a repeated one 3 more: at most
            # two repeats in a row (8) over 3000 samples, against PX4's 100
            assert not v.stale and v.max_equal_count <= 8, (name, v.max_equal_count)
        else:
            assert v.stale, name
    if noise:
        # what PX4 receives has the presets' noise (HMC5883L 2 mG, MS5611 0.027 mbar at OSR 1024):
        # Allan deviation at one sample, within 10 % (6000 and 3000 samples: ~1-2 % estimates)
        mag_adev = np.sqrt(0.5 * np.mean(np.diff(view["mag"], axis=0) ** 2, axis=0))
        np.testing.assert_allclose(mag_adev, 2e-3, rtol=0.10)
        baro_adev = np.sqrt(0.5 * np.mean(np.diff(view["baro_pa"]) ** 2))
        assert baro_adev == pytest.approx(2.7, rel=0.10)


def test_airspeed_is_along_the_airframe_even_with_the_gimbal_imu() -> None:
    """PX4 turns the differential pressure into airspeed, sqrt(2 dp / rho); fed the gimbal IMU
    (autopilot_imu=gimbal, the sine gimbal moving), it still reads the airframe's forward
    air-relative speed (before, along the IMU x axis: -11 m/s on average)."""
    from agisim_replay.core.sensors import isa as isa_model
    from agisim_replay.pipeline import RunConfig

    from peers.px4_sitl import px4_sensor_view

    port = free_port()
    wind = [-4.0, 3.0, 0.0]
    config = RunConfig(
        source="synthetic:straight?duration=20&heading=30&speed=60", outputs=[f"sitl+px4://127.0.0.1:{port}"],
        imu_rate_hz=100.0, quiet=True, lead_in_s=0, autopilot_imu="gimbal", sensors={"airspeed": {"wind_n_mps": wind}},
        sink_options={"px4": {"connect_timeout_s": 20, "timeout_s": 10, "mag": "dipole", "airspeed": 1}},
    )
    result, peer = run_against_peer(config, port, 2000)
    view = px4_sensor_view(peer.rx.sensors)
    dp = view["diff_pressure_pa"]
    assert len(dp) == 2000
    rho = isa_model(np.array([1500.0]))[2][0]  # the flight's height; PX4 would take it from the baro
    tas = np.sqrt(2 * dp / rho)
    psi = np.radians(30.0)
    u = 60.0 - (wind[0] * np.cos(psi) + wind[1] * np.sin(psi))
    # 1.05 Pa of noise on ½ρu² at 61 m/s: 0.016 m/s per sample; the path's speed is 60 m/s to 0.1 %
    assert abs(np.mean(tas) - u) < 0.07 and np.std(tas) < 0.05


@pytest.mark.parametrize("delay_s", [None, 0.037])
def test_hil_gps_arrives_with_the_configured_latency(tmp_path: Path, delay_s: float | None) -> None:
    """Each HIL_GPS describes the vehicle ``gps_delay_s`` before the HIL_SENSOR it follows (PX4
    stamps a fix when it arrives and subtracts EKF2_GPS_DELAY, which PX4's SITL start-up sets to
    10 ms: the default); 37 ms falls between two 4 ms samples and is interpolated."""
    from agisim_replay.pipeline import RunConfig

    port = free_port()
    npz = tmp_path / "truth.npz"
    px4 = {"connect_timeout_s": 20, "timeout_s": 10, "mag": "dipole"} | (
        {} if delay_s is None else {"gps_delay_s": delay_s})
    config = RunConfig(
        source="synthetic:straight?duration=3&speed=60", outputs=[f"sitl+px4://127.0.0.1:{port}", str(npz)],
        imu_rate_hz=250.0, quiet=True, lead_in_s=0, gimbal="off", imu="none", sink_options={"px4": px4},
    )
    result, peer = run_against_peer(config, port, 750)
    data = np.load(npz)
    delay = 0.010 if delay_s is None else delay_s
    seen, lags = 0, []
    for kind in peer.rx.order:
        seen += kind == "HIL_SENSOR"
        if kind != "HIL_GPS":
            continue
        g = peer.rx.gps[len(lags)]
        k = seen - 1  # the sample whose HIL_SENSOR it follows
        t_arrive = data["t_s"][k]
        if t_arrive - delay < data["t_s"][0]:
            lags.append(None)
            continue
        lat_valid = np.degrees(np.interp(t_arrive - delay, data["t_s"], data["plat_lat_rad"])) * 1e7
        lat_now = np.degrees(data["plat_lat_rad"][k]) * 1e7
        assert abs(g.lat - lat_valid) <= 0.6  # 1e-7 deg rounding
        assert abs(lat_now - lat_valid) > 5  # 60 m/s x delay: 0.6 m or 2.2 m, 5-20 units of 1e-7 deg
        # time_usec is the fix's time of validity on the bridge's clock (µs from the start of
        # the first interval, t_s[0] - dt: the stream has no epoch)
        lags.append(t_arrive - (g.time_usec * 1e-6 + data["t_s"][0] - 0.004))
    assert len(lags) == 30 and all(abs(x - delay) < 2e-6 for x in lags if x is not None)


def test_speed_paces_the_px4_bridge_in_lockstep() -> None:
    """--speed 2: HIL_SENSOR leaves at stream time / 2, lockstep kept (one per actuator reply);
    before this the bridge ran as fast as PX4 answered (a 200 s flight in 33 s). (50 Hz: the
    test's peer parses four MAVLink messages a sample in this process, sharing the GIL; 100
    samples a second leave it room.)"""
    from agisim_replay.pipeline import RunConfig

    port = free_port()
    speed, n = 2.0, 500
    config = RunConfig(source="synthetic:straight?duration=10", outputs=[f"sitl+px4://127.0.0.1:{port}"],
                       imu_rate_hz=50.0, quiet=True, lead_in_s=0, imu="none", speed=speed,
                       sink_options={"px4": {"connect_timeout_s": 20, "timeout_s": 10, "mag": "dipole"}})
    result, peer = run_against_peer(config, port, n)
    assert result["status"] == "ok" and len(peer.rx.sensors) == n and peer.clock_errors == 0
    assert any("lockstep from sample" in m for m in result["messages"])
    t = np.array([m.time_usec for m in peer.rx.sensors]) * 1e-6
    arr = np.array(peer.rx.arrival_s)
    lag = (arr - arr[0]) - (t - t[0]) / speed
    # never early; before lockstep (PX4 booting, 10 samples) the bridge sends at 1x, then the
    # schedule catches up: from the second second on, on time (a loaded machine: the median)
    assert lag.min() > -1e-3
    assert arr[-1] - arr[0] > 9.98 / speed - 1e-3
    assert np.median(lag[100:]) < 10e-3 and result["pacing"]["p50_us"] < 5000


def test_a_new_bridge_does_not_resume_px4() -> None:
    """PX4 connects to its simulator once, at start-up (SimulatorMavlink::run loops on connect()
    until it succeeds, then only reads; it never reconnects), so a bridge restarted under a running
    PX4 is never called: the new bridge says so, and a new PX4 starts a new flight. (The ArduPilot
    bridge resumes instead: SITL keeps sending servo packets to whoever listens.)"""
    from agisim_replay.pipeline import RunConfig, run

    port = free_port()
    target = f"sitl+px4://127.0.0.1:{port}?connect_timeout_s=20&timeout_s=10&mag=dipole"
    config = RunConfig(source="synthetic:turn", outputs=[target], imu_rate_hz=100.0, duration_s=1.0,
                       lead_in_s=0, quiet=True)
    result, peer = run_against_peer(config, port, 100)
    assert result["status"] == "ok" and len(peer.rx.sensors) == 100
    with pytest.raises(SinkError, match="only when it starts"):
        run(RunConfig(source="synthetic:turn", outputs=[target.replace("connect_timeout_s=20", "connect_timeout_s=0.5")],
                      imu_rate_hz=100.0, duration_s=1.0, lead_in_s=0, quiet=True))
