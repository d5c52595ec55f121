"""The sensor's front end (core.frontend): tones alias where the chip's filter and the decimation
put them, ``integrate`` nulls what PX4's integrator nulls, the truth goes through unchanged but
for the filter, chunking is invisible.

Closed form (chain_response): a tone exp(i 2π f t) reaches output sample k (at the output instant
t_k) as H(f) exp(i 2π f t_k) with H = sinc(f/ODR) e^{-iπ f/ODR} (the ODR sample is the average
over its period) × the chip's Butterworth at the ODR × (integrate) the trapezoid of the R ODR
samples of the interval, (1/2, 1, ..., 1, 1/2)/R. Sampled at the output rate the tone appears at
|f - round(f/fs) fs|. The time-domain path (the numba kernel) and an independent one built here
from scipy (sosfilt over the ODR samples, then slicing or a trapezoid) must both agree with it.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import butter, sosfilt, sosfilt_zi

from agisim_replay.core.frontend import (
    ChipChannel,
    FrontEndChannel,
    alias_hz,
    chain_response,
    front_end,
    subinterval_matrix,
)
from agisim_replay.core.kinematics import LOB_W, LOB_X
from agisim_replay.errors import UsageError

FS = 200.0


def _odr_tone(f0: float, odr: float, n_odr: int, phase: float = 0.3) -> np.ndarray:
    """Exact ODR-period averages of cos(2π f0 t + phase), periods ending at k/odr, k = 1..n."""
    w, d = 2 * np.pi * f0, 1.0 / odr
    t = np.arange(1, n_odr + 1) * d
    return (np.sin(w * t + phase) - np.sin(w * (t - d) + phase)) / (w * d)


def _through_chain(ch: ChipChannel, mode: str, x_odr: np.ndarray) -> np.ndarray:
    """The front end of one axis fed ODR samples directly (the truth's nodes zero)."""
    R = int(round(ch.odr_hz / FS))
    fe = FrontEndChannel(ch, FS, mode, R)
    n = len(x_odr) // R
    z = np.zeros((n, 3))
    out, _ = fe.apply((z, np.zeros((2 * n, 3)), z), np.repeat(x_odr[:, None], 3, axis=1), fe.initial_carry())
    return out[:, 0]


def _scipy_reference(ch: ChipChannel, mode: str, x_odr: np.ndarray) -> np.ndarray:
    """The same chain written with scipy: settled Butterworth over the ODR samples, then the newest
    sample of each output interval or PX4's trapezoid (the last sample of the previous interval
    with weight 1/2)."""
    R = int(round(ch.odr_hz / FS))
    sos = butter(ch.order, ch.bw_hz, fs=ch.odr_hz, output="sos")
    y, _ = sosfilt(sos, x_odr, zi=sosfilt_zi(sos) * x_odr[0])
    if mode == "sample":
        return y[R - 1::R]
    prev = np.concatenate([[x_odr[0]], y[R - 1:-1:R]])
    blocks = y.reshape(-1, R)
    return (0.5 * prev + blocks[:, :-1].sum(axis=1) + 0.5 * blocks[:, -1]) / R


CHIPS = {"icm-42688-p": front_end("icm-42688-p").accel, "bmi088-gyro": front_end("bmi088").gyro,
         "bmi088-accel": front_end("bmi088").accel}


#: tones below each chip's ODR Nyquist frequency (above it is the chip's anti-alias filter's business)
TONES = [(chip, f0) for chip in CHIPS for f0 in (450.0, 130.0, 37.0, 612.5) if f0 < 0.5 * CHIPS[chip].odr_hz]


@pytest.mark.parametrize("mode", ["sample", "integrate"])
@pytest.mark.parametrize(("chip", "f0"), TONES)
def test_tone_aliases_as_the_closed_form_says(chip: str, mode: str, f0: float) -> None:
    ch = CHIPS[chip]
    R = int(round(ch.odr_hz / FS))
    n_out = 3000
    x = _odr_tone(f0, ch.odr_hz, n_out * R)
    ours = _through_chain(ch, mode, x)
    ref = _scipy_reference(ch, mode, x)
    H = complex(chain_response(f0, ch, FS, mode))
    t_k = np.arange(1, n_out + 1) / FS
    pred = np.real(H * np.exp(1j * (2 * np.pi * f0 * t_k + 0.3)))
    settled = slice(500, None)  # the filter started settled at the first value, not on the tone
    # the same arithmetic in another order: rounding only (1e-12 of a unit tone)
    assert np.max(np.abs(ours - ref)) < 1e-12
    assert np.max(np.abs(ours[settled] - pred[settled])) < 1e-10
    # and what a user sees: a tone at the alias frequency with amplitude |H|
    fa = float(alias_hz(f0, FS))
    basis = np.column_stack([np.cos(2 * np.pi * fa * t_k), np.sin(2 * np.pi * fa * t_k), np.ones(n_out)])
    coef, *_ = np.linalg.lstsq(basis[settled], ours[settled], rcond=None)
    if 0 < fa < 0.5 * FS:
        assert np.hypot(coef[0], coef[1]) == pytest.approx(abs(H), rel=1e-8, abs=1e-12)


def test_integrate_removes_a_tone_at_twice_the_output_rate_that_sample_turns_into_a_bias() -> None:
    """400 Hz (a blade-pass line of a small quad) against 200 Hz output: every output instant sees
    the same phase, so ``sample`` makes it a constant offset (vibration rectification); the
    trapezoid over the 5 ODR samples of 1 ms has a zero at every multiple of 200 Hz (below the
    ODR), so ``integrate`` removes it, as PX4's sensor_combined does."""
    ch = CHIPS["icm-42688-p"]
    x = _odr_tone(400.0, ch.odr_hz, 3000 * 5, phase=0.7)
    sampled = _through_chain(ch, "sample", x)[500:]
    integrated = _through_chain(ch, "integrate", x)[500:]
    H = complex(chain_response(400.0, ch, FS, "sample"))
    assert abs(H) > 0.05  # the UI filter (250 Hz, 2nd order) leaves 8 % of it
    assert np.std(sampled) < 1e-10  # a constant
    assert np.mean(sampled) == pytest.approx(np.real(H * np.exp(1j * 0.7)), abs=1e-10)
    assert np.max(np.abs(integrated)) < 1e-10
    assert abs(chain_response(400.0, ch, FS, "integrate")) < 1e-15


def test_truth_inside_the_interval_from_the_lobatto_nodes() -> None:
    M = subinterval_matrix(5)
    # the rows average to the Lobatto weights on [0, 1]: the interval's own average is kept
    np.testing.assert_allclose(M.mean(axis=0), LOB_W / 2.0, rtol=0, atol=1e-15)
    # a cubic is reproduced exactly: sub-interval averages of p(x) = 1 + 2x - 3x² + 4x³
    p = np.polynomial.Polynomial([1.0, 2.0, -3.0, 4.0])
    nodes = p((LOB_X + 1.0) / 2.0)
    P = p.integ()
    edges = np.arange(6) / 5.0
    np.testing.assert_allclose(M @ nodes, (P(edges[1:]) - P(edges[:-1])) * 5.0, rtol=0, atol=1e-14)


@pytest.mark.parametrize("mode", ["sample", "integrate"])
def test_front_end_on_the_truth_equals_the_chain_on_a_1khz_simulation(mode: str) -> None:
    """The truth the front end shapes: a 200 Hz run with the ICM-42688-P front end against the
    chain applied to an independent 1 kHz run (its interval averages are the ODR samples). The
    cubic through the Lobatto nodes stands for the truth inside each 5 ms interval: for the
    turn and the sine gimbal (0.1–0.25 Hz, rates < 1 rad/s) its error is ~(2π f dt)^4 relative,
    far below 1e-9 of the signal."""
    from agisim_replay.pipeline import simulate

    src = "synthetic:turn?duration=20"
    ch = simulate(src, imu_rate_hz=FS, gimbal="sine", imu="none", front_end="icm-42688-p", front_end_mode=mode)
    fast = simulate(src, imu_rate_hz=1000.0, gimbal="sine", imu="none")
    chan = front_end("icm-42688-p").accel
    for sig, ref_sig in ((ch.meas.f_ibI_bI, fast.true.f_ibI_bI), (ch.meas.omega_ibI_bI, fast.true.omega_ibI_bI)):
        # the 1 kHz run's first interval starts where the 200 Hz run's does
        ref = np.column_stack([_scipy_reference(chan, mode, ref_sig[:, j]) for j in range(3)])
        scale = np.max(np.abs(ref_sig))
        # the first value differs: the 200 Hz chain starts settled at the start node, the
        # reference at the first 1 ms average
        np.testing.assert_allclose(sig[20:], ref[20:], rtol=0, atol=1e-9 * scale)
    # the chip delays the motion (the filter's group delay), so the output is not the truth
    assert np.max(np.abs(ch.meas.omega_ibI_bI - ch.true.omega_ibI_bI)) > 1e-6


def test_chunking_is_invisible_with_vibration_and_front_end() -> None:
    from agisim_replay.core.vibration import Line, SensorVibration, VibrationModel
    from agisim_replay.pipeline import simulate

    f = np.linspace(0.0, 400.0, 201)
    model = VibrationModel(SensorVibration(f, np.full((len(f), 3), 1e-3), (Line(150.0, [0.5, 0.5, 1.0], 3.0),)),
                           SensorVibration(f, np.full((len(f), 3), 1e-6)), "test")
    kw = dict(imu_rate_hz=FS, gimbal="sine", imu="paper-table2", vibration=model.to_dict(),
              front_end="icm-42688-p", seed=4)
    one = simulate("synthetic:turn?duration=30", chunk_s=60.0, **kw)
    many = simulate("synthetic:turn?duration=30", chunk_s=1.37, **kw)
    for a, b in ((one.meas.f_ibI_bI, many.meas.f_ibI_bI), (one.meas.omega_ibI_bI, many.meas.omega_ibI_bI)):
        np.testing.assert_array_equal(a, b)


def test_bad_front_end_settings_are_one_line_errors() -> None:
    with pytest.raises(UsageError, match="odr_hz must be one of"):
        front_end("icm-42688-p", {"odr_hz": 1234})
    with pytest.raises(UsageError, match="unknown front end option"):
        front_end("icm-42688-p", {"odr": 1000})
    with pytest.raises(UsageError, match="unknown front end"):
        front_end("mpu6000")
    with pytest.raises(UsageError, match="whole multiple"):
        fe = front_end("icm-42688-p")
        assert fe is not None
        fe.ratio(fe.accel, 300.0)
    with pytest.raises(UsageError, match="gyro_bandwidth"):
        front_end("bmi088", {"gyro_bandwidth": 9})
    assert front_end("none") is None
