"""A multirotor's replay: above the logged velocity's coherent band the acceleration follows the
thrust axis (core.resample, ``thrust_axis``).

The synthetic vehicle is an ideal multirotor: its only force besides gravity is the thrust along
-z_b, of the magnitude that holds its height (T cos(tilt) = g), so its true body-axis specific
force has no x or y component at all. Its attitude wobbles at 0.3 Hz (5°) and 3.1 Hz (1°); its
"logged" velocity is an estimator's: the true velocity low-passed at 1 Hz (2 poles) plus 1 cm/s
of white noise, sampled at 10 Hz with the attitude, as a 10 Hz autopilot log has them.
"""

from __future__ import annotations

import numpy as np

from agisim_replay.core import earth
from agisim_replay.core.kinematics import exact_rates
from agisim_replay.core.resample import (
    MIN_THRUST_CROSSOVER_HZ,
    fit_trajectory,
    thrust_crossover_hz,
)
from agisim_replay.core.rotation import euler_to_dcm

G = 9.80665
LAT0 = np.radians(47.0)
FS_LOG = 10.0
DURATION_S = 120.0


def _tilt(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(roll, pitch) rad: a slow and a fast wobble on each axis."""
    roll = np.radians(5.0) * np.sin(2 * np.pi * 0.23 * t) + np.radians(1.0) * np.sin(2 * np.pi * 2.9 * t + 1.0)
    pitch = np.radians(5.0) * np.sin(2 * np.pi * 0.31 * t + 0.5) + np.radians(1.0) * np.sin(2 * np.pi * 3.1 * t)
    return roll, pitch


def _body_rates(tf: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(omega_b, alpha_b) (N, 3) of C_b_n on the 1 kHz clock tf: the skew part of C^T dC/dt
    (central differences, O(dt²) ~ 1e-6 relative at these rates)."""
    W = np.einsum("kji,kjl->kil", C, np.gradient(C, tf, axis=0))
    w = np.column_stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]])
    return w, np.gradient(w, tf, axis=0)


def _multirotor_log(noise_mps: float = 0.01, lp_hz: float | None = 1.0, seed: int = 3,
                    nav_point_b_m: np.ndarray | None = None):
    """10 Hz rows (t, lat, lon, h, v_n, C_b_n) of the ideal multirotor and its true NED velocity
    on a fine clock (t_fine, v_fine); with ``nav_point_b_m`` the rows' position and velocity are
    those of that point (body axes, from the CG), as an estimator at an offset IMU logs them."""
    from scipy.signal import butter, sosfiltfilt

    tf = np.arange(0.0, DURATION_S, 1e-3)
    roll, pitch = _tilt(tf)
    C = euler_to_dcm(np.column_stack([roll, pitch, np.zeros_like(tf)]))
    z_b = C[:, :, 2]
    thrust = G / z_b[:, 2]  # holds the height: the vertical acceleration is zero
    a_h = -thrust[:, None] * z_b[:, :2]
    v_h = np.concatenate([np.zeros((1, 2)), np.cumsum(0.5 * (a_h[1:] + a_h[:-1]) * 1e-3, axis=0)])
    v_h -= v_h.mean(axis=0)
    p_h = np.concatenate([np.zeros((1, 2)), np.cumsum(0.5 * (v_h[1:] + v_h[:-1]) * 1e-3, axis=0)])
    if nav_point_b_m is not None:  # the point's velocity and position: + C (ω × r), + C r
        w, _ = _body_rates(tf, C)
        v_h = v_h + np.einsum("kij,kj->ki", C, np.cross(w, nav_point_b_m))[:, :2]
        p_h = p_h + np.einsum("kij,j->ki", C, nav_point_b_m)[:, :2]
    step = int(round(1.0 / (1e-3 * FS_LOG)))  # 1 kHz truth -> 10 Hz rows
    t = tf[::step]
    v_log = v_h[::step].copy()
    if lp_hz is not None:
        v_log = sosfiltfilt(butter(2, lp_hz, fs=FS_LOG, output="sos"), v_log, axis=0)
    v_log += noise_mps * np.random.default_rng(seed).standard_normal(v_log.shape)
    R_N, R_E = earth.radii(np.full(len(t), LAT0))
    lat = LAT0 + p_h[::step, 0] / R_N
    lon = p_h[::step, 1] / (R_E * np.cos(LAT0))
    v_n = np.column_stack([v_log, np.zeros(len(t))])
    return t, lat, lon, np.full(len(t), 300.0), v_n, C[::step], tf, v_h


def _band(x: np.ndarray, fs: float, lo: float) -> np.ndarray:
    from scipy.signal import butter, sosfiltfilt

    return sosfiltfilt(butter(4, lo, btype="high", fs=fs, output="sos"), x, axis=0)


