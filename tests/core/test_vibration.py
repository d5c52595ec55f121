"""Airframe vibration (core.vibration): the spectrum a run carries is the one the model and the
chain say, independently of how it is computed; lines follow the throttle; the vibration has its
own seed stream; a default run is today's run; model files round-trip.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import butter, fftconvolve, firwin2, sosfilt, sosfilt_zi, welch

from agisim_replay.core.frontend import chain_response, front_end
from agisim_replay.core.vibration import (
    Envelope,
    Line,
    MotorSignal,
    SensorVibration,
    SensorVibrationStream,
    VibrationModel,
    model_from_dict,
    output_psd,
)
from agisim_replay.errors import InputError, UsageError

FS = 200.0


def _band_model(lo: float, hi: float, level: float, f_max: float = 500.0) -> SensorVibration:
    """A flat PSD ``level`` (unit²/Hz) between lo and hi Hz, zero elsewhere (linear edges 1 Hz wide)."""
    f = np.array([0.0, lo - 1.0, lo, hi, hi + 1.0, f_max])
    p = np.array([0.0, 0.0, level, level, 0.0, 0.0])
    return SensorVibration(f, np.repeat(p[:, None], 3, axis=1))


def _db_stats(P_a: np.ndarray, P_b: np.ndarray) -> tuple[float, float]:
    d = 10.0 * np.log10(P_a / P_b)
    return float(np.mean(d)), float(np.max(np.abs(d)))


def test_aliased_broadband_matches_an_independent_time_domain_chain() -> None:
    """Vibration only between 120 and 480 Hz, all of it above the 100 Hz output Nyquist: what the
    200 Hz output shows is aliased through the ICM-42688-P chain. Our output is drawn directly at
    200 Hz from the closed-form aliasing sum; the reference makes the process at 8 kHz (white
    noise through a scipy FIR), averages it over each 1 ms ODR period, runs the UI filter and
    PX4's trapezoid, all in the time domain. Their Welch spectra must agree: with K segments each
    bin's estimate has a relative SD of ~1/sqrt(K) (Hann, 50 % overlap: ~1.2/sqrt(K) with the
    correlation), so the mean of the dB differences over the bins stays within ~4 SDs of its
    sampling error and no bin beyond ~5 SDs of a single difference."""
    fe = front_end("icm-42688-p")
    assert fe is not None
    ch = fe.accel
    sv = _band_model(120.0, 480.0, 1e-3)
    stream = SensorVibrationStream("accel", sv, FS, lambda f: chain_response(f, ch, FS, "integrate"), 5, 7, 0, None)
    T = 400.0
    n_out = int(T * FS)
    ours = stream.broadband(np.arange(1, n_out + 1) / FS)[:, 0]
    # the reference: 8 kHz continuous stand-in
    fs_hi = 8000.0
    rng = np.random.default_rng(123)
    taps = firwin2(2047, [0, 119, 120, 480, 481, fs_hi / 2], [0, 0, 1, 1, 0, 0], fs=fs_hi)
    x_hi = fftconvolve(rng.standard_normal(int(T * fs_hi) + 4096), taps, mode="valid")[: int(T * fs_hi)]
    x_hi *= math.sqrt(1e-3 * fs_hi / 2.0)  # unit white noise at fs has one-sided PSD 2/fs
    x_odr = x_hi.reshape(-1, 8).mean(axis=1)
    sos = butter(ch.order, ch.bw_hz, fs=ch.odr_hz, output="sos")
    y, _ = sosfilt(sos, x_odr, zi=sosfilt_zi(sos) * x_odr[0])
    prev = np.concatenate([[y[0]], y[4:-1:5]])
    blocks = y.reshape(-1, 5)
    ref = (0.5 * prev + blocks[:, :-1].sum(axis=1) + 0.5 * blocks[:, -1]) / 5.0
    nper = 256
    f, Pa = welch(ours[1000:], fs=FS, nperseg=nper)
    _, Pb = welch(ref[1000:], fs=FS, nperseg=nper)
    K = 2 * (n_out - 1000) // nper
    # both band edges (120 Hz and 480 Hz) fold onto 80 Hz, where the reference FIR's transition
    # (Hamming window, 2047 taps at 8 kHz: ~3.3 fs/N = 13 Hz wide) differs from the model's 1 Hz
    # edge: those bins compare the two edges, not the chain
    sel = (f > 2.0) & (f < 98.0) & (np.abs(f - 80.0) > 8.0)
    mean_db, max_db = _db_stats(Pa[sel], Pb[sel])
    sd_bin = 4.34 * 1.2 * math.sqrt(2.0 / K)  # dB, one bin's difference of two estimates
    assert abs(mean_db) < 4.0 * sd_bin / math.sqrt(sel.sum() / 2.0), (mean_db, sd_bin)
    assert max_db < 5.0 * sd_bin, (max_db, sd_bin)
    # and both follow the closed form of the model
    P_model = output_psd(sv, f[sel], lambda q: chain_response(q, ch, FS, "integrate"), FS)[:, 0]
    m2, _ = _db_stats(Pa[sel], P_model)
    assert abs(m2) < 4.0 * sd_bin / math.sqrt(sel.sum() / 2.0)


def test_without_a_front_end_the_vibration_is_averaged_like_the_truth() -> None:
    """No front end: the ideal integrating sensor, |H| = sinc(f/fs). A band between 210 and 290 Hz
    folds into 10..90 Hz attenuated by sinc²(f/200) (0.05 at 210 Hz, 0.01 at 290 Hz)."""
    sv = _band_model(210.0, 290.0, 1e-3)
    resp = lambda f: chain_response(f, None, FS)  # noqa: E731
    stream = SensorVibrationStream("accel", sv, FS, resp, 1, 3, 0, None)
    x = stream.broadband(np.arange(1, 160_001) / FS)[:, 1]
    f, P = welch(x, fs=FS, nperseg=256)
    sel = (f > 15.0) & (f < 85.0)
    # the only image of f in the band is fs + f (fs - f, 2 fs - f, ... fall outside 210..290)
    expect = 1e-3 * np.sinc((FS + f[sel]) / FS) ** 2
    mean_db, _ = _db_stats(P[sel], expect)
    assert abs(mean_db) < 0.3, mean_db


def test_a_line_follows_the_throttle() -> None:
    """A line at 20 Hz for throttle 0.5 moving 40 Hz per unit of throttle, the throttle ramping from
    0.3 to 0.7 over 100 s: in every 5 s window the spectrum peaks at 20 + 40 (u - 0.5) Hz within
    the window's resolution (0.2 Hz) plus the frequency's sweep over the window (0.8 Hz)."""
    t_m = np.linspace(0.0, 100.0, 1001)
    motor = MotorSignal(t_m, np.repeat((0.3 + 0.004 * t_m)[:, None], 4, axis=1), "throttle", "test ramp")
    sv = SensorVibration(np.array([0.0, 100.0]), np.zeros((2, 3)), (Line(20.0, [1.0, 0.5, 0.2], 0.3, 40.0, 0.5),))
    stream = SensorVibrationStream("accel", sv, FS, lambda f: chain_response(f, None, FS), 1, 0, 0, motor)
    t = np.arange(1, 20_001) / FS
    x = stream.lines(t, 1.0 / FS)
    assert x is not None
    # the amplitudes per axis keep their ratio (one phase, three gains)
    np.testing.assert_allclose(x[:, 1], 0.5 * x[:, 0], rtol=1e-12, atol=1e-15)
    for a in range(0, 19_000, 2000):
        seg = x[a:a + 1000, 0]
        spec = np.abs(np.fft.rfft(seg * np.hanning(len(seg)))) ** 2
        fr = np.fft.rfftfreq(len(seg), 1.0 / FS)
        u = 0.3 + 0.004 * t[a + 500]
        assert abs(fr[np.argmax(spec)] - (20.0 + 40.0 * (u - 0.5))) <= 0.2 + 0.8, (t[a], fr[np.argmax(spec)])
    # a steady amplitude: RMS 1 times the output interval's average of a tone, sinc(f / FS), over
    # the sweep (12 to 28 Hz: 0.994 to 0.968), to the averaging of a sinusoid over 100 s (< 0.5 %)
    f_t = 20.0 + 40.0 * (0.3 + 0.004 * t - 0.5)
    assert np.std(x[:, 0]) == pytest.approx(math.sqrt(np.mean(np.sinc(f_t / FS) ** 2)), rel=0.005)


def test_a_line_stays_in_the_band_it_was_fitted_in() -> None:
    """The same ramp with the line held in 15 … 25 Hz (f_min_hz, f_max_hz: the band a fit saw it
    in): where 20 + 40 (u - 0.5) leaves the band the spectrum peaks at its edge (within the 0.2 Hz
    resolution plus 0.8 Hz of sweep inside the band)."""
    t_m = np.linspace(0.0, 100.0, 1001)
    motor = MotorSignal(t_m, np.repeat((0.3 + 0.004 * t_m)[:, None], 4, axis=1), "throttle", "test ramp")
    sv = SensorVibration(np.array([0.0, 100.0]), np.zeros((2, 3)),
                         (Line(20.0, [1.0, 0.5, 0.2], 0.3, 40.0, 0.5, 15.0, 25.0),))
    stream = SensorVibrationStream("accel", sv, FS, lambda f: chain_response(f, None, FS), 1, 0, 0, motor)
    t = np.arange(1, 20_001) / FS
    x = stream.lines(t, 1.0 / FS)
    assert x is not None
    for a in range(0, 19_000, 2000):
        seg = x[a:a + 1000, 0]
        spec = np.abs(np.fft.rfft(seg * np.hanning(len(seg)))) ** 2
        fr = np.fft.rfftfreq(len(seg), 1.0 / FS)
        u = 0.3 + 0.004 * t[a + 500]
        want = min(max(20.0 + 40.0 * (u - 0.5), 15.0), 25.0)
        assert abs(fr[np.argmax(spec)] - want) <= 0.2 + 0.8, (t[a], fr[np.argmax(spec)], want)
    with pytest.raises(UsageError, match="bad vibration line"):
        Line(20.0, [1.0, 1.0, 1.0], 0.3, 40.0, 0.5, 25.0, 15.0)


def test_a_line_is_a_steady_sinusoid_with_a_lorentzian_width() -> None:
    """A fixed 20 Hz line of -3 dB width 2 Hz: a sinusoid of steady amplitude (kurtosis 1.5, the
    arcsine law of a cosine of uniform phase) whose phase walks (diffusion D = pi width): its
    autocorrelation at whole periods of the line is exp(-pi width tau). 400 s at FS: the ACF
    estimate's SE ~ sqrt(tau_c / T) = sqrt(0.16 s / 400 s) = 0.02, 4 SE allowed; the sample
    kurtosis of a steady sinusoid scatters only through the phase walk's finite run (< 0.01)."""
    from scipy.stats import kurtosis

    sv = SensorVibration(np.array([0.0, 100.0]), np.zeros((2, 3)), (Line(20.0, [1.0, 0.5, 0.2], 2.0),))
    stream = SensorVibrationStream("accel", sv, FS, lambda f: chain_response(f, None, FS), 1, 3, 0, None)
    n = int(400 * FS)
    x = stream.lines(np.arange(1, n + 1) / FS, 1.0 / FS)
    assert x is not None
    assert kurtosis(x[:, 0], fisher=False) == pytest.approx(1.5, abs=0.02)
    y = x[:, 0] - x[:, 0].mean()
    for tau in (0.1, 0.2, 0.3):  # whole periods of the 20 Hz line
        k = int(round(tau * FS))
        r = float(np.mean(y[:-k] * y[k:]) / np.mean(y * y))
        assert r == pytest.approx(math.exp(-math.pi * 2.0 * tau), abs=0.08), (tau, r)


