"""Depth + segmentation from SAPIEN's Vulkan renderer (lavapipe on CPU), minimal shader.

One free camera entity per distinct intrinsics lives in the shared scene; each render moves it to
``T_world_cam`` (OpenCV axes), renders, and reads the ``GbufferDepth`` and ``PositionSegmentation``
pictures (every ``take_picture`` is followed by reading them: a scene dropped with an unread
picture crashes in ``Scene.__del__``). Depth: ``n f / (f - g (f - n))`` for the normalised depth
``g``, 0 where nothing was hit (``g >= 1``) or outside [near, far].
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import CameraIntrinsics
from acevis.sim.poses import T_CV_SAPIEN, to_sapien


class VulkanDepthRenderer:
    """Renders the shared scene's visible bodies; segmentation is SAPIEN's per-entity id."""

    name = "vulkan"

    def __init__(self, scene: Any) -> None:
        self.scene = scene
        self._cameras: dict[tuple, tuple[Any, Any]] = {}

    def _camera(self, intr: CameraIntrinsics, near: float, far: float) -> Any:
        import sapien

        key = (intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy, near, far)
        if key not in self._cameras:
            entity = sapien.Entity()
            entity.set_name(f"acevis_depth_camera_{intr.width}x{intr.height}")
            cam = sapien.render.RenderCameraComponent(intr.width, intr.height)
            # SAPIEN's principal point is in continuous pixel coordinates (pixel u spans [u, u+1]);
            # acevis puts pixel u's centre at u, hence +0.5.
            cam.set_perspective_parameters(near, far, intr.fx, intr.fy, intr.cx + 0.5, intr.cy + 0.5, 0.0)
            entity.add_component(cam)
            self.scene.add_entity(entity)
            self._cameras[key] = (entity, cam)
        return self._cameras[key][1]

    def render(self, T_world_cam: NDArray[np.float64], intr: CameraIntrinsics, near: float, far: float,
               segmentation: bool = True) -> tuple[NDArray[np.float32], NDArray[np.int32] | None]:
        """``depth`` (H, W) float32 metres and the per-pixel SAPIEN entity id (H, W) int32 (0 = none),
        or None without ``segmentation`` (saves reading a second picture)."""
        cam = self._camera(intr, near, far)
        cam.entity.set_pose(to_sapien(np.asarray(T_world_cam, dtype=np.float64) @ T_CV_SAPIEN))
        self.scene.update_render()
        cam.take_picture()
        g = np.asarray(cam.get_picture("GbufferDepth"), dtype=np.float32).reshape(intr.height, intr.width)
        seg = cam.get_picture("PositionSegmentation")[..., 3].astype(np.int32) if segmentation else None
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.float32(near * far) / (np.float32(far) - g * np.float32(far - near))
        miss = (g >= 1.0) | ~np.isfinite(depth) | (depth < near) | (depth > far)
        depth[miss] = 0.0
        if seg is not None:
            seg[miss] = 0
        return depth.astype(np.float32, copy=False), seg

    def close(self) -> None:
        for entity, _cam in self._cameras.values():
            self.scene.remove_entity(entity)
        self._cameras.clear()
