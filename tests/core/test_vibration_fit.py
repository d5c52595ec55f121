"""The vibration fit (core.vibration_fit) recovers a model it did not make: a flight whose recorded
IMU is a smooth motion plus vibration drawn from a known model (a broadband spectrum, a line whose
frequency follows the throttle, an envelope following the motors' spread), fitted back.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agisim_replay.core.frontend import chain_response
from agisim_replay.core.vibration import Envelope, Line, MotorSignal, SensorVibration, SensorVibrationStream
from agisim_replay.core.vibration_fit import fit_sensor, psd_distance_db, runs_of, welch_runs

FS = 50.0
T = 1200.0


def _motor() -> MotorSignal:
    """Four motors at 10 Hz: a throttle wandering between 0.4 and 0.6 over minutes, and a spread
    (attitude control) that comes and goes."""
    t = np.arange(0.0, T + 1.0, 0.1)
    thr = 0.5 + 0.1 * np.sin(2 * np.pi * t / 300.0)
    spread = 0.03 + 0.02 * np.sin(2 * np.pi * t / 47.0) ** 2
    u = thr[:, None] + spread[:, None] * np.array([1.0, -1.0, 1.0, -1.0])[None, :]
    return MotorSignal(t, u, "throttle", "synthetic motors")


def _flight() -> tuple[np.ndarray, np.ndarray, np.ndarray, MotorSignal, SensorVibration]:
    motor = _motor()
    f = np.linspace(0.0, 25.0, 101)
    psd = np.column_stack([2e-3 * np.ones_like(f), 1e-3 * (1 + f / 10.0), 4e-3 * np.exp(-f / 10.0)])
    # the envelope: log g = 20 (spread - 0.04) per axis: spread 0.03..0.05 -> g 0.82..1.22
    beta = np.array([[20.0, 0.0]] * 3)
    z = motor.features(np.arange(1, int(T * FS) + 1) / FS)
    gz = np.exp((z - [0.04, 0.0]) @ beta.T)
    env = Envelope(beta, [0.04, 0.0], 0.0, 1.0, (gz ** 2).mean(axis=0), z_lo=[0.0, 0.0], z_hi=[1.0, 1.0])
    line = Line(12.0, [0.05, 0.03, 0.08], 0.3, 20.0, 0.5)  # 12 Hz at throttle 0.5, 20 Hz per unit
    sv = SensorVibration(f, psd, (line,), env)
    resp = lambda q: chain_response(q, None, FS)  # noqa: E731
    stream = SensorVibrationStream("accel", sv, FS, resp, 1, 5, 0, motor)
    t = np.arange(1, int(T * FS) + 1) / FS
    vib = stream.broadband(t) + stream.lines(t, 1.0 / FS)
    motion = np.column_stack([0.5 * np.sin(2 * np.pi * 0.2 * t), 0.3 * np.cos(2 * np.pi * 0.13 * t), -9.81 + 0 * t])
    return t, motion + vib, motion, motor, sv


@pytest.fixture(scope="module")
def fitted():
    t, rec, sim, motor, truth = _flight()
    h2 = lambda q: np.abs(chain_response(q, None, FS)) ** 2  # noqa: E731
    return t, rec, sim, motor, truth, fit_sensor(t, rec, sim, np.ones(len(t), bool), FS, h2, motor, 2.0)


def test_broadband_spectrum_comes_back(fitted) -> None:
    t, rec, sim, motor, truth, fit = fitted
    sel = (fit.f_hz >= 2.0) & (fit.f_hz <= 23.0) & (np.abs(fit.f_hz - 12.0) > 3.0)  # away from the line's sweep
    P_true = truth.psd_at(fit.f_hz[sel])
    d = 10.0 * np.log10(fit.psd[sel] / P_true)
    # ~100 segments of 10 s smoothed over 5 bins: ~0.2 dB per bin; the broadband's envelope is
    # normalised over this very flight
    assert np.all(np.abs(d.mean(axis=0)) < 0.5), d.mean(axis=0)
    assert np.all(np.abs(d) < 2.0)


def test_the_line_and_its_throttle_tracking_come_back(fitted) -> None:
    *_, truth, fit = fitted
    assert len(fit.lines) == 1, [ln.f0_hz for ln in fit.lines]
    ln, tr = fit.lines[0], truth.lines[0]
    # centre: the power-weighted mean over the sweep (throttle 0.4..0.6 moves it ±2 Hz)
    assert ln.f0_hz + ln.slope_hz * (0.5 - ln.u0) == pytest.approx(12.0, abs=0.3)
    assert ln.slope_hz == pytest.approx(20.0, rel=0.2)
    np.testing.assert_allclose(ln.amp, tr.amp, rtol=0.25)


def test_the_envelope_follows_the_motors(fitted) -> None:
    *_, fit = fitted
    env = fit.envelope
    # 20 per unit of spread on every axis, as drawn; nothing random left (sigma ~ 0)
    np.testing.assert_allclose(env.beta[:, 0], 20.0, rtol=0.3)
    assert np.all(env.sigma < 0.15), env.sigma


def test_psd_tools() -> None:
    t = np.arange(0, 100.0, 0.02)
    m = np.ones(len(t), bool)
    m[1000:1100] = False
    assert [(r.start, r.stop) for r in runs_of(m, t, 0.03)] == [(0, 1000), (1100, len(t))]
    rng = np.random.default_rng(0)
    x = rng.standard_normal((len(t), 2))
    f, P, n = welch_runs(x, m, t, 50.0, 256)
    assert n > 30 and np.mean(P[5:-5]) == pytest.approx(2.0 / 50.0, rel=0.05)  # white: 2 / fs one-sided
    d = psd_distance_db(f, P * 2.0, P, 2.0, 25.0)
    assert d == [pytest.approx(10 * math.log10(2.0))] * 2
