"""Is the arm clear of what the camera saw? Points on the arm's links (world frame) tested against
the fused TSDF: a point is blocked where the map observed it within ``clearance`` metres of a surface
or behind one (nearest voxel, weight > 0, signed distance ``tsdf * trunc`` below ``clearance``).
Unobserved voxels and points outside the task cube count as free (the map knows nothing there), as
a motion planner's known-obstacles check does. Used to drop grasps whose pre-grasp pose would put
the arm into the clutter (:class:`acevis.core.loop.LoopConfig` ``clear_pregrasp``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from acevis.core.tsdf import TSDFVolume

PREGRASP_CLEARANCE = 0.005
"""Default clearance (m): the execution fails on any contact at the pre-grasp, so a point within
5 mm of an observed surface blocks (under one voxel of the 7.5 mm grid)."""


def blocked_points(volume: TSDFVolume, points_world: NDArray[np.floating],
                   clearance: float = PREGRASP_CLEARANCE) -> NDArray[np.bool_]:
    """``(N,)`` bool: which of ``points_world`` ``(N, 3)`` the map says are in or within ``clearance``
    of an observed surface."""
    P = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    T_task_world = np.linalg.inv(volume.T_world_task)
    p_task = P @ T_task_world[:3, :3].T + T_task_world[:3, 3]
    R = volume.resolution
    idx = np.floor(p_task / volume.voxel_size).astype(np.int64)
    inside = np.all((idx >= 0) & (idx < R), axis=1)
    out = np.zeros(len(P), dtype=bool)
    if not inside.any():
        return out
    i, j, k = idx[inside].T
    tsdf = volume.tsdf.detach().cpu().numpy()
    weight = volume.weight.detach().cpu().numpy()
    sdf = tsdf[i, j, k].astype(np.float64) * volume.trunc
    out[inside] = (weight[i, j, k] > 0) & (sdf < clearance)
    return out


def arm_clear(volume: TSDFVolume, points_world: NDArray[np.floating] | None,
              clearance: float = PREGRASP_CLEARANCE) -> bool:
    """True when none of the arm's points is blocked (None: no pose to check, so not clear)."""
    if points_world is None:
        return False
    return not bool(blocked_points(volume, points_world, clearance).any())


__all__ = ["PREGRASP_CLEARANCE", "arm_clear", "blocked_points"]
