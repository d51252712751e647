"""Exact depth of an analytic scene, spheres above a table plane, by ray casting (no simulator):
the scenes of the tests, the training stand-in (:mod:`acevis.train.synthetic`) and the benchmarks."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import CameraIntrinsics


def render_spheres(intr: CameraIntrinsics, T_world_cam: NDArray[np.floating], centres: NDArray[np.floating],
                   radii: NDArray[np.floating], plane_z: float | None = 0.0) -> NDArray[np.float32]:
    """Z-depth (H, W) float32 metres seen by a camera at ``T_world_cam`` (4, 4) (OpenCV axes) of
    spheres ``centres`` (K, 3) world, ``radii`` (K,) metres, above the plane z = ``plane_z`` (None:
    no plane); 0 where a ray hits nothing."""
    rays = intr.pixel_rays().reshape(-1, 3)
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    d = rays @ R.T  # world directions with camera z = 1, so the ray parameter is the z-depth
    a = np.sum(d * d, 1)
    best = np.full(len(d), np.inf)
    for c, r in zip(np.asarray(centres, np.float64).reshape(-1, 3), np.asarray(radii, np.float64).reshape(-1),
                    strict=True):
        oc = t - c
        b = 2 * d @ oc
        disc = b * b - 4 * a * (oc @ oc - r * r)
        s = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
        best = np.minimum(best, np.where(s > 0, s, np.inf))
    if plane_z is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            s_plane = (plane_z - t[2]) / d[:, 2]
        best = np.minimum(best, np.where(s_plane > 0, s_plane, np.inf))
    best[~np.isfinite(best)] = 0.0
    return best.reshape(intr.height, intr.width).astype(np.float32)
