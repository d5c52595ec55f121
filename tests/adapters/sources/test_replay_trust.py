"""What a replay trusts and what it repairs: the plausibility gate, ULog ground truth, late and
missing references, and the three shared logs with estimator events.
"""

from __future__ import annotations

import copy
import csv
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agisim_replay.errors import InputError, SourceError
from tests.helpers.inject import inject_ulog

ROOT = Path(__file__).resolve().parents[3]
LOGS = ROOT / ".." / "shared" / "logs"


def shared(name: str) -> Path:
    path = LOGS / name
    if not path.is_file():
        pytest.skip(f"{name} not found in {LOGS} (needs ../shared beside the repo)")
    return path


# ------------------------------------------------------------------ plausibility gate
@pytest.mark.shared_logs
def test_a_diverged_solution_is_named_and_strict_refuses_it(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    from agisim_replay.cli import main
    from agisim_replay.pipeline import simulate

    out = tmp_path / "blowup.ulg"
    # the EKF blows up between 14 and 18 s: 400 m/s north, 4 km of height
    inject_ulog(shared("px4_sitl_quad_takeoff.ulg"), out, 0.0, blowup=(14.0, 18.0))
    with caplog.at_level(logging.WARNING, logger="agisim_replay"):
        simulate(str(out), gimbal="off", imu="none", imu_rate_hz=50.0)
    lines = [r.getMessage() for r in caplog.records if "implausible truth" in r.getMessage()]
    assert any("speed up to" in m for m in lines), lines
    assert any("|f| up to" in m for m in lines), lines
    # the stretch named is the blow-up's, not the flight around it
    spans = [tuple(float(x) for x in m.split("t = ")[1].split(" s:")[0].split(" to ")) for m in lines if "speed" in m]
    assert all(14.0 <= a and b <= 18.0 for a, b in spans), spans
    # --strict: one error line, exit 1, no output left behind
    target = tmp_path / "o.csv"
    assert main([str(out), "--out", str(target), "--strict", "-q"]) == 1
    assert not target.exists() and not (tmp_path / "o.csv.partial").exists()
    with pytest.raises(InputError, match="implausible truth"):
        simulate(str(out), gimbal="off", imu="none", imu_rate_hz=50.0, source_options={"strict": True})


@pytest.mark.shared_logs
def test_the_simulated_imus_range_is_part_of_the_gate(caplog: pytest.LogCaptureFixture) -> None:
    from agisim_replay.plugins import make_source

    path = shared("plane_sitl_ap443_soaring.bin")  # 12.5 g rolls (README)
    with caplog.at_level(logging.WARNING, logger="agisim_replay"):
        src = make_source(str(path), {"imu_range_mps2": 8 * 9.80665})
        list(src.segments())
        src.close()
    lines = [r.getMessage() for r in caplog.records if "saturates" in r.getMessage()]
    assert lines and all("beyond its range of 78 m/s²" in m for m in lines)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="agisim_replay"):
        src = make_source(str(path), {})  # no range (an error-free IMU): 12.5 g is plausible
        list(src.segments())
        src.close()
    assert not [r for r in caplog.records if "saturates" in r.getMessage() or "implausible" in r.getMessage()]


def test_estimator_status_words() -> None:
    from agisim_replay.adapters.sources._logcommon import status_from_flags

    t = np.arange(20.0)
    sol = np.full(20, 0b111)
    sol[:3] = 0  # start-up: not yet valid, not reported
    sol[10:13] = 0b110  # attitude lost in flight
    found = status_from_flags(t, sol, np.where(t == 15, 4, 0), "EKF")
    assert [(f.t0_s, f.t1_s) for f in found] == [(10.0, 12.0), (15.0, 15.0)]
    assert "attitude not valid" in found[0].why and "filter faults" in found[1].why
    # an estimator that never reports a valid attitude (beside the AHRS that flies) says nothing
    assert status_from_flags(t, np.zeros(20), None, "EKF") == []


