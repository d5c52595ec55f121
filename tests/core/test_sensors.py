"""Magnetometer, barometer and airspeed sensor models (core.sensors): truth against published
numbers and closed forms, noise against the preset, chunking, and no value that repeats."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agisim_replay.core.sensor_presets import sensor_preset, sensor_setup
from agisim_replay.core.sensors import (
    FieldModel,
    SensorParams,
    apply_sensor_errors,
    dipole_field_ned,
    dynamic_pressure,
    isa,
    isa_altitude,
    sensor_carry,
)
from agisim_replay.errors import UsageError
from agisim_replay.pipeline import RunConfig, Simulation
from agisim_replay.records import concat_chunks

SENSORS = {"mag": {}, "baro": {}, "airspeed": {}}


def sensor_run(source: str, chunk_s: float = 20.0, **kw) -> object:  # noqa: ANN003
    sim = Simulation(RunConfig(source=source, imu="none", sensors=kw.pop("sensors", SENSORS), chunk_s=chunk_s, **kw))
    out = concat_chunks([c for g in sim.chunk_sets() for c in g])
    sim.source.close()
    return out


def test_isa_against_the_icao_table() -> None:
    # ICAO Doc 7488 / US Standard Atmosphere 1976 table values (geopotential altitude)
    # (geopotential altitude): the layer bases 0, 11 km, 20 km, which the standard defines
    h = np.array([0.0, 11000.0, 20000.0])
    p, T, rho = isa(h)
    np.testing.assert_allclose(p, [101325.0, 22632.06, 5474.889], rtol=1e-6)
    np.testing.assert_allclose(T, [288.15, 216.65, 216.65], atol=1e-9)
    np.testing.assert_allclose(rho, [1.2250, 0.36392, 0.088035], rtol=1e-4)
    np.testing.assert_allclose(isa_altitude(p), h, atol=1e-6)


def test_dipole_and_wmm_fields() -> None:
    pytest.importorskip("pygeomag")
    lat, lon, h = np.radians([47.4]), np.radians([8.5]), np.array([500.0])
    wmm = FieldModel("wmm", 2025.5).field_n(lat, lon, h, np.array([0.0]))[0]
    from pygeomag import GeoMag

    r = GeoMag().calculate(glat=47.4, glon=8.5, alt=0.5, time=2025.5, allow_date_outside_lifespan=True)
    np.testing.assert_allclose(wmm, np.array([r.x, r.y, r.z]) * 1e-9, rtol=1e-12)
    dip = dipole_field_ned(lat, lon, h)[0] * 1e-9
    assert abs(np.linalg.norm(dip) / np.linalg.norm(wmm) - 1) < 0.2  # the dipole is the main term
    const = FieldModel([2e-5, 0.0, 4e-5]).field_n(lat, lon, h, np.array([0.0]))
    np.testing.assert_array_equal(const, [[2e-5, 0.0, 4e-5]])
    with pytest.raises(UsageError):
        FieldModel("igrf")


def test_static_sensors_never_repeat_and_have_the_presets_noise() -> None:
    ch = sensor_run("synthetic:static?duration=60", imu_rate_hz=100.0, gimbal="off")
    ex = ch.extra
    presets = {"mag_bI_T": sensor_preset("mag", None).main, "baro_pressure_pa": sensor_preset("baro", None).main,
               "baro_temperature_k": sensor_preset("baro", None).temp,
               "diff_pressure_pa": sensor_preset("airspeed", None).main}
    for name, params in presets.items():
        y = np.asarray(ex[name], dtype=float).reshape(len(ch), -1)
        # no value repeats bit for bit while the vehicle is still (each component)
        assert np.all(np.diff(y, axis=0) != 0.0), name
        # overlapping Allan deviation at one sample, ADEV(tau0)^2 = <(y[k+1]-y[k])^2>/2: the white
        # noise SD (the drifts add < 0.1 % at 10 ms); 6000 samples estimate it to ~1 %: within 10 %
        adev = np.sqrt(0.5 * np.mean(np.diff(y, axis=0) ** 2, axis=0))
        np.testing.assert_allclose(adev, params.white_sd, rtol=0.10, err_msg=name)
        assert np.all(params.white_sd > 0)
    # the values are the truth plus errors: a still vehicle at 1500 m (ISA) in the WMM field
    p, T, _ = isa(np.array([1500.0]))
    assert abs(np.mean(ex["baro_pressure_pa"]) - p[0]) < 6 * 50.0  # turn-on offset SD 50 Pa
    assert abs(np.mean(ex["baro_temperature_k"]) - T[0]) < 6 * 0.8 / 3
    assert abs(np.mean(ex["diff_pressure_pa"])) < 0.2  # no air speed; 6000 samples of 1.05 Pa


def test_sensor_noise_is_chunk_invariant_and_seeded() -> None:
    a = sensor_run("synthetic:turn?duration=5", chunk_s=0.37, seed=3)
    b = sensor_run("synthetic:turn?duration=5", chunk_s=20.0, seed=3)
    c = sensor_run("synthetic:turn?duration=5", chunk_s=20.0, seed=4)
    for k in a.extra:
        np.testing.assert_array_equal(a.extra[k], b.extra[k], err_msg=k)
    assert not np.array_equal(a.extra["mag_bI_T"], c.extra["mag_bI_T"])


def test_airspeed_is_the_airframes_forward_air_relative_speed() -> None:
    # straight level flight at 60 m/s heading 30 deg with a wind from the north-west: the pitot on
    # the airframe x axis sees V minus the wind's component along the heading (closed form), and
    # the dynamic pressure ½ρu² with the ISA density at 1500 m (ICAO table: 1.0581 kg/m³)
    wind = np.array([-4.0, 3.0, 0.5])
    sensors = {"airspeed": {"preset": "none", "wind_n_mps": wind.tolist()}}
    ch = sensor_run("synthetic:straight?duration=5&heading=30&speed=60", sensors=sensors, gimbal="sine")
    psi = math.radians(30.0)
    x_bc = np.array([math.cos(psi), math.sin(psi), 0.0])
    u_closed = (ch.platform.v_n - wind) @ x_bc
    np.testing.assert_allclose(ch.extra["airspeed_mps"], u_closed, rtol=0, atol=1e-9)
    np.testing.assert_allclose(u_closed, 60.0 - wind @ x_bc, atol=0.06)  # the path's speed: < 0.1 % off 60
    np.testing.assert_allclose(ch.extra["diff_pressure_pa"], 0.5 * 1.0581 * u_closed**2, rtol=2e-4)
    # the gimbal IMU points elsewhere: along its x axis the air speed would be tens of m/s less
    u_gimbal = np.einsum("ni,ni->n", ch.imu.C_b_n[:, :, 0], ch.platform.v_n - wind)
    assert np.max(np.abs(u_gimbal - u_closed)) > 5.0


def test_magnetometer_is_the_field_in_the_imu_axes_with_iron() -> None:
    B_n = [2.2e-5, 1e-6, 4.1e-5]
    S = [[1.02, 0.01, 0.0], [0.01, 0.98, 0.0], [0.0, 0.0, 1.0]]
    hard = [3e-6, -2e-6, 1e-6]
    sensors = {"mag": {"preset": "none", "field": B_n, "scale": S, "offset": hard}}
    ch = sensor_run("synthetic:turn?duration=2", sensors=sensors)
    expect = np.einsum("nji,j->ni", ch.imu.C_b_n, np.array(B_n)) @ np.array(S).T + hard
    np.testing.assert_allclose(ch.extra["mag_bI_T"], expect, rtol=0, atol=1e-18)


def test_quantisation_and_errors_of_one_sensor() -> None:
    params = SensorParams(width=1, white_sd=0.5, lsb=0.25, offset=3.0)
    carry = sensor_carry(params, 7, 0, (2010, 2011, 2012))
    y, _ = apply_sensor_errors(np.full((1000, 1), 100.0), 0.01, params, carry)
    np.testing.assert_array_equal(np.round(y / 0.25) * 0.25, y)  # on the LSB grid
    assert abs(y.mean() - 103.0) < 0.1


def test_sensor_config_errors() -> None:
    with pytest.raises(UsageError, match="unknown sensor"):
        sensor_setup({"lidar": {}}, [])
    with pytest.raises(UsageError, match="unknown mag preset"):
        sensor_setup({"mag": {"preset": "ms5611"}}, [])
    with pytest.raises(UsageError, match="unknown"):
        sensor_setup({"baro": {"noise": 1}}, [])
    with pytest.raises(UsageError, match="needs field"):
        sensor_setup({"mag": {"field": "wmm"}}, [("sitl+px4:", {"mag": {"field": "dipole"}})])
    assert sensor_setup({}, []) is None


def test_dynamic_pressure_is_signed() -> None:
    np.testing.assert_allclose(dynamic_pressure(np.array([-10.0, 10.0]), np.array([1.2, 1.2])), [-60.0, 60.0])


def test_wmm_knots_follow_the_field_along_a_flight() -> None:
    pytest.importorskip("pygeomag")
    from pygeomag import GeoMag

    ch = sensor_run("synthetic:straight?duration=120&speed=60&heading=45", imu_rate_hz=50.0,
                    sensors={"mag": {"preset": "none", "year": 2025.5}}, gimbal="off")
    B_b = ch.extra["mag_bI_T"]
    B_n = np.einsum("nij,nj->ni", ch.imu.C_b_n, B_b)
    g = GeoMag()
    k = np.linspace(0, len(ch) - 1, 15).astype(int)
    direct = np.array([[r.x, r.y, r.z] for r in (
        g.calculate(glat=math.degrees(ch.imu.lat_rad[i]), glon=math.degrees(ch.imu.lon_rad[i]),
                    alt=ch.imu.h_m[i] * 1e-3, time=2025.5, allow_date_outside_lifespan=True) for i in k)]) * 1e-9
    # 7.2 km flown: the field changes by tens of nT; between knots 1 s (60 m) apart the linear
    # extrapolation misses only its curvature: well under 0.1 nT (a magnetometer's noise: ~200 nT)
    assert np.abs(direct[-1] - direct[0]).max() > 10e-9
    np.testing.assert_allclose(B_n[k], direct, rtol=0, atol=0.1e-9)
