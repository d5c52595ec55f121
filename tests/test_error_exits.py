"""What an error exit keeps (README "Errors", docs/sitl.md "Errors"): a peer that stops, stalls or
closes ends the run with one error line, and every other output holds exactly the samples the
peer was sent; a peer that never connected leaves no output behind."""

from __future__ import annotations

import socket
import threading
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from agisim_replay.cli import main

from helpers.net import free_port
from peers.ardupilot_sitl import ArduPilotSitlPeer
from peers.px4_sitl import Px4SitlPeer


def cli_in_thread(argv: list[str]) -> tuple[threading.Thread, dict]:
    out: dict = {}

    def target() -> None:
        out["code"] = main(argv)

    th = threading.Thread(target=target, daemon=True)
    th.start()
    return th, out


def error_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.strip()]


def csv_t(path: Path) -> np.ndarray:
    return np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)[:, 0]


def mcap_imu_times(path: Path, topic: str) -> np.ndarray:
    with open(path, "rb") as fh:
        return np.array([m.log_time for _, c, m in make_reader(fh).iter_messages(topics=[topic])], dtype=np.int64)


def test_ardupilot_that_stops_one_line_and_the_outputs_hold_what_it_was_sent(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    port = free_port(socket.SOCK_DGRAM)
    csv, npz, mcap = tmp_path / "payload.csv", tmp_path / "payload.npz", tmp_path / "run.mcap"
    th, out = cli_in_thread([
        "synthetic:turn?duration=60", "--quiet", "--imu-rate", "200", "--lead-in", "2", "--chunk", "1.3",
        "--out", f"sitl+ardupilot://127.0.0.1:{port}?timeout_s=0.5&connect_timeout_s=20",
        "--out", str(csv), "--out", str(npz), "--out", str(mcap)])
    peer = ArduPilotSitlPeer(("127.0.0.1", port))
    try:
        sent = peer.run(777, timeout=20.0, resend_s=0.2)  # SITL steps 777 frames, then stops
    finally:
        peer.close()
    th.join(30)
    assert sent == 777 and out["code"] == 1
    lines = error_lines(capsys.readouterr().err)
    # one line: the cause, and what was kept; no "interrupted" (nobody pressed Ctrl-C)
    assert len(lines) == 1, lines
    assert lines[0].startswith("agisim-replay: error: ArduPilot SITL") and "after 777 samples" in lines[0]
    assert "interrupted" not in lines[0] and "hold every sample sent" in lines[0]
    # the payload's outputs: exactly the 777 samples the autopilot was sent (same rate, same grid)
    ts = np.array([f.values["timestamp"] for f in peer.frames])
    t_csv = csv_t(csv)
    expect = ts + (t_csv[0] - ts[0])  # the bridge's physics time starts at the first interval
    np.testing.assert_allclose(t_csv, expect, rtol=0, atol=1e-9)
    assert len(np.load(npz)["t_s"]) == 777
    assert len(mcap_imu_times(mcap, "/imu/payload/data")) == 777
    assert len(mcap_imu_times(mcap, "/imu/autopilot/data")) == 777
    assert not list(tmp_path.glob("*.partial"))


def test_a_slower_payload_keeps_what_was_sent_up_to_its_time(tmp_path: Path) -> None:
    # the autopilot's IMU at 400 Hz to the bridge, the payload's at 100 Hz to the CSV: the CSV
    # holds the payload samples up to the time of the last one sent, and no later one
    from agisim_replay.errors import SinkError
    from agisim_replay.pipeline import RunConfig

    from helpers.background import run_in_background

    port = free_port(socket.SOCK_DGRAM)
    csv = tmp_path / "payload.csv"
    cfg = RunConfig(source="synthetic:turn?duration=30", imu_rate_hz=400.0, lead_in_s=0, quiet=True,
                    outputs=[f"sitl+ardupilot://127.0.0.1:{port}?timeout_s=0.5&connect_timeout_s=20", str(csv)],
                    imus=[{"name": "autopilot", "mount": "body"}, {"name": "payload", "rate_hz": 100}])
    th, result = run_in_background(cfg)
    peer = ArduPilotSitlPeer(("127.0.0.1", port))
    try:
        assert peer.run(1001, timeout=20.0, resend_s=0.2) == 1001
    finally:
        peer.close()
    th.join(30)
    assert isinstance(result.get("error"), SinkError)
    t = csv_t(csv)
    # 1001 samples of 2.5 ms: up to t = 2.5025 s; the payload's 10 ms samples up to 2.50 s
    np.testing.assert_allclose(t, 0.01 * np.arange(1, 251), atol=1e-9)


@pytest.mark.parametrize("how", ["closes", "stalls"])
def test_px4_that_closes_or_stalls_one_line_and_the_outputs_hold_what_it_was_sent(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], how: str) -> None:
    port = free_port()
    csv = tmp_path / "payload.csv"
    th, out = cli_in_thread([
        "synthetic:turn?duration=60", "--quiet", "--imu-rate", "100", "--lead-in", "1",
        "--out", f"sitl+px4://127.0.0.1:{port}?timeout_s=0.5&connect_timeout_s=20&mag=dipole",
        "--out", str(csv)])
    peer = Px4SitlPeer(("127.0.0.1", port), boot_sensors=5, stop_replying_after=300 if how == "stalls" else None)
    try:
        peer.connect(timeout=20.0)
        peer.run(300, timeout=20.0)
        if how == "closes":
            peer.close()
        th.join(30)
    finally:
        peer.close()
    assert out["code"] == 1
    lines = error_lines(capsys.readouterr().err)
    assert len(lines) == 1, lines
    word = "closed the connection" if how == "closes" else "lockstep stalled"
    assert lines[0].startswith("agisim-replay: error: PX4 SITL") and word in lines[0] and "interrupted" not in lines[0]
    sent = int(lines[0].split(" after ")[1].split(" samples")[0])
    assert sent >= 300  # what PX4 received, and what was in flight when it went
    assert len(csv_t(csv)) == sent


def test_sitl_that_never_connects_leaves_no_output(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    port = free_port(socket.SOCK_DGRAM)
    outs = [tmp_path / "a.csv", tmp_path / "a.npz", tmp_path / "a.mcap"]
    argv = ["synthetic:turn?duration=60", "--quiet", "--out", f"sitl+ardupilot://127.0.0.1:{port}?connect_timeout_s=0.4"]
    for p in outs:
        argv += ["--out", str(p)]
    assert main(argv) == 1
    lines = error_lines(capsys.readouterr().err)
    assert len(lines) == 1 and "no servo packet" in lines[0] and "no output was written" in lines[0]
    assert not any(p.exists() for p in outs) and not list(tmp_path.iterdir())


def test_readme_and_sitl_docs_say_the_same() -> None:
    root = Path(__file__).resolve().parents[1]
    readme = (root / "README.md").read_text()
    sitl = (root / "docs" / "sitl.md").read_text()
    for doc in (readme, sitl):
        flat = " ".join(doc.split())
        assert "exactly the samples" in flat and "never connected" in flat
        assert "no output" in flat and "one error line" in flat