# ------------------------------------------------------------------ ULog ground truth
def _with_groundtruth(src: Path, dst: Path, yaw_deg: float, north_m: float) -> None:
    """A copy of a PX4 log with SITL ground-truth topics: the attitude turned by ``yaw_deg`` and
    the local position moved ``north_m`` north (so that truth=sim is told apart from nav)."""
    from pyulog import ULog

    u = ULog(str(src))
    next_id = max(d.msg_id for d in u.data_list) + 1
    for base in ("vehicle_attitude", "vehicle_local_position"):
        d = next(x for x in u.data_list if x.name == base and x.multi_id == 0)
        gt = copy.deepcopy(d)
        gt.name = base + "_groundtruth"
        gt.msg_id = next_id
        next_id += 1
        if base == "vehicle_attitude":
            h = math.radians(yaw_deg) / 2
            w, z = math.cos(h), math.sin(h)
            q = np.column_stack([gt.data[f"q[{i}]"] for i in range(4)]).astype(float)
            new = np.column_stack([w * q[:, 0] - z * q[:, 3], w * q[:, 1] - z * q[:, 2],
                                   w * q[:, 2] + z * q[:, 1], w * q[:, 3] + z * q[:, 0]])
            for i in range(4):
                gt.data[f"q[{i}]"] = new[:, i].astype(np.float32)
        else:
            gt.data["x"] = (gt.data["x"] + north_m).astype(np.float32)
            for k in ("xy_valid", "z_valid", "v_xy_valid", "v_z_valid", "xy_global", "z_global"):
                gt.data[k] = np.ones_like(gt.data[k])
            ok = np.isfinite(d.data["ref_lat"])
            for k in ("ref_lat", "ref_lon", "ref_alt"):
                gt.data[k] = np.full_like(gt.data[k], d.data[k][ok][-1])
        fmt = copy.deepcopy(u._message_formats[base])
        fmt.name = gt.name
        u._message_formats[gt.name] = fmt
        u._data_list.append(gt)
    u.write_ulog(str(dst))


@pytest.mark.shared_logs
def test_ulog_truth_sim_reads_the_groundtruth_topics(tmp_path: Path) -> None:
    from agisim_replay.core.rotation import dcm_to_euler
    from agisim_replay.plugins import make_source

    out = tmp_path / "gt.ulg"
    _with_groundtruth(shared("px4_sitl_quad_takeoff.ulg"), out, yaw_deg=5.0, north_m=3.0)
    nav = make_source(str(out), {})
    sim = make_source(str(out), {"truth": "sim"})
    assert any("groundtruth" in n for n in sim.nav.notes) and sim.describe()["nav_events"] == []
    t = sim.nav.att.t_s
    # in the air, after the log's last (recorded, -0.11°) yaw reset at 21.14 s, which the
    # replay of the navigation solution removes from the stretch before it and the simulator's
    # truth never had
    sel = (t > 21.2) & (t < 24)
    common, i_s, i_n = np.intersect1d(t[sel], nav.nav.att.t_s, return_indices=True)
    yaw_s = dcm_to_euler(sim.nav.att.values[sel][i_s])[:, 2]
    yaw_n = dcm_to_euler(nav.nav.att.values[i_n])[:, 2]
    dyaw = np.degrees(np.angle(np.exp(1j * (yaw_s - yaw_n))))
    assert np.allclose(dyaw, 5.0, atol=0.01), dyaw[:5]  # float32 quaternions
    # 3 m north of the navigation solution's position (same reference)
    tp = sim.nav.pos.t_s
    lat_s = np.interp(15.0, tp, sim.nav.pos.values[:, 0])
    lat_n = np.interp(15.0, nav.nav.pos.t_s, nav.nav.pos.values[:, 0])
    assert (lat_s - lat_n) * 6.36e6 == pytest.approx(3.0, abs=0.05)
    nav.close()
    sim.close()


@pytest.mark.shared_logs
def test_ulog_truth_sim_without_groundtruth_is_one_clear_error() -> None:
    from agisim_replay.plugins import make_source

    with pytest.raises(SourceError, match="vehicle_attitude_groundtruth"):
        make_source(str(shared("px4_sitl_quad_takeoff.ulg")), {"truth": "sim"})