def test_the_thrust_axis_removes_the_tilt_the_velocity_does_not_cancel() -> None:
    t, lat, lon, h, v_n, C, _, _ = _multirotor_log()
    tq = np.arange(10.0, DURATION_S - 10.0, 0.005)  # 200 Hz, away from the fit's ends
    f_off, _ = exact_rates(fit_trajectory(t, lat, lon, h, v_n, C, smoothing_hz=4.0).state(tq))
    traj = fit_trajectory(t, lat, lon, h, v_n, C, smoothing_hz=4.0, thrust_axis=True)
    f_on, _ = exact_rates(traj.state(tq))
    # the logged velocity loses the 3 Hz wobble (1 Hz low-pass: gain 0.012) and its 1 cm/s noise
    # differentiates into ~0.1 m/s² at 3 Hz: it stops following the tilt between the two wobbles
    assert traj.thrust_axis_hz is not None and 0.6 < traj.thrust_axis_hz < 2.5, traj.thrust_axis_hz
    off = np.sqrt(np.mean(_band(f_off[:, :2], 200.0, 2.0) ** 2, axis=0))
    on = np.sqrt(np.mean(_band(f_on[:, :2], 200.0, 2.0) ** 2, axis=0))
    # without: the 3 Hz tilt g·1°/√2 = 0.12 m/s² stands uncancelled in the body axes (plus the
    # velocity's noise). With: what is left (measured 0.8 %) is the thrust magnitude's approximation
    # (the low band's specific force along z_b: second order in the 1° wobble, ~1.5e-4 g, which the
    # kept vertical velocity does not share: the body x, y see it times the tilt) and the 40 Hz
    # spline of the thrust axis between the 10 Hz attitude samples (~0.2 % of the tilt acceleration)
    assert np.all(off > 0.10), off
    assert np.all(on < 0.01 * off), (on, off)
    # the low band (the 5° wobble, 0.2-0.3 Hz) stays the logged velocity's: there the two fits'
    # velocities differ by what the crossover's 2-pole high-pass passes of W - v_log at 0.3 Hz,
    # (0.3/crossover)⁴ < 1 % of the 0.3 m/s wobble's velocity's small mismatch: under 1 mm/s
    s_on, s_off = traj.state(tq), fit_trajectory(t, lat, lon, h, v_n, C, smoothing_hz=4.0).state(tq)
    low_on, low_off = s_on.v_e - _band(s_on.v_e, 200.0, 0.5), s_off.v_e - _band(s_off.v_e, 200.0, 0.5)
    assert np.sqrt(np.mean(low_off ** 2)) > 0.2
    assert np.sqrt(np.mean((low_on - low_off) ** 2)) < 1e-3
    # along z_b the thrust: -g/cos(tilt), on average g·(1 + 4e-3) with these wobbles; the
    # low-passed velocity gets it to 3e-3 m/s² (measured), the thrust axis to 1e-3 of it
    roll, pitch = _tilt(tq)
    g = np.linalg.norm(earth.gravity_ecef(earth.geodetic_to_ecef(LAT0, 0.0, 300.0)))
    f_z_true = -g / (np.cos(roll) * np.cos(pitch))
    assert abs(np.mean(f_on[:, 2] - f_z_true)) < 1e-3


def test_the_thrust_axis_fit_is_one_consistent_trajectory() -> None:
    t, lat, lon, h, v_n, C, tf, v_true = _multirotor_log()
    traj = fit_trajectory(t, lat, lon, h, v_n, C, smoothing_hz=4.0, thrust_axis=True)
    tt = np.linspace(t[0] + 5, t[-1] - 5, 700)
    eps = 1e-3
    s, sp, sm = traj.state(tt), traj.state(tt + eps), traj.state(tt - eps)
    # the same cubic-spline identities as any smoothed fit (central differences: O(eps²) and the
    # ECEF position's float64 rounding, 1e-9 m / 2 ms)
    np.testing.assert_allclose((sp.r_e - sm.r_e) / (2 * eps), s.v_e, atol=1e-5)
    np.testing.assert_allclose((sp.v_e - sm.v_e) / (2 * eps), s.a_e, atol=1e-4)
    # and the velocity is the true one again above the crossover: the 3 Hz wobble's velocity
    # (g·1°/(2π·3) = 9 mm/s), which the logged one had lost, is back to within 1 mm/s
    v_n_fit = np.einsum("kji,kj->ki", earth.C_n_e(*earth.ecef_to_geodetic(s.r_e)[:2]), s.v_e)
    vt = np.column_stack([np.interp(tt, tf, v_true[:, j]) for j in range(2)])
    hp_fit, hp_true = _hp_on(tt, v_n_fit[:, :2]), _hp_on(tt, vt)
    assert np.sqrt(np.mean(hp_true ** 2)) > 0.005
    assert np.sqrt(np.mean((hp_fit - hp_true) ** 2)) < 0.001