def test_envelope_gives_the_kurtosis_of_a_lognormal_amplitude() -> None:
    """g = exp(s), s Gauss–Markov with SD 0.3: kurtosis 3 E[g⁴]/E[g²]² = 3 exp(4·0.09) = 4.30, and
    the mean power is the PSD's (norm = E[g²] = exp(0.18)). 3000 s with tau 1 s: the estimate's
    spread is a few per cent."""
    from scipy.stats import kurtosis

    env = Envelope(sigma=0.3, tau_s=1.0, norm=math.exp(2 * 0.09))
    sv = SensorVibration(np.array([0.0, 20.0, 80.0, 100.0]), np.array([[1.0] * 3, [1.0] * 3, [1.0] * 3, [0.0] * 3]),
                         envelope=env)
    stream = SensorVibrationStream("gyro", sv, FS, lambda f: chain_response(f, None, FS), 1, 11, 0, None)
    x = stream.broadband(np.arange(1, 600_001) / FS)
    var_model = float(np.sum(output_psd(sv, stream.f_out, lambda f: chain_response(f, None, FS), FS)[:, 0])
                      * (stream.f_out[1] - stream.f_out[0]))
    assert np.var(x, axis=0) == pytest.approx(np.full(3, var_model), rel=0.06)
    assert kurtosis(x, axis=0, fisher=False) == pytest.approx(np.full(3, 3.0 * math.exp(4 * 0.09)), rel=0.12)


