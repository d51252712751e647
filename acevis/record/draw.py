"""Display geometry shared by the Rerun and MCAP writers: gripper and frustum line shapes, colours.

All shapes are batched numpy (no per-grasp Python loops). Colours are ``(N, 4)`` uint8 RGBA.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import CameraIntrinsics, transform_points
from acevis.core.gripper import PANDA_GRIPPER, GripperGeometry

SEGMENTS_PER_GRASP = 4
"""Line segments in :func:`gripper_segments` per grasp: two fingers, the palm bar, the approach stub."""

CHOSEN_RGBA = np.array([255, 0, 255, 255], np.uint8)
"""Colour of the chosen next view (magenta)."""
BEST_GRASP_RGBA = np.array([0, 200, 255, 255], np.uint8)
"""Colour of the best grasp (cyan)."""
UNREACHABLE_RGBA = np.array([128, 128, 128, 160], np.uint8)
"""Colour of unreachable candidate views (grey)."""
TARGET_RGBA = np.array([255, 140, 0, 255], np.uint8)
"""Colour of the target object and its bbox (orange)."""
OBJECT_RGBA = np.array([170, 170, 190, 255], np.uint8)
"""Colour of the other scene objects."""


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


_VIRIDIS = np.array([
    [68, 1, 84], [72, 40, 120], [62, 74, 137], [49, 104, 142], [38, 130, 142],
    [31, 158, 137], [53, 183, 121], [109, 205, 89], [180, 222, 44], [253, 231, 37],
], np.float64)
_RDYLGN = np.array([[215, 48, 39], [252, 141, 89], [254, 224, 139], [217, 239, 139], [145, 207, 96], [26, 152, 80]],
                   np.float64)


def _ramp(values: NDArray[np.floating], table: NDArray[np.float64], alpha: int = 255) -> NDArray[np.uint8]:
    v = np.clip(np.nan_to_num(np.asarray(values, np.float64), nan=0.0), 0.0, 1.0)
    x = np.linspace(0.0, 1.0, len(table))
    rgb = np.stack([np.interp(v, x, table[:, c]) for c in range(3)], -1)
    out = np.empty(v.shape + (4,), np.uint8)
    out[..., :3] = np.round(rgb).astype(np.uint8)
    out[..., 3] = alpha
    return out


def viridis(values: NDArray[np.floating], alpha: int = 255) -> NDArray[np.uint8]:
    """RGBA ``(..., 4)`` uint8 for ``values`` in [0, 1] (clipped; NaN -> 0)."""
    return _ramp(values, _VIRIDIS, alpha)


def quality_colors(q: NDArray[np.floating]) -> NDArray[np.uint8]:
    """Red (0) - yellow - green (1) RGBA for grasp qualities in [0, 1]."""
    return _ramp(q, _RDYLGN)


def normalized(scores: NDArray[np.floating]) -> NDArray[np.float64]:
    """Min-max normalise finite scores to [0, 1] (all equal -> 1; non-finite -> 0)."""
    s = np.asarray(scores, np.float64)
    ok = np.isfinite(s)
    out = np.zeros_like(s)
    if ok.any():
        lo, hi = s[ok].min(), s[ok].max()
        out[ok] = (s[ok] - lo) / (hi - lo) if hi > lo else 1.0
    return out


def score_colors(scores: NDArray[np.floating], reachable: NDArray[np.bool_]) -> NDArray[np.uint8]:
    """Candidate colours: viridis of the normalised score, grey when unreachable."""
    c = viridis(normalized(scores))
    c[~np.asarray(reachable, bool)] = UNREACHABLE_RGBA
    return c


def quality_map_rgba(qmap: NDArray[np.floating]) -> NDArray[np.uint8]:
    """An (h, w) quality map in [0, 1] as an (h, w, 4) image; NaN (no grasp projects) is transparent."""
    q = np.asarray(qmap, np.float64)
    img = quality_colors(q)
    img[~np.isfinite(q), 3] = 0
    return img
