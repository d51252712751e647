"""Analytic test scene for the detector, ray casting and information gain: an axis-aligned box
standing on the table z = 0, rendered exactly (ray-slab intersection), fused into a TSDF."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from acevis.core.geometry import Bbox, CameraIntrinsics, look_at, task_frame_for_bbox
from acevis.core.tsdf import TSDFVolume
from acevis.core.views import sphere_views


def render_box_on_plane(
    intr: CameraIntrinsics, T_world_cam: np.ndarray, lo: np.ndarray, hi: np.ndarray, plane_z: float | None = 0.0
) -> np.ndarray:
    """Exact z-depth (H, W) float32 metres of the box [lo, hi] (world, axis-aligned) above the
    plane z = plane_z (no plane when None); 0 where a ray hits nothing."""
    return render_boxes_on_plane(intr, T_world_cam, [(lo, hi)], plane_z)


def render_boxes_on_plane(
    intr: CameraIntrinsics, T_world_cam: np.ndarray, boxes: list[tuple[np.ndarray, np.ndarray]],
    plane_z: float | None = 0.0,
) -> np.ndarray:
    """Exact z-depth (H, W) float32 metres of axis-aligned boxes ``[(lo (3,), hi (3,)), ...]`` (world)
    above the plane z = plane_z (no plane when None); 0 where a ray hits nothing."""
    rays = intr.pixel_rays().reshape(-1, 3)
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    d = rays @ R.T  # world directions with camera z = 1, so the ray parameter is the z-depth
    s = np.full(len(d), np.inf)
    for lo, hi in boxes:
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            t0 = (np.asarray(lo) - t) * inv
            t1 = (np.asarray(hi) - t) * inv
        tn = np.nanmax(np.minimum(t0, t1), axis=1)
        tf = np.nanmin(np.maximum(t0, t1), axis=1)
        s = np.minimum(s, np.where((tn <= tf) & (tn > 0), tn, np.inf))
    if plane_z is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            s_plane = (plane_z - t[2]) / d[:, 2]
        s = np.minimum(s, np.where(s_plane > 0, s_plane, np.inf))
    s[~np.isfinite(s)] = 0.0
    return s.reshape(intr.height, intr.width).astype(np.float32)


class BoxScene:
    """A ``size`` box (x, y, z metres) standing on z = 0 at ``xy``; its bbox and task frame.

    ``neighbours``: more boxes ``[(size (3,), xy (2,)), ...]`` standing on the table (rendered, not
    the target); ``boxes`` lists all of them as (lo, hi), the target first.
    """

    def __init__(self, size=(0.05, 0.035, 0.08), xy=(0.5, 0.0), intr: CameraIntrinsics | None = None,
                 neighbours: Sequence[tuple[tuple[float, float, float], tuple[float, float]]] = ()):
        self.size = np.asarray(size, dtype=np.float64)
        self.lo = np.array([xy[0] - size[0] / 2, xy[1] - size[1] / 2, 0.0])
        self.hi = np.array([xy[0] + size[0] / 2, xy[1] + size[1] / 2, size[2]])
        self.bbox = Bbox.from_arrays(self.lo, self.hi)
        self.center = self.bbox.center
        self.T_world_task = task_frame_for_bbox(self.bbox)
        self.intr = intr or CameraIntrinsics.from_fov(160, 120, 42.5)
        self.boxes = [(self.lo, self.hi)]
        for n_size, n_xy in neighbours:
            extent = np.asarray(n_size, dtype=np.float64)
            lo = np.array([n_xy[0] - extent[0] / 2, n_xy[1] - extent[1] / 2, 0.0])
            self.boxes.append((lo, lo + extent))

    def render(self, T_world_cam: np.ndarray, intr: CameraIntrinsics | None = None) -> np.ndarray:
        return render_boxes_on_plane(intr or self.intr, T_world_cam, self.boxes)

    def all_round_views(self, radius: float = 0.4) -> np.ndarray:
        """Top view plus two rings (polar 35 and 65 deg, 8 azimuths each): (17, 4, 4)."""
        ring = sphere_views(self.center, radius, (35.0, 65.0), 8, 22.5)
        top = look_at(self.center + np.array([0.0, 0.0, radius]), self.center)
        return np.concatenate([top[None], ring])

    def side_view(self, azimuth_deg: float = 180.0, polar_deg: float = 60.0, radius: float = 0.4) -> np.ndarray:
        """One view from ``azimuth_deg`` (180: from -x) at ``polar_deg`` from the vertical (4, 4)."""
        return sphere_views(self.center, radius, (polar_deg,), 1, azimuth_deg)[0]

    def volume(self, poses: np.ndarray) -> TSDFVolume:
        """A fresh TSDF with the box rendered from ``poses`` (K, 4, 4) fused in."""
        poses = np.asarray(poses).reshape(-1, 4, 4)
        vol = TSDFVolume(self.T_world_task)
        vol.integrate(np.stack([self.render(T) for T in poses]), self.intr, poses)
        return vol
