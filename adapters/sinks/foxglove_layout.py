"""A Foxglove layout for agisim-replay files and live views (``docs/foxglove-layout*.json``).

Panels: a 3D view on the TF tree (display frame ``base_link``, following its pose, so the gimbal
links move in front of the camera; the URDF on ``/robot_description`` draws them as bodies), a
Map of the platform's track (``/platform/fix``; the Map panel shows ``/gnss/fix`` too when the
run has it), and plots of simulated vs true specific force and angular rate (``/imu/data`` vs
``/imu/truth``, FLU) and of the gimbal angles.

The panel configurations are built with the Foxglove SDK's typed layout classes
(``foxglove.layouts``: the field names the app reads) and put in the layout file format the
Foxglove app exports and imports (``configById`` + a ``layout`` tree of splits), which Lichtblick
reads too. ``python -m agisim_replay.adapters.sinks.foxglove_layout DIR`` writes both files.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

#: file name under docs/ for each message profile
FILES = {"ros2": "foxglove-layout.json", "foxglove": "foxglove-layout-foxglove-profile.json"}
#: the app's panel type ids (the prefix of a configById key)
PANEL_TYPES = {"ThreeDee": "3D", "Map": "map", "Plot": "Plot"}
_SIM, _TRUE = "/imu/data", "/imu/truth"
_COLORS = {"x": ("#e6194b", "#f5a3b1"), "y": ("#3cb44b", "#a6dcae"), "z": ("#4363d8", "#a8b8ee")}


def _config(panel: Any, title: str) -> dict[str, Any]:
    cfg: dict[str, Any] = json.loads(panel.to_json())["config"]
    cfg["foxglovePanelTitle"] = title
    return cfg


def _signal_plot(fl: Any, field: str) -> Any:
    series = []
    for axis, (c_sim, c_true) in _COLORS.items():
        series.append(fl.PlotSeries(value=f"{_SIM}.{field}.{axis}", label=f"{axis} simulated", color=c_sim,
                                    enabled=True, timestamp_method="receiveTime"))
        series.append(fl.PlotSeries(value=f"{_TRUE}.{field}.{axis}", label=f"{axis} true", color=c_true,
                                    enabled=True, timestamp_method="receiveTime"))
    return fl.PlotPanel(config=fl.PlotConfig(paths=series, show_legend=True, is_synced=True))


def foxglove_layout(profile: str = "ros2") -> dict[str, Any]:
    """The layout (a JSON-able dict) for files and live views of ``profile`` (``ros2`` or
    ``foxglove``)."""
    import foxglove.layouts as fl

    if profile == "ros2":
        gimbal = [(f"/gimbal/joint_states.position[{i}]", name) for i, name in enumerate(("pan", "tilt", "roll"))]
    elif profile == "foxglove":
        gimbal = [(f"/gimbal/angles.{name}", name) for name in ("pan", "tilt", "roll")]
    else:
        raise ValueError(f"unknown profile {profile!r}")
    three = fl.ThreeDeePanel(config=fl.ThreeDeeConfig(
        follow_tf="base_link", follow_mode="follow-pose",
        camera_state=fl.ThreeDeeCameraState(distance=0.8, perspective=True, phi=60.0, theta_offset=135.0,
                                            target_offset=(0.05, 0.0, -0.05)),
        scene=fl.BaseRendererSceneSettings(transforms=fl.BaseRendererTransforms(show_label=True, axis_size=0.06)),
        topics={"/robot_description": fl.BaseRendererUrdfTopicSettings(visible=True, opacity=0.8)},
    ))
    track = fl.MapPanel(config=fl.MapConfig(follow_topic="/platform/fix", layer="map", zoom_level=16,
                                            topic_colors={"/platform/fix": "#f58231"}))
    angles = fl.PlotPanel(config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=v, label=f"{n} (rad)", enabled=True, timestamp_method="receiveTime")
               for v, n in gimbal],
        show_legend=True, is_synced=True))
    panels = {
        "3D!agisim-gimbal": _config(three, "Gimbal TF chain (base_link)"),
        "map!agisim-track": _config(track, "Track"),
        "Plot!agisim-f": _config(_signal_plot(fl, "linear_acceleration"), "Specific force, m/s² (FLU)"),
        "Plot!agisim-w": _config(_signal_plot(fl, "angular_velocity"), "Angular rate, rad/s (FLU)"),
        "Plot!agisim-gimbal": _config(angles, "Gimbal angles, rad"),
    }
    tree = {
        "direction": "row",
        "first": {"direction": "column", "first": "3D!agisim-gimbal", "second": "map!agisim-track",
                  "splitPercentage": 60},
        "second": {"direction": "column", "first": "Plot!agisim-f",
                   "second": {"direction": "column", "first": "Plot!agisim-w", "second": "Plot!agisim-gimbal",
                              "splitPercentage": 50},
                   "splitPercentage": 34},
        "splitPercentage": 50,
    }
    return {"configById": panels, "globalVariables": {}, "userNodes": {}, "playbackConfig": {"speed": 1},
            "layout": tree}


def layout_text(profile: str = "ros2") -> str:
    """The layout file's text (indented JSON, ends with a newline)."""
    return json.dumps(foxglove_layout(profile), indent=2, ensure_ascii=False) + "\n"


def main(argv: list[str]) -> int:
    out = Path(argv[0]) if argv else Path("docs")
    for profile, name in FILES.items():
        (out / name).write_text(layout_text(profile), encoding="utf-8")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main(sys.argv[1:]))
