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
