"""Every message of every file decodes in the readers Foxglove and Lichtblick run (Node).

tests/js/decode_mcap.mjs opens each file with @mcap/core's indexed reader (zstd/lz4 through
@mcap/support's wasm handlers) and decodes every message: ros2msg/cdr with @foxglove/rosmsg
``parse(text, {ros2: true})`` + @foxglove/rosmsg2-serialization ``MessageReader``, protobuf with
protobufjs from the FileDescriptorSet, json with JSON.parse. Its per-topic counts and exact
float64 checksums must equal those of the Python readers (mcap + mcap_ros2 / google.protobuf /
json) on the same file, for every profile, encoding and compression the sink writes.

Without node or tests/js/node_modules (``npm ci --prefix tests/js``) the tests skip with the
reason, except under CI (CI=true), where .ci/run installs them and a skip would hide a failure.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("mcap_ros2.decoder")

from agisim_replay.pipeline import RunConfig, run

from helpers.mcap_readers import compare, js_digest, node_unavailable, python_digest

ENCODINGS = {  # name -> sink options
    "ros2-cdr": {"profile": "ros2"},
    "foxglove-json": {"profile": "foxglove"},
    "foxglove-protobuf": {"profile": "foxglove", "foxglove_encoding": "protobuf"},
}
SOURCE = "synthetic:turn?duration=4&epoch_ns=1700000000250000000"
TARGET = "point:32.004,52.002,1400"  # ~450 m north-east of the synthetic start, below it
#: several IMU instances in one file: each under /imu/<name>/ (the body one in its own frame)
TWO_IMUS = [{"name": "autopilot", "mount": "body", "l_bcbI_bc": [0.1, 0.0, -0.05], "preset": "consumer-mems"},
            {"name": "payload", "mount": "gimbal"}]
#: (file id, encoding, compression, gimbal, gnss, imus)
CASES = [
    *[(f"{e}-{c}-sine-gnss", e, c, "sine", True, []) for e in ENCODINGS for c in ("zstd", "lz4", "none")],
    *[(f"{e}-zstd-point", e, "zstd", TARGET, False, []) for e in ENCODINGS],
    *[(f"{e}-zstd-stabilize-gnss", e, "zstd", "stabilize", True, []) for e in ENCODINGS],
    *[(f"{e}-zstd-sine-gnss-two-imus", e, "zstd", "sine", True, TWO_IMUS) for e in ENCODINGS],
]


def _require_node() -> None:
    reason = node_unavailable()
    if reason is None:
        return
    if os.environ.get("CI") == "true":
        pytest.fail(f"CI must run the Node readers: {reason}")
    pytest.skip(reason)


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    _require_node()
    root = tmp_path_factory.mktemp("js")
    out = {}
    for name, enc, comp, gimbal, gnss, imus in CASES:
        path = root / f"{name}.mcap"
        opts = {**ENCODINGS[enc], "compression": comp}
        run(RunConfig(source=SOURCE, outputs=[str(path)], imu_rate_hz=100.0, gimbal=gimbal, seed=3,
                      gnss={"enabled": True, "rate_hz": 5.0} if gnss else {},
                      sink_options={"mcap": opts}, quiet=True, imus=imus))
        out[name] = path
    return out


@pytest.fixture(scope="module")
def digests(files: dict[str, Path]) -> dict[str, tuple[dict[str, Any], dict[str, Any]]]:
    js = js_digest(list(files.values()))
    return {name: (js[str(path)], python_digest(path)) for name, path in files.items()}


@pytest.mark.parametrize("name", [c[0] for c in CASES])
def test_js_readers_decode_every_message_like_python(name, digests):
    js, py = digests[name]
    assert compare(js, py) == []
    assert sum(t["count"] for t in js["topics"].values()) == py["message_count"] > 0
    assert all(t["errors"] == 0 for t in js["topics"].values())
    # every channel carries messages, and the IMU topic every sample (4 s at 100 Hz)
    assert all(t["count"] > 0 for t in js["topics"].values())
    imu_topics = ["/imu/autopilot/data", "/imu/payload/data"] if name.endswith("two-imus") else ["/imu/data"]
    assert [js["topics"][t]["count"] for t in imu_topics] == [400] * len(imu_topics)


def test_comparison_detects_a_changed_value(digests):
    """The checksum is exact: one flipped mantissa bit in one message is a difference."""
    js, py = digests["ros2-cdr-zstd-sine-gnss"]
    field = py["topics"]["/imu/data"]["fields"]["angular_velocity.x"]
    field["bits"] = format((int(field["bits"], 16) + 1) % (1 << 64), "x")
    problems = compare(js, py)
    assert len(problems) == 1 and problems[0].startswith("/imu/data.angular_velocity.x: JS n=400")


def test_the_old_schema_spelling_is_rejected_by_foxglove(tmp_path):
    """Control: the ``MSG: std_msgs/msg/Header`` spelling this project wrote before fails in the
    JS readers (so the passing tests above are not vacuous)."""
    _require_node()
    from agisim_replay.adapters.sinks.mcap_schemas import ros2msg_text
    from mcap.writer import Writer

    path = tmp_path / "old.mcap"
    text = ros2msg_text("sensor_msgs/msg/JointState").replace("MSG: std_msgs/Header", "MSG: std_msgs/msg/Header")
    text = text.replace("MSG: builtin_interfaces/Time", "MSG: builtin_interfaces/msg/Time")
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2")
        sid = w.register_schema("sensor_msgs/msg/JointState", "ros2msg", text.encode())
        cid = w.register_channel("/j", "cdr", sid)
        w.add_message(cid, log_time=1, publish_time=1,
                      data=b"\x00\x01\x00\x00" + bytes(8) + b"\x01\x00\x00\x00\x00\x00\x00\x00" + bytes(16))
        w.finish()
    js = js_digest([path])[str(path)]
    assert js["topics"]["/j"]["errors"] == 1
    assert "Expected 1 top level type definition for 'std_msgs/Header'" in js["topics"]["/j"]["first_error"]


SHARED_COPTER = Path(__file__).resolve().parents[3] / ".." / "shared" / "logs" / "copter_real_ap36dev_hover.bin"


def test_a_vibrating_replay_of_a_real_log_decodes_like_python(tmp_path):
    """A real quad's log replayed with the vibration fitted to it and the ICM-42688-P front end
    (issue 19): Foxglove's readers decode every message of the file to the Python readers'
    numbers, bit for bit, and the IMU topic carries the vibration (its specific force differs in
    every component from the same replay without it, on the same seed)."""
    _require_node()
    if not SHARED_COPTER.is_file():
        pytest.skip(f"shared log not found at {SHARED_COPTER}")
    paths = {}
    for tag, extra in (("vib", {"vibration": "fit", "front_end": "icm-42688-p"}), ("plain", {})):
        paths[tag] = tmp_path / f"{tag}.mcap"
        run(RunConfig(source=str(SHARED_COPTER), outputs=[str(paths[tag])], imu_rate_hz=200.0, seed=5,
                      sink_options={"mcap": {"profile": "ros2"}}, quiet=True, **extra))
    js = js_digest(list(paths.values()))
    py = {tag: python_digest(p) for tag, p in paths.items()}
    for tag, p in paths.items():
        assert compare(js[str(p)], py[tag]) == [], tag
        assert all(t["errors"] == 0 for t in js[str(p)]["topics"].values())
    vib, plain = (py[t]["topics"]["/imu/data"]["fields"] for t in ("vib", "plain"))
    for axis in "xyz":
        key = f"linear_acceleration.{axis}"
        assert vib[key]["n"] == plain[key]["n"] > 40_000  # 240 s at 200 Hz
        assert vib[key]["bits"] != plain[key]["bits"], axis
