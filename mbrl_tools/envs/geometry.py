"""Batched rotation helpers in numpy (MuJoCo conventions: quaternions are w, x, y, z).

Every function takes arrays with arbitrary leading batch dimensions.
"""

from __future__ import annotations

import numpy as np


def _product_table(rows: list[list[tuple[int, int, float]]]) -> np.ndarray:
    """[16, len(rows)] weights of the pairwise products a_i b_j in each output."""
    table = np.zeros((16, len(rows)))
    for k, terms in enumerate(rows):
        for i, j, sign in terms:
            table[4 * i + j, k] += sign
    return table


# Small batches (an environment's single state): the Hamilton product and the rotation
# matrix as linear maps of the pairwise products, one matmul instead of a dozen ufunc
# calls whose fixed cost dominates; large batches (planners) keep per-component ufuncs.
_SMALL = 512  # quaternions (the table wins below ~700 here)
_MUL = _product_table(
    [
        [(0, 0, 1), (1, 1, -1), (2, 2, -1), (3, 3, -1)],
        [(0, 1, 1), (1, 0, 1), (2, 3, 1), (3, 2, -1)],
        [(0, 2, 1), (1, 3, -1), (2, 0, 1), (3, 1, 1)],
        [(0, 3, 1), (1, 2, 1), (2, 1, -1), (3, 0, 1)],
    ]
)
_MAT = 2.0 * _product_table(
    [
        [(2, 2, -1), (3, 3, -1)],
        [(1, 2, 1), (0, 3, -1)],
        [(1, 3, 1), (0, 2, 1)],
        [(1, 2, 1), (0, 3, 1)],
        [(1, 1, -1), (3, 3, -1)],
        [(2, 3, 1), (0, 1, -1)],
        [(1, 3, 1), (0, 2, -1)],
        [(2, 3, 1), (0, 1, 1)],
        [(1, 1, -1), (2, 2, -1)],
    ]
)
_EYE = np.eye(3).reshape(9)
_CONJ = np.array([1.0, -1.0, -1.0, -1.0])


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b."""
    a, b = np.asarray(a), np.asarray(b)
    if a.size <= 4 * _SMALL and b.size <= 4 * _SMALL:
        outer = a[..., :, None] * b[..., None, :]
        return outer.reshape(outer.shape[:-2] + (16,)) @ _MUL
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), dtype=np.result_type(a, b))
    out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
    out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion)."""
    return q * _CONJ


def quat_normalize(q: np.ndarray) -> np.ndarray:
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] from unit quaternions [..., 4]."""
    q = np.asarray(q)
    if q.size <= 4 * _SMALL and q.dtype == np.float64:
        outer = q[..., :, None] * q[..., None, :]
        flat = outer.reshape(outer.shape[:-2] + (16,)) @ _MAT + _EYE
        return flat.reshape(q.shape[:-1] + (3, 3))
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3), dtype=q.dtype if q.dtype.kind == "f" else np.float64)
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def axis_angle_to_quat(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Quaternion of a rotation by `angle` [...] about unit `axis` [..., 3]."""
    half = 0.5 * np.asarray(angle)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.cross over the last axis (3-vectors), bit for bit, without its axis juggling."""
    a, b = np.asarray(a), np.asarray(b)
    out = np.empty(np.broadcast_shapes(a.shape, b.shape), dtype=np.result_type(a, b))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def rotate(mat: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """mat @ vec for batches: mat [..., 3, 3], vec [..., 3]."""
    return np.einsum("...ij,...j->...i", mat, vec)


def rotate_inverse(mat: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """mat.T @ vec: a world-frame vector expressed in the frame `mat`."""
    return np.einsum("...ji,...j->...i", mat, vec)


def in_frame(mat: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """R^T v for R given as MjData's row-major xmat [B, 9] and v [B, ..., 3].

    Written per component, summed x, y, z in order, so that the same sums in Python floats
    (an environment's single state) give the same bits (BLAS and einsum use FMA or other
    orders)."""
    rows = [
        mat[:, 3 * j : 3 * j + 3].reshape((len(mat),) + (1,) * (vec.ndim - 2) + (3,))
        for j in range(3)
    ]
    return vec[..., 0, None] * rows[0] + vec[..., 1, None] * rows[1] + vec[..., 2, None] * rows[2]


def in_frame_one(m: list[float], x: float, y: float, z: float) -> tuple[float, float, float]:
    """`in_frame` of one vector in Python floats: R^T v for R = m (xmat, 9 floats)."""
    return (
        x * m[0] + y * m[3] + z * m[6],
        x * m[1] + y * m[4] + z * m[7],
        x * m[2] + y * m[5] + z * m[8],
    )


def dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot products [B] of 3-vectors [B, 3], x + y + z in order (as in Python floats)."""
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]
