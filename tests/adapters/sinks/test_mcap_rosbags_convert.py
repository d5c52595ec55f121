"""rosbags-convert (a converter nobody here wrote) turns our ros2 MCAP into a rosbag2 sqlite3 bag
and a ROS 1 bag, and every message reads back (rosbags' AnyReader, with the definitions each bag
carries) with the same count, log times and values, bit for bit, as in the MCAP."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rosbags.highlevel")
pytest.importorskip("mcap_ros2.decoder")

from agisim_replay.pipeline import RunConfig, run

from helpers.mcap_readers import python_digest, rosbags_digest


@pytest.fixture(scope="module")
def source(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("conv") / "run.mcap"
    run(RunConfig(source="synthetic:turn?duration=3&epoch_ns=1700000000250000000", outputs=[str(path)],
                  imu_rate_hz=100.0, gimbal="stabilize", gnss={"enabled": True}, seed=5, quiet=True))
    return path


def _convert(src: Path, dst: Path, *extra: str) -> None:
    exe = shutil.which("rosbags-convert", path=str(Path(sys.executable).parent)) or shutil.which("rosbags-convert")
    assert exe, "rosbags-convert is installed with rosbags (the test extra)"
    out = subprocess.run([exe, "--src", str(src), "--dst", str(dst), *extra], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr


@pytest.mark.parametrize("kind", ["rosbag2-sqlite3", "ros1"])
def test_rosbags_convert_reads_back_every_message(tmp_path, source, kind):
    if kind == "ros1":
        dst = tmp_path / "run.bag"
        _convert(source, dst)
    else:
        dst = tmp_path / "run_sqlite3"
        _convert(source, dst, "--dst-storage", "sqlite3")
        assert any(p.suffix == ".db3" for p in dst.iterdir())
    ours = python_digest(source)["topics"]
    theirs = rosbags_digest(dst)["topics"]
    assert set(theirs) == set(ours) and len(ours) == 12
    for topic, a in ours.items():
        b = theirs[topic]
        assert (b["count"], b["log_time_sum"]) == (a["count"], a["log_time_sum"]), topic
        assert b["schema"] == a["schema"], topic
        # every field of ours, bit for bit (ROS 1 adds header.seq; nothing else may differ)
        extra = set(b["fields"]) - set(a["fields"])
        assert extra <= {p for p in b["fields"] if p.endswith("header.seq")}, (topic, extra)
        for path, f in a["fields"].items():
            assert (b["fields"][path]["n"], b["fields"][path]["bits"]) == (f["n"], f["bits"]), f"{topic}.{path}"
        assert b["strings"] == a["strings"], topic