def _hp_on(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    return _band(x, (len(t) - 1) / (t[-1] - t[0]), 2.0)


def test_a_coherent_velocity_keeps_the_crossover_at_the_low_pass() -> None:
    # an exact velocity follows the thrust axis at every frequency: nothing is replaced below the
    # velocity's own low-pass (the crossover is that corner)
    t, lat, lon, h, v_n, C, _, _ = _multirotor_log(noise_mps=0.0, lp_hz=None)
    traj = fit_trajectory(t, lat, lon, h, v_n, C, smoothing_hz=4.0, thrust_axis=True)
    assert traj.thrust_axis_hz == 4.0


def test_at_rest_the_thrust_axis_changes_nothing() -> None:
    # level and still: |f| is the local gravity, with or without the thrust axis
    n = 1200
    t = np.arange(n) / FS_LOG
    lat, lon, h = np.full(n, LAT0), np.zeros(n), np.full(n, 300.0)
    C = euler_to_dcm(np.column_stack([np.full(n, 0.02), np.full(n, -0.01), np.full(n, 1.0)]))
    v = np.zeros((n, 3))
    tq = np.linspace(5, t[-1] - 5, 2000)
    f_off, _ = exact_rates(fit_trajectory(t, lat, lon, h, v, C, smoothing_hz=4.0).state(tq))
    f_on, _ = exact_rates(fit_trajectory(t, lat, lon, h, v, C, smoothing_hz=4.0, thrust_axis=True).state(tq))
    np.testing.assert_allclose(f_on, f_off, atol=1e-9)
    g = np.linalg.norm(earth.gravity_ecef(earth.geodetic_to_ecef(LAT0, 0.0, 300.0)))
    np.testing.assert_allclose(np.linalg.norm(f_on, axis=1), g, rtol=1e-6)


def test_too_short_or_incoherent_stretches() -> None:
    rng = np.random.default_rng(0)
    t = np.arange(0, 20, 1 / 40.0)  # 20 s: fewer than 8 segments of 4 s
    a = rng.standard_normal((len(t), 3))
    up = np.array([0.0, 0.0, 1.0])
    assert thrust_crossover_hz(t, a, a, up, 4.0) == 4.0
    t = np.arange(0, 200, 1 / 40.0)
    a, b = rng.standard_normal((len(t), 3)), rng.standard_normal((len(t), 3))
    # independent: incoherent from the lowest frequency on
    assert thrust_crossover_hz(t, a, b, up, 4.0) == MIN_THRUST_CROSSOVER_HZ
    # a logged velocity that holds still (a local-only log without horizontal velocity): the same
    assert thrust_crossover_hz(t, np.zeros_like(b), b, up, 4.0) == MIN_THRUST_CROSSOVER_HZ
    # identical: coherent up to the cap
    assert thrust_crossover_hz(t, a, a, up, 4.0) == 4.0


def test_the_nav_point_s_motion_about_the_cg_joins_the_thrust_axis() -> None:
    """An estimator at an IMU 5 cm above the CG (r = [0, 0, -0.05] m, FRD) logs that point's
    velocity. Its true specific force is the thrust's plus its motion about the CG,
    α × r + ω × (ω × r): for the 1° wobbles at ~3 Hz, (2π·3)²·1°·5 cm ≈ 0.3 m/s² along x and y.
    With ``nav_point_b_m`` the fit carries that of its own attitude (the rotation spline's α and ω,
    what the kinematics downstream uses for every lever arm) to within 8 % (measured 5.0 / 4.6 %:
    the spline's α is piecewise linear with a kink at every 10 Hz sample, which W's 40 Hz cubic
    spline rounds off); against the
    exact α it is as good as a 10 Hz attitude allows: a cubic spline's second derivative of a
    3 Hz sinusoid sampled at 10 Hz is off by about (ωh)²/12 = 30 %. Without it, it is missing whole."""
    r = np.array([0.0, 0.0, -0.05])
    t, lat, lon, h, v_n, C, tf, _ = _multirotor_log(nav_point_b_m=r)
    tq = np.arange(10.0, DURATION_S - 10.0, 0.005)
    Cf = euler_to_dcm(np.column_stack([*_tilt(tf), np.zeros_like(tf)]))
    w, al = _body_rates(tf, Cf)
    lever = np.cross(al, r) + np.cross(w, np.cross(w, r))
    exact = _band(np.column_stack([np.interp(tq, tf, lever[:, j]) for j in range(2)]), 200.0, 2.0)
    traj = fit_trajectory(t, lat, lon, h, v_n, C, smoothing_hz=4.0, thrust_axis=True, nav_point_b_m=r)
    s = traj.state(tq)
    own = _band((np.cross(s.alpha_eb_b, r) + np.cross(s.omega_eb_b, np.cross(s.omega_eb_b, r)))[:, :2], 200.0, 2.0)
    f_with, _ = exact_rates(s)
    f_without, _ = exact_rates(fit_trajectory(t, lat, lon, h, v_n, C, smoothing_hz=4.0, thrust_axis=True).state(tq))
    hp_with, hp_without = _band(f_with[:, :2], 200.0, 2.0), _band(f_without[:, :2], 200.0, 2.0)
    size = np.sqrt(np.mean(exact ** 2, axis=0))
    assert np.all(size > 0.15), size
    assert np.all(np.sqrt(np.mean((hp_with - own) ** 2, axis=0)) < 0.08 * size)
    assert np.all(np.sqrt(np.mean((hp_with - exact) ** 2, axis=0)) < 0.35 * size)
    assert np.all(np.sqrt(np.mean((hp_without - exact) ** 2, axis=0)) > 0.9 * size)
