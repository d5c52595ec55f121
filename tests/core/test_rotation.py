"""rotation.dcm_to_rotvec against SciPy's Rotation (an implementation nobody here wrote)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from agisim_replay.core.rotation import dcm_to_rotvec


def _matrices() -> np.ndarray:
    rng = np.random.default_rng(7)
    sets = [Rotation.random(20000, random_state=1).as_matrix()]
    for scale in (1e-9, 1e-6, 9e-4, 1.1e-3, 0.3):  # both sides of the 1e-3 rad series switch
        sets.append(Rotation.from_rotvec(rng.normal(size=(5000, 3)) * scale).as_matrix())
    axis = rng.normal(size=(5000, 3))
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    sets.append(Rotation.from_rotvec(axis * (np.pi - rng.uniform(0.0, 1e-3, (5000, 1)))).as_matrix())  # near pi
    sets.append(np.array([np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])]))
    return np.concatenate(sets)


def test_rotation_vectors_agree_with_scipy() -> None:
    C = _matrices()
    ours, scipy = dcm_to_rotvec(C), Rotation.from_matrix(C).as_rotvec()
    # the same algorithm (Shepperd's quaternion, canonical w >= 0, the small-angle series) in
    # the same order: equal to the bit with SciPy 1.17; 1e-15 rad (a few ulp of pi) leaves room
    # for a SciPy that rounds one step differently, and catches any formula slip (>= 1e-12)
    np.testing.assert_allclose(ours, scipy, rtol=0, atol=1e-15)
    # and the log map is right: the vectors rebuild the matrices
    np.testing.assert_allclose(Rotation.from_rotvec(ours).as_matrix(), C, rtol=0, atol=1e-12)


def test_shapes_and_what_scipy_decides() -> None:
    C = Rotation.random(6, random_state=2).as_matrix().reshape(2, 3, 3, 3)
    assert dcm_to_rotvec(C).shape == (2, 3, 3)
    assert dcm_to_rotvec(C[0, 0]).shape == (3,)
    # not orthogonal: SciPy orthogonalises it first (by SVD) — the result is SciPy's
    skewed = np.eye(3) + np.array([[0.0, 1e-3, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 2e-3]])
    assert np.array_equal(dcm_to_rotvec(skewed[None]), Rotation.from_matrix(skewed[None]).as_rotvec())
    with pytest.raises(ValueError, match="determinant"):  # a reflection: SciPy's error
        dcm_to_rotvec(np.diag([1.0, 1.0, -1.0])[None])
