"""Display geometry for the viewer, batched numpy: poses as (wxyz, position), gripper boxes,
bbox edges, frustum parameters, fused point clouds.

Frames: every pose is ``T_world_x`` (4, 4) float64. Viser's cameras and frustums use OpenCV axes
(+z forward, +y down) like acevis, so a camera pose goes to viser unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import Bbox, CameraIntrinsics, depth_to_points, make_pose, transform_points
from acevis.core.gripper import PANDA_GRIPPER, GripperGeometry
from acevis.record.transforms import matrix_to_quaternion, quaternion_to_matrix


def matrix_to_wxyz(R: NDArray[np.floating]) -> NDArray[np.float64]:
    """Unit quaternions ``(..., 4)`` (w, x, y, z; w >= 0) of rotations ``(..., 3, 3)`` (viser's order
    of :func:`acevis.record.transforms.matrix_to_quaternion`)."""
    return np.roll(matrix_to_quaternion(R), 1, axis=-1)


def wxyz_to_matrix(wxyz: NDArray[np.floating]) -> NDArray[np.float64]:
    """Rotations ``(..., 3, 3)`` of quaternions ``(..., 4)`` (w, x, y, z; normalised here)."""
    return quaternion_to_matrix(np.roll(np.asarray(wxyz, dtype=np.float64), -1, axis=-1))


def pose_to_viser(T: NDArray[np.floating]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(wxyz (..., 4), position (..., 3))`` of poses ``(..., 4, 4)``."""
    T = np.asarray(T, dtype=np.float64)
    return matrix_to_wxyz(T[..., :3, :3]), np.array(T[..., :3, 3], dtype=np.float64)


def viser_to_pose(wxyz: NDArray[np.floating], position: NDArray[np.floating]) -> NDArray[np.float64]:
    """The pose ``(4, 4)`` of a viser node / camera (``wxyz``, ``position``)."""
    return make_pose(wxyz_to_matrix(wxyz), np.asarray(position, dtype=np.float64))


def frustum_params(intrinsics: CameraIntrinsics) -> tuple[float, float]:
    """``(fov_y radians, aspect width / height)`` for viser's camera frustums."""
    return intrinsics.fov_y, intrinsics.width / intrinsics.height


# ---------------------------------------------------------------------------------------------
# boxes: grippers and bboxes

