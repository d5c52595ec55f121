"""The vectorised core matches the independent per-sample reference (tests/reference).

Both take the same platform input (``Trajectory.state()`` of the ``synthetic:`` source)
and the same gimbal angles (the reference computes its own sinusoids / fixed angles from
the options), then everything else — gimbal chain, earth model, geodetic conversions,
kinematics, quadrature — is computed separately. Runs are short (3 s at 100 Hz or 1.5 s
at 200 Hz) because the reference loops over samples in Python.

Tolerances are float64 round-off budgets, not fits (eps = 2.2e-16):
* exact mode: f to 1e-12 m/s² (|f| ≲ 12 m/s², a few hundred operations → ~1e-13),
  omega to 1e-14 rad/s, dv/dth scaled by dt.
* paper mode: f is a velocity difference over dt, so its round-off is ~eps·|v|/dt
  (60 m/s at dt = 0.01 s → 1.3e-12 m/s²); omega is a DCM difference over 2 dt → eps/dt.
* truth: lat/lon to 1e-14 rad (6e-8 m), h to 1e-8 m (ECEF coordinates carry 9e-10 m
  ulps and the two geodetic inversions differ in algorithm), v_n 1e-12 m/s, DCMs 1e-13.
"""

from __future__ import annotations

import numpy as np
import pytest

from reference import ref_earth as E
from reference import ref_gimbal_kinematics as R

pipeline = pytest.importorskip("agisim_replay.pipeline")
synthetic = pytest.importorskip("agisim_replay.adapters.sources.synthetic")

EPS = np.finfo(float).eps

GEOM_ODD = {  # every geometry field non-default
    "l_bcgP_bc": [0.05, -0.02, 0.03],
    "l_gPgT_gP": [0.01, 0.02, 0.12],
    "l_gTgR_gT": [0.08, -0.03, 0.01],
    "l_gRbI_gR": [0.02, 0.04, -0.03],
}


GEOM_ODD["C_bI_gR"] = (E.Rz(0.3) @ E.Ry(-0.2) @ E.Rx(0.1)).tolist()  # IMU mounting

SINE_ODD = {"pan_amp_rad": 0.4, "tilt_amp_rad": 0.25, "roll_amp_rad": 0.3,
            "pan_period_s": 3.0, "tilt_period_s": 5.0, "roll_period_s": 2.5,
            "pan_offset_rad": 0.2, "tilt_offset_rad": -0.3, "roll_offset_rad": 0.1}


FAST_SINE = {"pan_amp_rad": 1.2, "tilt_amp_rad": 0.9, "roll_amp_rad": 0.8,
             "pan_period_s": 0.6, "tilt_period_s": 0.7, "roll_period_s": 0.9}


def _fixed(pan_deg: float, tilt_deg: float, roll_deg: float):
    th = np.radians([pan_deg, tilt_deg, roll_deg])

    def angles(t_rel: float):
        return th.copy(), np.zeros(3), np.zeros(3)

    return angles


CASES = {
    # id: (source spec, rate, gimbal, gimbal_options, geometry, reference angles[, run kwargs])
    "turn-sine": ("synthetic:turn?duration=3", 100.0, "sine", {}, {}, R.SineAngles()),
    "straight-off": ("synthetic:straight?duration=3&lat=-33&heading=70", 100.0, "off", {}, {},
                     R.zero_angles),
    "static-fixed-geom": ("synthetic:static?duration=3&lat=60&lon=-120&h=30&roll=10&pitch=-5",
                          100.0, "fixed:20,-35,15", {}, GEOM_ODD, _fixed(20, -35, 15)),
    "turn-sine-options-geom-200Hz": (
        "synthetic:turn?duration=1.5&speed=80&turn_rate=-6&climb=-2&heading=200", 200.0, "sine",
        SINE_ODD, GEOM_ODD,
        R.SineAngles(amp=(0.4, 0.25, 0.3), period=(3.0, 5.0, 2.5), offset=(0.2, -0.3, 0.1))),
    # a fast gimbal (up to 12.6 rad/s): many intervals rotate beyond the paper-mode kernels'
    # small-angle series (sc > 0.045 rad, |alpha| > 0.1 rad), so blocks mix the vectorised and
    # the general paths (paper mode only: exact mode has no series, and at these rates its
    # 4-node quadrature differs from the reference's 6 nodes by ~1e-8 m/s²)
    "fast-gimbal-wide-angles": ("synthetic:turn?duration=2", 100.0, "sine", FAST_SINE, GEOM_ODD,
                                R.SineAngles(amp=(1.2, 0.9, 0.8), period=(0.6, 0.7, 0.9), offset=(0.0, 0.0, 0.0))),
    # a window that starts inside the source: the gimbal clock stays the stream's, and the
    # paper-mode history starts one interval before the first output
    "turn-sine-window": ("synthetic:turn?duration=10", 100.0, "sine", {}, {}, R.SineAngles(),
                         {"start_s": 6.5, "duration_s": 1.5}),
}