def test_vibration_draws_from_its_own_seed_stream() -> None:
    """The error model's white noise is the same with and without vibration: (meas with both) -
    (vibration alone) = (meas with noise alone) - truth, to rounding."""
    from agisim_replay.pipeline import simulate

    model = VibrationModel(_band_model(5.0, 60.0, 1e-2, 100.0), _band_model(5.0, 60.0, 1e-5, 100.0), "t").to_dict()
    kw = dict(imu_rate_hz=FS, gimbal="off", seed=9, imu="none",
              imu_options={"accel_vrw": 2e-3, "gyro_arw": 1e-4})
    src = "synthetic:turn?duration=10"
    both = simulate(src, vibration=model, **kw)
    noise = simulate(src, **kw)
    vib = simulate(src, vibration=model, imu_rate_hz=FS, gimbal="off", seed=9, imu="none")
    w_both = both.meas.f_ibI_bI - vib.meas.f_ibI_bI
    w_noise = noise.meas.f_ibI_bI - noise.true.f_ibI_bI
    assert np.std(w_noise) > 1e-3  # there is noise (2e-3 / sqrt(5 ms) = 0.028 m/s²)
    np.testing.assert_allclose(w_both, w_noise, rtol=0, atol=1e-12)
    assert np.std(vib.meas.f_ibI_bI - vib.true.f_ibI_bI) > 0.1  # and there is vibration
    # another seed moves the vibration (its own stream follows the run's seed)
    other = simulate(src, vibration=model, imu_rate_hz=FS, gimbal="off", seed=10, imu="none")
    assert not np.allclose(other.meas.f_ibI_bI, vib.meas.f_ibI_bI)


