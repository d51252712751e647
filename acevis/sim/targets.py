"""Initial view and target selection (as Breyer et al.): the camera starts at a fixed pose on the
robot's side looking at the workspace; the target is the object with the fewest visible pixels
among those at least partly visible, and it must be partly occluded."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import look_at
from acevis.sim.config import SimConfig


def initial_camera_pose(config: SimConfig, d_polar_deg: float = 0.0, d_azimuth_deg: float = 0.0,
                        d_distance: float = 0.0) -> NDArray[np.float64]:
    """The requested initial ``T_world_cam`` (4, 4): ``initial_view_distance`` from the point
    ``initial_view_target_height`` above the workspace centre, ``initial_view_polar_deg`` from the
    vertical towards the robot (-x), image up towards +z. (The arm may take it with another roll.)
    ``d_*``: a perturbation (hard scenes): polar and azimuth (about +z, 0 = towards -x) in degrees,
    distance in metres."""
    cx, cy = config.workspace_center
    target = np.array([cx, cy, config.initial_view_target_height])
    th = np.deg2rad(config.initial_view_polar_deg + d_polar_deg)
    az = np.pi + np.deg2rad(d_azimuth_deg)
    r = config.initial_view_distance + d_distance
    eye = target + r * np.array([np.sin(th) * np.cos(az), np.sin(th) * np.sin(az), np.cos(th)])
    return look_at(eye, target)


@dataclass(frozen=True)
class TargetChoice:
    """The chosen target's ``name``, its visible pixels in the initial view, the fraction of its
    silhouette that is visible (visible / rendered alone), and every object's visible pixels."""

    name: str
    visible: int
    visible_fraction: float
    counts: dict[str, int]


def by_visibility(counts: dict[str, int], min_pixels: int) -> list[str]:
    """Names of the objects with at least ``min_pixels`` visible pixels, fewest first (ties by name)."""
    return [n for c, n in sorted((c, n) for n, c in counts.items() if c >= min_pixels)]


def select_target(world: Any, T_world_cam0: NDArray[np.float64], min_pixels: int,
                  max_visible_fraction: float) -> TargetChoice | None:
    """The object with the fewest visible pixels from ``T_world_cam0`` among those partly visible:
    at least ``min_pixels`` visible and at most ``max_visible_fraction`` of its silhouette (it is
    partly occluded). Occlusion is measured at 1/4 resolution (each candidate rendered alone)."""
    frame = world.render(T_world_cam0, noise=False)
    counts = frame.visible_pixels()
    order = by_visibility(counts, min_pixels)
    if not order:
        return None
    intr = frame.intrinsics
    low = intr.scaled(intr.width // 4, intr.height // 4) if intr.width >= 320 else intr
    low_counts = world.render(T_world_cam0, low, noise=False).visible_pixels()
    for name in order:
        alone = world.render(T_world_cam0, low, noise=False, only=[name]).visible_pixels()[name]
        frac = low_counts[name] / max(alone, 1)
        if frac <= max_visible_fraction:
            return TargetChoice(name, counts[name], float(frac), counts)
    return None
