"""Quaternions (x, y, z, w) <-> rotation matrices and pose interpolation, batched numpy."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def matrix_to_quaternion(R: NDArray[np.floating]) -> NDArray[np.float64]:
    """Unit quaternions ``(..., 4)`` as (x, y, z, w), w >= 0, of rotations ``(..., 3, 3)``.

    Shepperd's method (numerically stable for every rotation)."""
    R = np.asarray(R, np.float64)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    cands = np.stack([
        np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1], 1 + tr], -1),
        np.stack([1 + m00 - m11 - m22, R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0],
                  R[..., 2, 1] - R[..., 1, 2]], -1),
        np.stack([R[..., 0, 1] + R[..., 1, 0], 1 - m00 + m11 - m22, R[..., 1, 2] + R[..., 2, 1],
                  R[..., 0, 2] - R[..., 2, 0]], -1),
        np.stack([R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1], 1 - m00 - m11 + m22,
                  R[..., 1, 0] - R[..., 0, 1]], -1),
    ], -2)  # (..., 4, 4): row k is 4 * q_k * q (in x, y, z, w order) up to scale
    k = np.argmax(np.stack([tr, m00, m11, m22], -1), -1)
    q = np.take_along_axis(cands, k[..., None, None], -2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0, -q, q)


def quaternion_to_matrix(q: NDArray[np.floating]) -> NDArray[np.float64]:
    """Rotations ``(..., 3, 3)`` of quaternions ``(..., 4)`` (x, y, z, w; normalised here)."""
    q = np.asarray(q, np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def slerp(q0: NDArray[np.floating], q1: NDArray[np.floating], a: float) -> NDArray[np.float64]:
    """Spherical interpolation between unit quaternions (x, y, z, w) at fraction ``a`` in [0, 1]."""
    q0 = np.asarray(q0, np.float64)
    q1 = np.asarray(q1, np.float64)
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + a * (q1 - q0)
        return q / np.linalg.norm(q)
    th = np.arccos(np.clip(d, -1.0, 1.0))
    return (np.sin((1 - a) * th) * q0 + np.sin(a * th) * q1) / np.sin(th)