def _ref_geometry(geom: dict) -> R.RefGeometry:
    g = R.RefGeometry()
    for k, v in geom.items():
        setattr(g, k, np.asarray(v, float))
    return g


def _trajectory(spec: str):
    src = synthetic.SyntheticSource(spec, {})
    seg = next(iter(src.segments()))
    pieces = list(seg.pieces)
    assert len(pieces) == 1
    return pieces[0]


PAPER_ONLY = {"fast-gimbal-wide-angles"}


@pytest.mark.parametrize(("case", "mode"), [(c, m) for c in CASES for m in ("exact", "paper")
                                            if not (m == "exact" and c in PAPER_ONLY)])
def test_core_matches_reference(case: str, mode: str) -> None:
    spec, rate, gimbal, gopts, geom, angles, *more = CASES[case]
    kw = more[0] if more else {}
    out = pipeline.simulate(spec, imu_rate_hz=rate, kinematics=mode, imu="none", gimbal=gimbal,
                            gimbal_options=gopts, geometry=geom, **kw)
    traj = _trajectory(spec)
    g = _ref_geometry(geom)
    dt = 1.0 / rate
    # the IMU clock: interval end times t_start + k/rate, k = k0+1..k0+N
    n = len(out)
    t_lo = traj.t_start_s + kw.get("start_s", 0.0)
    t_hi = t_lo + kw["duration_s"] if "duration_s" in kw else traj.t_end_s
    assert n == int(round((t_hi - t_lo) * rate))
    np.testing.assert_allclose(out.t_s, t_lo + dt * np.arange(1, n + 1), rtol=0, atol=1e-9)
    # imu="none": error-free (the error stage may still round: allow a few ulps)
    np.testing.assert_allclose(out.meas.f_ibI_bI, out.true.f_ibI_bI, rtol=4 * EPS, atol=0)
    np.testing.assert_allclose(out.meas.omega_ibI_bI, out.true.omega_ibI_bI, rtol=4 * EPS, atol=0)
    if mode == "exact":
        ref = R.exact_mode(traj, out.t_s, out.dt_s, angles, g, t_stream0=traj.t_start_s)
        tol_f, tol_w = 1e-12, 1e-14
    else:
        t_inst = np.concatenate([[out.t_s[0] - dt], out.t_s])
        ref = R.paper_mode(traj, t_inst, angles, g, t_stream0=traj.t_start_s)
        vmax = float(np.max(np.abs(ref.imu_v_n))) + 1.0
        tol_f = 1e-12 + 16 * EPS * vmax / dt
        tol_w = 1e-14 + 16 * EPS / dt
    want_angles = np.array([angles(t - traj.t_start_s)[0] for t in out.t_s])
    np.testing.assert_allclose(out.gimbal_rad, want_angles, rtol=0, atol=1e-15)
    cmp = [
        ("f", out.true.f_ibI_bI, ref.f, tol_f),
        ("omega", out.true.omega_ibI_bI, ref.w, tol_w),
        ("dv", out.true.dv_ibI_bI, ref.dv, tol_f * dt),
        ("dtheta", out.true.dtheta_ibI_bI, ref.dth, tol_w * dt),
        ("imu lat", out.imu.lat_rad, ref.imu_lat, 1e-14),
        ("imu lon", out.imu.lon_rad, ref.imu_lon, 1e-14),
        ("imu h", out.imu.h_m, ref.imu_h, 1e-8),
        ("imu v_n", out.imu.v_n, ref.imu_v_n, 1e-12),
        ("imu C_b_n", out.imu.C_b_n, ref.imu_C_n, 1e-13),
        ("imu rpy", out.imu.rpy_rad, ref.imu_rpy, 1e-12),
        ("platform lat", out.platform.lat_rad, ref.plat_lat, 1e-14),
        ("platform lon", out.platform.lon_rad, ref.plat_lon, 1e-14),
        ("platform h", out.platform.h_m, ref.plat_h, 1e-8),
        ("platform v_n", out.platform.v_n, ref.plat_v_n, 1e-12),
        ("platform C_b_n", out.platform.C_b_n, ref.plat_C_n, 1e-13),
        ("platform rpy", out.platform.rpy_rad, ref.plat_rpy, 1e-12),
    ]
    bad = []
    for name, got, want, tol in cmp:
        err = float(np.max(np.abs(np.asarray(got) - want)))
        if not err <= tol:
            bad.append(f"{name}: max |core - reference| = {err:.3e} > {tol:.1e}")
    assert not bad, f"{case}/{mode}: " + "; ".join(bad)
