"""Geo-pointing gimbal profile ``point:LAT,LON,ALT`` (issue 8).

Independent checks: the sensor axis from the IMU *truth* pose (C_bI_n and position, through
the WGS84 round trip) against the line of sight to the target; the jets' derivatives against
finite-difference stencils of the solved angles; the horizon condition from the truth
attitude; continuity through a full turn (pan wraps) and through an overflight (the branch
switch); chunk invariance.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agisim_replay.core import earth
from agisim_replay.core.pointing import PanCarry, PointingSetup, parse_target, solve_continuous, solve_pointing
from agisim_replay.errors import UsageError
from agisim_replay.pipeline import simulate
from agisim_replay.plugins import make_gimbal_profile, make_source
from agisim_replay.records import GimbalGeometry

from helpers.motions import Rocking

#: outside synthetic:turn's 1146 m turn circle (3.8 km east of the start): pan sweeps 360°
TARGET = "32.0,52.04,0"
#: the synthetic sources' start point and default height
LAT0, LON0, H0 = 32.0, 52.0, 1500.0


def los_error(chunk, target: str, axis=(1.0, 0.0, 0.0)) -> np.ndarray:
    """Angle between the sensor axis and the line of sight, from the IMU truth only."""
    T = parse_target(target, "point")
    r = earth.geodetic_to_ecef(chunk.imu.lat_rad, chunk.imu.lon_rad, chunk.imu.h_m)
    los_n = np.einsum("nji,nj->ni", earth.C_n_e(chunk.imu.lat_rad, chunk.imu.lon_rad), T - r)
    s_n = chunk.imu.C_b_n @ np.asarray(axis)
    return np.arctan2(np.linalg.norm(np.cross(s_n, los_n), axis=1), np.sum(s_n * los_n, axis=1))


def test_points_within_1e6_rad_through_a_full_turn_and_angles_stay_continuous() -> None:
    c = simulate("synthetic:turn?duration=130", gimbal=f"point:{TARGET}", imu="none", chunk_s=1.0)
    err = los_error(c, TARGET)
    # spec: 1e-6 rad; the solver converges to ~1e-13, the truth round trip (Heikkinen, sub-mm
    # over ~4 km) is ~1e-12 rad
    assert err.max() < 1e-6
    assert np.allclose(c.extra["pointing_error_rad"], err, atol=1e-9)
    assert np.array_equal(c.extra["gimbal_cmd_rad"], c.gimbal_rad)
    pan = c.gimbal_rad[:, 0]
    assert np.ptp(pan) > 2 * math.pi  # 390° of turn: pan goes once round, unwrapped
    # continuity: per-sample steps bounded by the rates (3°/s turn, target ~1-5 km away)
    steps = np.abs(np.diff(c.gimbal_rad, axis=0))
    assert steps.max() < math.radians(0.1)


def test_derivatives_are_the_time_derivatives_of_the_angles() -> None:
    traj = next(iter(next(iter(Rocking(60.0).segments())).pieces))
    setup = PointingSetup(parse_target("32.01,52.01,0", "point"), np.array([1.0, 0.0, 0.0]), "horizon",
                          GimbalGeometry())
    t = np.linspace(5.0, 55.0, 41)
    ang = solve_pointing(traj.state(t), setup)[0]
    # 7-point central first-derivative stencil (6th order), h = 0.01 s, applied to the solved
    # angles (-> theta_dot) and to the solved rates (-> theta_ddot). The jets are exact, so the
    # difference is the stencil's own error: truncation h^6/140 θ⁽⁷⁾ (θ⁽⁸⁾ for the rates) — the
    # horizon roll under the 0.5 Hz rocking has θ⁽⁵⁾ ~ 750 rad/s⁵ (measured from the h^4 error of
    # a 5-point stencil), so θ⁽⁷⁾ ~ 1e4, θ⁽⁸⁾ ~ 1e5-1e6 (each order adds a factor ~π and the
    # geometry's harmonics): 7e-11 / 1e-9 — plus the rounding of the solved values (~5e-12, the
    # geodetic vertical of the horizon roll) times 1.8/h: 1e-9.
    w1 = np.array([-1, 9, -45, 0, 45, -9, 1]) / 60
    h = 0.01
    sols = [solve_pointing(traj.state(t + k * h), setup)[0] for k in range(-3, 4)]
    d1 = sum(w1[k] * sols[k].theta_rad for k in range(7)) / h
    d2 = sum(w1[k] * sols[k].theta_dot for k in range(7)) / h
    assert np.abs(d1 - ang.theta_dot).max() < 2e-9
    assert np.abs(d2 - ang.theta_ddot).max() < 5e-9
    assert np.abs(ang.theta_dot[:, 2]).max() > 0.05  # the horizon roll really moves


def test_horizon_roll_keeps_the_imu_y_axis_level_while_pointing() -> None:
    c = simulate(Rocking(20.0), gimbal=f"point:{TARGET}", gimbal_options={"roll": "horizon"}, imu="none")
    assert los_error(c, TARGET).max() < 1e-6
    # the horizon is b_c's local vertical; the truth C_b_n is at the IMU (0.14 m away): the two
    # verticals differ by 0.14 m / 6.4e6 m = 2e-8 rad
    assert np.abs(c.imu.C_b_n[:, 2, 1]).max() < 1e-7
    assert np.abs(c.gimbal_rad[:, 2]).max() > math.radians(3.0)  # it compensates the 5° rocking
    zero = simulate(Rocking(20.0), gimbal=f"point:{TARGET}", imu="none")
    assert np.abs(zero.imu.C_b_n[:, 2, 1]).max() > 0.05  # without it the y axis tilts


def test_overflight_switches_branch_and_stays_continuous() -> None:
    # straight north at 60 m/s over a target 900 m north of the start, 1500 m below
    tgt = "32.0081,52.0,0"
    c = simulate("synthetic:straight?duration=60", gimbal=f"point:{tgt}", imu="none", chunk_s=1.0)
    assert los_error(c, tgt).max() < 1e-6
    tilt = c.gimbal_rad[:, 1]
    assert tilt.min() < -math.radians(120) and tilt.max() > -math.radians(60)  # through -90°
    assert np.ptp(c.gimbal_rad[:, 0]) < 1e-6  # pan stays put (no 180° flip)
    assert np.abs(np.diff(c.gimbal_rad, axis=0)).max() < math.radians(0.1)


def test_target_on_the_pan_axis_holds_the_last_pan() -> None:
    src = make_source(f"synthetic:static?lat={LAT0}&lon={LON0}&h={H0}", {})
    traj = next(iter(next(iter(src.segments())).pieces))
    geo = GimbalGeometry(l_gPgT_gP=np.zeros(3), l_gTgR_gT=np.zeros(3))
    setup = PointingSetup(parse_target(f"{LAT0},{LON0},0", "point"), np.array([1.0, 0.0, 0.0]), "zero", geo)
    st = traj.state(np.array([1.0, 2.0, 3.0]))
    ang, carry = solve_continuous(st, setup, PanCarry(principal=0.7, flip=False, pan=0.7))
    assert np.allclose(ang.theta_rad[:, 0], 0.7) and np.all(ang.theta_dot[:, 0] == 0.0)
    assert np.allclose(ang.theta_rad[:, 1], -math.pi / 2, atol=1e-6)  # straight down
    assert np.all(np.isfinite(ang.theta_ddot)) and carry.pan == pytest.approx(0.7)
    c = simulate(f"synthetic:static?lat={LAT0}&lon={LON0}&duration=3", gimbal=f"point:{LAT0},{LON0},0",
                 imu="none", geometry={"l_gPgT_gP": [0, 0, 0], "l_gTgR_gT": [0, 0, 0]})
    assert np.all(c.gimbal_rad[:, 0] == 0.0)  # held at the stream's start value
    assert los_error(c, f"{LAT0},{LON0},0").max() < 1e-6


@pytest.mark.parametrize("mode", ["exact", "paper"])
def test_chunk_invariance_with_pointing(mode: str) -> None:
    runs = [simulate("synthetic:turn?duration=20", gimbal=f"point:{TARGET}", kinematics=mode, imu="consumer-mems",
                     seed=2, chunk_s=cs) for cs in (1.0, 7.3)]
    a, b = runs
    assert np.array_equal(a.gimbal_rad, b.gimbal_rad)
    assert np.array_equal(a.meas.omega_ibI_bI, b.meas.omega_ibI_bI)
    assert np.array_equal(a.true.f_ibI_bI, b.true.f_ibI_bI)
    assert np.array_equal(a.extra["pointing_error_rad"], b.extra["pointing_error_rad"])
    assert los_error(a, TARGET).max() < 1e-6


def test_other_sensor_axis() -> None:
    # a camera looking along the IMU's +z (down at zero angles) still stares at the target
    c = simulate("synthetic:turn?duration=30", gimbal=f"point:{TARGET}", gimbal_options={"sensor_axis": "+z"},
                 imu="none")
    assert los_error(c, TARGET, (0.0, 0.0, 1.0)).max() < 1e-6


@pytest.mark.parametrize("spec, options", [
    ("point:32,52", {}), ("point:a,b,c", {}), ("point:95,52,0", {}),
    (f"point:{TARGET}", {"sensor_axis": [0, 0, 0]}), (f"point:{TARGET}", {"roll": "level"}),
    (f"point:{TARGET}", {"bogus": 1}),
])
def test_bad_specs_are_usage_errors(spec: str, options: dict) -> None:
    with pytest.raises(UsageError):
        make_gimbal_profile(spec, options)
