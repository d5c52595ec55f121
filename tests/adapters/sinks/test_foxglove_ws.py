"""Live view (foxglove+ws:): a WebSocket client speaking the Foxglove protocol (foxglove.sdk.v1:
serverInfo, advertise, subscribe, binary message data) receives, from the Foxglove SDK's server,
every message the MCAP file of the same run holds, byte for byte, and decodes it with the
advertised schema."""

from __future__ import annotations

import json
import struct
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("foxglove")
ws_client = pytest.importorskip("websockets.sync.client")
from mcap.reader import make_reader  # noqa: E402
from mcap.records import Schema  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402
from websockets.exceptions import ConnectionClosed  # noqa: E402

from agisim_replay.cli import main  # noqa: E402
from agisim_replay.errors import UsageError  # noqa: E402
from agisim_replay.pipeline import RunConfig, run  # noqa: E402
from agisim_replay.plugins import make_sink  # noqa: E402

from helpers.net import free_port  # noqa: E402


def _connect(port: int, deadline: float):
    while True:
        try:
            return ws_client.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=5)
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def _file_messages(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list[tuple[int, bytes]]] = {}
    with open(path, "rb") as fh:
        for _s, ch, m in make_reader(fh).iter_messages(log_time_order=True):
            out.setdefault(ch.topic, []).append((m.log_time, bytes(m.data)))
    return out


@pytest.mark.parametrize("profile", ["ros2", "foxglove"])
def test_client_receives_and_decodes_what_the_file_holds(tmp_path, profile):
    port = free_port()
    path = tmp_path / "same.mcap"
    target = f"foxglove+ws://127.0.0.1:{port}?wait_client_s=120&profile={profile}"
    cfg = RunConfig(source="synthetic:turn?duration=2", outputs=[target, f"{path}?profile={profile}"],
                    imu_rate_hz=100.0, realtime=True, gimbal="point:32.004,52.002,1400", gnss={"enabled": True},
                    quiet=True)
    result: list = []
    thread = threading.Thread(target=lambda: result.append(run(cfg)), daemon=True)
    thread.start()
    got: dict[int, list[tuple[int, bytes]]] = {}
    times: list[int] = []
    with _connect(port, time.monotonic() + 120) as ws:
        info = json.loads(ws.recv(timeout=30))
        assert info["op"] == "serverInfo" and "time" in info["capabilities"]
        channels: dict[int, dict] = {}
        while not channels:
            msg = json.loads(ws.recv(timeout=30))
            if msg["op"] == "advertise":
                channels.update({c["id"]: c for c in msg["channels"]})
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1000 + c, "channelId": c} for c in channels]}))
        while True:  # until the server stops at the end of the run (it closes the connection)
            try:
                frame = ws.recv(timeout=60)
            except (TimeoutError, ConnectionClosed):
                break
            if isinstance(frame, str):
                continue  # status / further advertisements
            op = frame[0]
            if op == 1:  # message data: subscription id u32, log time u64, payload
                sub, t = struct.unpack_from("<IQ", frame, 1)
                got.setdefault(sub - 1000, []).append((t, bytes(frame[13:])))
            elif op == 2:  # server time
                times.append(struct.unpack_from("<Q", frame, 1)[0])
    thread.join(timeout=60)
    assert result and result[0]["status"] == "ok"
    file_msgs = _file_messages(path)
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    file_schemas = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()}
    live = {channels[c]["topic"]: v for c, v in got.items()}
    assert set(live) == set(file_msgs) == {c["topic"] for c in channels.values()}
    for topic, msgs in file_msgs.items():
        assert live[topic] == msgs, topic  # every message, same log time, same bytes
    assert len(live["/imu/data"]) == 200 and len(live["/robot_description"]) == 1
    assert "/gimbal/pointing_error" in live and "/gnss/fix" in live
    assert times and times == sorted(times) and times[-1] == max(t for v in live.values() for t, _ in v)
    # decode with what the server advertised (not the file): schema names, encodings, text
    for c in channels.values():
        fs = file_schemas[c["topic"]]
        assert (c["schemaName"], c["schemaEncoding"]) == (fs.name, fs.encoding)
    if profile == "ros2":
        ch = next(c for c in channels.values() if c["topic"] == "/imu/data")
        schema = Schema(id=1, name=ch["schemaName"], encoding=ch["schemaEncoding"], data=ch["schema"].encode())
        decode = DecoderFactory().decoder_for("cdr", schema)
        imu = [decode(p) for _, p in live["/imu/data"]]
        assert all(9.0 < m.linear_acceleration.z < 10.6 for m in imu)  # FLU specific force, ~+g up
    else:
        fix = [json.loads(p) for _, p in live["/gnss/fix"]]
        assert all(f["position_covariance_type"] == 2 and 31.9 < f["latitude"] < 32.1 for f in fix)


