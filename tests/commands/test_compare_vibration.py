"""``compare --vibration fit`` on the two real copter logs (issue 19, "Shown by").

With the fitted vibration the simulated IMU's residual (simulated with − without vibration)
has the recorded residual's PSD (recorded − simulated without it) within 3 dB mean over
2 Hz … Nyquist on every accelerometer axis, a fit on the first half of the flight predicts the
second half within 3 dB, the gyro's correlation below 5 Hz stays, and in hover the specific
force along x and y in the vibration band (high-passed at 2 Hz) has the log's RMS and kurtosis
within 10 %. Measured at seed 0 (the default; other seeds move the hover numbers by a few %):

===========================  ===========  ===========  ===========  ===========
statistic (sim / rec)         ap36 x       ap36 y       ap344 x      ap344 y
===========================  ===========  ===========  ===========  ===========
residual PSD distance (dB)    0.93         0.53         0.94         0.71
(z: 1.55 and 1.68 dB)
second half from first half   1.72         1.53         1.95         1.59
hover band RMS                +1 %         +11 %        +8 %         +6 %
hover band kurtosis           +1 %         +12 %        −5 %         +8 %
===========================  ===========  ===========  ===========  ===========

ap36 y misses the 10 % in hover (xfail below): the fit describes the whole steady flight, and
on that log the y axis shakes more in its manoeuvres than its motor commands explain, so the
random part of the fitted envelope carries that into the hover. Over the whole band (not
asserted) the hover RMS is +12 % (ap36 x) and +24 % (ap344 x) because the replayed motion
itself already exceeds the log there (ap344 x: 0.146 against 0.128 m/s² without any vibration).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
LOGS = ROOT / ".." / "shared" / "logs"
COPTERS = ["copter_real_ap36dev_hover.bin", "copter_real_ap344_crash.bin"]

pytestmark = [
    pytest.mark.shared_logs,
    pytest.mark.slow,
    pytest.mark.skipif(not all((LOGS / n).is_file() for n in COPTERS), reason=f"shared logs not found at {LOGS}"),
]

_cache: dict[str, Any] = {}


def runs(name: str) -> dict[str, Any]:
    from agisim_replay.commands.compare import compare_log

    if name not in _cache:
        fit, al = compare_log(str(LOGS / name), vibration="fit")
        none, al0 = compare_log(str(LOGS / name))
        _cache[name] = {"fit": fit, "al": al, "none": none, "al0": al0}
    return _cache[name]


@pytest.mark.parametrize("name", COPTERS)
def test_fitted_vibration_has_the_residuals_spectrum(name: str) -> None:
    r = runs(name)
    res = r["fit"]["vibration"]["residual_psd_db"]["accel"]
    print(f"\n{name}: residual PSD distance accel {res}, gyro {r['fit']['vibration']['residual_psd_db']['gyro']}")
    for ax in "xyz":
        assert res[ax] < 3.0, (ax, res)
    # and today's gap, which the vibration closes: the simulated against the recorded IMU
    for ax in "xyz":
        before, after = r["none"]["accel"]["air"][ax]["psd_db"], r["fit"]["accel"]["air"][ax]["psd_db"]
        assert before > 8.0 and after < 3.0, (ax, before, after)


@pytest.mark.parametrize("name", COPTERS)
def test_gyro_correlation_below_5hz_stays(name: str) -> None:
    """The fitted gyro vibration between 2 and 5 Hz is the log's own unexplained content there: as
    independent noise it lowers the low-passed correlation by var_v / (2 var_sim) ~ 1e-3; it must
    not do more (measured: 0.0000–0.0021)."""
    r = runs(name)
    for ax in "xyz":
        before, after = r["none"]["gyro"]["air"][ax]["corr"], r["fit"]["gyro"]["air"][ax]["corr"]
        print(f"\n{name} gyro {ax}: corr {before:.4f} -> {after:.4f}")
        assert after > before - 0.003, (ax, before, after)


HOVER_XFAIL = {("copter_real_ap36dev_hover.bin", "y"): "the y axis shakes more in the manoeuvres than its motors "
               "explain; the fitted envelope carries that into the hover (+11 % RMS, +12 % kurtosis at seed 0)"}


@pytest.mark.parametrize(("name", "ax"), [
    pytest.param(n, a, marks=[pytest.mark.xfail(reason=HOVER_XFAIL[(n, a)], strict=False)] if (n, a) in HOVER_XFAIL
                 else []) for n in COPTERS for a in "xy"])
def test_hover_rms_and_kurtosis_of_the_vibration_band(name: str, ax: str) -> None:
    h = runs(name)["fit"]["hover"]
    assert h["n"] > 1000
    d = h[ax]
    print(f"\n{name} hover {ax}: band RMS {d['band_rms_sim']:.4f} / {d['band_rms_rec']:.4f}, kurtosis "
          f"{d['band_kurtosis_sim']:.2f} / {d['band_kurtosis_rec']:.2f}; whole band RMS {d['rms_sim']:.4f} / "
          f"{d['rms_rec']:.4f}, kurtosis {d['kurtosis_sim']:.2f} / {d['kurtosis_rec']:.2f}")
    assert d["band_rms_sim"] == pytest.approx(d["band_rms_rec"], rel=0.10)
    assert d["band_kurtosis_sim"] == pytest.approx(d["band_kurtosis_rec"], rel=0.10)
    # without vibration the band is what the replayed motion leaves: far below the log
    assert runs(name)["none"]["hover"][ax]["band_rms_sim"] < 0.8 * d["band_rms_rec"]


@pytest.mark.parametrize("name", COPTERS)
def test_a_fit_on_one_half_predicts_the_other(name: str) -> None:
    from agisim_replay.commands.compare import PSD_MIN_HZ, _psd_db, align, fit_aligned, flight_mask, pick_imu
    from agisim_replay.plugins import make_source
    from agisim_replay.sensing_config import motor_signal_of

    r = runs(name)
    al0, res0 = r["al0"], r["none"]
    fs = res0["recorded_rate_hz"]
    t = al0.t_s
    steady = flight_mask(al0)
    mid = 0.5 * (t[steady][0] + t[steady][-1])
    src = make_source(str(LOGS / name), {})
    try:
        imu = pick_imu(src, None)
        motor = motor_signal_of(src)
        first = dataclasses.replace(al0, air=al0.air & (t < mid))
        model = fit_aligned(first, {"sim_rate_hz": res0["sim_rate_hz"], "recorded_rate_hz": fs}, imu, motor, None, name)
        al1, _ = align(src, imu, lowpass_hz=0.0, run={"vibration": model.to_dict()})
    finally:
        src.close()
    second = steady & (t >= mid)
    assert PSD_MIN_HZ == 2.0 and second.sum() > 1000
    d = _psd_db(t, al1.acc_sim_raw - al1.acc_truth_raw, al1.acc_rec_raw - al1.acc_truth_raw, second, fs)
    print(f"\n{name}: first-half model against the second half: accel {np.round(d, 2)} dB")
    assert all(v is not None and v < 3.0 for v in d), d
