"""Chunk invariance and determinism of the whole pipeline (issue 2)."""

from __future__ import annotations

import numpy as np
import pytest

from agisim_replay.pipeline import simulate

FIELDS = ("f_ibI_bI", "omega_ibI_bI", "dv_ibI_bI", "dtheta_ibI_bI")


@pytest.mark.parametrize("mode", ["exact", "paper"])
@pytest.mark.parametrize("imu", ["paper-table2", "consumer-mems"])
def test_chunks_of_1s_7_3s_and_whole_run_are_identical(mode: str, imu: str) -> None:
    # consumer-mems exercises every stateful process: Gauss-Markov, quantiser, saturation.
    src = "synthetic:turn?duration=40"
    runs = [simulate(src, kinematics=mode, imu=imu, chunk_s=c, seed=3) for c in (1.0, 7.3, 1000.0)]
    base = runs[0]
    for other in runs[1:]:
        assert np.array_equal(base.t_s, other.t_s)
        for name in FIELDS:
            assert np.array_equal(getattr(base.meas, name), getattr(other.meas, name)), name
            assert np.array_equal(getattr(base.true, name), getattr(other.true, name)), name
        assert np.array_equal(base.imu.lat_rad, other.imu.lat_rad)
        assert np.array_equal(base.imu.C_b_n, other.imu.C_b_n)
        assert np.array_equal(base.gimbal_rad, other.gimbal_rad)


@pytest.mark.parametrize("mode", ["exact", "paper"])
def test_chunking_is_invisible_where_rows_leave_the_small_angle_series(mode: str) -> None:
    # A fast gimbal: a share of the intervals rotate beyond the kernels' small-angle series
    # and are redone by the general formulas. Blocks of rows then mix both paths, and a row's
    # result must not depend on which block (chunk boundary) it fell into.
    fast = {"pan_amp_rad": 1.2, "tilt_amp_rad": 0.9, "pan_period_s": 0.6, "tilt_period_s": 0.7}
    src = "synthetic:turn?duration=12"
    runs = [simulate(src, kinematics=mode, imu="none", gimbal_options=fast, chunk_s=c) for c in (0.37, 2.9, 1000.0)]
    angle = np.linalg.norm(runs[0].true.dtheta_ibI_bI, axis=1)  # rotation per interval, rad
    wide = angle > 0.0447  # beyond the sc/sin(sc) series
    assert 0.1 < wide.mean() < 0.9  # both paths are taken, in the same blocks
    for other in runs[1:]:
        for name in FIELDS:
            assert np.array_equal(getattr(runs[0].true, name), getattr(other.true, name)), name
        assert np.array_equal(runs[0].imu.C_b_n, other.imu.C_b_n)


def test_same_seed_same_signals_other_seed_other_noise() -> None:
    a = simulate("synthetic:turn?duration=20", seed=11)
    b = simulate("synthetic:turn?duration=20", seed=11)
    c = simulate("synthetic:turn?duration=20", seed=12)
    assert np.array_equal(a.meas.f_ibI_bI, b.meas.f_ibI_bI)
    assert np.array_equal(a.true.f_ibI_bI, c.true.f_ibI_bI)  # truth does not depend on the seed
    d = a.meas.f_ibI_bI - c.meas.f_ibI_bI
    # different noise: the difference has the scale of the white noise (sqrt(2) * 7.845e-4 / sqrt(dt))
    assert 0.5 * 0.0157 < np.std(d) < 2.0 * 0.0157


def test_start_and_duration_select_the_same_samples() -> None:
    whole = simulate("synthetic:turn?duration=30", imu="none")
    part = simulate("synthetic:turn?duration=30", imu="none", start_s=10.0, duration_s=5.0)
    sel = (whole.t_s > 10.0 - 1e-9) & (whole.t_s <= 15.0 + 1e-9)
    sel &= whole.t_s - 1.0 / 200.0 >= 10.0 - 1e-9
    assert len(part) == 1000
    assert np.array_equal(part.t_s, whole.t_s[sel])
    assert np.array_equal(part.true.f_ibI_bI, whole.true.f_ibI_bI[sel])