def test_loopback_only_unless_asked(tmp_path):
    with pytest.raises(UsageError, match="allow_remote=true"):
        make_sink("foxglove+ws://0.0.0.0:8765", {})
    with pytest.raises(UsageError, match="allow_remote=true"):
        make_sink("foxglove+ws://192.168.1.2:8765", {})
    for ok in ("foxglove+ws://127.0.0.1:8765", "foxglove+ws://localhost:1", "foxglove+ws://[::1]:2",
               "foxglove+ws:", "foxglove+ws://0.0.0.0:9?allow_remote=true"):
        sink = make_sink(ok, {})
        assert sink.allow_remote or sink.host in ("127.0.0.1", "localhost", "::1")
    with pytest.raises(UsageError, match="unknown foxglove_ws option"):
        make_sink("foxglove+ws://127.0.0.1:1?compression=lz4", {})


def test_port_in_use_and_no_client_are_one_line_errors(tmp_path, capsys):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        rc = main(["synthetic:turn?duration=1", "--out", f"foxglove+ws://127.0.0.1:{port}", "-q"])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and err.startswith(f"agisim-replay: error: cannot serve ws://127.0.0.1:{port}:") and "\n" not in err
    rc = main(["synthetic:turn?duration=1", "--out", f"foxglove+ws://127.0.0.1:{free_port()}?wait_client_s=0.3", "-q"])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and "no Foxglove client subscribed" in err and "\n" not in err


def test_a_late_client_still_gets_the_robot_description(tmp_path):
    """/robot_description is published once per run; a client that subscribes to it later (the
    usual case: the app is opened during the flight) is sent it again, once."""
    port = free_port()
    cfg = RunConfig(source="synthetic:turn?duration=3", outputs=[f"foxglove+ws://127.0.0.1:{port}"],
                    imu_rate_hz=50.0, realtime=True, quiet=True)
    thread = threading.Thread(target=lambda: run(cfg), daemon=True)
    thread.start()
    got: dict[str, list[int]] = {}
    with _connect(port, time.monotonic() + 120) as ws:
        json.loads(ws.recv(timeout=30))
        channels = {}
        while not channels:
            msg = json.loads(ws.recv(timeout=30))
            if msg["op"] == "advertise":
                channels = {c["id"]: c["topic"] for c in msg["channels"]}
        ids = {t: c for c, t in channels.items()}
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": ids["/imu/data"], "channelId": ids["/imu/data"]}]}))
        late = False
        while True:
            try:
                frame = ws.recv(timeout=60)
            except (TimeoutError, ConnectionClosed):
                break
            if isinstance(frame, bytes) and frame[0] == 1:
                sub, t = struct.unpack_from("<IQ", frame, 1)
                got.setdefault(channels[sub], []).append(t)
                if not late and channels[sub] == "/imu/data":
                    # the stream is under way (its robot description went out already): subscribe now
                    late = True
                    rd = ids["/robot_description"]
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": rd, "channelId": rd}]}))
    thread.join(timeout=60)
    assert late and got["/robot_description"] == [20_000_000]  # once, with its own stamp (the first sample's)
    assert len(got["/imu/data"]) > 10
