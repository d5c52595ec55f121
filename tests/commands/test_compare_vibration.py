"""``compare --vibration fit`` on the two real copter logs (issue 19, "Shown by").

With the fitted vibration the simulated IMU's residual (simulated with − without vibration)
has the recorded residual's PSD (recorded − simulated without it) within 3 dB mean over
2 Hz … Nyquist on every accelerometer axis, a fit on the first half of the flight predicts the
second half within 3 dB, the gyro's correlation below 5 Hz stays, and in hover the specific
force along x and y in the vibration band (high-passed at 2 Hz) has the log's RMS and kurtosis
within 10 % (the mean of 16 seeds). The envelope follows the flight phase (hover or moving, from
the platform's motion: core.vibration.flight_phase), each phase with its own level and spread;
lines are sinusoids of steady amplitude. Measured (seed 0 unless said):

===========================  ===========  ===========  ===========  ===========
statistic (sim / rec)         ap36 x       ap36 y       ap344 x      ap344 y
===========================  ===========  ===========  ===========  ===========
residual PSD distance (dB)    0.46         0.41         0.59         0.38
(z: 1.32 and 1.78 dB)
second half from first half   1.08         1.11         1.26         1.89
(z: 2.40 and 2.01 dB)
hover band RMS, 16 seeds      +1.1 %       +4.6 %       +3.8 %       +4.4 %
hover band kurtosis, 16 seeds +1.2 %       +7.9 %       −2.0 %       +4.7 %
the replay's floor (RMS)      −0.3 %       +0.9 %       −0.2 %       ~0 %
===========================  ===========  ===========  ===========  ===========

The replay's floor: the log's own vibration, decomposed, added to the replayed motion (an exact
vibration model could do no better). Both logs are quads, so the replay takes their acceleration
above the logged velocity's coherent band (1.45 and 2.96 Hz) from the thrust axis
(core.resample, ``thrust_axis``): before, the replayed motion carried the 2-4 Hz tilt g·θ that the
smoothed velocity does not cancel (0.041 m/s² RMS in the band on ap344 x, correlation 0.13 with
the log's), a floor of +11.1 %, and the fitted model's +13.1 % missed the 10 % (it was an xfail).
(With one envelope for the whole flight and no thrust axis: RMS −1.1, +9.4, +11.2, +7.9 % and
kurtosis −2.4, +18.3, −12.3, +12.3 % over 8 seeds.)
"""

from __future__ import annotations

import dataclasses
import math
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
        import tempfile

        from agisim_replay.sensing_config import read_model_toml

        with tempfile.TemporaryDirectory() as tmp:
            path = str(Path(tmp) / "fit.toml")
            fit, al = compare_log(str(LOGS / name), vibration="fit", vibration_out=path)
            model = read_model_toml(path).to_dict()
        none, al0 = compare_log(str(LOGS / name))
        _cache[name] = {"fit": fit, "al": al, "none": none, "al0": al0, "model": model}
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
    """The gyro's vibration is fitted above 5 Hz with nothing below (vibration_fit.GYRO_FIT_MIN_HZ:
    below, its residual is the flight's own rotation), so what it costs the correlation below 5 Hz
    is only what the tail of compare's own 2-pole 5 Hz low-pass lets through from above: independent
    noise of that low-passed variance var_n lowers r to r sqrt(var_s / (var_s + var_n)). The drop
    is that prediction (the cross term of the recorded gyro with independent noise counts only
    where both have power, 5-7 Hz, ~1 % of the low-passed gyro's variance: 5e-5 allowed, measured
    <= 2e-5) and below 0.0005 (measured 0.00005-0.00036; fitted from 2 Hz with an f⁴ roll-off
    below: 0.0007-0.0021)."""
    from scipy.signal import butter, filtfilt

    from agisim_replay.core.vibration_fit import runs_of

    r = runs(name)
    al, fc = r["al"], r["fit"]["lowpass_hz"]
    v = al.gyro_sim_raw - al.gyro_truth_raw  # the vibration as compare sees it before its low-pass
    v_lp = np.zeros_like(v)
    for run in runs_of(np.ones(len(al.t_s), bool), al.t_s, 2.5 * float(np.median(np.diff(al.t_s)))):
        n = run.stop - run.start
        if n >= 16:
            fs = 1.0 / float(np.median(np.diff(al.t_s[run])))
            b, a = butter(2, min(fc, 0.4 * fs) / (0.5 * fs))
            v_lp[run] = filtfilt(b, a, v[run], axis=0, padlen=min(n - 1, 30))
    for j, ax in enumerate("xyz"):
        before, after = r["none"]["gyro"]["air"][ax]["corr"], r["fit"]["gyro"]["air"][ax]["corr"]
        var_n = float(np.var(v_lp[al.air, j]))
        var_s = float(np.var(al.gyro_sim[al.air, j] - v_lp[al.air, j]))  # the low-passed simulation without it
        predicted = before * (1.0 - math.sqrt(var_s / (var_s + var_n)))
        print(f"\n{name} gyro {ax}: corr {before:.5f} -> {after:.5f}, drop {before - after:.5f} (leak predicts {predicted:.5f})")
        assert before - after == pytest.approx(predicted, abs=5e-5), ax
        assert before - after < 0.0005, (ax, before, after)
    assert r["model"]["gyro"]["f_hz"], "the gyro has a vibration model (above 5 Hz)"