UNIT_BOX_VERTICES = np.array(
    [[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)], np.float32
)
"""Corners (8, 3) of a unit cube centred at the origin (index = 4 x + 2 y + z bits)."""
UNIT_BOX_FACES = np.array(
    [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
     [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], np.uint32
)
"""Outward-facing triangles (12, 3) of :data:`UNIT_BOX_VERTICES`."""

BOXES_PER_GRASP = 4
"""Boxes drawn per grasp: the two fingers, the bar joining their roots, the approach stem."""


@dataclass
class BoxInstances:
    """Instances of the unit box: ``wxyz`` (M, 4), ``positions`` (M, 3), ``scales`` (M, 3)
    (full extents, metres), ``owner`` (M,) index of the grasp each box belongs to."""

    wxyz: NDArray[np.float64]
    positions: NDArray[np.float64]
    scales: NDArray[np.float64]
    owner: NDArray[np.intp]

    def __len__(self) -> int:
        return len(self.positions)


def gripper_boxes(poses: NDArray[np.floating], widths: NDArray[np.floating],
                  gripper: GripperGeometry = PANDA_GRIPPER, thin: float = 1.0, stem: float = 0.04) -> BoxInstances:
    """Boxes (:data:`BOXES_PER_GRASP` per grasp) drawing parallel grippers.

    poses: ``T_world_grasp`` (N, 4, 4) (grasp frame: +z approach, +y closing axis, origin between
    the finger pads); widths (N,) metres. ``thin`` scales the finger/bar cross-sections (e.g. 0.5
    for many small grippers). Boxes of grasp ``n`` are ``[4n, 4n + 4)``.
    """
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    w = np.clip(np.asarray(widths, dtype=np.float64).reshape(-1), 0.0, gripper.max_width)
    n = len(poses)
    t = gripper.finger_thickness * thin
    fw = gripper.finger_width * thin
    L = gripper.finger_length
    zc = gripper.tip_offset - L / 2
    z0 = gripper.finger_root_z
    yc = w / 2 + t / 2
    zero, one = np.zeros(n), np.ones(n)
    centres = np.stack([
        np.stack([zero, yc, zc * one], -1),
        np.stack([zero, -yc, zc * one], -1),
        np.stack([zero, zero, (z0 - t / 2) * one], -1),
        np.stack([zero, zero, (z0 - t - stem / 2) * one], -1),
    ], 1)  # (N, 4, 3) grasp frame
    sizes = np.stack([
        np.stack([fw * one, t * one, L * one], -1),
        np.stack([fw * one, t * one, L * one], -1),
        np.stack([fw * one, w + 2 * t, t * one], -1),
        np.stack([t * one, t * one, stem * one], -1),
    ], 1)
    world = transform_points(poses, centres)  # (N, 4, 3)
    q = np.repeat(matrix_to_wxyz(poses[:, :3, :3])[:, None], BOXES_PER_GRASP, 1)
    return BoxInstances(q.reshape(-1, 4), world.reshape(-1, 3), sizes.reshape(-1, 3),
                        np.repeat(np.arange(n), BOXES_PER_GRASP))


def gripper_mesh(pose: NDArray[np.floating], width: float, gripper: GripperGeometry = PANDA_GRIPPER,
                 thin: float = 1.0) -> tuple[NDArray[np.float32], NDArray[np.uint32]]:
    """One gripper as a single triangle mesh ``(vertices (32, 3) world, faces (48, 3))``."""
    boxes = gripper_boxes(np.asarray(pose)[None], np.array([width]), gripper, thin)
    R = wxyz_to_matrix(boxes.wxyz)  # (4, 3, 3)
    local = UNIT_BOX_VERTICES[None].astype(np.float64) * boxes.scales[:, None]  # (4, 8, 3)
    verts = np.einsum("bij,bvj->bvi", R, local) + boxes.positions[:, None]
    faces = UNIT_BOX_FACES[None] + (8 * np.arange(len(R), dtype=np.uint32))[:, None, None]
    return verts.reshape(-1, 3).astype(np.float32), faces.reshape(-1, 3).astype(np.uint32)


BOX_EDGES = np.array([[0, 1], [2, 3], [4, 5], [6, 7], [0, 2], [1, 3], [4, 6], [5, 7], [0, 4], [1, 5], [2, 6], [3, 7]])
"""The 12 edges of :meth:`Bbox.corners` (corner index = 4 i + 2 j + k)."""


def bbox_segments(bbox: Bbox) -> NDArray[np.float64]:
    """Edges ``(12, 2, 3)`` of an axis-aligned box."""
    return bbox.corners()[BOX_EDGES]


def cube_segments(T_world_cube: NDArray[np.floating], size: float) -> NDArray[np.float64]:
    """Edges ``(12, 2, 3)`` of the cube ``[0, size]^3`` in frame ``T_world_cube`` (the TSDF volume)."""
    corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], np.float64) * size
    return transform_points(np.asarray(T_world_cube, np.float64), corners)[BOX_EDGES]


# ---------------------------------------------------------------------------------------------
# fused point cloud

def fused_cloud(depths: list[NDArray[np.floating]], intrinsics: list[CameraIntrinsics],
                poses: list[NDArray[np.floating]], keep_lo: NDArray[np.floating] | None = None,
                keep_hi: NDArray[np.floating] | None = None, max_points: int = 60_000,
                seed: int = 0) -> tuple[NDArray[np.float32], NDArray[np.intp]]:
    """World points ``(N, 3)`` back-projected from depth images and the index ``(N,)`` of the view
    each came from; points outside ``[keep_lo, keep_hi]`` are dropped and at most ``max_points``
    are kept (the same random subset for the same inputs and ``seed``)."""
    pts_all, src_all = [], []
    per_view = max(1, max_points // max(len(depths), 1))
    rng = np.random.default_rng(seed)
    for i, (d, intr, T) in enumerate(zip(depths, intrinsics, poses, strict=True)):
        stride = max(1, int(np.sqrt(d.size / (4.0 * per_view))))
        p = depth_to_points(d, intr, T, stride=stride)
        if keep_lo is not None and keep_hi is not None:
            p = p[np.all((p >= keep_lo) & (p <= keep_hi), axis=1)]
        if len(p) > per_view:
            p = p[rng.choice(len(p), per_view, replace=False)]
        pts_all.append(p)
        src_all.append(np.full(len(p), i, np.intp))
    if not pts_all:
        return np.zeros((0, 3), np.float32), np.zeros(0, np.intp)
    return np.concatenate(pts_all).astype(np.float32), np.concatenate(src_all)
