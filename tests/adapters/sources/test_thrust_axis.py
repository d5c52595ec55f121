"""Which logs replay as multirotors (their acceleration above the logged velocity's coherent band
from the thrust axis), how a user turns it on or off, and what it does to real logs.

The vehicle type comes from the log's own records, read the way the autopilots write them:
ArduPilot's firmware line, FRAME_CLASS (AP_Motors' motor_frame_class) or "Frame: ..." message and
Q_ENABLE; MAVLink's MAV_TYPE (common.xml) from a tlog's HEARTBEAT or PX4's MAV_TYPE parameter.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from agisim_replay.adapters.sources import _logcommon as lc

from agisim_replay.errors import UsageError

ROOT = Path(__file__).resolve().parents[3]
LOGS = ROOT / ".." / "shared" / "logs"


@pytest.mark.parametrize(("messages", "params", "airframe"), [
    (["APM:Copter V3.4.4-rc1 (65ffe9d7)", "Frame: QUAD"], {"FRAME": 1.0}, "multirotor"),
    (["ArduCopter V3.6-dev (0258ac73)", "Frame: QUAD"], {"FRAME_CLASS": 1.0}, "multirotor"),
    (["ArduCopter V4.5.7 (2a3dc4b7)", "Frame: HEXA/X"], {"FRAME_CLASS": 2.0}, "multirotor"),
    (["ArduCopter V4.5.7 (2a3dc4b7)", "Frame: HELI"], {"FRAME_CLASS": 6.0}, "helicopter"),
    (["ArduCopter V4.5.7 (2a3dc4b7)"], {"FRAME_CLASS": 9.0}, "helicopter"),  # coax: thrust-vectoring vanes
    (["ArduCopter V4.5.7 (2a3dc4b7)"], {"FRAME_CLASS": 13.0}, "multirotor"),  # heli-quad: fixed rotor axes
    (["APM:Copter V3.4.4", "Frame: OCTA_QUAD"], {}, "multirotor"),
    (["APM:Copter V3.4.4", "Frame: SINGLE"], {}, "helicopter"),
    (["APM:Copter V3.4.4"], {}, "unknown"),  # nothing says which frame
    (["ArduPlane V4.4.3 (b1219f5b)"], {"Q_ENABLE": 0.0}, "fixed-wing"),
    (["ArduPlane V4.4.3 (b1219f5b)"], {"Q_ENABLE": 1.0}, "vtol"),
    (["ArduRover V4.5.0"], {}, "ground"),
    ([], {}, "unknown"),
])
def test_ardupilot_airframe(messages: list[str], params: dict[str, float], airframe: str) -> None:
    assert lc.ardupilot_airframe(messages, params)[0] == airframe


def test_mav_type_airframe() -> None:
    # common.xml MAV_TYPE: 2 quadrotor, 13 hexa, 14 octo, 15 tricopter, 29 dodeca, 35 deca, 43 generic
    # multirotor; 4 helicopter; 1 fixed wing; 19-25 VTOL; 10 ground rover; 11 surface boat
    assert [lc.mav_type_airframe(k) for k in (2, 13, 14, 15, 29, 35, 43)] == ["multirotor"] * 7
    assert lc.mav_type_airframe(4) == "helicopter"
    assert lc.mav_type_airframe(1) == "fixed-wing"
    assert lc.mav_type_airframe(22) == "vtol"
    assert lc.mav_type_airframe(11) == "ground"
    assert lc.mav_type_airframe(None) == lc.mav_type_airframe(99) == "unknown"


def test_the_option() -> None:
    assert lc.parse_options({}, {}).thrust_axis == "auto"
    assert lc.parse_options({"thrust_axis": "OFF"}, {}).thrust_axis == "off"
    assert lc.parse_options({"thrust_axis": True}, {}).thrust_axis == "on"
    with pytest.raises(UsageError, match="thrust_axis must be auto, on or off"):
        lc.parse_options({"thrust_axis": "maybe"}, {})
    nav = lc.NavLog("x", 0, lc.Stream("p", np.zeros(2), np.zeros((2, 3))), lc.Stream("v", np.zeros(2), np.zeros((2, 3))),
                    lc.Stream("a", np.zeros(2), np.repeat(np.eye(3)[None], 2, 0)), airframe="multirotor")
    assert lc.uses_thrust_axis(nav, lc.parse_options({}, {}))
    assert not lc.uses_thrust_axis(nav, lc.parse_options({"thrust_axis": "off"}, {}))
    assert not lc.uses_thrust_axis(nav, lc.parse_options({"smoothing": "off"}, {}))  # exact rows stay exact
    nav.airframe = "fixed-wing"
    assert not lc.uses_thrust_axis(nav, lc.parse_options({}, {}))
    assert lc.uses_thrust_axis(nav, lc.parse_options({"thrust_axis": "on"}, {}))


def test_the_cli_passes_it(tmp_path: Path) -> None:
    from agisim_replay.cli import build_parser, config_from_args, main

    args = build_parser().parse_args(["flight.bin", "--thrust-axis", "off", "--out", str(tmp_path / "x.csv")])
    assert config_from_args(args).source_options["thrust_axis"] == "off"
    assert main(["synthetic:static", "--thrust-axis", "sometimes", "--out", str(tmp_path / "x.csv")]) != 0
    assert not (tmp_path / "x.csv").exists()


SHARED = {  # file -> the airframe its own records give
    "copter_real_ap344_crash.bin": "multirotor",  # "Frame: QUAD" (3.4.4 has no FRAME_CLASS)
    "copter_real_ap36dev_hover.bin": "multirotor",  # FRAME_CLASS 1
    "plane_sitl_ap443_soaring.bin": "fixed-wing",
    "quadplane_sitl_ap310.tlog": "vtol",  # HEARTBEAT type 1 (ArduPlane) with Q_ENABLE 1
    "usv_gcs_mav.tlog": "ground",  # HEARTBEAT type 10 (ArduRover)
    "px4_sitl_quad_takeoff.ulg": "multirotor",  # MAV_TYPE 2
    "px4_ascend_test.ulg": "multirotor",
    "px4_auterion_quadrotor_local.ulg": "multirotor",
    "px4_real_vtol_hop.ulg": "vtol",  # MAV_TYPE 22
}


@pytest.mark.shared_logs
@pytest.mark.parametrize("name", sorted(SHARED))
def test_shared_logs_name_their_airframe(name: str) -> None:
    if not (LOGS / name).is_file():
        pytest.skip(f"shared log {name} not found at {LOGS}")
    from agisim_replay.plugins import make_source

    src = make_source(str(LOGS / name), {})
    try:
        for seg in src.segments():
            list(seg.pieces)
        d = src.describe()
    finally:
        src.close()
    assert d["airframe"] == SHARED[name]
    said = d["notes"][-1]
    assert said.startswith("acceleration: ")
    assert ("thrust axis" in said) == (SHARED[name] == "multirotor"), said
    # every segment of a multirotor says where its thrust axis took over: 0.5 Hz ... the 5 Hz
    # smoothing corner (at most 0.4 x the stream's rate)
    assert bool(d["thrust_axis_hz"]) == (SHARED[name] == "multirotor")
    assert all(0.5 <= f <= 5.0 for f in d["thrust_axis_hz"]), d["thrust_axis_hz"]
