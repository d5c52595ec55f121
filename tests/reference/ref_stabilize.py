"""Reference stabilise loop, one sample at a time in plain Python (loops over samples are intended).

Written from the loop's description (agisim_replay/core/stabilize.py module docstring,
docs/gimbal-control.md), not from its compiled kernel: per sample k, over the interval
[t_(k-1), t_k] with the joint acceleration a held since the last sample,

1. the joint angles and rates at the interval's four Lobatto nodes, θ(τ) = θ + θ̇ τ + ½ a τ²;
2. the IMU state at each node by a gimbal chain (``chain="core"``: the package's public
   ``exact_chain`` on those four rows; ``chain="reference"``: :mod:`ref_gimbal_kinematics`,
   written separately from the package) and its instantaneous f and ω, integrated with the
   Lobatto weights (1, 5, 5, 1)/6 · dt/2;
3. the run's error model on that one sample: the package's public ``apply_errors`` on a
   one-row chunk, with the carry passed from sample to sample (so the controller reads the
   emitted gyro);
4. the controller in floats: Ĉ ← Exp(−ω_in dt) Ĉ Exp(dθ̃); φ = Log(Ĉᵀ C_cmd); per joint
   e = k_att (J⁻¹φ)_j + (J⁻¹(ω_ff − ω̃))_j, the integrator clamped to ±a_max, a_cmd =
   k_rate e + ∫; torque lag, torque limit, viscous and Coulomb friction with stiction, the rate
   limit and the travel limits' braking bound on the rate at the end of the next interval.

The commands (C_cmd, ω_ff, ω_in per sample) and the start state come from the profile (its
vectorised, chunk-independent part); the loop here is what they feed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import ref_earth as E
from . import ref_gimbal_kinematics as R

STICK_RPS = 1e-9  # rad/s: joint rates below count as at rest (stiction)
#: per-sample flag bits, as the profile's LimitCounts counts them
RATE, TRAVEL, TORQUE, INTEGRATOR = 1, 2, 4, 8
LOBATTO_X = (-1.0, -1.0 / math.sqrt(5.0), 1.0 / math.sqrt(5.0), 1.0)


@dataclass
class RefLoopOutput:
    """Per sample (N, 3): true and emitted f (m/s²), ω (rad/s), dv, dθ; joint angles and rates
    at the interval ends; limit flags (bits RATE, TRAVEL, TORQUE, INTEGRATOR)."""

    f: np.ndarray
    w: np.ndarray
    dv: np.ndarray
    dth: np.ndarray
    f_m: np.ndarray
    w_m: np.ndarray
    dv_m: np.ndarray
    dth_m: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    flags: np.ndarray


def _mm(A: list[list[float]], B: list[list[float]]) -> list[list[float]]:
    return [[A[i][0] * B[0][j] + A[i][1] * B[1][j] + A[i][2] * B[2][j] for j in range(3)] for i in range(3)]


def _exp(x: float, y: float, z: float) -> list[list[float]]:
    """Rodrigues' formula I + s1 [φ×] + s2 [φ×]² for φ = (x, y, z), with [φ×]² = φφᵀ − |φ|² I;
    s1 = sin|φ|/|φ|, s2 = (1 − cos|φ|)/|φ|², by their series below |φ|² = 1e-8. (Products
    associate as (s2 φ_i) φ_j with i <= j, the compiled loop's order: compared bit for bit.)"""
    phi = (x, y, z)
    a2 = x * x + y * y + z * z
    if a2 < 1e-8:
        s1, s2 = 1.0 - a2 / 6.0 + a2 * a2 / 120.0, 0.5 - a2 / 24.0 + a2 * a2 / 720.0
    else:
        s1, s2 = math.sin(math.sqrt(a2)) / math.sqrt(a2), (1.0 - math.cos(math.sqrt(a2))) / a2
    K = [[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]]
    out = [[0.0] * 3 for _ in range(3)]
    for i in range(3):
        j, m = (i + 1) % 3, (i + 2) % 3
        out[i][i] = 1.0 - s2 * (phi[min(j, m)] * phi[min(j, m)] + phi[max(j, m)] * phi[max(j, m)])
        for j in range(3):
            if j != i:
                out[i][j] = s1 * K[i][j] + s2 * phi[min(i, j)] * phi[max(i, j)]
    return out


def _log(C: list[list[float]]) -> tuple[float, float, float]:
    """Rotation vector of C: angle atan2(|vee(C - Cᵀ)|/2, (tr C - 1)/2) along vee(C - Cᵀ)."""
    vx, vy, vz = C[2][1] - C[1][2], C[0][2] - C[2][0], C[1][0] - C[0][1]
    c = max(-1.0, min(1.0, 0.5 * (C[0][0] + C[1][1] + C[2][2] - 1.0)))
    s = 0.5 * math.sqrt(vx * vx + vy * vy + vz * vz)
    ang = math.atan2(s, c)
    k = 0.5 + ang * ang / 12.0 if ang < 1e-6 else 0.5 * ang / s
    return k * vx, k * vy, k * vz


def _joint_rates(tilt: float, roll: float, b: tuple[float, float, float]) -> tuple[float, float, float]:
    """J⁻¹ b: joint rates giving the rate b (in g_R); joint axes in g_R are pan
    (-st, ct sr, ct cr), tilt (0, cr, -sr), roll (1, 0, 0); cos tilt clamped to ±1e-3."""
    st, ct, sr, cr = math.sin(tilt), math.cos(tilt), math.sin(roll), math.cos(roll)
    if abs(ct) < 1e-3:
        ct = math.copysign(1e-3, ct)
    pan_rate = (sr * b[1] + cr * b[2]) / ct
    return pan_rate, cr * b[1] - sr * b[2], b[0] + st * pan_rate


def _reference_chain_rates(ps, k: int, th: np.ndarray, thd: np.ndarray, thdd: np.ndarray,
                           geometry) -> tuple[np.ndarray, np.ndarray]:
    """(f, ω) of b_I at row k of the platform states ``ps`` by :mod:`ref_gimbal_kinematics`."""
    geom = R.RefGeometry(geometry.l_bcgP_bc, geometry.l_gPgT_gP, geometry.l_gTgR_gT, geometry.l_gRbI_gR,
                         geometry.C_bI_gR)
    plat = R.RigidState(ps.r_e[k], ps.v_e[k], ps.a_e[k], ps.C_b_e[k], ps.omega_eb_b[k], ps.alpha_eb_b[k])
    return R.inertial_signals(R.exact_chain(plat, th, thd, thdd, geom)[-1])


def stabilize_loop(trajectory, t_end: np.ndarray, dt: float, params, geometry, C_cmd: np.ndarray,
                   w_ff: np.ndarray, w_in: np.ndarray, state, model, carry, chain: str = "core") -> RefLoopOutput:
    """The loop over the intervals ending at ``t_end`` (N,) s of ``trajectory`` (``state(t)``).

    params: the profile's LoopParams (per-axis k_att, k_rate, k_int, servo_bw_hz, accel_max,
    rate_max, viscous, coulomb, angle_min, angle_max); geometry: GimbalGeometry; C_cmd (N, 3, 3)
    commanded C_bI_n, w_ff (N, 3) commanded inertial rate of b_I (rad/s, in b_I), w_in (N, 3)
    navigation-frame rate (rad/s, in n); state: the loop's start (t_prev, th, v, a, a_lag, integ,
    C_hat); model, carry: the error model and its carry at the first sample.
    """
    from agisim_replay.core.gimbal import exact_chain
    from agisim_replay.core.imu_errors import apply_errors
    from agisim_replay.core.kinematics import exact_rates
    from agisim_replay.records import GimbalAngles, ImuSignals

    n = len(t_end)
    out = {name: np.zeros((n, 3)) for name in RefLoopOutput.__dataclass_fields__ if name != "flags"}
    flags = np.zeros((n, 3), dtype=np.int64)
    th, v, a = [float(x) for x in state.th], [float(x) for x in state.v], [float(x) for x in state.a]
    a_lag, integ = [float(x) for x in state.a_lag], [float(x) for x in state.integ]
    C_hat = np.asarray(state.C_hat, float).tolist()
    M = np.asarray(geometry.C_bI_gR, float).tolist()
    p = params
    k_att, k_rate, k_int = p.k_att.tolist(), p.k_rate.tolist(), p.k_int.tolist()
    amax, vmax, cv, cc = p.accel_max.tolist(), p.rate_max.tolist(), p.viscous.tolist(), p.coulomb.tolist()
    lo, hi = p.angle_min.tolist(), p.angle_max.tolist()
    lag = [1.0 - math.exp(-2.0 * math.pi * bw * dt) if math.isfinite(bw) else 1.0 for bw in p.servo_bw_hz.tolist()]
    t_prev = float(state.t_prev)
    for k in range(n):
        t1 = float(t_end[k])
        half = 0.5 * dt
        times = np.array([t_prev, (t1 - half) + half * LOBATTO_X[1], (t1 - half) + half * LOBATTO_X[2], t1])
        tau = times - t_prev
        # 1. joint motion at the nodes (constant acceleration over the interval)
        th4 = np.array([[th[j] + v[j] * t + 0.5 * a[j] * t * t for j in range(3)] for t in tau])
        v4 = np.array([[v[j] + a[j] * t for j in range(3)] for t in tau])
        a4 = np.array([a] * 4)
        # 2. IMU at the nodes, integrated
        ps = trajectory.state(times)
        if chain == "core":
            f4, w4 = exact_rates(exact_chain(ps, GimbalAngles(th4, v4, a4), geometry))
        else:
            fw = [_reference_chain_rates(ps, i, th4[i], v4[i], a4[i], geometry) for i in range(4)]
            f4, w4 = np.array([x[0] for x in fw]), np.array([x[1] for x in fw])
        wts = (1.0 / 6.0, 5.0 / 6.0, 5.0 / 6.0, 1.0 / 6.0)
        dv = np.array([dt * (wts[0] * f4[0, j] + wts[1] * f4[1, j] + wts[2] * f4[2, j] + wts[3] * f4[3, j]) / 2.0
                       for j in range(3)])
        dth = np.array([dt * (wts[0] * w4[0, j] + wts[1] * w4[1, j] + wts[2] * w4[2, j] + wts[3] * w4[3, j]) / 2.0
                        for j in range(3)])
        # 3. the run's error model on this one sample
        meas, carry = apply_errors(ImuSignals(dv[None] / dt, dth[None] / dt, dv[None], dth[None]), dt, model, carry)
        out["f"][k], out["w"][k], out["dv"][k], out["dth"][k] = dv / dt, dth / dt, dv, dth
        out["f_m"][k], out["w_m"][k] = meas.f_ibI_bI[0], meas.omega_ibI_bI[0]
        out["dv_m"][k], out["dth_m"][k] = meas.dv_ibI_bI[0], meas.dtheta_ibI_bI[0]
        th, v = th4[3].tolist(), v4[3].tolist()
        out["theta"][k], out["theta_dot"][k] = th, v
        # 4. controller on the emitted gyro
        g = meas.dtheta_ibI_bI[0].tolist()
        wn = (-w_in[k] * dt).tolist()
        C_hat = _mm(_mm(_exp(*wn), C_hat), _exp(*g))
        Cc = C_cmd[k].tolist()
        E_err = [[C_hat[0][i] * Cc[0][j] + C_hat[1][i] * Cc[1][j] + C_hat[2][i] * Cc[2][j] for j in range(3)]
                 for i in range(3)]  # Ĉᵀ C_cmd
        phi = _log(E_err)
        wm = meas.omega_ibI_bI[0].tolist()
        d = (w_ff[k, 0] - wm[0], w_ff[k, 1] - wm[1], w_ff[k, 2] - wm[2])
        d_g = tuple(M[i][0] * d[0] + M[i][1] * d[1] + M[i][2] * d[2] for i in range(3))  # b_I -> g_R
        phi_g = tuple(M[i][0] * phi[0] + M[i][1] * phi[1] + M[i][2] * phi[2] for i in range(3))
        e_rate = _joint_rates(th[1], th[2], d_g)  # type: ignore[arg-type]
        e_att = _joint_rates(th[1], th[2], phi_g)  # type: ignore[arg-type]
        a_next = [0.0, 0.0, 0.0]
        for j in range(3):
            e = k_att[j] * e_att[j] + e_rate[j]
            i_j = integ[j] + k_int[j] * e * dt
            if abs(i_j) > amax[j]:
                i_j = math.copysign(amax[j], i_j)
                flags[k, j] |= INTEGRATOR
            integ[j] = i_j
            a_lag[j] += lag[j] * (k_rate[j] * e + i_j - a_lag[j])
            if abs(a_lag[j]) > amax[j]:
                flags[k, j] |= TORQUE
            drive = min(max(a_lag[j], -amax[j]), amax[j])
            vj = v[j]
            acc = drive - cv[j] * vj
            if cc[j] > 0.0:
                at_rest = abs(vj) < STICK_RPS
                if at_rest and abs(acc) <= cc[j]:
                    acc = -vj / dt  # stiction holds
                else:
                    up = vj >= STICK_RPS or (at_rest and acc > 0.0)
                    acc2 = acc - (cc[j] if up else -cc[j])
                    if not at_rest and (vj + acc2 * dt) * vj < 0.0 and abs(acc) <= cc[j]:
                        acc2 = -vj / dt  # friction stops the joint within the interval
                    acc = acc2
            # bounds on the rate at the end of the next interval: the rate limit, and braking
            # to the travel stops (reach the stop within one interval, or at a_max)
            bounds_hi, bounds_lo = [(vmax[j], RATE)], [(-vmax[j], RATE)]
            if math.isfinite(hi[j]):
                room = max(hi[j] - th[j], 0.0)
                bounds_hi.append((2.0 * room / dt - vj, TRAVEL))
                if math.isfinite(amax[j]):
                    bounds_hi.append((math.sqrt(2.0 * amax[j] * room), TRAVEL))
            if math.isfinite(lo[j]):
                room = max(th[j] - lo[j], 0.0)
                bounds_lo.append((-2.0 * room / dt - vj, TRAVEL))
                if math.isfinite(amax[j]):
                    bounds_lo.append((-math.sqrt(2.0 * amax[j] * room), TRAVEL))
            v_hi, by_hi = min(bounds_hi, key=lambda b: b[0])
            v_lo, by_lo = max(bounds_lo, key=lambda b: b[0])
            if v_lo > v_hi:
                v_hi, by_hi = v_lo, by_lo
            if vj + acc * dt > v_hi:
                acc = (v_hi - vj) / dt
                flags[k, j] |= by_hi
            elif vj + acc * dt < v_lo:
                acc = (v_lo - vj) / dt
                flags[k, j] |= by_lo
            a_next[j] = acc
        a = a_next
        t_prev = t1
    return RefLoopOutput(**out, flags=flags)


__all__ = ["RefLoopOutput", "stabilize_loop", "E"]