def test_a_default_run_is_todays_run() -> None:
    """No vibration, no front end: the stage is not built, the emitted signals are the very arrays
    the kinematics made (imu none), and the recorded configuration has exactly the keys it had
    (the MCAP metadata of a default run is unchanged; checked byte for byte against main at
    ac29acb for CSV and MCAP outputs when this was written)."""
    from agisim_replay.pipeline import RunConfig, Simulation

    cfg = RunConfig(source="synthetic:turn?duration=2", imu="none")
    sim = Simulation(cfg)
    assert all(i.sensing is None for i in sim.imus)
    for chunk in sim.chunks():
        assert chunk.meas is chunk.true
    assert set(cfg.to_dict()) == {"source", "outputs", "imu_rate_hz", "kinematics", "gimbal", "imu", "seed",
                                  "start_s", "duration_s", "chunk_s", "overwrite", "quiet", "realtime", "speed",
                                  "source_options", "gimbal_options", "geometry", "imu_options", "sink_options",
                                  "gnss"}
    assert RunConfig(source="x", vibration="psd:a.csv").to_dict()["vibration"] == "psd:a.csv"


def test_model_files_round_trip(tmp_path) -> None:
    from agisim_replay.sensing_config import read_model_toml, read_psd_csv, write_model_toml

    env = Envelope(beta=[[1.0, 2.0], [0.0, 0.5], [3.0, 0.0]], z0=[0.02, 0.1], sigma=[0.1, 0.2, 0.3], tau_s=2.0,
                   norm=[1.1, 1.2, 1.3], z_sd=[0.01, 0.05], z_tau_s=[1.0, 3.0], z_lo=[0.0, 0.0], z_hi=[0.1, 1.0])
    sv = SensorVibration(np.array([0.0, 1.0, 2.0]), np.array([[1e-3] * 3, [2e-3] * 3, [0.0] * 3]),
                         (Line(100.0, [0.1, 0.2, 0.3], 2.0, 50.0, 0.5),), env)
    model = VibrationModel(sv, None, "round trip")
    path = str(tmp_path / "m.toml")
    write_model_toml(model, path)
    back = read_model_toml(path)
    assert back.to_dict() == model.to_dict() == model_from_dict(model.to_dict()).to_dict()
    with pytest.raises(Exception, match="exists"):
        write_model_toml(model, path)
    csv_path = tmp_path / "p.csv"
    csv_path.write_text("# a PSD\nf_hz,accel_x,accel_y,accel_z\n0,1e-3,1e-3,2e-3\n500,1e-3,1e-3,2e-3\n")
    m = read_psd_csv(str(csv_path))
    assert m.gyro is None and m.accel is not None and m.accel.psd[0, 2] == 2e-3
    bad = tmp_path / "bad.csv"
    bad.write_text("f_hz,accel_x,accel_y\n0,1,1\n1,1,1\n")
    with pytest.raises(InputError, match="give all of"):
        read_psd_csv(str(bad))
    bad.write_text("f_hz,accel_x,accel_y,accel_z\n0,1,1,1\n1,1,x,1\n")
    with pytest.raises(InputError, match="not a number"):
        read_psd_csv(str(bad))
    bad.write_text("f_hz,accel_x,accel_y,accel_z\n1,1,1,1\n0,1,1,1\n")
    with pytest.raises(InputError, match="increasing"):
        read_psd_csv(str(bad))
    with pytest.raises(UsageError, match="not found"):
        read_psd_csv(str(tmp_path / "none.csv"))
    with pytest.raises(UsageError, match="unknown key"):
        model_from_dict({"accel": {}, "colour": 1})


