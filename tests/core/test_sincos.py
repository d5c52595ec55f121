"""The core's vectorised sin/cos (agisim_replay.core.jit.sincos) against libm (numpy).

The kernels take sin and cos of positions, attitudes and joint angles from this pass, so its
error budget is the core's: the tests hold it to 2.3e-16 absolute (the fdlibm kernels with a
three-part Cody–Waite reduction are within 2 ulp of the true value over the reduction's
range; libm is within 1 ulp, so the two differ by at most ~2 ulp of 1).
"""

from __future__ import annotations

import numpy as np
import pytest

from agisim_replay.core.jit import sincos

ABS_TOL = 2.3e-16  # ~2 ulp of 1.0 (ulp(1) = 2.2e-16)


@pytest.mark.parametrize("scale", [1e-6, 1.0, np.pi, 50.0, 4000.0, 99_000.0])
def test_matches_libm(scale: float) -> None:
    x = np.random.default_rng(7).uniform(-scale, scale, 400_000)
    s, c = sincos(x)
    assert np.max(np.abs(s - np.sin(x))) <= ABS_TOL
    assert np.max(np.abs(c - np.cos(x))) <= ABS_TOL
    # identities the kernels rely on (unit DCM rows)
    assert np.max(np.abs(s * s + c * c - 1.0)) <= 4.5e-16


def test_quadrant_edges_and_small_angles() -> None:
    k = np.arange(-2000, 2001)
    edges = np.concatenate([k * (np.pi / 4), k * (np.pi / 2), np.nextafter(k * (np.pi / 2), np.inf),
                            np.nextafter(k * (np.pi / 2), -np.inf)])
    small = np.array([0.0, -0.0, 1e-300, -1e-300, 5e-324, 1e-8, -1e-8])
    for x in (edges, small):
        s, c = sincos(x)
        assert np.max(np.abs(s - np.sin(x))) <= ABS_TOL
        assert np.max(np.abs(c - np.cos(x))) <= ABS_TOL
    s, _ = sincos(small)
    np.testing.assert_array_equal(s[:4], np.sin(small[:4]))  # tiny arguments: sin x == x exactly


def test_large_and_non_finite_fall_back_to_libm() -> None:
    x = np.array([1e5, -1e5, 3.7e6, 1e300, np.inf, -np.inf, np.nan])
    s, c = sincos(x)
    with np.errstate(invalid="ignore"):
        np.testing.assert_array_equal(s, np.sin(x))
        np.testing.assert_array_equal(c, np.cos(x))


def test_shapes_and_layout() -> None:
    x = np.random.default_rng(3).normal(size=(40, 3))[:, ::-1]  # a non-contiguous view
    s, c = sincos(x)
    assert s.shape == c.shape == (40, 3) and s.flags.c_contiguous
    np.testing.assert_allclose(s, np.sin(x), rtol=0, atol=ABS_TOL)
    np.testing.assert_allclose(c, np.cos(x), rtol=0, atol=ABS_TOL)
    s0, c0 = sincos(0.5)
    assert s0.shape == () and abs(float(s0) - np.sin(0.5)) <= ABS_TOL and abs(float(c0) - np.cos(0.5)) <= ABS_TOL
