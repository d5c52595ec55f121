"""Closure: strapdown integration of error-free exact-mode output reproduces the IMU truth.

10 min of ``synthetic:turn`` (60 m/s, 3°/s turn, 1 m/s climb) with the ``sine`` gimbal
(paper Table 3) at 200 Hz = 120 000 intervals, ``imu="none"``. The integrator
(tests/reference/strapdown.py) starts from the IMU truth at the first sample and runs
open loop to the end. Bounds (issue 2): position < 1 m, attitude < 1e-5 rad.

Exact-mode increments are dtheta = ∫omega dt and dv = ∫f dt in instantaneous IMU axes,
*without* coning or sculling compensation, so the integrator must add it. Ours rebuilds
omega(t) and f(t) inside each interval from the neighbouring increments (the continuous
form of the two-sample corrections) and integrates attitude, velocity and position with
RK4 in an ECI frame. A conventional Groves ``Nav_equations_ECEF`` mechanisation with
the two-sample (previous-interval) coning and sculling terms is checked as well.
Measured (max over the run): ECI/RK4 position 3.4e-5 m, velocity 1.1e-7 m/s, attitude
8.4e-11 rad; ECEF two-sample 1.2e-2 m, 3.9e-5 m/s, 7.6e-9 rad. The same increments
integrated as if they were rotation vectors (no coning/sculling terms) drift to 4.0 m,
1.2e-2 m/s and 1.2e-5 rad — outside both bounds, which shows both that the compensation
is needed and that the test is sensitive to the definition of the increments.

200 Hz (the default rate) rather than 100 Hz: one plain-Python RK4 step costs ~50 µs, so
120 000 steps take ~6 s, and the per-step O(h^5) error is 32x smaller.
"""

from __future__ import annotations

import numpy as np
import pytest

from reference import ref_earth as E
from reference import strapdown as S

RATE_HZ = 200.0
DURATION_S = 600.0


@pytest.fixture(scope="module")
def turn_run():
    pipeline = pytest.importorskip("agisim_replay.pipeline")
    return pipeline.simulate(f"synthetic:turn?duration={DURATION_S:g}", imu_rate_hz=RATE_HZ,
                             kinematics="exact", imu="none", gimbal="sine")


def _truth_ecef(pose, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    C_n_e = E.C_n_e(pose.lat_rad[k], pose.lon_rad[k])
    return (E.geodetic_to_ecef(pose.lat_rad[k], pose.lon_rad[k], pose.h_m[k]),
            C_n_e @ pose.v_n[k], C_n_e @ pose.C_b_n[k])


INTEGRATORS = {"eci-rk4": S.integrate_eci_rk4, "ecef-two-sample": S.integrate_ecef_two_sample}


def _closure_errors(run, compensate: bool, n_check: int = 121, integrator: str = "eci-rk4"
                    ) -> tuple[float, float, float]:
    """Max (position m, velocity m/s, attitude rad) error at n_check instants over the run."""
    r0, v0, C0 = _truth_ecef(run.imu, 0)
    dt = float(run.dt_s[0])
    assert np.all(run.dt_s == dt)
    r, v, C = INTEGRATORS[integrator](dt, run.true.dtheta_ibI_bI[1:], run.true.dv_ibI_bI[1:],
                                      r0, v0, C0, compensate=compensate)
    pos = vel = att = 0.0
    for j in np.linspace(0, len(r) - 1, n_check).astype(int):
        rt, vt, Ct = _truth_ecef(run.imu, j + 1)
        pos = max(pos, float(np.linalg.norm(r[j] - rt)))
        vel = max(vel, float(np.linalg.norm(v[j] - vt)))
        att = max(att, float(np.linalg.norm(E.so3_log(Ct.T @ C[j]))))
    return pos, vel, att


@pytest.mark.parametrize("integrator", list(INTEGRATORS))
def test_closure_turn_sine_10min(turn_run, integrator: str) -> None:
    n = len(turn_run)
    assert n == int(RATE_HZ * DURATION_S)
    # the run really moves: ~36 km flown, gimbal rates up to ~0.8 rad/s
    assert np.ptp(turn_run.imu.lat_rad) > 1e-4 and np.max(np.abs(turn_run.true.omega_ibI_bI)) > 0.5
    pos, vel, att = _closure_errors(turn_run, compensate=True, integrator=integrator)
    print(f"\n{integrator} closure over {DURATION_S:g} s at {RATE_HZ:g} Hz: position {pos:.3e} m, "
          f"velocity {vel:.3e} m/s, attitude {att:.3e} rad")
    assert pos < 1.0, pos
    assert att < 1e-5, att


def test_closure_needs_coning_sculling(turn_run) -> None:
    """Without coning/sculling terms the same signals miss the bounds (sensitivity check)."""
    pos, vel, att = _closure_errors(turn_run, compensate=False, n_check=13)
    print(f"\nuncompensated: position {pos:.3e} m, velocity {vel:.3e} m/s, attitude {att:.3e} rad")
    # coning of ~h²/12·|ω×ω̇| per step accumulates to ~1e-5 rad: well above the 1e-9 rad
    # the compensated integration reaches; require at least 1e-6 to stay robust
    assert att > 1e-6, att


def test_paper_mode_closes_without_compensation() -> None:
    """Paper mode's dtheta is the rotation vector between successive attitudes (eqs 9-10,
    6-8) and its f comes from velocity differences (eq 11), so its increments already are
    what a first-order strapdown step wants: integrated *without* coning/sculling terms
    they close (measured 1.2e-2 m, 3.2e-5 m/s, 1.3e-11 rad); with the terms added they
    would be compensated twice."""
    pipeline = pytest.importorskip("agisim_replay.pipeline")
    run = pipeline.simulate(f"synthetic:turn?duration={DURATION_S:g}", imu_rate_hz=RATE_HZ,
                            kinematics="paper", imu="none", gimbal="sine")
    pos, vel, att = _closure_errors(run, compensate=False)
    print(f"\npaper mode, uncompensated integration: position {pos:.3e} m, "
          f"velocity {vel:.3e} m/s, attitude {att:.3e} rad")
    assert pos < 1.0, pos
    assert att < 1e-5, att