def _instances(cfg):  # noqa: ANN001, ANN202 - a RunConfig -> ({instance name: ImuChunk}, {name: error model})
    from agisim_replay.pipeline import Simulation
    from agisim_replay.records import concat_chunks

    sim = Simulation(cfg)
    out: dict = {}
    try:
        for group in sim.chunk_sets():
            for c in group:
                out.setdefault(c.name, []).append(c)
    finally:
        sim.source.close()
    return {k: concat_chunks(v) for k, v in out.items()}, {i.name: i.model for i in sim.imus}


def test_every_imu_instance_vibrates_in_its_own_stream() -> None:
    """Vibration on every IMU instance (issue 15's [[imu]] tables): each instance draws it from its
    own seed stream (two instances never share it), a slower instance gets it at its own rate, and
    adding it shifts none of the error draws: with Table 2's errors on, (with − without vibration)
    is exactly the vibration through the accelerometer's (I + M_a) (f~ = b_a + (I + M_a) f + w_a:
    the same bias and noise draws cancel), to the rounding of f ~ 10 m/s² (1e-12); a re-drawn
    noise would leave ~1e-2 m/s² per sample (white noise at 200 Hz)."""
    from agisim_replay.pipeline import RunConfig

    f = np.linspace(0.0, 100.0, 101)
    model = VibrationModel(SensorVibration(f, np.full((len(f), 3), 1e-3)), SensorVibration(f, np.full((len(f), 3), 1e-6)),
                           "test").to_dict()
    imus = [{"name": "payload", "mount": "gimbal"}, {"name": "autopilot", "mount": "body"},
            {"name": "slow", "mount": "body", "rate_hz": 50}]
    base = dict(source="synthetic:turn?duration=10", imu_rate_hz=200.0, seed=3, imus=imus)
    vib, _ = _instances(RunConfig(**base, imu="none", vibration=model))
    shakes = {k: c.meas.f_ibI_bI - c.true.f_ibI_bI for k, c in vib.items()}
    assert set(shakes) == {"payload", "autopilot", "slow"} and len(vib["slow"]) == len(vib["payload"]) // 4
    for k, d in shakes.items():  # 1e-3 (m/s²)²/Hz to 100 Hz: 0.32 m/s² RMS, less the interval average at 50 Hz
        assert 0.15 < float(np.std(d)) < 0.4, (k, np.std(d))
    assert not np.allclose(shakes["payload"], shakes["autopilot"])
    with_err, models = _instances(RunConfig(**base, imu="paper-table2", vibration=model))
    without, _ = _instances(RunConfig(**base, imu="paper-table2"))
    for k in shakes:
        diff = with_err[k].meas.f_ibI_bI - without[k].meas.f_ibI_bI
        np.testing.assert_allclose(diff, shakes[k] @ (np.eye(3) + models[k].M_a).T, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(with_err[k].true.f_ibI_bI, without[k].true.f_ibI_bI)


def test_a_front_end_needs_an_imu_at_the_grid_rate() -> None:
    from agisim_replay.pipeline import RunConfig, Simulation

    cfg = RunConfig(source="synthetic:turn?duration=2", imu_rate_hz=200.0, front_end="icm-42688-p",
                    imus=[{"name": "a", "mount": "body"}, {"name": "b", "mount": "body", "rate_hz": 100}])
    with pytest.raises(UsageError, match="'b': the sensor front end needs the IMU at the run's grid rate 200 Hz"):
        Simulation(cfg)
