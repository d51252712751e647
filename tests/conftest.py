"""Shared fixtures: small analytic scenes rendered without a simulator."""

from __future__ import annotations

import numpy as np
import pytest

from acevis.core.geometry import Bbox, CameraIntrinsics, look_at


def render_sphere_on_plane(
    intr: CameraIntrinsics, T_world_cam: np.ndarray, center: np.ndarray, radius: float, plane_z: float = 0.0
) -> np.ndarray:
    """Exact depth (H, W) float32 metres of a sphere resting above the plane z = plane_z."""
    rays = intr.pixel_rays().reshape(-1, 3)
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    dirs = rays @ R.T  # world directions with camera z = 1 (depth = ray parameter)
    oc = t - center
    a = np.sum(dirs * dirs, 1)
    b = 2 * dirs @ oc
    c = oc @ oc - radius**2
    disc = b * b - 4 * a * c
    s_sphere = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
    s_sphere = np.where(s_sphere > 0, s_sphere, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        s_plane = (plane_z - t[2]) / dirs[:, 2]
    s_plane = np.where(s_plane > 0, s_plane, np.inf)
    s = np.minimum(s_sphere, s_plane)
    s[~np.isfinite(s)] = 0.0
    return s.reshape(intr.height, intr.width).astype(np.float32)


@pytest.fixture
def small_camera() -> CameraIntrinsics:
    return CameraIntrinsics.from_fov(160, 120, 42.5)


@pytest.fixture
def sphere_scene():
    """A 4 cm sphere on a table at z = 0; its bbox; a helper to render it."""
    center = np.array([0.5, 0.0, 0.04])
    radius = 0.04
    bbox = Bbox.from_arrays(center - radius, center + radius)

    def render(intr: CameraIntrinsics, T_world_cam: np.ndarray) -> np.ndarray:
        return render_sphere_on_plane(intr, T_world_cam, center, radius)

    return center, radius, bbox, render


@pytest.fixture
def front_pose():
    return look_at([0.2, 0.0, 0.35], [0.5, 0.0, 0.04])


def observed_sphere(eye=(0.2, 0.0, 0.35)):
    """``(bbox, intr, vol, T0)``: a 4 cm sphere at (0.5, 0, 0.04) seen once from ``eye`` at 160x120."""
    from acevis.core.geometry import Bbox, look_at, task_frame_for_bbox
    from acevis.core.tsdf import TSDFVolume

    centre = np.array([0.5, 0.0, 0.04])
    bbox = Bbox.from_arrays(centre - 0.04, centre + 0.04)
    intr = CameraIntrinsics.from_fov(160, 120, 42.5)
    vol = TSDFVolume(task_frame_for_bbox(bbox))
    T0 = look_at(list(eye), centre)
    vol.integrate(render_sphere_on_plane(intr, T0, centre, 0.04), intr, T0)
    return bbox, intr, vol, T0
