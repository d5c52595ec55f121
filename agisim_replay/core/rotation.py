"""Rotations on stacks: DCMs (N, 3, 3), Groves Euler angles, quaternions, rotation vectors.

Euler: ``C_b_n = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (active, right-handed); columns of ``rpy``
are (roll, pitch, yaw) in rad. Quaternions are ``[w, x, y, z]`` of the same body->reference
rotation (scalar first, as MAVLink and PX4 write them).
"""

from __future__ import annotations

import numpy as np

from .jit import kernel, mat9

Array = np.ndarray


def skew(v: Array) -> Array:
    """Skew-symmetric matrices [v×] of vectors ``v`` (..., 3) -> (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack(
        [np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2
    )


def rot_axis(axis: int, angle: Array) -> Array:
    """Active rotation matrices about body axis 0 (x), 1 (y) or 2 (z); angle (N,) -> (N, 3, 3)."""
    a = np.asarray(angle, dtype=float)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[..., axis, axis] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., i, j] = -s
    out[..., j, i] = s
    return out


def euler_to_dcm(rpy: Array) -> Array:
    """Groves Euler angles (..., 3) [roll, pitch, yaw] rad -> C_b_n (..., 3, 3)."""
    rpy = np.asarray(rpy, dtype=float)
    cr, sr = np.cos(rpy[..., 0]), np.sin(rpy[..., 0])
    cp, sp = np.cos(rpy[..., 1]), np.sin(rpy[..., 1])
    cy, sy = np.cos(rpy[..., 2]), np.sin(rpy[..., 2])
    C = np.empty(rpy.shape[:-1] + (3, 3))
    C[..., 0, 0] = cp * cy
    C[..., 0, 1] = -cr * sy + sr * sp * cy
    C[..., 0, 2] = sr * sy + cr * sp * cy
    C[..., 1, 0] = cp * sy
    C[..., 1, 1] = cr * cy + sr * sp * sy
    C[..., 1, 2] = -sr * cy + cr * sp * sy
    C[..., 2, 0] = -sp
    C[..., 2, 1] = sr * cp
    C[..., 2, 2] = cr * cp
    return C


def dcm_to_euler(C_b_n: Array) -> Array:
    """C_b_n (..., 3, 3) -> Groves Euler angles (..., 3) [roll, pitch, yaw] rad, yaw in (-pi, pi]."""
    C = np.asarray(C_b_n, dtype=float)
    out = np.empty(C.shape[:-2] + (3,))
    np.arctan2(C[..., 2, 1], C[..., 2, 2], out=out[..., 0])
    np.negative(np.arcsin(np.minimum(np.maximum(C[..., 2, 0], -1.0), 1.0)), out=out[..., 1])
    np.arctan2(C[..., 1, 0], C[..., 0, 0], out=out[..., 2])
    return out


def quat_to_dcm(q: Array) -> Array:
    """Unit quaternions (..., 4) [w, x, y, z] (normalised here) -> DCMs (..., 3, 3)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    C = np.empty(q.shape[:-1] + (3, 3))
    C[..., 0, 0] = 1 - 2 * (y * y + z * z)
    C[..., 0, 1] = 2 * (x * y - w * z)
    C[..., 0, 2] = 2 * (x * z + w * y)
    C[..., 1, 0] = 2 * (x * y + w * z)
    C[..., 1, 1] = 1 - 2 * (x * x + z * z)
    C[..., 1, 2] = 2 * (y * z - w * x)
    C[..., 2, 0] = 2 * (x * z - w * y)
    C[..., 2, 1] = 2 * (y * z + w * x)
    C[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return C


def dcm_to_quat(C: Array) -> Array:
    """DCMs (..., 3, 3) -> unit quaternions (..., 4) [w, x, y, z] with w >= 0.

    Shepperd's method, vectorised: per row, of the four equivalent formulas the one whose pivot
    (4w², 4x², 4y² or 4z²) is largest, so no square root nears zero.
    """
    C = np.asarray(C, dtype=float)
    flat = C.reshape(-1, 3, 3)
    n = flat.shape[0]
    m00, m11, m22 = flat[:, 0, 0], flat[:, 1, 1], flat[:, 2, 2]
    piv = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], axis=1)
    i = np.argmax(piv, axis=1)
    s = 2.0 * np.sqrt(np.maximum(piv[np.arange(n), i], 1e-300))  # 4 |q_i|
    a21 = (flat[:, 2, 1] - flat[:, 1, 2]) / s
    a02 = (flat[:, 0, 2] - flat[:, 2, 0]) / s
    a10 = (flat[:, 1, 0] - flat[:, 0, 1]) / s
    b01 = (flat[:, 0, 1] + flat[:, 1, 0]) / s
    b02 = (flat[:, 0, 2] + flat[:, 2, 0]) / s
    b12 = (flat[:, 1, 2] + flat[:, 2, 1]) / s
    q4 = s / 4.0
    q = np.stack([np.choose(i, [q4, a21, a02, a10]), np.choose(i, [a21, q4, b01, b02]),
                  np.choose(i, [a02, b01, q4, b12]), np.choose(i, [a10, b02, b12, q4])], axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q = np.where(q[:, :1] < 0, -q, q)
    return q.reshape(C.shape[:-2] + (4,))


def rotvec_to_dcm(phi: Array) -> Array:
    """Rodrigues: rotation vectors (..., 3) rad -> DCMs exp([phi×]) (..., 3, 3), small-angle safe."""
    phi = np.asarray(phi, dtype=float)
    a2 = np.sum(phi * phi, axis=-1)
    a = np.sqrt(a2)
    small = a < 1e-4
    safe = np.where(small, 1.0, a)
    s1 = np.where(small, 1.0 - a2 / 6.0 + a2 * a2 / 120.0, np.sin(safe) / safe)
    s2 = np.where(small, 0.5 - a2 / 24.0 + a2 * a2 / 720.0, (1.0 - np.cos(safe)) / (safe * safe))
    K = skew(phi)
    return np.eye(3) + s1[..., None, None] * K + s2[..., None, None] * (K @ K)


def dcm_to_rotvec(C: Array) -> Array:
    """DCMs (..., 3, 3) -> rotation vectors (..., 3) rad (log map), accurate near 0 and pi.

    SciPy's ``Rotation.from_matrix(C).as_rotvec()`` (Shepperd's quaternion, normalised, with
    w >= 0; the series below 1e-3 rad), computed in one compiled pass with the same operations
    in the same order. Matrices SciPy would first re-orthogonalise (its Gramian check, by SVD)
    or reject (determinant <= 0), or NaN, are not decided here: then SciPy itself converts
    the whole stack.
    """
    C = np.asarray(C, dtype=float)
    flat = np.ascontiguousarray(C.reshape(-1, 3, 3))
    out = np.empty((flat.shape[0], 3))
    if not _rotvec_rows(flat, out):
        from scipy.spatial.transform import Rotation

        out = Rotation.from_matrix(flat).as_rotvec()
    return out.reshape(C.shape[:-2] + (3,))


@kernel
def _rotvec_rows(C, out):  # pragma: no cover - compiled
    """:func:`dcm_to_rotvec` row by row; False (out incomplete) at the first matrix that is not
    a rotation within half of SciPy's Gramian tolerances (|G - I| <= 1e-12 + 1e-5 |I|) with a
    determinant near 1, which SciPy would orthogonalise or reject."""
    for k in range(C.shape[0]):
        c00, c01, c02, c10, c11, c12, c20, c21, c22 = mat9(C, k)
        for i in range(3):  # the Gramian C C^T
            for j in range(3):
                g = C[k, i, 0] * C[k, j, 0] + C[k, i, 1] * C[k, j, 1] + C[k, i, 2] * C[k, j, 2]
                if not abs(g - (1.0 if i == j else 0.0)) <= (0.5e-12 + 0.5e-5 if i == j else 0.5e-12):
                    return False
        det = c00 * (c11 * c22 - c12 * c21) - c01 * (c10 * c22 - c12 * c20) + c02 * (c10 * c21 - c11 * c20)
        if not det > 0.5:
            return False
        tr = c00 + c11 + c22
        choice, best = 0, c00  # argmax of (c00, c11, c22, trace), the first of equals
        if c11 > best:
            choice, best = 1, c11
        if c22 > best:
            choice, best = 2, c22
        if tr > best:
            choice = 3
        if choice == 0:
            x, y, z, w = 1 - tr + 2 * c00, c10 + c01, c20 + c02, c21 - c12
        elif choice == 1:
            y, z, x, w = 1 - tr + 2 * c11, c21 + c12, c01 + c10, c02 - c20
        elif choice == 2:
            z, x, y, w = 1 - tr + 2 * c22, c02 + c20, c12 + c21, c10 - c01
        else:
            x, y, z, w = c21 - c12, c02 - c20, c10 - c01, 1 + tr
        norm = np.sqrt(x * x + y * y + z * z + w * w)
        x, y, z, w = x / norm, y / norm, z / norm, w / norm
        if w < 0 or (w == 0 and x < 0) or (w == 0 and x == 0 and y < 0) or (w == 0 and x == 0 and y == 0 and z < 0):
            x, y, z, w = -x, -y, -z, -w  # the canonical cover: 0 <= angle <= pi
        angle = 2 * np.arctan2(np.sqrt(x * x + y * y + z * z), w)
        if angle <= 1e-3:
            angle2 = angle * angle
            scale = 2 + angle2 / 12 + 7 * angle2 * angle2 / 2880
        else:
            scale = angle / np.sin(angle / 2)
        out[k, 0], out[k, 1], out[k, 2] = scale * x, scale * y, scale * z
    return True


def cross(a: Array, b: Array) -> Array:
    """Row-wise cross product of (N, 3) arrays (or an (N, 3) array and a (3,) vector)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = ay * bz - az * by
    out[..., 1] = az * bx - ax * bz
    out[..., 2] = ax * by - ay * bx
    return out


def angle_between(a: Array, b: Array) -> Array:
    """Angle (N,) rad between the vectors a and b (N, 3): atan2(|a × b|, a · b), accurate near
    0 and pi (where arccos of the normalised dot product is not)."""
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.sum(a * b, axis=1))


def transpose(C: Array) -> Array:
    """Transpose of a stack of matrices (..., 3, 3)."""
    return np.swapaxes(C, -1, -2)


def mv(C: Array, v: Array) -> Array:
    """Stacked matrix-vector product C @ v: (N, 3, 3) x (N, 3) -> (N, 3) (also (..., 3, 3) x (..., 3));
    elementwise for (N, 3, 3) x (N, 3), as :func:`mtv`."""
    if C.ndim != 3 or v.ndim != 2:
        return np.einsum("...ij,...j->...i", C, v)
    out = np.empty(np.broadcast_shapes(C.shape[:-1], v.shape))
    v0, v1, v2 = v[:, 0], v[:, 1], v[:, 2]
    for i in range(3):
        out[:, i] = C[:, i, 0] * v0 + C[:, i, 1] * v1 + C[:, i, 2] * v2
    return out


def mtv(C: Array, v: Array) -> Array:
    """Stacked transposed product C^T @ v: (N, 3, 3) x (N, 3) -> (N, 3) (also (..., 3, 3) x (..., 3)).
    For (N, 3, 3) x (N, 3), plain elementwise products: no einsum/BLAS path, whose rounding can
    depend on the array's length or alignment, so a row's result does not depend on N."""
    if C.ndim != 3 or v.ndim != 2:
        return np.einsum("...ji,...j->...i", C, v)
    out = np.empty(np.broadcast_shapes(C.shape[:-1], v.shape))
    v0, v1, v2 = v[:, 0], v[:, 1], v[:, 2]
    for i in range(3):
        out[:, i] = C[:, 0, i] * v0 + C[:, 1, i] * v1 + C[:, 2, i] * v2
    return out
