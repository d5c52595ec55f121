"""The vibration's flight phase (core.vibration, core.sensing, core.vibration_fit): the platform's
angular rate from consecutive attitudes, the hover/moving phase as the closed-form response of
its first-order lags, the envelope by phase (a level exp(gamma) and a log-normal spread per phase)
in the synthesised vibration, chunking and old model files unchanged, the sensing stage feeding
the phase from the platform's truth, and the fit recovering a known per-phase level.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import kurtosis

from agisim_replay.core.frontend import chain_response
from agisim_replay.core.sensing import SensingStage
from agisim_replay.core.vibration import (
    HOVER_CLIMB_MPS,
    HOVER_RATE_RPS,
    HOVER_SPEED_MPS,
    PHASE_TAU_S,
    Envelope,
    SensorVibration,
    SensorVibrationStream,
    VibrationModel,
    flight_phase,
    model_from_dict,
    platform_rate_rps,
)
from agisim_replay.core.vibration_fit import EDGE_S, MIN_PHASE_S, fit_sensor
from agisim_replay.records import ImuSignals, PoseTruth

FS = 200.0
DT = 1.0 / FS
EPS = np.finfo(float).eps


def _flat(level: float = 1e-3, f_top: float = 80.0) -> tuple[np.ndarray, np.ndarray]:
    """A flat one-sided PSD ``level`` from 0 to f_top Hz (falling to 0 over the next 1 Hz)."""
    return np.array([0.0, f_top, f_top + 1.0]), np.array([level, level, 0.0])


def _stream(env: Envelope, seed: int = 1, name: str = "accel") -> SensorVibrationStream:
    """A broadband-only stream at FS, no chain (|H| = 1), no front end (R = 1), no motors."""
    f, p = _flat()
    sv = SensorVibration(f, p, envelope=env)
    return SensorVibrationStream(name, sv, FS, lambda q: np.ones_like(q), 1, seed, 0, None)


def _noise_variance(s: SensorVibrationStream) -> np.ndarray:
    """The variance (3,) the block noise is scaled to: the output PSD summed over its grid with
    half weights at the ends (``_BlockNoise``'s own target)."""
    w = np.full(len(s.f_out), s.f_out[1] - s.f_out[0])
    w[0] = w[-1] = w[0] / 2.0
    return (s.P_out * w[:, None]).sum(axis=0)


LAGS = 5000  #: samples: rho_x² falls as 1/l², beyond this its sum is < 1e-4


def _rho_x() -> np.ndarray:
    """The correlation rho_x(l), l = -LAGS..LAGS, of the flat broadband of :func:`_flat` sampled
    at FS with |H| = 1: the inverse transform of its PSD (on a 0.8 mHz grid)."""
    f_hz, p = _flat()
    M = 2 ** 18
    R = np.fft.irfft(np.interp(np.arange(M // 2 + 1) * FS / M, f_hz, p, right=0.0), n=M)[:LAGS + 1]
    return np.r_[R[:0:-1], R] / R[0]


def _kurtosis_rel_var(s2: float, tau_s: float) -> float:
    """N var(K)/K² of the sample kurtosis K of y = x e^(s u) (x Gaussian with correlation rho_x, u
    unit Gauss–Markov, rho_u = exp(-|l| dt/tau), independent): the delta method, K - E K ~ K mean
    of h(y_k) = y⁴/mu4 - 2 y²/mu2, so N var = sum over lags of cov(h_0, h_l), each from Isserlis
    (E x⁴x'⁴ = 9 + 72 r² + 24 r⁴, E x⁴x'² = 3 + 12 r², E x²x'² = 1 + 2 r²) and the log-normal
    moments E g^a g'^b = exp(s² (a² + b² + 2 a b rho_u)/2)."""
    rx = _rho_x()
    ru = np.exp(-np.abs(np.arange(-LAGS, LAGS + 1)) * DT / tau_s)
    mu2, mu4 = math.exp(2.0 * s2), 3.0 * math.exp(8.0 * s2)
    e44 = (9.0 + 72.0 * rx ** 2 + 24.0 * rx ** 4) * np.exp(16.0 * s2 * (1.0 + ru))
    e42 = (3.0 + 12.0 * rx ** 2) * np.exp(s2 * (10.0 + 8.0 * ru))
    e22 = (1.0 + 2.0 * rx ** 2) * np.exp(4.0 * s2 * (1.0 + ru))
    return float(np.sum(e44 / mu4 ** 2 - 4.0 * e42 / (mu4 * mu2) + 4.0 * e22 / mu2 ** 2 - 1.0))


# ----------------------------------------------------------------------------- platform rate
def test_platform_rate_of_a_constant_rotation() -> None:
    """A constant rate about a fixed axis (body axis after a tilted start, and a tilted nav axis)
    comes back to 1e-9 relative: C_(k-1)ᵀ C_k is one rotation by omega dt = 0.015 rad (its angle
    from atan2, exact to ~eps / angle = 1e-14); chunked with the carry it is the one-shot bitwise;
    the first sample without a carry takes the second's rate (a segment that starts turning)."""
    n, omega = 600, 3.0  # omega dt = 0.015 rad
    t = np.arange(n) * DT
    axis = np.array([1.0, 2.0, -0.5]) / math.sqrt(5.25)
    C0 = Rotation.from_euler("ZYX", [0.7, -0.3, 0.2]).as_matrix()
    spin = Rotation.from_rotvec(np.outer(omega * t, axis)).as_matrix()
    for C in (C0 @ spin, spin @ C0, Rotation.from_rotvec(np.outer(omega * t, [0.0, 0.0, 1.0])).as_matrix()):
        rate, last = platform_rate_rps(C, DT, None)
        np.testing.assert_allclose(rate[1:], omega, rtol=1e-9, atol=0)
        assert rate[0] == rate[1]
        np.testing.assert_array_equal(last, C[-1])
        parts, carry = [], None
        for a in range(0, n, 37):
            r, carry = platform_rate_rps(C[a:a + 37], DT, carry)
            parts.append(r)
        np.testing.assert_array_equal(np.concatenate(parts), rate)
    assert platform_rate_rps(np.eye(3)[None], DT, None)[0][0] == 0.0
    # a constant attitude: no rate (CᵀC is exactly symmetric, so its vee is 0; a wrong pairing of
    # rows would read omega)
    held = np.repeat(C0[None], 50, axis=0)
    assert np.all(platform_rate_rps(held, DT, C0)[0] == 0.0)


# ----------------------------------------------------------------------------- flight phase
A = math.exp(-DT / PHASE_TAU_S)  # the lags' pole: m_k = (1 - a) x_k + a m_(k-1)


def _phase(speed=None, climb=None, rate=None, n: int = 400, carry=None):  # noqa: ANN001, ANN202
    z = np.zeros(n)
    return flight_phase(DT, z if speed is None else speed, z if climb is None else climb,
                        z if rate is None else rate, carry)


def _step_response(n: int, k_on: int) -> np.ndarray:
    """The discrete first-order lag of a unit step of the indicator at sample k_on, from rest:
    m_k = 1 - a^(k - k_on + 1) = 1 - exp(-t/tau) at t = (k - k_on + 1) dt (the sample's value
    held over the interval ending at it)."""
    j = np.arange(n) - k_on + 1
    return np.where(j > 0, 1.0 - np.exp(-np.maximum(j, 0) * DT / PHASE_TAU_S), 0.0)


def test_phase_is_the_step_response_of_a_first_order_lag() -> None:
    """Hovering, then the horizontal speed steps above its bound at sample 100 and back below at
    300: m is 0 before, 1 - exp(-t/tau) after (to 1e-12: the filter and the closed form round
    differently only at the last bits), and decays as m(300) a^j after; the recursion holds."""
    n, k_on, k_off = 400, 100, 300
    speed = np.where((np.arange(n) >= k_on) & (np.arange(n) < k_off), 2.0 * HOVER_SPEED_MPS, 0.5 * HOVER_SPEED_MPS)
    m, carry = _phase(speed=speed, n=n)
    up = _step_response(n, k_on)
    np.testing.assert_array_equal(m[:k_on], 0.0)
    np.testing.assert_allclose(m[:k_off], up[:k_off], rtol=0, atol=1e-12)
    j = np.arange(n - k_off + 1)
    np.testing.assert_allclose(m[k_off - 1:], m[k_off - 1] * A ** j, rtol=0, atol=1e-12)
    x = (speed >= HOVER_SPEED_MPS).astype(float)
    np.testing.assert_allclose(m[1:], (1.0 - A) * x[1:] + A * m[:-1], rtol=0, atol=1e-15)
    assert carry[1] == m[-1]


def test_each_condition_alone_makes_the_platform_move() -> None:
    """Speed, |climb| (either sign) and rate RMS each at their bound trigger moving on their own
    (">= bound"), just below they do not; a rate held from the first sample starts settled (m = 1
    throughout, the RMS's carry is that rate)."""
    n, k_on = 200, 50
    step = (np.arange(n) >= k_on).astype(float)
    up = _step_response(n, k_on)
    for kw in ({"speed": HOVER_SPEED_MPS * step}, {"climb": HOVER_CLIMB_MPS * step},
               {"climb": -HOVER_CLIMB_MPS * step}):
        np.testing.assert_allclose(_phase(**kw, n=n)[0], up, rtol=0, atol=1e-12, err_msg=str(kw))
    below = 1.0 - 1e-9
    for kw in ({"speed": below * HOVER_SPEED_MPS * step}, {"climb": below * HOVER_CLIMB_MPS * step},
               {"climb": -below * HOVER_CLIMB_MPS * step}, {"rate": below * HOVER_RATE_RPS * np.ones(n)}):
        np.testing.assert_array_equal(_phase(**kw, n=n)[0], 0.0, err_msg=str(kw))
    np.testing.assert_allclose(_phase(rate=np.full(n, HOVER_RATE_RPS), n=n)[0], 1.0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(_phase(speed=np.full(n, 2.0), n=n)[0], 1.0, rtol=0, atol=1e-15)


def test_the_rate_condition_is_a_lagged_rms() -> None:
    """|omega| steps from 0 to w1 = 1 rad/s: its mean square is w1² (1 - a^(j+1)), at the bound
    0.5 rad/s first where a^(j+1) <= 1 - (0.5/w1)², so moving starts ceil(tau ln(4/3)/dt) - 1 = 14
    samples later and m is the step response from there; a 15 ms spike of 2 rad/s (far above the
    bound as an instantaneous rate) peaks at an RMS 2 sqrt(1 - a³) = 0.48 and moves nothing, a
    50 ms one (2 sqrt(1 - a^10) = 0.85) does."""
    n, k_on, w1 = 300, 60, 1.0
    rate = np.where(np.arange(n) >= k_on, w1, 0.0)
    x = math.log(1.0 - (HOVER_RATE_RPS / w1) ** 2) / math.log(A)  # samples until the RMS reaches the bound
    assert abs(x - round(x)) > 0.05  # not at a sample boundary: the rounded filter cannot tip it
    k1 = k_on + math.ceil(x) - 1
    m, _ = _phase(rate=rate, n=n)
    np.testing.assert_allclose(m, _step_response(n, k1), rtol=0, atol=1e-12)
    assert k1 > k_on  # the lag is real: an instantaneous test would move at k_on
    spike = np.zeros(n)
    spike[100:103] = 2.0
    assert 2.0 * math.sqrt(1.0 - A ** 3) < HOVER_RATE_RPS <= 2.0
    np.testing.assert_array_equal(_phase(rate=spike, n=n)[0], 0.0)
    spike[100:110] = 2.0
    assert 2.0 * math.sqrt(1.0 - A ** 10) > HOVER_RATE_RPS
    assert _phase(rate=spike, n=n)[0].max() > 0.0


def test_phase_chunked_with_its_carry_is_the_one_shot() -> None:
    """Conditions toggling at random: chunks of 37 and 1000 samples with the carry give the
    one-shot phase bit for bit (the lags are sequential)."""
    rng = np.random.default_rng(4)
    n = 5000
    speed = np.abs(rng.normal(0.0, 1.0, n)).cumsum() % 2.0
    climb = rng.normal(0.0, 0.4, n)
    rate = np.abs(rng.normal(0.0, 0.4, n))
    one, c_one = flight_phase(DT, speed, climb, rate, None)
    assert 0.05 < one.mean() < 0.95  # both phases occur
    for size in (37, 1000):
        parts, carry = [], None
        for a in range(0, n, size):
            m, carry = flight_phase(DT, speed[a:a + size], climb[a:a + size], rate[a:a + size], carry)
            parts.append(m)
        np.testing.assert_array_equal(np.concatenate(parts), one)
        np.testing.assert_array_equal(carry, c_one)


# ----------------------------------------------------------------------------- synthesis
def test_the_moving_level_is_exp_gamma() -> None:
    """gamma = 0.7, no spread: 200 s hovering then 200 s moving at 200 Hz: the moving/hover RMS
    ratio is exp(gamma) = 2.01. A mean square of N correlated Gaussian samples has relative
    variance 2 sum(rho_x²)/N = 2/N_eff (N_eff = 32 000 here, 2 B T for the 80 Hz band), an RMS
    1/sqrt(2 N_eff), the log of a ratio of two independent ones 1/sqrt(N_eff) = 0.56 %; 5 SE per
    axis. Without motors the stream is normalised by the fitted flight's mean power
    (1 - p) + p e^(2 gamma) (p = moving_share = 0.3): the hover variance times that is the
    spectrum's, to 5 SE of a variance (sqrt(2/N_eff))."""
    gamma, p = 0.7, 0.3
    env = Envelope(sigma=0.0, sigma_moving=0.0, gamma=gamma, moving_share=p, tau_s=0.05, norm=1.0)
    assert env.by_phase and not env.is_flat
    s = _stream(env, seed=3)
    n = int(200.0 * FS)
    x = s.broadband(np.arange(1, 2 * n + 1) * DT, np.r_[np.zeros(n), np.ones(n)])
    rms_h, rms_m = np.sqrt(np.mean(x[:n] ** 2, axis=0)), np.sqrt(np.mean(x[n:] ** 2, axis=0))
    n_eff = n / float(np.sum(_rho_x() ** 2))
    np.testing.assert_allclose(np.log(rms_m / rms_h), gamma, rtol=0, atol=5.0 / math.sqrt(n_eff))
    norm = (1.0 - p) + p * math.exp(2.0 * gamma)
    np.testing.assert_allclose(rms_h ** 2 * norm / _noise_variance(s), 1.0, rtol=0, atol=5.0 * math.sqrt(2.0 / n_eff))


def test_without_a_phase_the_stream_keeps_the_spectrum() -> None:
    """A by-phase envelope with no phase given (no platform truth) draws at the fitted flight's
    mean phase and its mean power: the stream's variance is the spectrum's (spread 0.2 / 0.4,
    tau 0.05 s: 400 s at 200 Hz; the variance of a log-normal-enveloped mean square is a few
    times the Gaussian's 2/N_eff, 6 SE of the Gaussian one bound it)."""
    env = Envelope(sigma=0.2, sigma_moving=0.4, gamma=0.7, moving_share=0.3, tau_s=0.05, norm=1.0)
    s = _stream(env, seed=5)
    n = int(400.0 * FS)
    x = s.broadband(np.arange(1, n + 1) * DT, None)
    n_eff = n / float(np.sum(_rho_x() ** 2))
    np.testing.assert_allclose(np.mean(x ** 2, axis=0) / _noise_variance(s), 1.0, rtol=0,
                               atol=6.0 * math.sqrt(2.0 / n_eff))


def test_the_moving_spread_gives_a_lognormal_kurtosis() -> None:
    """sigma_moving = 0.3, sigma = 0, tau 0.05 s: 600 s each phase at 200 Hz. Moving: x e^(sigma u),
    x Gaussian, u unit Gauss–Markov: kurtosis 3 E[g⁴]/E[g²]² = 3 e^(4 sigma²) = 4.30; hovering 3.
    The mean over the three independent axes, to 4 SE of the sample kurtosis
    (:func:`_kurtosis_rel_var`: 1.6 % per axis moving, 0.47 % hovering)."""
    sig, tau = 0.3, 0.05
    env = Envelope(sigma=0.0, sigma_moving=sig, gamma=0.0, moving_share=0.5, tau_s=tau)
    assert env.by_phase
    s = _stream(env, seed=9)
    n = int(600.0 * FS)
    x = s.broadband(np.arange(1, 2 * n + 1) * DT, np.r_[np.zeros(n), np.ones(n)])
    k_h = float(np.mean(kurtosis(x[:n], axis=0, fisher=False)))
    k_m = float(np.mean(kurtosis(x[n:], axis=0, fisher=False)))
    se_m = math.sqrt(_kurtosis_rel_var(sig ** 2, tau) / (3.0 * n))
    se_h = math.sqrt(_kurtosis_rel_var(0.0, tau) / (3.0 * n))
    assert k_m == pytest.approx(3.0 * math.exp(4.0 * sig ** 2), rel=4.0 * se_m)
    assert k_h == pytest.approx(3.0, rel=4.0 * se_h)


def test_an_old_envelope_ignores_the_phase() -> None:
    """An envelope without gamma/sigma_moving (an old model file) is not by phase, and its output
    is bitwise the same with no phase and with any phase (the old path: the same draws)."""
    t = np.arange(1, 20_001) * DT
    rng = np.random.default_rng(0)
    for env in (Envelope(sigma=0.3, tau_s=0.5, norm=1.2), Envelope()):
        assert not env.by_phase and np.array_equal(env.sigma_moving, env.sigma) and not np.any(env.gamma)
        ref = _stream(env, seed=5).broadband(t)
        for ph in (rng.random(len(t)), np.ones(len(t))):
            np.testing.assert_array_equal(_stream(env, seed=5).broadband(t, ph), ref)
    # an envelope by phase does follow it (the comparison above can fail)
    env = Envelope(sigma=0.3, sigma_moving=0.5, gamma=0.2, tau_s=0.5)
    assert not np.array_equal(_stream(env, seed=5).broadband(t, np.ones(len(t))), _stream(env, seed=5).broadband(t))


def test_model_files_keep_the_phase(tmp_path) -> None:
    """gamma, sigma_moving and moving_share round-trip through the dict and a TOML file; a dict
    without them (an old file) loads with gamma 0, sigma_moving = sigma, not by phase."""
    from agisim_replay.sensing_config import read_model_toml, write_model_toml

    env = Envelope(sigma=[0.1, 0.2, 0.3], tau_s=0.4, norm=[1.1, 1.2, 1.3], gamma=[0.5, 0.3, -0.2],
                   sigma_moving=[0.3, 0.2, 0.1], moving_share=0.37)
    f, p = _flat()
    model = VibrationModel(SensorVibration(f, p, envelope=env), None, "phase")
    write_model_toml(model, str(tmp_path / "m.toml"))
    for back in (model_from_dict(model.to_dict()), read_model_toml(str(tmp_path / "m.toml"))):
        assert back.accel is not None
        e = back.accel.envelope
        np.testing.assert_array_equal(e.gamma, [0.5, 0.3, -0.2])
        np.testing.assert_array_equal(e.sigma_moving, [0.3, 0.2, 0.1])
        assert e.moving_share == 0.37 and e.by_phase
        assert back.to_dict() == model.to_dict()
    old = model.to_dict()
    for k in ("gamma", "sigma_moving", "moving_share"):
        del old["accel"]["envelope"][k]
    loaded = model_from_dict(old).accel
    assert loaded is not None
    e = loaded.envelope
    np.testing.assert_array_equal(e.gamma, 0.0)
    np.testing.assert_array_equal(e.sigma_moving, [0.1, 0.2, 0.3])
    assert e.moving_share == 0.0 and not e.by_phase


def test_a_stream_by_phase_is_chunk_invariant() -> None:
    """Level, spread by phase and the motor-free regressors on: chunks of 37 and 1000 samples of
    the same phase give the same output bit for bit (two fresh streams, same seed), across three
    noise blocks."""
    env = Envelope(beta=[[2.0, 0.0]] * 3, z_sd=[0.05, 0.0], sigma=0.2, sigma_moving=0.4, gamma=0.5,
                   moving_share=0.4, tau_s=0.3)
    n = 20_000
    t = np.arange(1, n + 1) * DT
    speed = 2.0 * (np.sin(2 * np.pi * t / 17.0) > 0.3)
    m, _ = flight_phase(DT, speed, np.zeros(n), np.zeros(n), None)
    out = []
    for size in (37, 1000):
        s = _stream(env, seed=2)
        out.append(np.concatenate([s.broadband(t[a:a + size], m[a:a + size]) for a in range(0, n, size)]))
    np.testing.assert_array_equal(out[0], out[1])
    np.testing.assert_array_equal(out[0], _stream(env, seed=2).broadband(t, m))


# ----------------------------------------------------------------------------- sensing stage
def _platform(n: int) -> PoseTruth:
    """Hover 2 s, a 3 m/s dash 2-4 s, hover, a 1 rad/s yaw 6-8 s, hover to 10 s (at FS)."""
    t = np.arange(1, n + 1) * DT
    v = np.zeros((n, 3))
    v[(t > 2.0) & (t < 4.0), 0] = 3.0
    yaw_rate = np.where((t > 6.0) & (t < 8.0), 1.0, 0.0)
    yaw = np.cumsum(yaw_rate) * DT
    C = Rotation.from_euler("ZYX", np.column_stack([yaw, 0.05 + 0 * t, -0.02 + 0 * t])).as_matrix()
    z = np.zeros(n)
    return PoseTruth(z, z, z, v, C, np.zeros((n, 3)))


def _take(p: PoseTruth, s: slice) -> PoseTruth:
    return PoseTruth(p.lat_rad[s], p.lon_rad[s], p.h_m[s], p.v_n[s], p.C_b_n[s], p.rpy_rad[s])


def test_the_sensing_stage_feeds_the_phase_from_the_platform() -> None:
    """Fed the platform's truth in chunks, the stage's accelerometer vibration is the stream's
    broadband at the one-shot phase of that truth, bit for bit; restart() starts the phase afresh
    (no carry across a gap)."""
    n = int(10.0 * FS)
    plat = _platform(n)
    rate, _ = platform_rate_rps(plat.C_b_n, DT, None)
    m_ref, _ = flight_phase(DT, np.hypot(plat.v_n[:, 0], plat.v_n[:, 1]), -plat.v_n[:, 2], rate, None)
    assert m_ref[int(3.9 * FS)] > 0.99 and m_ref[int(7.9 * FS)] > 0.99 and m_ref[int(5.9 * FS)] < 0.01
    env = Envelope(sigma=0.1, sigma_moving=0.3, gamma=0.6, moving_share=0.3, tau_s=0.2)
    f, p = _flat()
    stage = SensingStage(VibrationModel(SensorVibration(f, p, envelope=env), None, "stage"), None, FS, seed=8)
    assert stage.by_phase
    t = np.arange(1, n + 1) * DT
    zero = np.zeros((n, 3))
    got = []
    for a in range(0, n, 333):
        s = slice(a, a + 333)
        out = stage.apply(t[s], ImuSignals(zero[s], zero[s], zero[s], zero[s]), None, _take(plat, s))
        np.testing.assert_array_equal(out.omega_ibI_bI, 0.0)  # no gyro model
        got.append(out.f_ibI_bI)
    ref = SensorVibration(f, p, envelope=env)
    direct = SensorVibrationStream("accel", ref, FS, lambda q: chain_response(q, None, FS, "integrate"), 1, 8, 0, None)
    np.testing.assert_array_equal(np.concatenate(got), direct.broadband(t, m_ref))
    # after a gap the phase restarts settled at the new segment's first sample: 50 ms into the
    # dash it is moving at once, where the carried phase is still ~1 - e^(-0.2) = 0.18
    stage.restart()
    seg = slice(int(2.05 * FS), n)
    r_seg, _ = platform_rate_rps(plat.C_b_n[seg], DT, None)
    v_seg = plat.v_n[seg]
    m_seg, _ = flight_phase(DT, np.hypot(v_seg[:, 0], v_seg[:, 1]), -v_seg[:, 2], r_seg, None)
    np.testing.assert_array_equal(stage.phase(_take(plat, seg), DT), m_seg)
    assert m_seg[0] == 1.0 and m_ref[seg.start] < 0.5


# ----------------------------------------------------------------------------- fit
FIT_FS = 100.0
FIT_T = 400.0


def _fit_flight(k: float, moving_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """100 Hz for 400 s: hovering, then moving for the last ``moving_s`` (the speed steps; the
    phase is flight_phase's, lagged); rec = sim + v, v white Gaussian whose level is
    exp(log(k) m), sim a slow independent motion (below the fit's 2 Hz band)."""
    rng = np.random.default_rng(21)
    n = int(FIT_T * FIT_FS)
    t = np.arange(1, n + 1) / FIT_FS
    speed = np.where(t > FIT_T - moving_s, 3.0, 0.2)
    m, _ = flight_phase(1.0 / FIT_FS, speed, np.zeros(n), np.zeros(n), None)
    v = 0.2 * rng.standard_normal((n, 3)) * np.exp(math.log(k) * m)[:, None]
    sim = np.column_stack([0.3 * np.sin(2 * np.pi * 0.2 * t), 0.2 * np.cos(2 * np.pi * 0.13 * t), -9.81 + 0 * t])
    return t, sim + v, sim, m


def _fit(t, rec, sim, phase):  # noqa: ANN001, ANN202
    return fit_sensor(t, rec, sim, np.ones(len(t), bool), FIT_FS, lambda f: np.ones_like(f), None, 2.0,
                      phase=phase).envelope


def test_the_fit_recovers_the_moving_level() -> None:
    """The moving half's vibration is k = 2 times the hover's: gamma = log 2 = 0.693. Each phase
    keeps ~194 s (5 s edges and 1 s windows cut) = 19 400 samples of white noise high-passed at
    2 Hz (N_eff >= 0.8 N = 15 500): the level's error 0.5 (d log var_m - d log var_h) has SE
    1/sqrt(N_eff) = 0.008; each phase's fitted spread adds at most sigma² = log(K/3)/4 with K
    within 4 SE (sqrt(24/N_eff) = 0.039) of 3: 0.013; the lagged transition puts <= 52
    sample-equivalents of the other level in a phase: 0.0014. Tolerance 4 SE + 0.013 + 0.002.
    Without a phase the envelope is one phase (gamma 0)."""
    t, rec, sim, m = _fit_flight(2.0, FIT_T / 2.0)
    env = _fit(t, rec, sim, m)
    n_eff = 0.8 * 19_400
    s2_max = math.log(1.0 + 4.0 * math.sqrt(24.0 / n_eff) / 3.0) / 4.0
    assert env.by_phase
    np.testing.assert_allclose(env.gamma, math.log(2.0), rtol=0, atol=4.0 / math.sqrt(n_eff) + s2_max + 0.002)
    assert np.all(env.sigma <= math.sqrt(s2_max)) and np.all(env.sigma_moving <= math.sqrt(s2_max))  # Gaussian
    # the mean of m over the kept samples: half, but for the lag (tau fs = 25 samples of 38 800)
    assert env.moving_share == pytest.approx(0.5, abs=1e-3)
    # norm (E[g²] over the kept samples) is the two-phase mix phase_power() but for the lagged
    # transition: sum of (1 - m) over it is tau fs = 25 samples, each off by <= 2.6 (1 - m) of ~2.5
    np.testing.assert_allclose(env.norm, env.phase_power(), rtol=2e-3)
    none = _fit(t, rec, sim, None)
    assert not none.by_phase and not np.any(none.gamma)
    np.testing.assert_array_equal(none.sigma_moving, none.sigma)


def test_the_fit_needs_enough_of_each_phase() -> None:
    """Moving only the last MIN_PHASE_S = 20 s, of which the 5 s edge and the 1 s window cut leave
    14 s, less than the 20 s each phase needs: the fit keeps one phase, although the level there is
    3 times the hover's; moving the last 30 s (24 s kept) it is by phase."""
    t, rec, sim, m = _fit_flight(3.0, MIN_PHASE_S)
    env = _fit(t, rec, sim, m)
    assert not env.by_phase and not np.any(env.gamma)
    t, rec, sim, m = _fit_flight(3.0, MIN_PHASE_S + EDGE_S + 5.0)
    assert _fit(t, rec, sim, m).by_phase