# ------------------------------------------------------------------ late and missing references
@pytest.mark.shared_logs
def test_a_reference_that_becomes_valid_late_anchors_the_samples_before_it(tmp_path: Path) -> None:
    from pyulog import ULog

    from agisim_replay.plugins import make_source

    src = shared("px4_ascend_test.ulg")  # reference valid throughout
    u = ULog(str(src))
    lp = next(d for d in u.data_list if d.name == "vehicle_local_position")
    t = lp.data["timestamp"] / 1e6
    late = t > t[0] + 0.9 * (t[-1] - t[0])  # valid only in the last tenth
    for k in ("xy_global", "z_global"):
        lp.data[k] = late.astype(lp.data[k].dtype)
    lp.data["ref_lat"] = np.where(late, lp.data["ref_lat"], np.nan)
    out = tmp_path / "late.ulg"
    u.write_ulog(str(out))
    a, b = make_source(str(src), {}), make_source(str(out), {})
    # every sample is replayed, at the first valid reference: the same positions
    assert len(b.nav.pos) == len(a.nav.pos)
    assert np.allclose(b.nav.pos.values, a.nav.pos.values, atol=1e-12)
    assert any("reference" in n and "nearest valid" in n for n in b.nav.notes)


@pytest.mark.shared_logs
def test_a_local_only_flight_replays_with_origin_and_its_gyro_compares(tmp_path: Path) -> None:
    from agisim_replay.commands.compare import compare_log
    from agisim_replay.plugins import make_source

    path = shared("px4_auterion_quadrotor_local.ulg")
    with pytest.raises(InputError, match="strict"):  # its horizontal fallback, first
        make_source(str(path), {"strict": True})
    src = make_source(str(path), {"origin": "47.3977,8.5456,488"})
    assert np.degrees(src.nav.pos.values[0, :2]) == pytest.approx([47.3977, 8.5456], abs=1e-6)
    assert any("given by the user" in n for n in src.describe()["notes"])
    src.close()
    result, _ = compare_log(str(path), source_options={"origin": "47.3977,8.5456,488"})
    # issue 13: r >= 0.97 on every axis; measured 0.9998/0.9995/0.9960 after the in-flight yaw
    # reset (6.3°, recorded) and a 25° magnetic heading excursion that the gyro does not show
    # (137-142 s) are removed; 0.91 on z with the excursion left in
    corr = [result["gyro"]["air"][ax]["corr"] for ax in "xyz"]
    assert min(corr) >= 0.97, corr


# ------------------------------------------------------------------ the shared logs with events
@pytest.mark.shared_logs
def test_px4_in_flight_yaw_reset_is_removed() -> None:
    from agisim_replay.commands.compare import compare_log

    result, _ = compare_log(str(shared("px4_ascend_test.ulg")))
    corr = [result["gyro"]["air"][ax]["corr"] for ax in "xyz"]
    # logs README: a 21° yaw reset at 1098.95 s read as motion gave r = 0.32 on z; removed
    # (the record, and the EKF's +4.5° settling in the next 0.25 s that the gyro does not show)
    # measured 0.994/0.985/0.997
    assert min(corr) >= 0.97, corr


@pytest.mark.shared_logs
def test_a_boat_at_rest_stays_at_rest_through_the_origin_step(tmp_path: Path) -> None:
    from agisim_replay.core import earth
    from agisim_replay.pipeline import RunConfig, run

    out = tmp_path / "usv.csv"
    run(RunConfig(source=str(shared("usv_gcs_mav.tlog")), outputs=[str(out)], gimbal="off", imu="none",
                  imu_rate_hz=50.0, quiet=True))
    with out.open() as fh:
        rows = list(csv.reader(fh))
    col = {n: i for i, n in enumerate(rows[0])}
    d = np.array(rows[1:], dtype=float)
    vd = d[:, col["plat_vd_mps"]]
    f = np.linalg.norm(d[:, [col["true_f_x"], col["true_f_y"], col["true_f_z"]]], axis=1)
    r = earth.geodetic_to_ecef(d[:, col["plat_lat_rad"]], d[:, col["plat_lon_rad"]], d[:, col["plat_h_m"]])
    g = np.linalg.norm(earth.gravity_ecef(r), axis=1)
    # issue 13: |vd| <= 0.2 m/s and |f| within 0.05 m/s² of gravity everywhere (with the 584 m
    # origin step left in: 7 m/s of climb). Measured 0.02 m/s and 0.046 m/s²: the rest is the
    # 1 cm/s quantisation of GLOBAL_POSITION_INT's vz at 4 Hz
    assert np.max(np.abs(vd)) <= 0.2
    assert np.max(np.abs(f - g)) <= 0.05
    # and the height is the one after the origin was set, all along
    assert np.ptp(d[:, col["plat_h_m"]]) < 1.0


