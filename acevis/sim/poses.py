"""Conversions between acevis 4x4 poses and SAPIEN poses / camera frames.

SAPIEN's camera entity looks along its local +x with +z up; acevis cameras use OpenCV axes
(+z forward, +y down). ``T_world_sapiencam = T_world_cam @ T_CV_SAPIEN``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

T_CV_SAPIEN = np.array(
    [[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)
"""The SAPIEN camera frame (x forward, y left, z up) expressed in the OpenCV camera frame."""


def to_sapien(T: NDArray[np.floating]) -> Any:
    """``sapien.Pose`` of a (4, 4) rigid transform."""
    import sapien

    return sapien.Pose(np.asarray(T, dtype=np.float64).astype(np.float32))


def from_sapien(pose: Any) -> NDArray[np.float64]:
    """(4, 4) float64 matrix of a ``sapien.Pose``."""
    return np.asarray(pose.to_transformation_matrix(), dtype=np.float64)


def rpy_deg_pose(xyz: tuple[float, ...], rpy_deg: tuple[float, ...]) -> NDArray[np.float64]:
    """(4, 4) pose from a translation and roll/pitch/yaw in degrees (static x, y, z axes)."""
    from transforms3d.euler import euler2mat

    T = np.eye(4)
    T[:3, :3] = euler2mat(*np.deg2rad(np.asarray(rpy_deg, dtype=np.float64)), "sxyz")
    T[:3, 3] = np.asarray(xyz, dtype=np.float64)
    return T


def rot_z(angle: float) -> NDArray[np.float64]:
    """(4, 4) rotation by ``angle`` radians about the local z axis."""
    c, s = np.cos(angle), np.sin(angle)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def trans(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> NDArray[np.float64]:
    """(4, 4) pure translation."""
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def pose_error(T_a: NDArray[np.floating], T_b: NDArray[np.floating]) -> tuple[float, float]:
    """(position error m, rotation error rad) between two (4, 4) poses."""
    T_a, T_b = np.asarray(T_a, float), np.asarray(T_b, float)
    dp = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    R = T_a[:3, :3].T @ T_b[:3, :3]
    ang = float(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)))
    return dp, ang
