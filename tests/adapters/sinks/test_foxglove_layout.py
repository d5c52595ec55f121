"""docs/foxglove-layout*.json: built from the Foxglove SDK's layout types, in the app's layout
file format, and referencing only topics, fields and frames that a file of that profile has."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

pytest.importorskip("foxglove.layouts")
pytest.importorskip("mcap_ros2.decoder")

from agisim_replay.adapters.sinks.foxglove_layout import FILES, PANEL_TYPES, layout_text

from agisim_replay.pipeline import RunConfig, run

from helpers.mcap_readers import python_digest

DOCS = Path(__file__).resolve().parents[3] / "docs"
_PATH = re.compile(r"^(/[A-Za-z0-9_/]+?)\.([A-Za-z0-9_.\[\]]+)$")


@pytest.mark.parametrize("profile", sorted(FILES))
def test_docs_file_is_the_generated_layout(profile):
    assert (DOCS / FILES[profile]).read_text(encoding="utf-8") == layout_text(profile), (
        "regenerate: python -m agisim_replay.adapters.sinks.foxglove_layout docs")


def _leaves(node):
    if isinstance(node, str):
        return [node]
    return _leaves(node["first"]) + _leaves(node["second"])


def _strings(obj, out):
    if isinstance(obj, dict):
        for k, v in obj.items():
            _strings(k, out)
            _strings(v, out)
    elif isinstance(obj, list):
        for v in obj:
            _strings(v, out)
    elif isinstance(obj, str):
        out.append(obj)
    return out


@pytest.mark.parametrize("profile", sorted(FILES))
def test_layout_references_only_what_the_file_has(tmp_path, profile):
    layout = json.loads((DOCS / FILES[profile]).read_text(encoding="utf-8"))
    # the app's file format: every panel of the split tree configured, known panel types
    assert sorted(_leaves(layout["layout"])) == sorted(layout["configById"])
    assert {k.split("!")[0] for k in layout["configById"]} == set(PANEL_TYPES.values())
    path = tmp_path / "run.mcap"
    run(RunConfig(source="synthetic:turn?duration=2", outputs=[f"{path}?profile={profile}"], imu_rate_hz=50.0,
                  quiet=True))
    d = python_digest(path)["topics"]
    frames = set(d["/tf"]["strings"]["transforms[].child_frame_id"]) | set(
        d["/tf"]["strings"]["transforms[].parent_frame_id" if profile == "foxglove" else "transforms[].header.frame_id"])
    checked = 0
    for text in _strings(layout["configById"], []):
        if not text.startswith("/"):
            continue
        m = _PATH.match(text)
        topic, field = (m.group(1), m.group(2)) if m else (text, None)
        assert topic in d and d[topic]["count"] > 0, f"{text}: no topic {topic} in a {profile} file"
        if field is not None:
            index = re.search(r"\[(\d+)\]$", field)
            name = re.sub(r"\[\d+\]$", "[]", field)
            assert name in d[topic]["fields"], f"{text}: {topic} has no numeric field {field}"
            if index:  # every message has that element
                assert d[topic]["fields"][name]["n"] >= (int(index.group(1)) + 1) * d[topic]["count"]
        checked += 1
    assert checked >= 14  # 12 signal series, 3 gimbal angles, the URDF and the map topic
    three = layout["configById"]["3D!agisim-gimbal"]
    assert three["followTf"] in frames and {"gimbal_pan", "gimbal_tilt", "gimbal_roll", "imu_link"} <= frames
    fix = layout["configById"]["map!agisim-track"]["followTopic"]
    assert d[fix]["schema"] in ("sensor_msgs/msg/NavSatFix", "foxglove.LocationFix")