def _fmt(result: dict[str, Any]) -> str:  # pragma: no cover - debugging aid
    return str({k: result[k] for k in ("gyro", "accel")})


def test_a_gyro_in_other_axes_switches_heading_detection_off(caplog: pytest.LogCaptureFixture) -> None:
    """A log whose gyro is not in the attitude's axes (a board rotation not applied) must not
    have its heading "repaired" from it: detection is switched off with a warning."""
    from agisim_replay.adapters.sources import _logcommon as lc

    from agisim_replay.core.rotation import euler_to_dcm

    t = np.arange(0.0, 60.0, 0.1)
    yaw = 0.5 * np.sin(2 * np.pi * t / 7.0)
    roll = 0.3 * np.sin(2 * np.pi * t / 5.0)
    C = euler_to_dcm(np.column_stack([roll, np.zeros_like(t), yaw]))
    # body rates of this motion: p = roll', r = yaw' (pitch 0, small-angle cross terms aside)
    p = 0.3 * 2 * np.pi / 5.0 * np.cos(2 * np.pi * t / 5.0)
    r = 0.5 * 2 * np.pi / 7.0 * np.cos(2 * np.pi * t / 7.0)
    w_true = np.column_stack([p, np.sin(roll) * r, np.cos(roll) * r])
    llh = np.column_stack([np.full_like(t, 0.8), np.full_like(t, 0.15), np.full_like(t, 100.0)])
    opts = lc.parse_options({}, {})
    for w, expect_off in ((w_true, False), (w_true[:, [2, 0, 1]], True)):
        C_jump = C.copy()
        C_jump[t >= 30.0] = lc_heading(np.radians(5.0)) @ C_jump[t >= 30.0]
        nav = lc.NavLog("synthetic", 0, lc.Stream("pos", t, llh), lc.Stream("vel", t, np.zeros((len(t), 3))),
                        lc.Stream("att", t, C_jump))
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="agisim_replay"):
            lc.repair(nav, (t, w), np.zeros(0), opts)
        off = any("does not follow" in r.getMessage() for r in caplog.records)
        assert off == expect_off
        found = [e for e in nav.events if e.kind == "heading"]
        assert (len(found) == 0) if expect_off else (len(found) == 1 and "+5.0°" in found[0].what)


def lc_heading(angle: float) -> np.ndarray:
    from agisim_replay.core.resets import heading_rotation

    return heading_rotation(angle)


@pytest.mark.shared_logs
def test_the_simulators_own_state_confirms_every_heading_event_removed() -> None:
    """An independent check: the ArduRover SITL log carries SIMSTATE, the simulator's state.
    Every heading jump the replay removed from the EKF's attitude must be one the simulated
    vehicle did not make (SIMSTATE's heading still across it), and the repaired attitude must
    not turn there either."""
    from agisim_replay.core.rotation import dcm_to_euler
    from agisim_replay.plugins import make_source

    path = shared("usv_gcs_mav.tlog")
    sim = make_source(str(path), {"truth": "sim"})
    rep = make_source(str(path), {})
    t_s, yaw_s = sim.nav.att.t_s, np.unwrap(dcm_to_euler(sim.nav.att.values)[:, 2])
    events = [e for e in rep.nav.events if e.kind == "heading"]
    assert events  # the EKF's yaw steps at start-up and when the origin is set
    t_r, yaw_r = rep.nav.att.t_s, np.unwrap(dcm_to_euler(rep.nav.att.values)[:, 2])
    for e in events:
        a, b = e.t_s - 0.3, (e.t_end_s or e.t_s) + 0.05
        turned = np.degrees(np.interp(b, t_s, yaw_s) - np.interp(a, t_s, yaw_s))
        # SIMSTATE's heading is a float32 in rad: 1e-3° is its resolution here
        assert abs(turned) < 0.05, (e.line(), turned)
        # and the repaired attitude does not turn there either: from the sample before the
        # event to its last step (the early telemetry is at 1 Hz: whole samples, no interpolation)
        i0 = int(np.searchsorted(t_r, e.t_s)) - 1
        i1 = int(np.searchsorted(t_r, e.t_end_s or e.t_s))
        assert abs(np.degrees(yaw_r[i1] - yaw_r[i0])) < 0.05, e.line()
    sim.close()
    rep.close()