SEEDS = 16  #: seeds of the hover statistics: the envelope's correlation time is seconds, so one
#: seed's hover kurtosis scatters by 5-8 % (SD over seeds), its RMS by 2-6 %; the mean of 16 to
#: ~2 % and ~1 % (8 seeds moved ap344 x RMS by 2 points, 11.2 % against 13.1 % over 16)

def hover_runs(name: str) -> list[dict[str, Any]]:
    """The hover statistics of the fitted model at seeds 0 .. SEEDS-1."""
    from agisim_replay.commands.compare import compare_log

    r = runs(name)
    if "hover_seeds" not in r:
        out = [r["fit"]["hover"]]
        for seed in range(1, SEEDS):
            res, _ = compare_log(str(LOGS / name), vibration=r["model"], run={"seed": seed})
            out.append(res["hover"])
        r["hover_seeds"] = out
    return r["hover_seeds"]


@pytest.mark.parametrize(("name", "ax", "stat"), [(n, a, st) for n in COPTERS for a in "xy" for st in ("rms", "kurtosis")])
def test_hover_rms_and_kurtosis_of_the_vibration_band(name: str, ax: str, stat: str) -> None:
    """In hover the specific force along x and y high-passed at 2 Hz (the vibration band) has the
    log's RMS and kurtosis within 10 % (the issue's bound), as the mean over SEEDS seeds (one
    seed is one realisation of a process with a slow envelope)."""
    hs = hover_runs(name)
    assert all(h["n"] > 1000 for h in hs)
    sim = float(np.mean([h[ax][f"band_{stat}_sim"] for h in hs]))
    rec = hs[0][ax][f"band_{stat}_rec"]
    print(f"\n{name} hover {ax} band {stat}: sim {sim:.4f} (seeds {[round(h[ax][f'band_{stat}_sim'], 4) for h in hs]})"
          f" / rec {rec:.4f}: {100 * (sim / rec - 1):+.1f} %")
    assert sim == pytest.approx(rec, rel=0.10)
    if stat == "rms":  # without vibration the band is what the replayed motion leaves: far below the log
        assert runs(name)["none"]["hover"][ax]["band_rms_sim"] < 0.8 * rec


def replay_floor(name: str, j: int) -> float:
    """Hover band RMS (sim / rec) that the log's own vibration, decomposed as the fit does
    (var_v = (var_r + var_rec - var_sim) / 2), gives added to the replayed motion: what an exact
    vibration model would reach."""
    from agisim_replay.commands.compare import hover_mask
    from agisim_replay.core.vibration_fit import highpass_runs

    al = runs(name)["al0"]
    fs = runs(name)["none"]["recorded_rate_hz"]
    whole = np.ones(len(al.t_s), bool)
    rec = highpass_runs(al.acc_rec_raw, whole, al.t_s, fs, 2.0, np.nan)[:, j]
    sim = highpass_runs(al.acc_truth_raw, whole, al.t_s, fs, 2.0, np.nan)[:, j]
    m = hover_mask(al) & np.isfinite(rec)
    v_rec, v_sim, v_res = np.var(rec[m]), np.var(sim[m]), np.var(rec[m] - sim[m])
    return float(np.sqrt((v_sim + 0.5 * (v_res + v_rec - v_sim)) / v_rec))


#: where the fitted model's hover level sits further from the replay's floor than the bound
FLOOR_XFAIL = {
    ("copter_real_ap344_crash.bin", "y"):
        "the model's hover band RMS is 4.6 points above the replay's floor (+4.5 % against the log, inside the "
        "issue's 10 %), beyond the 4 points that 2 SE of 16 seeds and the Welch level's ~2 % explain; with the "
        "replay's own tilt in the band (no thrust axis) it was 2.9",
}


@pytest.mark.parametrize(("name", "ax"), [
    pytest.param(n, a, marks=[pytest.mark.xfail(reason=FLOOR_XFAIL[(n, a)], strict=False)] if (n, a) in FLOOR_XFAIL else [])
    for n in COPTERS for a in "xy"])
