"""Display geometry shared by the Rerun and MCAP writers: gripper and frustum line shapes.

All shapes are batched numpy (no per-grasp Python loops); colours are in :mod:`acevis.record.palette`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import CameraIntrinsics, transform_points
from acevis.core.gripper import PANDA_GRIPPER, GripperGeometry

SEGMENTS_PER_GRASP = 4
"""Line segments in :func:`gripper_segments` per grasp: two fingers, the palm bar, the approach stub."""


def gripper_segments(
    poses: NDArray[np.floating], widths: NDArray[np.floating], gripper: GripperGeometry = PANDA_GRIPPER,
    stub: float = 0.04,
) -> NDArray[np.float64]:
    """World line segments ``(N, 4, 2, 3)`` of a parallel gripper per grasp.

    poses: ``T_world_grasp`` (N, 4, 4) (grasp frame: +z approach, +y closing axis); widths (N,)
    metres. Segments: the two fingers (root to tip, at ``y = +-width / 2``), the palm bar joining
    the finger roots, and an approach stub of length ``stub`` behind the palm.
    """
    poses = np.asarray(poses, np.float64).reshape(-1, 4, 4)
    w = np.asarray(widths, np.float64).reshape(-1) / 2.0
    n = len(poses)
    z0, z1 = gripper.finger_root_z, gripper.tip_offset
    zero = np.zeros(n)
    pts = np.stack([
        np.stack([zero, w, np.full(n, z0)], -1), np.stack([zero, w, np.full(n, z1)], -1),      # finger +y
        np.stack([zero, -w, np.full(n, z0)], -1), np.stack([zero, -w, np.full(n, z1)], -1),    # finger -y
        np.stack([zero, -w, np.full(n, z0)], -1), np.stack([zero, w, np.full(n, z0)], -1),     # palm bar
        np.stack([zero, zero, np.full(n, z0 - stub)], -1), np.stack([zero, zero, np.full(n, z0)], -1),  # stub
    ], 1)  # (N, 8, 3) grasp frame
    world = transform_points(poses, pts)
    return world.reshape(n, SEGMENTS_PER_GRASP, 2, 3)


def frustum_segments(T_world_cam: NDArray[np.floating], intrinsics: CameraIntrinsics, depth: float = 0.04
                     ) -> NDArray[np.float64]:
    """World line segments ``(K, 8, 2, 3)`` of camera frustums: 4 apex-to-corner edges and the
    image rectangle at ``depth`` metres along the optical axis (OpenCV camera axes)."""
    T = np.asarray(T_world_cam, np.float64).reshape(-1, 4, 4)
    W, H = intrinsics.width, intrinsics.height
    uv = np.array([[-0.5, -0.5], [W - 0.5, -0.5], [W - 0.5, H - 0.5], [-0.5, H - 0.5]])
    corners = np.stack([(uv[:, 0] - intrinsics.cx) / intrinsics.fx * depth,
                        (uv[:, 1] - intrinsics.cy) / intrinsics.fy * depth, np.full(4, depth)], -1)
    apex = np.zeros(3)
    seg = np.concatenate([
        np.stack([np.broadcast_to(apex, (4, 3)), corners], 1),
        np.stack([corners, np.roll(corners, -1, 0)], 1),
    ])  # (8, 2, 3) camera frame
    world = transform_points(T, np.broadcast_to(seg.reshape(16, 3), (len(T), 16, 3)))
    return world.reshape(len(T), 8, 2, 3)
