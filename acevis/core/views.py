"""Candidate camera views around a target (look-at poses, OpenCV camera axes)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import Bbox, look_at


def sphere_views(
    center: NDArray[np.floating],
    radius: float,
    polar_deg: tuple[float, ...] | NDArray[np.floating],
    n_azimuth: int = 8,
    azimuth_offset_deg: float = 0.0,
) -> NDArray[np.float64]:
    """Look-at poses ``T_world_cam`` ``(len(polar) * n_azimuth, 4, 4)`` on a sphere around ``center``.

    ``polar_deg`` are angles from the vertical (0 = straight above, looking down); azimuths are
    ``offset + k * 360 / n_azimuth`` degrees about world +z, measured from +x. Poses are ordered
    polar-major. A polar angle of 0 gives one pose (its azimuths are one point of the sphere), so
    the shape is ``(n_tilted * n_azimuth + n_zero, 4, 4)``.
    """
    center = np.asarray(center, dtype=np.float64)
    theta = np.deg2rad(np.asarray(polar_deg, dtype=np.float64).reshape(-1))
    phi = np.deg2rad(azimuth_offset_deg + np.arange(n_azimuth) * 360.0 / n_azimuth)
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    keep = (th > 0) | (np.arange(n_azimuth)[None] == 0)  # the pole once
    th, ph = th[keep], ph[keep]
    offs = radius * np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1).reshape(-1, 3)
    return look_at(center + offs, np.broadcast_to(center, offs.shape))


def breyer_candidate_views(
    bbox: Bbox,
    distance: float = 0.3,
    polar_deg: tuple[float, ...] = (15.0, 30.0),
    n_azimuth: int = 8,
) -> NDArray[np.float64]:
    """The NBV candidate set of Breyer et al.: a sphere centred on the bbox centre with radius
    ``0.5 * bbox height + distance``, polar angles ``polar_deg`` x ``n_azimuth`` azimuths,
    looking at the centre. Shape ``(n_azimuth, 4, 4)`` per nonzero polar angle; a polar angle of 0
    (the top-down view of the top-view baseline) adds one pose (:func:`sphere_views`)."""
    radius = 0.5 * float(bbox.size[2]) + distance
    return sphere_views(bbox.center, radius, polar_deg, n_azimuth)


def top_view(bbox: Bbox, height: float = 0.3) -> NDArray[np.float64]:
    """Straight down from ``height`` metres above the bbox centre, image x along world +x... (4, 4)."""
    c = bbox.center
    return look_at(c + np.array([0.0, 0.0, height]), c)


def overview(point: NDArray[np.floating], height: float) -> NDArray[np.float64]:
    """Straight down at ``point`` (3,) from ``height`` metres above it, as :func:`top_view` (4, 4)."""
    c = np.asarray(point, dtype=np.float64)
    return look_at(c + np.array([0.0, 0.0, height]), c)


def circle_views(
    bbox: Bbox,
    n: int = 4,
    polar_deg: float = 30.0,
    distance: float = 0.3,
    start_azimuth_deg: float = 180.0,
) -> NDArray[np.float64]:
    """``n`` views evenly spaced on a horizontal circle around the target, looking down at it with
    ``polar_deg`` from the vertical, ``0.5 * height + distance`` from the bbox centre (n, 4, 4).
    The first view is at ``start_azimuth_deg`` (180 = on the robot's side for a robot at -x)."""
    radius = 0.5 * float(bbox.size[2]) + distance
    return sphere_views(bbox.center, radius, (polar_deg,), n, start_azimuth_deg)


def view_direction(T_world_cam: NDArray[np.floating]) -> NDArray[np.float64]:
    """Unit optical axes (world) ``(..., 3)`` of camera poses ``(..., 4, 4)``."""
    z = np.asarray(T_world_cam, dtype=np.float64)[..., :3, 2]
    return z / np.linalg.norm(z, axis=-1, keepdims=True)
