"""The series that replace libm calls (arccos, sin, cos, cbrt) in the vectorised kernels.

* ``angle_over_sin``: the sc/sin(sc) factor of eqs (6)–(8) and (10) from x = 1 - cos(sc).
* ``rodrigues_terms``: eq (15)'s (1 - cos m)/m² and (1 - sin(m)/m)/m².
* ``cbrt_near_one``: the cube root in Heikkinen's geodetic conversion (``ned_pose``).

Each is checked against an evaluation that shares no code with it, over its whole range, and
at the boundary where the kernel switches to the direct formula.
"""

from __future__ import annotations

from decimal import Decimal, getcontext

import numpy as np
import pytest

from agisim_replay.core.earth import R_0, cbrt_near_one, ecef_to_geodetic, ned_pose
from agisim_replay.core.gimbal import _SERIES_X, angle_over_sin, dcm_pair_rate
from agisim_replay.core.kinematics import rodrigues_terms

ULP = 2.220446049250313e-16


def test_angle_over_sin_matches_direct_formula() -> None:
    # sc from Groves' threshold to the end of the series' range; x = 1 - cos(sc) is exact
    # (Sterbenz). The direct sc/sin(sc) with sc = arccos(c) is accurate to ~1 ulp even though
    # arccos near 1 is not: d(sc/sin sc)/d(sc) = sc/3, so arccos's error of ~1e-16/sc in sc
    # moves the factor by ~3e-17. Allow 2 ulp for the two roundings of each side.
    sc = np.geomspace(2e-5, np.arccos(1.0 - _SERIES_X) * 0.999, 20_000)
    c = np.cos(sc)
    x = 1.0 - c
    got = np.array([angle_over_sin(float(v)) for v in x])
    a = np.arccos(c)
    want = a / np.sin(a)
    assert np.max(np.abs(got / want - 1.0)) <= 2 * ULP


def test_dcm_pair_rate_is_continuous_across_the_series_boundary() -> None:
    # a rotation about z by sc on either side of x = _SERIES_X: the series branch and the
    # arccos branch must give the same rate to rounding (relative 1e-15: the rate is the
    # skew part of ΔC, ~sc, times the factor; both sides round the same ΔC)
    sc0 = float(np.arccos(1.0 - _SERIES_X))
    for sc in (sc0 * (1 - 1e-9), sc0 * (1 + 1e-9)):
        C_old = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
        C_now = (np.cos(sc), -np.sin(sc), 0.0, np.sin(sc), np.cos(sc), 0.0, 0.0, 0.0, 1.0)
        w = dcm_pair_rate(C_now, C_old, 1.0, 2e-5)
        assert abs(abs(w[2]) / sc - 1.0) < 1e-12  # recovers the angle (arccos(c) loses ~1e-16/sc)
        assert abs(w[0]) == 0.0 and abs(w[1]) == 0.0


def _decimal_terms(m: float) -> tuple[float, float]:
    """(1 - cos m)/m², (1 - sin(m)/m)/m² in 60-digit decimal arithmetic (series to convergence)."""
    getcontext().prec = 60
    x = Decimal(m)
    x2 = x * x
    one_minus_cos = Decimal(0)
    m_minus_sin = Decimal(0)
    term_c, term_s, k = x2 / 2, x * x2 / 6, 1  # x^2k / (2k)!, x^(2k+1) / (2k+1)!
    while term_c != 0 and abs(term_c) > Decimal(10) ** -80:
        sign = 1 if k % 2 == 1 else -1
        one_minus_cos += sign * term_c
        m_minus_sin += sign * term_s
        term_c = term_c * x2 / ((2 * k + 1) * (2 * k + 2))
        term_s = term_s * x2 / ((2 * k + 2) * (2 * k + 3))
        k += 1
    return float(one_minus_cos / x2), float(m_minus_sin / (x * x2))


@pytest.mark.parametrize("m", [*np.geomspace(1.0001e-8, 0.0999, 40), 0.1 * (1 - 1e-12), 0.1, 0.1 * (1 + 1e-12),
                               0.3, 0.7])
def test_rodrigues_terms_match_high_precision(m: float) -> None:
    c1, c2 = rodrigues_terms(m * m)
    w1, w2 = _decimal_terms(m)
    # series side: 2 ulp of rounding. Direct side (m >= 0.1): the cancellation of 1 - cos m and
    # 1 - sin(m)/m costs ~ulp/m² relative (2.2e-14 at m = 0.1, 4.5e-16 at 0.7)
    tol = 2 * ULP if m < 0.1 else 2 * ULP + 2 * ULP / (m * m)
    assert abs(c1 / w1 - 1.0) <= tol
    assert abs(c2 / w2 - 1.0) <= tol


def test_rodrigues_terms_zero_below_epsilon() -> None:
    # eq (14): at |alpha| <= 1e-8 the averaged DCM is the identity (both terms 0)
    assert rodrigues_terms(1e-16) == (0.0, 0.0)
    assert rodrigues_terms(0.0) == (0.0, 0.0)
    assert rodrigues_terms(1.0001e-16)[0] > 0.49


def test_cbrt_near_one_matches_libm() -> None:
    # Heikkinen's cube root, near 1 on and above the earth: two Newton steps from the series
    # leave only rounding (a few operations: allow 2 ulp of the root, which is ~1)
    t = np.concatenate([np.linspace(1.0, 1.1, 200_001), [1.0, np.nextafter(1.0, 2.0), 1.1]])
    got = np.array([cbrt_near_one(float(v)) for v in t[::50]] + [cbrt_near_one(float(v)) for v in t[-3:]])
    want = np.cbrt(np.concatenate([t[::50], t[-3:]]))
    assert np.max(np.abs(got / want - 1.0)) <= 2 * ULP


def test_ned_pose_agrees_with_the_scalar_conversion_everywhere() -> None:
    # ned_pose takes its cube root from cbrt_near_one inside [1, 1.1] and from libm outside
    # (deep inside the earth, far out): both paths must give the scalar conversion's answer.
    # Positions from 0.3 to 10 earth radii in all directions; h to 1e-9 relative to |r|
    # (a few ulps of the closed form's intermediate terms), latitude to 1e-14 rad.
    rng = np.random.default_rng(3)
    u = rng.normal(size=(4000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    r = u * (R_0 * np.geomspace(0.3, 10.0, 4000))[:, None]
    C = np.broadcast_to(np.eye(3), (4000, 3, 3))
    lat, lon, h, v_n, C_b_n = ned_pose(r, np.zeros((4000, 3)), C)
    lat_s, lon_s, h_s = ecef_to_geodetic(r)
    assert np.max(np.abs(lat - lat_s)) <= 1e-14
    np.testing.assert_array_equal(lon, lon_s)
    assert np.max(np.abs(h - h_s) / np.linalg.norm(r, axis=1)) <= 1e-15
    # C_b_n of a body aligned with ECEF is C_e_n: orthonormal rows
    assert np.max(np.abs(np.einsum("nij,nkj->nik", C_b_n, C_b_n) - np.eye(3))) <= 1e-15
