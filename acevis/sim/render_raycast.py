"""Depth + segmentation by ray casting (open3d ``RaycastingScene``) over the same triangle meshes
the SAPIEN scene holds: the fallback when no Vulkan device exists, and a cross-check.

Rays go through pixel centres with camera-frame direction ``((u - cx) / fx, (v - cy) / fy, 1)``, so
the hit parameter is the depth. The robot is never drawn.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import CameraIntrinsics, transform_points


@dataclass(frozen=True)
class MeshInstance:
    """A mesh to draw: ``label`` (> 0) reported in the segmentation, ``vertices`` (V, 3) float32
    and ``faces`` (F, 3) int32 in its own frame, placed at ``T_world_obj`` (4, 4)."""

    label: int
    vertices: NDArray[np.float32]
    faces: NDArray[np.int32]
    T_world_obj: NDArray[np.float64]


class RaycastDepthRenderer:
    """open3d ray caster; the BVH is rebuilt only when the set of meshes or their poses change."""

    name = "raycast"

    def __init__(self) -> None:
        import open3d as o3d

        self._o3d = o3d
        self._key: bytes | None = None
        self._scene: Any = None
        self._labels = np.zeros(0, dtype=np.int32)
        self._rays: dict[tuple, NDArray[np.float32]] = {}

    def _build(self, meshes: Sequence[MeshInstance]) -> None:
        h = hashlib.sha1()
        for m in meshes:
            h.update(np.int64(m.label).tobytes())
            h.update(np.ascontiguousarray(m.T_world_obj, dtype=np.float64).tobytes())
            h.update(np.ascontiguousarray(m.vertices, dtype=np.float32).tobytes())
        key = h.digest()
        if key == self._key:
            return
        o3d = self._o3d
        scene = o3d.t.geometry.RaycastingScene()
        labels = []
        for m in meshes:
            v = transform_points(m.T_world_obj, m.vertices).astype(np.float32)
            scene.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(np.asarray(m.faces, dtype=np.uint32)))
            labels.append(m.label)
        self._scene, self._labels, self._key = scene, np.asarray(labels, dtype=np.int32), key

    def _camera_rays(self, intr: CameraIntrinsics) -> NDArray[np.float32]:
        key = (intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy)
        if key not in self._rays:
            self._rays[key] = intr.pixel_rays().reshape(-1, 3).astype(np.float32)
        return self._rays[key]

    def render(self, T_world_cam: NDArray[np.float64], intr: CameraIntrinsics, near: float, far: float,
               meshes: Sequence[MeshInstance]) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
        """``depth`` (H, W) float32 metres (0 = no hit or outside [near, far]) and ``labels``
        (H, W) int32 (the hit mesh's label, 0 = none)."""
        self._build(meshes)
        H, W = intr.height, intr.width
        if not len(self._labels):
            return np.zeros((H, W), np.float32), np.zeros((H, W), np.int32)
        T = np.asarray(T_world_cam, dtype=np.float64)
        cam = self._camera_rays(intr)
        R = T[:3, :3].astype(np.float32)
        rays = np.empty((len(cam), 6), dtype=np.float32)
        rays[:, :3] = T[:3, 3]
        # world direction = R @ (x, y, 1), written out (a BLAS matmul spins threads on a busy CPU)
        rays[:, 3:] = cam[:, 0:1] * R[:, 0] + cam[:, 1:2] * R[:, 1] + R[:, 2]
        out = self._scene.cast_rays(self._o3d.core.Tensor(rays))  # type: ignore[call-overload]
        t = out["t_hit"].numpy().reshape(H, W)
        gid = out["geometry_ids"].numpy().reshape(H, W).astype(np.int64)
        hit = np.isfinite(t) & (t >= near) & (t <= far)
        depth = np.where(hit, t, 0.0).astype(np.float32)
        labels = np.zeros((H, W), dtype=np.int32)
        labels[hit] = self._labels[gid[hit]]
        return depth, labels

    def close(self) -> None:
        self._scene = None
        self._key = None
