"""CSV truth source: degree columns, gimbal angles for the `source` profile, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agisim_replay.errors import InputError
from agisim_replay.pipeline import simulate


def _rows(n: int = 500, rate: float = 50.0) -> np.ndarray:
    t = np.arange(n) / rate
    return np.column_stack([t, np.full(n, 32.0), np.full(n, 52.0), np.full(n, 1500.0), np.zeros((n, 3)),
                            np.zeros(n), np.zeros(n), np.full(n, 90.0),
                            20 * np.sin(0.5 * t), 10 * np.cos(0.3 * t), np.zeros(n)])


def test_degree_columns_and_gimbal_source_profile(tmp_path: Path) -> None:
    src = tmp_path / "truth.csv"
    np.savetxt(src, _rows(), delimiter=",", comments="", fmt="%.17g",
               header="t_s,lat_deg,lon_deg,h_m,vn_mps,ve_mps,vd_mps,roll_deg,pitch_deg,yaw_deg,pan_deg,tilt_deg,groll_deg")
    out = simulate(str(src), gimbal="source", imu="none", imu_rate_hz=100.0)
    # the angles the CSV carries come back at the IMU instants (cubic spline of smooth
    # sinusoids sampled at 50 Hz: error ~ (w dt)^4 · amp / 384 ≈ 1e-10 rad)
    np.testing.assert_allclose(out.gimbal_rad[:, 0], np.radians(20 * np.sin(0.5 * out.t_s)), atol=1e-7)
    np.testing.assert_allclose(out.gimbal_rad[:, 1], np.radians(10 * np.cos(0.3 * out.t_s)), atol=1e-7)
    np.testing.assert_allclose(out.platform.rpy_rad[:, 2], np.radians(90.0), atol=1e-12)
    np.testing.assert_allclose(out.platform.lat_rad, np.radians(32.0), atol=1e-12)
    # the pan motion shows in the IMU's z rate (pan axis = z of b_c, level platform)
    pan_rate = np.radians(20 * 0.5 * np.cos(0.5 * (out.t_s - 0.005)))
    assert np.corrcoef(out.true.omega_ibI_bI[:, 2], pan_rate)[0, 1] > 0.99


def test_source_profile_without_angles_is_an_error(tmp_path: Path) -> None:
    src = tmp_path / "truth.csv"
    np.savetxt(src, _rows()[:, :10], delimiter=",", comments="", fmt="%.17g",
               header="t_s,lat_deg,lon_deg,h_m,vn_mps,ve_mps,vd_mps,roll_deg,pitch_deg,yaw_deg")
    with pytest.raises(InputError, match="carries none"):
        simulate(str(src), gimbal="source", imu="none")


def test_empty_and_binary_files_are_input_errors(tmp_path: Path) -> None:
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(InputError, match="empty"):
        simulate(str(empty))
    junk = tmp_path / "junk.csv"
    junk.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(InputError):
        simulate(str(junk))


def test_a_latitude_beyond_the_pole_names_its_row(tmp_path: Path) -> None:
    rows = _rows(100)
    rows[41, 1] = 95.0  # lat_deg: a damaged or mis-scaled row
    src = tmp_path / "truth.csv"
    np.savetxt(src, rows, delimiter=",", comments="", fmt="%.17g",
               header="t_s,lat_deg,lon_deg,h_m,vn_mps,ve_mps,vd_mps,roll_deg,pitch_deg,yaw_deg,pan_deg,tilt_deg,groll_deg")
    with pytest.raises(InputError, match=r"latitude beyond ±90° at data row 42 \(95°\)"):
        simulate(str(src), imu="none")


def _turn_csv(path: Path, decimals: int | None) -> None:
    """A 50 Hz CSV of synthetic:turn, with lat/lon rounded to ``decimals`` (rad) or exact."""
    c = simulate("synthetic:turn?duration=30", imu="none", gimbal="off", imu_rate_hz=50.0)
    p = c.platform
    lat, lon = (p.lat_rad, p.lon_rad) if decimals is None else (np.round(p.lat_rad, decimals), np.round(p.lon_rad, decimals))
    np.savetxt(path, np.column_stack([c.t_s, lat, lon, p.h_m, p.v_n, p.rpy_rad]), delimiter=",", fmt="%.17g",
               header="t_s,lat_rad,lon_rad,h_m,vn_mps,ve_mps,vd_mps,roll_rad,pitch_rad,yaw_rad", comments="")


def test_rows_whose_positions_do_not_follow_their_velocities_are_refused(tmp_path: Path) -> None:
    """Lat/lon rounded to 1e-10 rad (0.6 mm) at 50 Hz: the exact fit, through every row's position
    and velocity, would make up the rounding with accelerations of several m/s² between the rows
    (measured with the check off: the specific force off the truth by up to 7.1 m/s², RMS 1.9;
    the check's quintic estimate of the peak, 11 m/s², is of that size). The file is an input
    error naming the step and saying what reads it; with smoothing it replays."""
    from agisim_replay.adapters.sources.csv_truth import MAX_ROW_SWING_MPS2

    src = tmp_path / "rounded.csv"
    _turn_csv(src, 10)
    with pytest.raises(InputError, match=r"positions do not follow their velocities \(from data row \d+ to \d+.*"
                                         r"smoothing=HZ \(--smoothing\)") as e:
        simulate(str(src), imu="none", gimbal="off")
    swing = float(str(e.value).split("swing the acceleration by ")[1].split(" m/s²")[0])
    assert 3.0 < swing < 30.0
    out = simulate(str(src), imu="none", gimbal="off", imu_rate_hz=200.0, source_options={"smoothing": 5.0})
    ref = simulate("synthetic:turn?duration=30", imu="none", gimbal="off", imu_rate_hz=200.0)
    n = min(len(out), len(ref))
    # the velocity's 5 Hz low-pass leaves the steady turn's acceleration (the velocity rows are exact)
    err = out.true.f_ibI_bI[200:n - 200] - ref.true.f_ibI_bI[200:n - 200]
    assert np.abs(err).max() < MAX_ROW_SWING_MPS2
    # an exact file passes the check: its own swing is the Hermite-versus-trapezoid error
    exact = tmp_path / "exact.csv"
    _turn_csv(exact, None)
    simulate(str(exact), imu="none", gimbal="off")


def test_the_cli_refuses_such_rows_in_one_line_without_output(tmp_path: Path) -> None:
    import subprocess
    import sys

    src = tmp_path / "rounded.csv"
    _turn_csv(src, 9)
    out = tmp_path / "sim.mcap"
    r = subprocess.run([sys.executable, "-m", "agisim_replay", str(src), "--out", str(out)], capture_output=True, text=True)
    assert r.returncode != 0
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and "positions do not follow their velocities" in lines[0], r.stderr
    assert not out.exists() and not list(tmp_path.glob("*.partial"))