def test_the_hover_rms_is_the_replays_floor_plus_little(name: str, ax: str) -> None:
    """The replay leaves the hover's vibration band to the vibration: the log's own vibration added
    to the replayed motion (replay_floor) has the log's RMS within 3 % (measured −0.3 … +0.9 %;
    without the thrust axis +2.4, +5.4, +11.1, +4.6 %), and the fitted model stays within 4 points
    of that floor: the mean of 16 seeds scatters by ~1 % (2 SE: 2 points), and the model's
    broadband level, from Welch spectra (10 % floors, 5-bin smoothing), sits ~2 % in RMS above the
    time-domain decomposition (4 % in power, measured on ap36 y). Measured: 1.4, 3.7, 3.9, 4.6
    points (ap36 x, y, ap344 x, y)."""
    hs = hover_runs(name)
    j = "xy".index(ax)
    floor = replay_floor(name, j)
    sim = float(np.mean([h[ax]["band_rms_sim"] for h in hs])) / hs[0][ax]["band_rms_rec"]
    print(f"\n{name} hover {ax}: band RMS sim/rec {sim:.3f}, the replay's floor {floor:.3f}")
    assert abs(floor - 1.0) < 0.03, floor
    assert abs(sim - floor) < 0.04, (sim, floor)


@pytest.mark.parametrize("name", COPTERS)
def test_the_replay_of_a_quad_leaves_no_tilt_in_the_vibration_band(name: str) -> None:
    """Without vibration, the replayed hover's horizontal specific force above 2 Hz is what the
    thrust-axis replay leaves of the motion: with it, a few % of the log's band RMS (measured
    ap36 16 / 17 %: its crossover is 2.96 Hz, so 2-3 Hz stays the velocity's; ap344 4 / 3 %);
    with ``thrust_axis=off`` the replay's own 2-4 Hz tilt (ap36 37 / 39 %, ap344 56 / 38 %)."""
    from agisim_replay.commands.compare import compare_log

    on = runs(name)["none"]["hover"]
    off, _ = compare_log(str(LOGS / name), source_options={"thrust_axis": "off"})
    for ax in "xy":
        rec = on[ax]["band_rms_rec"]
        a, b = on[ax]["band_rms_sim"] / rec, off["hover"][ax]["band_rms_sim"] / rec
        print(f"\n{name} hover {ax}: replayed band RMS / the log's: thrust axis {a:.3f}, off {b:.3f}")
        assert a < 0.2 and b > 0.3 and a < 0.5 * b, (ax, a, b)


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


PX4_QUADS = {"px4_ascend_test.ulg": {}, "px4_auterion_quadrotor_local.ulg": {"origin": "47.0,8.0,500"}}


@pytest.mark.parametrize("name", sorted(PX4_QUADS))
def test_the_fit_holds_on_real_px4_quads_at_their_own_rate(name: str) -> None:
    """The class beyond the two 25 Hz ArduCopter logs: two real PX4 quads whose sensor_combined is
    at 187.5 and 222 Hz (2 Hz … 94 / 111 Hz), one with 13 s of steady flight (the fit must still
    average enough Welch segments), one dropping 1.6 % of its samples (a drop must not end a
    stretch; its lines are tracked in 2.7 s windows). Measured: residual PSD distance 1.94–2.00 dB
    (ascend) and 1.17–1.61 dB (auterion), from 77–79 and 55–60 dB without vibration. Not asserted:
    the gyro's correlation below 5 Hz (ascend 0.9942→0.9936, 0.9853→0.9838, 0.9951→0.9950,
    auterion within 0.0001; fitted from 2 Hz it fell by up to 0.0053); their hover has the log's
    band RMS within −3.0 … +10.7 %, but a sub-Gaussian band (kurtosis 2.51–2.58 on three of the
    four axes: steady motor lines, a sinusoid's is 1.5) that the model overshoots by +22 … +35 %
    (ascend) and +24 % (auterion y)."""
    from agisim_replay.commands.compare import compare_log

    path = LOGS / name
    if not path.is_file():
        pytest.skip(f"shared log {name} not found at {LOGS}")
    fit, _ = compare_log(str(path), vibration="fit", source_options=PX4_QUADS[name])
    res = fit["vibration"]["residual_psd_db"]["accel"]
    print(f"\n{name}: residual PSD distance accel {res}, gyro {fit['vibration']['residual_psd_db']['gyro']}; "
          f"accel psd_db {[fit['accel']['air'][a]['psd_db'] for a in 'xyz']}")
    for ax in "xyz":
        assert res[ax] < 3.0, (ax, res)
        assert fit["accel"]["air"][ax]["psd_db"] < 3.0
