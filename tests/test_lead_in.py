"""--lead-in S: the flight's first state held for S seconds before it, in every output and in the
truth; the rest is the run without a lead-in, shifted by S."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agisim_replay.pipeline import RunConfig, effective_config, make_sinks, run, simulate

EPOCH_NS = 1_700_000_000_000_000_000


def fields(rec) -> dict:  # noqa: ANN001
    return {f: getattr(rec, f) for f in rec.__dataclass_fields__}


@pytest.mark.parametrize("kinematics", ["exact", "paper"])
@pytest.mark.parametrize("source", ["synthetic:turn?duration=6", "synthetic:static?duration=6"])
def test_the_rest_is_the_run_without_lead_in_shifted(kinematics: str, source: str) -> None:
    rate, S = 200.0, 3.0
    kw = dict(kinematics=kinematics, imu="none", imu_rate_hz=rate, gimbal="sine", chunk_s=0.9)
    a = simulate(source, lead_in_s=S, **kw)
    b = simulate(source, **kw)
    n = int(S * rate)
    assert len(a) == len(b) + n
    rest = a.take(slice(n, None))
    np.testing.assert_allclose(rest.t_s - S, b.t_s, rtol=0, atol=1e-9)
    for rec in ("meas", "true", "imu", "platform"):
        for name, v in fields(getattr(b, rec)).items():
            np.testing.assert_array_equal(fields(getattr(rest, rec))[name], v, err_msg=f"{rec}.{name}")
    np.testing.assert_array_equal(rest.gimbal_rad, b.gimbal_rad)
    # the lead-in: the first state held. Attitude and joint angles constant, velocity the first
    # one (0 at rest, else straight flight along it), rates those of the earth only
    lead = a.take(slice(0, n))
    p = lead.platform
    np.testing.assert_array_equal(lead.gimbal_rad, 0.0)  # the Table 3 sines at their start, held
    speed = float(np.linalg.norm(p.v_n[0]))
    if speed == 0:
        assert np.ptp(p.lat_rad) == 0 and np.ptp(p.lon_rad) == 0 and np.ptp(p.h_m) == 0
        np.testing.assert_array_equal(p.v_n, 0.0)
        assert np.linalg.norm(b.platform.v_n[0]) < 1e-9
    else:
        # a straight line in ECEF at the first velocity: over the 180 m flown the local NED frame
        # turns by V S / R = 2.8e-5 rad, so the NED velocity changes by at most V times that
        np.testing.assert_allclose(np.linalg.norm(p.v_n, axis=1), speed, rtol=1e-12)
        assert np.ptp(p.v_n, axis=0).max() < speed * speed * S / 6.35e6
        from agisim_replay.core.earth import geodetic_to_ecef

        r = geodetic_to_ecef(p.lat_rad, p.lon_rad, p.h_m)
        step = np.diff(r, axis=0)
        # equal steps along one straight line (to the geodetic round trip's ~1e-8 m)
        np.testing.assert_allclose(np.linalg.norm(step, axis=1), speed / rate, rtol=1e-6)
        np.testing.assert_allclose(step, np.repeat(step[:1], len(step), 0), rtol=0, atol=1e-6)
    # no rotation w.r.t. the earth: the gyro reads the earth rate, within its transport by 180 m
    om_ie = 7.292115e-5
    assert np.allclose(np.linalg.norm(lead.true.omega_ibI_bI, axis=1), om_ie, rtol=1e-3)
    # and the specific force is steady (gravity and Coriolis along the line)
    assert np.ptp(lead.true.f_ibI_bI, axis=0).max() < 1e-3


def test_noise_runs_through_the_lead_in() -> None:
    # the IMU is one device: its error processes go on through the lead-in (the flight's noise
    # differs from a run without one; its truth does not)
    a = simulate("synthetic:turn?duration=3", imu="tactical", lead_in_s=1.0)
    b = simulate("synthetic:turn?duration=3", imu="tactical")
    rest = a.take(slice(200, None))
    np.testing.assert_array_equal(rest.true.f_ibI_bI, b.true.f_ibI_bI)
    assert not np.array_equal(rest.meas.f_ibI_bI, b.meas.f_ibI_bI)
    lead = a.take(slice(0, 200))
    assert np.all(np.diff(lead.meas.omega_ibI_bI, axis=0) != 0)  # alive while still


def test_a_stream_with_an_epoch_keeps_the_flights_absolute_times() -> None:
    src = f"synthetic:turn?duration=2&epoch_ns={EPOCH_NS}"
    a = simulate(src, lead_in_s=1.5, imu="none")
    b = simulate(src, imu="none")
    n = 300
    np.testing.assert_allclose(a.take(slice(n, None)).time_ns(), b.time_ns(), rtol=0, atol=1)
    assert a.time_ns()[0] < b.time_ns()[0]  # the lead-in before it
    c = simulate("synthetic:turn?duration=2", lead_in_s=1.5, imu="none")  # no epoch: starts at 0
    assert c.t0_ns == 0 and c.t_s[0] == pytest.approx(0.005)


def test_sitl_bridges_ask_for_30_s_and_every_output_holds_it(tmp_path: Path) -> None:
    cfg = RunConfig(source="synthetic:turn?duration=5", outputs=["sitl+px4://127.0.0.1:1", "a.csv"])
    assert effective_config(cfg, make_sinks(cfg)).lead_in_s == 30.0
    plain = RunConfig(source="synthetic:turn?duration=5", outputs=["a.csv"])
    assert effective_config(plain, make_sinks(plain)).lead_in_s is None
    # every output: a CSV and an MCAP of a run with a lead-in start with the held state
    csv, mcap = tmp_path / "a.csv", tmp_path / "a.mcap"
    run(RunConfig(source="synthetic:turn?duration=2", outputs=[str(csv), str(mcap)], lead_in_s=1.0, quiet=True))
    data = np.genfromtxt(csv, delimiter=",", names=True)
    lead = data[:200]
    for col in ("pan_rad", "tilt_rad", "groll_rad"):
        assert np.ptp(lead[col]) == 0, col
    # held in ECEF while flying straight 60 m: the local level turns by V S / R = 9.4e-6 rad
    for col in ("plat_roll_rad", "plat_pitch_rad", "plat_yaw_rad"):
        assert np.ptp(lead[col]) < 60.0 * 1.0 / 6.35e6, col
    assert np.ptp(lead["plat_vn_mps"]) < 60.0 * 60.0 * 1.0 / 6.35e6
    assert np.ptp(data[200:]["pan_rad"]) > 0.1  # the gimbal moves once the flight begins
    from mcap.reader import make_reader

    with open(mcap, "rb") as fh:
        reader = make_reader(fh)
        meta = next(m for m in reader.iter_metadata() if m.name == "agisim-replay")
        n = reader.get_summary().statistics.message_count
    assert '"lead_in_s":1.0' in meta.metadata["config"] and n > 0


def test_closed_loop_gimbal_runs_through_the_lead_in() -> None:
    a = simulate("synthetic:turn?duration=2", gimbal="stabilize", imu="consumer-mems", lead_in_s=1.0)
    assert len(a) == 600 and np.all(np.isfinite(a.meas.omega_ibI_bI))
    assert np.ptp(a.platform.rpy_rad[:200], axis=0).max() < 60.0 * 1.0 / 6.35e6  # held (see above)
