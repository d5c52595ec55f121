"""``compare``'s ``thrust_line``: where a quad's recorded IMU sits from its thrust line, judged
on the half of the flight it was not fitted on.

A quad's replay takes its acceleration above the logged velocity's coherent band from the
thrust axis, at the centre of gravity (core.resample). The autopilot's IMU, the point its
navigation solution refers to when its offset parameters are zero (as on every shared quad
log: INS_POS*, EKF2_IMU_POS_* = 0), sits elsewhere, usually above: there it also feels
α × r + ω × (ω × r). compare estimates r from the first half of the steady flight; replayed with
``nav_point_m = r``, the second half's horizontal residual (recorded − simulated, 1-5 Hz) must
fall. Measured (first half's r, cm; second half's residual variance x + y):

=================================  ======================  ============
log                                 r (first half)          variance
=================================  ======================  ============
copter_real_ap344_crash.bin        2.8, 4.4, -3.8 (z ±0.15)   −19 %
px4_ascend_test.ulg                2.9, -0.7, -8.4 (±0.5)     −56 %
px4_auterion_quadrotor_local.ulg   1.6, 7.4, -5.0 (±0.4)      −36 %
copter_real_ap36dev_hover.bin      0.2, -0.4, -0.2 (±0.03)    −2 %
=================================  ======================  ============

The halves agree on the height of the IMU above the thrust line to 0.6, 0.8 and 0.5 cm
(ap344, ascend, auterion), several standard errors of each; x and y rest on the yaw
acceleration alone and are known to 1.5-6 cm only.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
LOGS = ROOT / ".." / "shared" / "logs"
QUADS = {  # log -> source options (auterion has no global reference: any origin)
    "copter_real_ap344_crash.bin": {},
    "px4_ascend_test.ulg": {},
    "px4_auterion_quadrotor_local.ulg": {"origin": "47.0,8.0,400"},
    "copter_real_ap36dev_hover.bin": {},
}

pytestmark = [pytest.mark.shared_logs, pytest.mark.slow]


def _halves(al: Any) -> tuple[np.ndarray, np.ndarray]:
    from agisim_replay.commands.compare import flight_mask

    fm = flight_mask(al)
    cut = np.flatnonzero(fm)[int(fm.sum()) // 2]
    k = np.arange(len(al.t_s))
    return fm & (k < cut), fm & (k >= cut)


def _band_var(al: Any, fs: float, mask: np.ndarray) -> float:
    from scipy.signal import butter, sosfiltfilt

    from agisim_replay.commands.compare import THRUST_LINE_BAND_HZ

    sos = butter(2, [THRUST_LINE_BAND_HZ[0], min(THRUST_LINE_BAND_HZ[1], 0.4 * fs)], btype="band", fs=fs, output="sos")
    res = sosfiltfilt(sos, al.acc_rec_raw - al.acc_truth_raw, axis=0)
    return float(np.sum(np.mean(res[mask, :2] ** 2, axis=0)))


@pytest.mark.parametrize("name", sorted(QUADS))
def test_the_thrust_line_found_on_one_half_explains_the_other(name: str) -> None:
    if not (LOGS / name).is_file():
        pytest.skip(f"shared log {name} not found at {LOGS}")
    from agisim_replay.commands.compare import compare_log, thrust_line

    res, al = compare_log(str(LOGS / name), source_options=QUADS[name])
    assert res["thrust_line"] is not None and res["thrust_line"]["n"] > 1000
    fs = res["recorded_rate_hz"]
    first, second = _halves(al)
    a, b = thrust_line(al, fs, first), thrust_line(al, fs, second)
    assert a is not None and b is not None
    r = np.array(a["nav_point_m"])
    # the height above the thrust line agrees between the halves within 3 combined SE + 1 cm
    se = np.hypot(a["se_m"][2], b["se_m"][2])
    assert abs(a["nav_point_m"][2] - b["nav_point_m"][2]) < 3 * se + 0.01, (a, b)
    again, al_r = compare_log(str(LOGS / name), source_options={**QUADS[name], "nav_point_m": ",".join(map(str, r))})
    before, after = _band_var(al, fs, second), _band_var(al_r, fs, second)
    print(f"\n{name}: r {np.round(100 * r, 1)} cm (z ±{100 * a['se_m'][2]:.2f}), second half's band residual "
          f"variance {before:.3g} -> {after:.3g} ({100 * (after / before - 1):+.0f} %)")
    if abs(r[2]) > 0.02:  # an IMU a few cm above the thrust line: the other half agrees
        assert after < 0.9 * before
    else:  # on the thrust line (ap36: 3 mm): nothing to gain, nothing lost
        assert np.all(np.abs(r) < 0.01)
        assert after == pytest.approx(before, rel=0.05)
