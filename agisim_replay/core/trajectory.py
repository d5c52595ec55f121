"""Continuous-time platform trajectories -> ECEF kinematic states (pure).

:func:`state_from_geodetic` turns geodetic position and Groves Euler angles with their first
and second time derivatives into a :class:`PlatformState` analytically (exact, no finite
differences): v_e = C_n_e v_n with v_n = [(R_N+h) L', (R_E+h) cos L λ', -h'],
a_e = C_n_e (v_n' + omega_en_n × v_n), omega_eb_b = C_n_b omega_en_n + omega_nb_b(Euler rates),
alpha_eb_b its time derivative.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..plugins import Trajectory
from ..records import GeodeticPose, GimbalAngles, PlatformState
from .earth import E2, R_0
from .jit import kernel, sincos

Array = np.ndarray
Triple = tuple[Array, Array, Array]


def state_from_geodetic(t_s: Array, lat: Triple, lon: Triple, h: Triple, rpy: Triple) -> PlatformState:
    """PlatformState from (value, d/dt, d²/dt²) triples, carrying its geodetic pose (the given
    lat, lon, h and the NED velocity and C_b_n computed on the way) as ``geodetic``.

    lat, lon, h: each a triple of (N,) arrays (rad, rad, m and their derivatives);
    rpy: a triple of (N, 3) arrays (roll, pitch, yaw of C_b_n in rad and derivatives).
    Every sine and cosine is computed once (this is the hot path of analytic sources).
    """
    t = np.asarray(t_s, float)
    n = t.shape[0]
    r_e, v_e, a_e, om, al, v_n = (np.empty((n, 3)) for _ in range(6))
    C_b_e, C_b_n = np.empty((n, 3, 3)), np.empty((n, 3, 3))
    geo = [_rows(x, (n,)) for x in (*lat, *lon, *h)]
    eul = [_rows(x, (n, 3)) for x in rpy]
    trig = (*sincos(geo[0]), *sincos(geo[3]), *sincos(eul[0]))  # latitude, longitude, Euler angles
    _geodetic_state(*geo, *eul, *trig, r_e, v_e, a_e, C_b_e, om, al, v_n, C_b_n)
    return PlatformState(t, r_e, v_e, a_e, C_b_e, om, al, GeodeticPose(geo[0], geo[3], geo[6], v_n, C_b_n))


def _rows(x: Array, shape: tuple[int, ...]) -> Array:
    """``x`` as a C-contiguous float array of ``shape`` (broadcast only when it is not one already)."""
    if isinstance(x, np.ndarray) and x.shape == shape and x.dtype == np.float64 and x.flags.c_contiguous:
        return x
    return np.ascontiguousarray(np.broadcast_to(np.asarray(x, float), shape))


@kernel
def _geodetic_state(L_, Ld_, Ldd_, lam_, lamd_, lamdd_, h_, hd_, hdd_, e_, ed_, edd_, sL_, cL_, sl_, cl_, se, ce,
                    r_e, v_e, a_e, C_b_e, om, al, v_n, C_b_n):  # pragma: no cover - compiled
    """Row loop of :func:`state_from_geodetic` (outputs written in place)."""
    for k in range(L_.shape[0]):
        Ld, Ldd = Ld_[k], Ldd_[k]
        lamd, lamdd = lamd_[k], lamdd_[k]
        hh, hd, hdd = h_[k], hd_[k], hdd_[k]
        sL, cL, sl, cl = sL_[k], cL_[k], sl_[k], cl_[k]
        d = 1.0 - E2 * sL * sL
        R_E = R_0 / np.sqrt(d)
        R_N = R_E * (1.0 - E2) / d
        dR_E = R_E * E2 * sL * cL / d
        dR_N = 3.0 * R_N * E2 * sL * cL / d
        # C_n_e: columns are the N, E, D unit vectors in ECEF
        n00, n01, n02 = -sL * cl, -sl, -cL * cl
        n10, n11, n12 = -sL * sl, cl, -cL * sl
        n20, n21, n22 = cL, 0.0, -sL
        r_e[k, 0] = (R_E + hh) * cL * cl
        r_e[k, 1] = (R_E + hh) * cL * sl
        r_e[k, 2] = ((1.0 - E2) * R_E + hh) * sL
        vn0 = (R_N + hh) * Ld
        vn1 = (R_E + hh) * cL * lamd
        vn2 = -hd
        v_n[k, 0], v_n[k, 1], v_n[k, 2] = vn0, vn1, vn2
        # d/dt v_n + omega_en_n × v_n, omega_en_n = [λ' cos L, -L', -λ' sin L]
        we0, we1, we2 = lamd * cL, -Ld, -lamd * sL
        an0 = we1 * vn2 - we2 * vn1 + (dR_N * Ld + hd) * Ld + (R_N + hh) * Ldd
        an1 = (we2 * vn0 - we0 * vn2 + (dR_E * Ld + hd) * cL * lamd - (R_E + hh) * sL * Ld * lamd
               + (R_E + hh) * cL * lamdd)
        an2 = we0 * vn1 - we1 * vn0 - hdd
        wd0 = lamdd * cL - lamd * sL * Ld
        wd1 = -Ldd
        wd2 = -lamdd * sL - lamd * cL * Ld
        v_e[k, 0] = n00 * vn0 + n01 * vn1 + n02 * vn2
        v_e[k, 1] = n10 * vn0 + n11 * vn1 + n12 * vn2
        v_e[k, 2] = n20 * vn0 + n21 * vn1 + n22 * vn2
        a_e[k, 0] = n00 * an0 + n01 * an1 + n02 * an2
        a_e[k, 1] = n10 * an0 + n11 * an1 + n12 * an2
        a_e[k, 2] = n20 * an0 + n21 * an1 + n22 * an2

        cp, sp = ce[k, 0], se[k, 0]
        ct, st = ce[k, 1], se[k, 1]
        cy, sy = ce[k, 2], se[k, 2]
        b00, b01, b02 = ct * cy, -cp * sy + sp * st * cy, sp * sy + cp * st * cy
        b10, b11, b12 = ct * sy, cp * cy + sp * st * sy, -sp * cy + cp * st * sy
        b20, b21, b22 = -st, sp * ct, cp * ct
        (C_b_n[k, 0, 0], C_b_n[k, 0, 1], C_b_n[k, 0, 2], C_b_n[k, 1, 0], C_b_n[k, 1, 1], C_b_n[k, 1, 2],
         C_b_n[k, 2, 0], C_b_n[k, 2, 1], C_b_n[k, 2, 2]) = b00, b01, b02, b10, b11, b12, b20, b21, b22
        pd, td, yd = ed_[k, 0], ed_[k, 1], ed_[k, 2]
        pdd, tdd, ydd = edd_[k, 0], edd_[k, 1], edd_[k, 2]
        wn0 = pd - st * yd
        wn1 = cp * td + sp * ct * yd
        wn2 = -sp * td + cp * ct * yd
        wdn0 = pdd - ct * td * yd - st * ydd
        wdn1 = -sp * pd * td + cp * tdd + cp * pd * ct * yd - sp * st * td * yd + sp * ct * ydd
        wdn2 = -cp * pd * td - sp * tdd - sp * pd * ct * yd - cp * st * td * yd + cp * ct * ydd
        # omega_en resolved in b (C_b_n^T w_en), then the body rates
        web0 = b00 * we0 + b10 * we1 + b20 * we2
        web1 = b01 * we0 + b11 * we1 + b21 * we2
        web2 = b02 * we0 + b12 * we1 + b22 * we2
        om[k, 0] = web0 + wn0
        om[k, 1] = web1 + wn1
        om[k, 2] = web2 + wn2
        # alpha = C_b_n^T wd_en + wd_nb - w_nb × w_en_b
        al[k, 0] = b00 * wd0 + b10 * wd1 + b20 * wd2 + wdn0 - (wn1 * web2 - wn2 * web1)
        al[k, 1] = b01 * wd0 + b11 * wd1 + b21 * wd2 + wdn1 - (wn2 * web0 - wn0 * web2)
        al[k, 2] = b02 * wd0 + b12 * wd1 + b22 * wd2 + wdn2 - (wn0 * web1 - wn1 * web0)
        # C_b_e = C_n_e C_b_n
        C_b_e[k, 0, 0] = n00 * b00 + n01 * b10 + n02 * b20
        C_b_e[k, 0, 1] = n00 * b01 + n01 * b11 + n02 * b21
        C_b_e[k, 0, 2] = n00 * b02 + n01 * b12 + n02 * b22
        C_b_e[k, 1, 0] = n10 * b00 + n11 * b10 + n12 * b20
        C_b_e[k, 1, 1] = n10 * b01 + n11 * b11 + n12 * b21
        C_b_e[k, 1, 2] = n10 * b02 + n11 * b12 + n12 * b22
        C_b_e[k, 2, 0] = n20 * b00 + n21 * b10 + n22 * b20
        C_b_e[k, 2, 1] = n20 * b01 + n21 * b11 + n22 * b21
        C_b_e[k, 2, 2] = n20 * b02 + n21 * b12 + n22 * b22


GeodeticFn = Callable[[Array], tuple[Triple, Triple, Triple, Triple]]


class GeodeticTrajectory(Trajectory):
    """A trajectory given analytically as geodetic position and Euler angles with derivatives.

    ``fn(t_s)`` returns (lat, lon, h, rpy) triples as in :func:`state_from_geodetic`;
    ``gimbal_fn(t_s)``, if given, returns the gimbal angles the source carries.
    """

    def __init__(
        self,
        fn: GeodeticFn,
        t_start_s: float,
        t_end_s: float,
        gimbal_fn: Callable[[Array], GimbalAngles] | None = None,
    ) -> None:
        self._fn = fn
        self._gimbal_fn = gimbal_fn
        self.t_start_s = float(t_start_s)
        self.t_end_s = float(t_end_s)

    def state(self, t_s: Array) -> PlatformState:
        t = np.asarray(t_s, dtype=float)
        lat, lon, h, rpy = self._fn(t)
        return state_from_geodetic(t, lat, lon, h, rpy)

    def gimbal(self, t_s: Array) -> GimbalAngles | None:
        return None if self._gimbal_fn is None else self._gimbal_fn(np.asarray(t_s, float))


class HeldTrajectory(Trajectory):
    """The state of one instant held over ``[t_start_s, t_end_s]`` (the ``--lead-in``).

    ``s0`` is a one-row :class:`PlatformState` at ``t0_s``. The frame keeps its attitude in
    ECEF (C_b_e constant, zero body rates) and its earth-relative velocity v_e along a straight
    line, ``r_e(t) = r_e0 + v_e0 (t - t0)``, with zero acceleration: at rest when v_e0 = 0, else
    steady straight flight. Position and velocity join the source's at t0, so the lead-in and the
    flight that follows it are one continuous trajectory (its acceleration and rates jump there,
    at an interval end). Gimbal angles, when the source carries them, are held at their t0 values.
    """

    def __init__(self, s0: PlatformState, t0_s: float, t_start_s: float, t_end_s: float,
                 gimbal0: GimbalAngles | None = None) -> None:
        if len(s0) != 1:
            raise ValueError("HeldTrajectory holds one state (a one-row PlatformState)")
        self.s0 = s0
        self.t0_s = float(t0_s)
        self.t_start_s = float(t_start_s)
        self.t_end_s = float(t_end_s)
        self._gimbal0 = gimbal0

    @property
    def at_rest(self) -> bool:
        """True when the held velocity is zero (else: steady straight flight)."""
        return not np.any(self.s0.v_e)

    def state(self, t_s: Array) -> PlatformState:
        t = np.asarray(t_s, dtype=float)
        n = t.shape[0]
        s = self.s0
        r_e = s.r_e + (t - self.t0_s)[:, None] * s.v_e
        z = np.zeros((n, 3))
        return PlatformState(t, r_e, np.repeat(s.v_e, n, axis=0), z, np.repeat(s.C_b_e, n, axis=0), z.copy(), z.copy())

    def gimbal(self, t_s: Array) -> GimbalAngles | None:
        if self._gimbal0 is None:
            return None
        n = len(np.asarray(t_s))
        z = np.zeros((n, 3))
        return GimbalAngles(np.repeat(self._gimbal0.theta_rad[:1], n, axis=0), z, z.copy())
