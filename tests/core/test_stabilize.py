"""Closed-loop stabilised gimbal ``stabilize`` (issue 8).

* Step response against the analytic second-order figures (k_int = 0, ideal servos).
* Disturbance rejection on a turn with an analytic roll/pitch rocking, realistic servos: the
  residual pointing error is far below the platform's own attitude motion.
* Gyro bias: the residual drifts at the bias rate (the loop integrates the *simulated* gyro).
* Chunk invariance with the loop in the stream; servo limits; consistency of the emitted
  angles, rates and increments; bad options.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from agisim_replay.errors import UsageError
from agisim_replay.pipeline import simulate
from agisim_replay.plugins import make_gimbal_profile

from helpers.motions import Rocking

DT = 1.0 / 200.0
#: "realistic" servos: 30 Hz torque lag, 100 rad/s² torque limit, 3 rad/s, viscous and Coulomb
#: friction, tilt/roll travel limits
REAL = dict(bandwidth_hz=5.0, damping=0.7, servo_bw_hz=30.0, accel_max_rps2=100.0, rate_max_rps=3.0,
            viscous_per_s=1.0, coulomb_rps2=0.5, angle_min_deg=[-1e9, -120, -60], angle_max_deg=[1e9, 30, 60])


def settling_time(t: np.ndarray, y: np.ndarray, band: float = 0.02) -> float:
    out = np.flatnonzero(np.abs(y - 1.0) > band)
    return float(t[out[-1] + 1])


@pytest.mark.parametrize("zeta", [0.5, 0.7])
def test_step_response_matches_the_analytic_second_order_figures(zeta: float) -> None:
    bw, step = 1.0, 5.0
    opts = dict(bandwidth_hz=bw, damping=zeta, k_int=0.0, step_deg=[0, step, 0], step_at_s=1.0)
    c = simulate("synthetic:static?duration=5", gimbal="stabilize", gimbal_options=opts, imu="none")
    t, tilt = c.t_s, c.gimbal_rad[:, 1]
    on = t >= 1.0 - 1e-9
    tt, y = t[on] - 1.0, (tilt[on] - tilt[0]) / math.radians(step)
    wn = 2 * math.pi * bw
    wd = wn * math.sqrt(1 - zeta**2)
    ya = 1 - np.exp(-zeta * wn * tt) * (np.cos(wd * tt) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * tt))
    yda = wn / math.sqrt(1 - zeta**2) * np.exp(-zeta * wn * tt) * np.sin(wd * tt)
    # the sampled loop adds ~one sample of delay (gyro averaged over the interval, acceleration
    # held over the next): the response differs from the continuous one by ~ dt·ẏ, allow 2 dt·max ẏ
    assert np.abs(y - ya).max() < 2 * DT * yda.max()
    overshoot = y.max() - 1.0
    os_a = math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))
    # dOS/dζ = -OS π/(1-ζ²)^1.5 and the delay lowers ζ by ~ω_n dt/2: |ΔOS| ~ 0.01 at ζ = 0.5
    assert overshoot == pytest.approx(os_a, abs=0.01)
    # peak time: the delay (~dt) and the 5 ms grid; a flat peak (ζ = 0.7) moves by ~2 dt
    assert tt[np.argmax(y)] == pytest.approx(math.pi / wd, abs=3 * DT)
    assert settling_time(tt, y) == pytest.approx(settling_time(tt, ya), abs=0.1)
    # the loop's other axes stay quiet and the sensor really turned: Σ dtheta_y = Δtilt (static
    # level platform, single-axis motion: no coning beyond the earth rate's, ~1e-11 rad)
    assert np.abs(c.gimbal_rad[:, [0, 2]]).max() < 1e-6
    assert c.true.dtheta_ibI_bI[:, 1].sum() == pytest.approx(tilt[-1] - tilt[0], abs=1e-9)


def test_residual_pointing_error_far_below_the_platform_motion() -> None:
    c = simulate(Rocking(20.0), gimbal="stabilize", gimbal_options=REAL, imu="none")
    settled = c.t_s > 2.0
    res = float(np.sqrt(np.mean(c.extra["pointing_error_rad"][settled] ** 2)))
    plat = float(np.sqrt(np.mean(np.sum((c.platform.rpy_rad[:, :2] - c.platform.rpy_rad[:, :2].mean(0)) ** 2, 1))))
    print(f"\nresidual pointing error RMS {res:.3e} rad, platform roll/pitch motion RMS {plat:.3e} rad")
    # 5 Hz loop against 0.3-0.5 Hz rocking: the disturbance reaches the sensor attenuated by
    # ~(f_d/f_n)^2..3 (1e-2..1e-3) plus friction effects; require at least a factor 50
    assert res < plat / 50
    # and the servos stay within their limits
    rate = c.extra["gimbal_rate_rps"]
    assert np.abs(rate).max() <= 3.0 + 1e-12
    assert c.gimbal_rad[:, 1].min() >= math.radians(-120) - 1e-9 and c.gimbal_rad[:, 1].max() <= math.radians(30) + 1e-9
    # with the paper's Table 2 IMU (biases ~2e-4 rad/s) the residual grows with the bias drift
    d = simulate(Rocking(20.0), gimbal="stabilize", gimbal_options=REAL, imu="paper-table2")
    res_imu = float(np.sqrt(np.mean(d.extra["pointing_error_rad"][settled] ** 2)))
    print(f"with paper-table2 errors: residual RMS {res_imu:.3e} rad")
    assert res < res_imu < plat / 10


def test_gyro_bias_makes_the_residual_drift_at_the_bias_rate() -> None:
    b_g = np.array([1e-3, -2e-3, 1.5e-3])  # rad/s, a consumer-MEMS turn-on bias
    err = {}
    for name, opts in (("bias", {"b_g": b_g.tolist()}), ("clean", {})):
        c = simulate(Rocking(20.0), gimbal="stabilize", gimbal_options=REAL, imu="none", imu_options=opts)
        err[name] = c.extra["attitude_error_rad"]  # Log(C_true^T C_cmd) in b_I
    late = c.t_s > 2.0

    def slopes(e: np.ndarray) -> np.ndarray:
        return np.array([np.polyfit(c.t_s[late], e[late, j], 1)[0] for j in range(3)])

    # the loop holds its gyro-integrated estimate, which leaves the truth at the measured-minus-
    # true rate: the residual drifts at +b_g. Without the bias there is no drift beyond the slow
    # change of the loop's tracking error through the turn (~5e-6 rad/s, 0.5 % of the bias); the
    # difference of the two runs cancels the common tracking error, leaving the bias (the fit's
    # residual scatter ~5e-5 rad over 18 s bounds the slope error to ~1e-5 rad/s = 1 %)
    assert np.abs(slopes(err["clean"])).max() < 0.01 * np.abs(b_g).min()
    assert np.allclose(slopes(err["bias"] - err["clean"]), b_g, rtol=0.01)
    assert np.allclose(slopes(err["bias"]), b_g, rtol=0.02)


def test_chunk_invariance_with_the_loop_in_the_stream() -> None:
    # consumer-mems: Gauss-Markov, random walk, quantisation, saturation all carried per sample
    a, b = (simulate(Rocking(6.0), gimbal="stabilize", gimbal_options=REAL, imu="consumer-mems", seed=5, chunk_s=cs)
            for cs in (1.0, 7.3))
    assert np.array_equal(a.t_s, b.t_s)
    for name in ("f_ibI_bI", "omega_ibI_bI", "dv_ibI_bI", "dtheta_ibI_bI"):
        assert np.array_equal(getattr(a.meas, name), getattr(b.meas, name)), name
        assert np.array_equal(getattr(a.true, name), getattr(b.true, name)), name
    assert np.array_equal(a.gimbal_rad, b.gimbal_rad)
    assert np.array_equal(a.imu.C_b_n, b.imu.C_b_n)
    for k in a.extra:
        assert np.array_equal(a.extra[k], b.extra[k]), k


def test_the_loop_reads_the_emitted_gyro() -> None:
    # a gyro scale-factor error changes what the loop sees, hence the motion (truth) itself
    base = simulate(Rocking(4.0), gimbal="stabilize", gimbal_options=REAL, imu="none")
    scaled = simulate(Rocking(4.0), gimbal="stabilize", gimbal_options=REAL, imu="none",
                      imu_options={"M_g": (0.05 * np.eye(3)).tolist()})
    assert not np.array_equal(base.gimbal_rad, scaled.gimbal_rad)
    assert np.abs(base.meas.omega_ibI_bI - base.true.omega_ibI_bI).max() == 0.0


def test_angles_rates_and_increments_are_consistent() -> None:
    c = simulate(Rocking(4.0), gimbal="stabilize", gimbal_options=REAL, imu="none")
    th, rate = c.gimbal_rad, c.extra["gimbal_rate_rps"]
    # constant acceleration per interval: θ_k - θ_{k-1} = (θ̇_{k-1} + θ̇_k)/2 dt exactly (rounding)
    assert np.abs(np.diff(th, axis=0) - 0.5 * (rate[1:] + rate[:-1]) * DT).max() < 1e-14
    # exact mode on the same angles with an open-loop profile would need them as a function;
    # instead: increments equal the average rate times dt
    assert np.allclose(c.true.dtheta_ibI_bI, c.true.omega_ibI_bI * DT, rtol=0, atol=1e-18)


def test_integrator_removes_the_friction_error_in_a_steady_turn() -> None:
    # a flat 3°/s turn: the sensor holds its NED attitude, so the pan joint turns at -3°/s against
    # viscous friction; a P-only rate loop needs an attitude error to push, the PI loop does not
    opts = dict(bandwidth_hz=5.0, damping=0.7, viscous_per_s=2.0)
    err = {}
    for name, extra in (("pi", {}), ("p", {"k_int": 0.0})):
        c = simulate("synthetic:turn?duration=12&bank=0", gimbal="stabilize", gimbal_options={**opts, **extra},
                     imu="none")
        err[name] = float(np.abs(c.extra["attitude_error_rad"][c.t_s > 10.0, 2]).max())
    wn = 2 * math.pi * 5.0
    expected_p = 2.0 * math.radians(3.0) / wn**2  # a = c_v |θ̇| needs φ = a / (k_rate k_att) = a / ω_n²
    assert err["p"] == pytest.approx(expected_p, rel=0.02)
    assert err["pi"] < 0.01 * err["p"]


def test_target_mode_commands_the_point_profile_angles() -> None:
    tgt = "32.0,52.04,0"
    c = simulate("synthetic:turn?duration=10", gimbal=f"stabilize:{tgt}", gimbal_options={"bandwidth_hz": 5.0},
                 imu="none")
    p = simulate("synthetic:turn?duration=10", gimbal=f"point:{tgt}", imu="none")
    assert np.allclose(c.extra["gimbal_cmd_rad"], p.gimbal_rad, atol=1e-12)
    # the loop lags the moving line of sight only slightly (3°/s turn, 5 Hz loop)
    assert c.extra["pointing_error_rad"].max() < 1e-4


@pytest.mark.parametrize("options", [
    {"bandwidth_hz": -1}, {"damping": 0}, {"k_rate": [1, 2]}, {"rate_max_rps": 0}, {"angle_min_deg": [0, 10, 0],
                                                                                 "angle_max_deg": [0, 5, 0]},
    {"viscous_per_s": -1}, {"roll": "horizon"}, {"bogus": 1}, {"attitude_deg": [0, "x", 0]},
])
def test_bad_options_are_usage_errors(options: dict) -> None:
    with pytest.raises(UsageError):
        make_gimbal_profile("stabilize", options)


def test_paper_kinematics_is_refused() -> None:
    with pytest.raises(UsageError, match="exact"):
        simulate("synthetic:static?duration=1", gimbal="stabilize", kinematics="paper")


def test_c310_paper_flight_residual() -> None:
    pytest.importorskip("jsbsim")
    # one minute of the paper's C310 flight (banked turns, ~20° roll RMS), NED hold, realistic servos
    c = simulate("jsbsim:c310-paper", gimbal="stabilize", gimbal_options=REAL, imu="none", start_s=60.0,
                 duration_s=60.0)
    late = c.t_s > c.t_s[0] + 2.0
    res = float(np.sqrt(np.mean(c.extra["pointing_error_rad"][late] ** 2)))
    rpy = c.platform.rpy_rad[late, :2]
    plat = float(np.sqrt(np.mean(np.sum((rpy - rpy.mean(0)) ** 2, 1))))
    print(f"\nC310: residual pointing error RMS {res:.3e} rad, platform roll/pitch motion RMS {plat:.3e} rad")
    assert res < plat / 100
