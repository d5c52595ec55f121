"""docs/sitl.md "Recipes": each recipe's agisim-replay command run end to end against the test
peers (tests/peers: ArduPilot SITL's SIM_JSON side, PX4's simulator_mavlink side), as written
there, with a free port and --duration to bound the flight; and what the recipe says the bridge
prints and sends."""

from __future__ import annotations

import re
import shlex
import socket
import threading
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

from agisim_replay.cli import main  # noqa: E402

from helpers.net import free_port  # noqa: E402
from peers.ardupilot_sitl import ArduPilotSitlPeer  # noqa: E402
from peers.px4_sitl import Px4SitlPeer, px4_sensor_view  # noqa: E402

DURATION_S = 2.0
LEAD_IN_S = 30.0  # the SITL bridges' default: the recipes do not set it


def recipes() -> dict[str, tuple[str, str]]:
    """name -> (agisim-replay command, the autopilot's command) from docs/sitl.md."""
    text = (ROOT / "docs" / "sitl.md").read_text()
    out = {}
    for m in re.finditer(r"<!-- recipe: ([\w-]+) -->\s*```sh\n(.*?)```\s*```sh\n(.*?)```", text, re.S):
        cmd = next(line for line in m.group(2).splitlines() if line.startswith("agisim-replay "))
        out[m.group(1)] = (cmd, m.group(3).replace("\\\n", " "))
    return out


def test_the_docs_hold_the_four_recipes() -> None:
    assert set(recipes()) == {"arduplane", "arducopter", "px4-quad", "px4-plane"}


def run_recipe(name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[list[str], int, str, str]:
    cmd, autopilot = recipes()[name]
    monkeypatch.chdir(tmp_path)  # the recipes write their files where they run
    argv = shlex.split(cmd)[1:]
    argv = [a.replace("samples/", f"{ROOT}/samples/") if a.startswith("samples/") else a for a in argv]
    kind = socket.SOCK_DGRAM if "sitl+ardupilot" in cmd else socket.SOCK_STREAM
    port = free_port(kind)
    argv = [re.sub(r"127\.0\.0\.1:(9002|4560)", f"127.0.0.1:{port}", a) for a in argv]
    return argv + ["--duration", str(DURATION_S)], port, cmd, autopilot


def rate_of(argv: list[str]) -> float:
    return float(argv[argv.index("--imu-rate") + 1])


@pytest.mark.parametrize("name", ["arduplane", "arducopter"])
def test_ardupilot_recipe(name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                          capsys: pytest.CaptureFixture[str]) -> None:
    argv, port, cmd, autopilot = run_recipe(name, tmp_path, monkeypatch)
    rate = rate_of(argv)
    n = int(round((LEAD_IN_S + DURATION_S) * rate))
    out: dict = {}
    th = threading.Thread(target=lambda: out.update(code=main(argv)), daemon=True)
    th.start()
    peer = ArduPilotSitlPeer(("127.0.0.1", port), frame_rate=int(rate))
    try:
        assert peer.run(n, timeout=60.0, resend_s=0.2) == n
        th.join(60)
        assert peer.step(timeout=0.3) is None  # the stream is over
    finally:
        peer.close()
    assert out.get("code") == 0
    err = capsys.readouterr().err
    # the bridge prints the location the recipe starts SITL at
    loc = re.search(r"--custom-location=(\S+)", autopilot).group(1)
    assert f"--custom-location={loc}" in err
    # the first 30 s: the flight's first state held (at rest on the runway, on the ground)
    vel = np.array([f.values["velocity"] for f in peer.frames])
    lead = int(LEAD_IN_S * rate)
    assert np.abs(vel[:lead]).max() < 1e-3
    gyro = np.array([f.values["gyro"] for f in peer.frames[:lead]])
    assert np.all(np.diff(gyro, axis=0) != 0)  # the IMU is alive while still (paper Table 2 noise)
    if "plane.mcap" in cmd:
        from mcap.reader import make_reader

        with open(tmp_path / "plane.mcap", "rb") as fh:
            topics = {c.topic for c in make_reader(fh).get_summary().channels.values()}
        assert {"/imu/autopilot/data", "/imu/payload/data"} <= topics


@pytest.mark.parametrize("name", ["px4-quad", "px4-plane"])
def test_px4_recipe(name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    argv, port, cmd, _ = run_recipe(name, tmp_path, monkeypatch)
    rate = rate_of(argv)
    n = int(round((LEAD_IN_S + DURATION_S) * rate))
    out: dict = {}
    th = threading.Thread(target=lambda: out.update(code=main(argv + ["--quiet"])), daemon=True)
    th.start()
    peer = Px4SitlPeer(("127.0.0.1", port), boot_sensors=10)
    try:
        peer.connect(timeout=60.0)
        peer.run(n, timeout=120.0)
        th.join(60)
    finally:
        peer.close()
    assert out.get("code") == 0 and len(peer.rx.sensors) == n and peer.clock_errors == 0
    view = px4_sensor_view(peer.rx.sensors)
    for sensor in ("mag", "baro_pa"):  # PX4's stale check passes while the vehicle sits still
        assert not view[sensor + "_validator"].stale and len(view[sensor]) > 0
    lead = int(LEAD_IN_S * rate)
    vel = np.array([[g.vn, g.ve, g.vd] for g in peer.rx.gps])
    assert np.abs(vel[: int(LEAD_IN_S * 10) - 1]).max() <= 1  # cm/s: at rest during the lead-in
    if "airspeed=1" in cmd:
        dp = view["diff_pressure_pa"]
        assert len(dp) == n and abs(np.mean(dp[:lead])) < 0.5  # no airspeed on the runway
    else:
        assert len(view["diff_pressure_pa"]) == 0
