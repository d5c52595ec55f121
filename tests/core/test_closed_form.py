"""Closed-form truths for the core (and for the independent reference itself).

* A static level IMU reads f = -g (Groves' Gravity_ECEF at the IMU's position, resolved in
  b_I) and omega = [w_ie cos L, 0, -w_ie sin L].
* Single-axis pan, tilt and roll sinusoids on a static platform: the IMU moves on a
  circle about the joint axis, so its position, velocity and acceleration relative to b_c
  are analytic (rho, theta_dot u x rho_arm, ...), and f and omega follow from
  f = C_e_bI (a + 2 Omega_ie v - g(r)), omega = C_e_bI omega_ie_e + theta_dot u.
  Interval averages of these instantaneous closed forms are taken with a 10-node
  Gauss-Legendre rule (error << 1e-18 for these sinusoids at 100 Hz).
* Classical coning of the platform: body rate omega = [-(1 - cos a) W, -W sin a sin Wt,
  W sin a cos Wt]. Exact mode defines dtheta = ∫ omega_ibI_bI dt with no coning
  compensation, so its analytic value is ∫ omega dt = [-(1 - cos a) W h,
  sin a (cos Wt1 - cos Wt0), sin a (sin Wt1 - sin Wt0)] plus the earth-rate term; paper
  mode instead returns the rotation vector between successive inertial attitudes (eqs 9-10,
  6-8). The two differ by the coning term, which the test shows is far above both
  tolerances.
* Paper vs exact in the paper's pan case (Fig. 5) at 100 Hz with the DESIGN §3 lever
  arms: paper mode shows its lever-arm lag (~1e-3 m/s²); exact mode < 1e-6 m/s² and
  < 1e-9 rad/s.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest

from reference import ref_earth as E
from reference import ref_gimbal_kinematics as R

EPS = np.finfo(float).eps
LAT, LON, H = math.radians(32.0), math.radians(52.0), 1500.0
GL_X, GL_W = np.polynomial.legendre.leggauss(10)


def _pipeline():
    return pytest.importorskip("agisim_replay.pipeline")


def _source(traj, name: str):
    """A TruthSource (public ABC) carrying one analytic trajectory."""
    from agisim_replay.plugins import Segment, TruthSource

    class _One(TruthSource):
        def segments(self) -> Iterator[Segment]:
            yield Segment(t0_ns=0, pieces=iter([traj]), label=name)

    return _One(name, {})


def _interval_mean(fn, t_end: np.ndarray, dt: float) -> np.ndarray:
    """Mean of a (3,)-valued function over each interval (t - dt, t], 10-node Gauss-Legendre."""
    return _interval_means(lambda t: (fn(t),), t_end, dt)[0]


def _interval_means(fn, t_end: np.ndarray, dt: float) -> tuple[np.ndarray, ...]:
    """Means of a tuple of (3,)-valued functions ``fn(t) -> (a, b, ...)`` over each interval."""
    vals = None
    for k, t1 in enumerate(t_end):
        t0 = t1 - dt
        acc = None
        for i in range(len(GL_X)):
            y = fn(t0 + 0.5 * dt * (GL_X[i] + 1.0))
            wi = 0.5 * GL_W[i]
            if acc is None:
                acc = [wi * v for v in y]
            else:
                acc = [a + wi * v for a, v in zip(acc, y, strict=True)]
        if vals is None:
            vals = [np.zeros((len(t_end), 3)) for _ in acc]
        for v, a in zip(vals, acc, strict=True):
            v[k] = a
    return tuple(vals)


def _run(impl: str, mode: str, traj, t_end: np.ndarray, dt: float, angles, geom: dict,
         gimbal: str = "off", gimbal_options: dict | None = None, spec: str | None = None):
    """(f, omega, dv, dtheta) (N, 3) from the core or from the reference."""
    if impl == "core":
        src = spec if spec is not None else _source(traj, "closed-form")
        out = _pipeline().simulate(src, imu_rate_hz=1.0 / dt, kinematics=mode, imu="none",
                                   gimbal=gimbal, gimbal_options=gimbal_options or {},
                                   geometry=geom, duration_s=float(t_end[-1]))
        np.testing.assert_allclose(out.t_s, t_end, rtol=0, atol=1e-9)
        t = out.true
        return t.f_ibI_bI, t.omega_ibI_bI, t.dv_ibI_bI, t.dtheta_ibI_bI
    g = R.RefGeometry()
    for k, v in geom.items():
        setattr(g, k, np.asarray(v, float))
    if mode == "exact":
        ref = R.exact_mode(traj, t_end, np.full(len(t_end), dt), angles, g)
    else:
        ref = R.paper_mode(traj, np.concatenate([[t_end[0] - dt], t_end]), angles, g)
    return ref.f, ref.w, ref.dv, ref.dth


# ----------------------------------------------------------------------------- static
ZERO_ARMS = {"l_gPgT_gP": [0.0, 0.0, 0.0], "l_gTgR_gT": [0.0, 0.0, 0.0]}


@pytest.mark.parametrize("arms", ["default", "zero"])
@pytest.mark.parametrize("mode", ["exact", "paper"])
@pytest.mark.parametrize("impl", ["reference", "core", "core-synthetic"])
def test_static_level_imu(impl: str, mode: str, arms: str) -> None:
    dt = 0.01
    t_end = dt * np.arange(1, 101)
    geom = {} if arms == "default" else ZERO_ARMS
    traj = R.StaticPlatform(LAT, LON, H, t_end_s=float(t_end[-1]))
    spec = None
    if impl == "core-synthetic":
        spec = f"synthetic:static?lat=32&lon=52&h=1500&duration={t_end[-1]}"
    f, w, dv, dth = _run("core" if impl.startswith("core") else "reference", mode, traj, t_end, dt,
                         R.zero_angles, geom, spec=spec)
    # closed form: the IMU sits at rho = sum of the lever arms (b_I parallel to b_c = NED)
    rho = np.array([0.1, 0.0, 0.1]) if arms == "default" else np.zeros(3)
    C_e_n = E.C_n_e(LAT, LON).T
    r_imu = E.geodetic_to_ecef(LAT, LON, H) + C_e_n.T @ rho
    f_cf = -C_e_n @ E.gravity_ecef(r_imu)
    w_cf = np.array([E.OMEGA_IE * math.cos(LAT), 0.0, -E.OMEGA_IE * math.sin(LAT)])
    if mode == "exact":
        tol_f = 1e-12  # round-off on |g| ~ 9.8 through a few rotations
        tol_w = 1e-17  # |omega| ~ 7e-5 rad/s
    else:
        # paper mode resolves each frame's NED attitude at that frame's own position
        # (eq 1, then NED->ECEF at the IMU): C_bI_e is off by the angle between the two
        # NED frames, |rho_horizontal| / R; plus O((w_ie dt)^2) from the averaged DCM (14)
        # and eps/dt round-off in the DCM differences (6). And eq (15) as written loses
        # precision at small |alpha|: 1 - cos|alpha| cancels (|alpha| = w_ie dt = 7.3e-7
        # here), so the coefficient (1 - cos|alpha|)/|alpha|² carries a relative error
        # ~eps/|alpha|², and the first-order cancellation against the -dt/2 Omega C term
        # of (14) leaves ~ g eps / |alpha| ≈ 3e-9 m/s² (2.7e-10 seen); paper-as-written.
        tilt = math.hypot(rho[0], rho[1]) / 6.33e6
        alpha = E.OMEGA_IE * dt
        tol_f = 1.05 * 9.8 * tilt + 9.8 * EPS / alpha + 1e-11
        tol_w = 1.05 * E.OMEGA_IE * tilt + 16 * EPS / dt
    assert np.max(np.abs(f - f_cf)) <= tol_f, np.max(np.abs(f - f_cf), axis=0)
    assert np.max(np.abs(w - w_cf)) <= tol_w, np.max(np.abs(w - w_cf), axis=0)
    # increments and averages agree to round-off (they may be summed separately)
    np.testing.assert_allclose(dv, f * dt, rtol=1e-13, atol=0)
    np.testing.assert_allclose(dth, w * dt, rtol=1e-13, atol=1e-24)
    # the numbers: f ≈ [-1.66e-5, 0, -9.790253]; the north component is the
    # deflection of the J2 gravity vector from the ellipsoid normal (at b_c -1.664e-5; the
    # default arms put b_I 0.1 m north and 0.1 m down: -1.649e-5 and -9.7902525)
    assert abs(f_cf[0] + 1.66e-5) < 2e-7 and abs(f_cf[1]) < 1e-14
    assert abs(f_cf[2] + 9.790253) < 1e-6


# --------------------------------------------------------------------- single axis
AXIS = {"pan": 0, "tilt": 1, "roll": 2}
UNIT = (np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0]))
ROT = (E.Rz, E.Ry, E.Rx)
AMP = (math.pi / 6, math.pi / 6, math.pi / 12)  # paper Table 3
PERIOD = (4.0, 6.0, 10.0)
GEOM_SA = {"l_gRbI_gR": [0.0, 0.03, 0.02]}  # an IMU offset so that roll moves the IMU too
L_PT, L_TR, L_RI = np.array([0.0, 0.0, 0.1]), np.array([0.1, 0.0, 0.0]), np.array([0.0, 0.03, 0.02])


def _single_axis_closed_form(j: int, plat: R.StaticPlatform, l_ri: np.ndarray = L_RI):
    """Instantaneous (f_ibI_bI, omega_ibI_bI) closed forms for joint j alone moving
    (lever arms L_PT, L_TR and the IMU offset ``l_ri``; C_bI_gR = I)."""
    u = UNIT[j]
    # fixed part rho0 and the arm q that turns with the joint (resolved in the joint's base)
    rho0 = [np.zeros(3), L_PT, L_PT + L_TR][j]
    q = [L_PT + L_TR + l_ri, L_TR + l_ri, l_ri][j]
    w = 2 * math.pi / PERIOD[j]
    r0, C_bc_e = plat.r0, plat.C_bc_e

    def inst(t: float) -> tuple[np.ndarray, np.ndarray]:
        th = AMP[j] * math.sin(w * t)
        thd = AMP[j] * w * math.cos(w * t)
        thdd = -AMP[j] * w * w * math.sin(w * t)
        Rj = ROT[j](th)
        p = Rj @ q
        rho = rho0 + p
        rho_d = thd * np.cross(u, p)
        rho_dd = thdd * np.cross(u, p) + thd * thd * np.cross(u, np.cross(u, p))
        r, v, a = r0 + C_bc_e @ rho, C_bc_e @ rho_d, C_bc_e @ rho_dd
        C_e_bI = Rj.T @ C_bc_e.T
        f = C_e_bI @ (a + 2.0 * np.cross(E.OMEGA_IE_E, v) - E.gravity_ecef(r))
        om = C_e_bI @ E.OMEGA_IE_E + thd * u
        return f, om

    return inst


def _sine_options(j: int) -> dict:
    opts = {}
    for i, ax in enumerate(("pan", "tilt", "roll")):
        opts[f"{ax}_amp_rad"] = AMP[i] if i == j else 0.0
        opts[f"{ax}_period_s"] = PERIOD[i]
        opts[f"{ax}_offset_rad"] = 0.0
    return opts


@pytest.mark.parametrize("impl", ["reference", "core"])
@pytest.mark.parametrize("axis", list(AXIS))
def test_single_axis_sinusoid_exact(axis: str, impl: str) -> None:
    j = AXIS[axis]
    dt = 0.01
    dur = 2.0 if impl == "reference" else 4.0  # the reference is a slow Python loop
    t_end = dt * np.arange(1, int(round(dur / dt)) + 1)
    plat = R.StaticPlatform(LAT, LON, H, rpy_rad=(0.05, -0.1, 0.7), t_end_s=dur)
    amp = [AMP[i] if i == j else 0.0 for i in range(3)]
    angles = R.SineAngles(amp=amp, period=PERIOD)
    f, w, dv, dth = _run(impl, "exact", plat, t_end, dt, angles, GEOM_SA, gimbal="sine",
                         gimbal_options=_sine_options(j))
    inst = _single_axis_closed_form(j, plat)

    def both(t: float):
        f_i, w_i = inst(t)
        return f_i, w_i, w_i - angles(t)[1][j] * UNIT[j]

    f_cf, w_cf, w_earth = _interval_means(both, t_end, dt)
    # round-off only: |f| ≲ 10 m/s², |omega| ≲ 0.6 rad/s
    assert np.max(np.abs(f - f_cf)) < 1e-12, np.max(np.abs(f - f_cf), axis=0)
    assert np.max(np.abs(w - w_cf)) < 1e-14, np.max(np.abs(w - w_cf), axis=0)
    # the rate about the joint axis integrates to the angle change exactly
    th = np.array([angles(t)[0][j] for t in np.concatenate([[0.0], t_end])])
    gyro_axis = dth @ UNIT[j] - dt * (w_earth @ UNIT[j])
    # (angles ~0.5 rad carry 1.1e-16 ulps; a few of them survive the differences)
    np.testing.assert_allclose(gyro_axis, np.diff(th), rtol=0, atol=2e-15)


# ---------------------------------------------------------- paper vs exact, pan case
def test_pan_case_paper_lag_vs_exact() -> None:
    """Paper Fig. 5: static platform, pan sinusoid only, 100 Hz, DESIGN §3 lever arms."""
    pipe = _pipeline()
    dt, dur = 0.01, 8.0
    spec = f"synthetic:static?lat=32&lon=52&h=1500&duration={dur}"
    opts = _sine_options(0)
    runs = {m: pipe.simulate(spec, imu_rate_hz=1 / dt, kinematics=m, imu="none", gimbal="sine",
                             gimbal_options=opts) for m in ("paper", "exact")}
    t_end = runs["exact"].t_s
    plat = R.StaticPlatform(LAT, LON, H, t_end_s=dur)
    inst = _single_axis_closed_form(0, plat, l_ri=np.zeros(3))  # default geometry
    f_cf, w_cf = _interval_means(inst, t_end, dt)
    err = {m: (runs[m].true.f_ibI_bI - f_cf, runs[m].true.omega_ibI_bI - w_cf) for m in runs}
    ef, ew = err["exact"]
    assert np.max(np.abs(ef)) < 1e-6 and np.max(np.abs(ew)) < 1e-9  # the bounds
    assert np.max(np.abs(ef)) < 1e-12 and np.max(np.abs(ew)) < 1e-14  # and in fact round-off
    # paper mode: row 0 is the start-up transient (no junction-rate history at t_0)
    pf, pw = err["paper"][0][1:], err["paper"][1][1:]
    # its known lag: the lever-arm velocity uses the backward-difference rate, i.e. the pan
    # rate of t - dt/2, so v lags by dt/2 * psi_ddot * l along the tangent; f, its
    # difference quotient, then errs by e = -(dt/2) l [-psi_ddot psi_dot, psi_dddot, 0] in
    # b_I (l = 0.1 m radius; b_I x is radial): peak (dt/2) l A w^3 = 1.01e-3 m/s²
    A, w = AMP[0], 2 * math.pi / PERIOD[0]
    tm = t_end[1:] - dt / 2
    psi_d = A * w * np.cos(w * tm)
    psi_dd = -A * w**2 * np.sin(w * tm)
    psi_ddd = -A * w**3 * np.cos(w * tm)
    l = 0.1
    model = -(dt / 2) * l * np.stack([-psi_dd * psi_d, psi_ddd, 0 * tm], axis=1)
    peak = (dt / 2) * l * A * w**3
    assert 0.95 * peak < np.max(np.abs(pf)) < 1.05 * peak, (np.max(np.abs(pf), axis=0), peak)
    # the model explains the error up to its O(dt^2) remainder (~ dt * w * peak)
    assert np.max(np.abs(pf - model)) < 2 * dt * w * peak, np.max(np.abs(pf - model), axis=0)
    # paper omega: rotation vector / dt; pan about one axis plus earth rate: only the
    # transport artefact of resolving b_I's attitude in its own moving NED frame,
    # ~ |v_IMU| / R = A w l / R ≈ 1.3e-8 rad/s
    assert np.max(np.abs(pw)) < 1.5 * A * w * l / 6.33e6 + 1e-12, np.max(np.abs(pw), axis=0)


# -------------------------------------------------------------------------- coning
CONE_A, CONE_W = 0.1, 2 * math.pi * 2.0  # half-cone angle (rad), coning rate (rad/s)


def _cone_truth(plat: R.ConingPlatform, t_end: np.ndarray, dt: float):
    """(∫omega_ib_b dt, rotation vector of C_b_i(t0)^T C_b_i(t1)) per interval."""
    def C_b_e(t: float) -> np.ndarray:
        return plat.C_bc_e @ E.so3_exp(plat.phi(t))

    earth = _interval_mean(lambda t: C_b_e(t).T @ E.OMEGA_IE_E, t_end, dt) * dt
    integ = np.array([plat.integral_omega_eb(t - dt, t) for t in t_end]) + earth

    def C_b_i(t: float) -> np.ndarray:
        return E.Rz(E.OMEGA_IE * t) @ C_b_e(t)

    rotvec = np.array([E.so3_log(C_b_i(t - dt).T @ C_b_i(t)) for t in t_end])
    return integ, rotvec


@pytest.mark.parametrize("impl", ["reference", "core"])
def test_classical_coning_dtheta(impl: str) -> None:
    dt, dur = 0.01, 2.0
    t_end = dt * np.arange(1, int(round(dur / dt)) + 1)
    plat = R.ConingPlatform(LAT, LON, H, CONE_A, CONE_W, rpy_rad=(0.2, 0.1, -0.4), t_end_s=dur)
    integ, rotvec = _cone_truth(plat, t_end, dt)
    geom = {"l_gPgT_gP": [0.0, 0.0, 0.0], "l_gTgR_gT": [0.0, 0.0, 0.0]}  # IMU at b_c
    _, _, _, dth_exact = _run(impl, "exact", plat, t_end, dt, R.zero_angles, geom)
    _, _, _, dth_paper = _run(impl, "paper", plat, t_end, dt, R.zero_angles, geom)
    # |dtheta| ≈ W sin(a) dt = 1.25e-2 rad: round-off ~1e-18; paper: DCM entries / 2 (eq 6)
    tol = 1e-15
    # exact mode integrates with a quadrature rule: the reference uses 6 Gauss-Legendre
    # nodes (truncation ~1e-19 here); the core samples the interval at 4 Lobatto points
    # (ends shared with the neighbours; observed through the state() calls), whose
    # truncation error is h^7/1512000 · max|d^6 omega/dt^6| = h^7 W^6 · W sin(a)/1512000
    # = 3.3e-14 rad at 2 Hz coning and 100 Hz (2.6e-12 relative, 3.3e-12 rad/s) — a
    # method bound, far below the 1e-9 rad/s the issue asks of exact mode
    lobatto4 = 1.1 * dt**7 * CONE_W**7 * math.sin(CONE_A) / 1512000
    tol_exact = tol if impl == "reference" else lobatto4 + tol
    assert np.max(np.abs(dth_exact - integ)) < tol_exact, np.max(np.abs(dth_exact - integ), axis=0)
    assert np.max(np.abs(dth_paper - rotvec)) < tol, np.max(np.abs(dth_paper - rotvec), axis=0)
    # the definitions differ by the coning term (mostly along the cone axis x):
    # ~ (W dt)^2 / 12 * W dt * sin²(a)... ≈ 1.6e-6 rad per interval here, >> tol
    coning = np.abs(rotvec - integ)
    assert np.max(coning[:, 0]) > 1e8 * tol
