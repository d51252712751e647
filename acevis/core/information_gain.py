"""Information gain of candidate views about the target (Breyer et al. 2022, active_grasp).

For each candidate view, rays through a (downsampled) pixel grid are cast into the TSDF. A ray
walks voxel by voxel (nearest voxel, half-voxel steps) and stops at the first sign change between
two consecutive *observed* voxels: + to - is a surface seen from the front, - to + means it
has gone through an object's observed side from behind. Before it stops, every voxel it visits
inside the target bbox that is unobserved (weight 0) or "rear side" (observed with tsdf < 0,
behind a surface) is information to gain. The gain of a view is the number of *distinct* such
voxels over all its rays (a scatter into a (K, R^3) mask), so overlapping rays are not counted
twice. Rays that never reach the bbox are dropped before marching; rays end at the bbox's far
side.

Differences from active_grasp's numba loop: there, rays also stop where observed free space
meets unobserved space (an artefact of encoding unobserved voxels as tsdf = -1), so only rear-side
voxels are ever counted; here unobserved voxels count too, as the paper describes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from acevis.core.geometry import Bbox, CameraIntrinsics
from acevis.core.raycast import (
    GridTensors,
    as_pose_batch,
    camera_rays,
    first_crossing,
    march,
    ray_box,
    raycast,
)
from acevis.core.tsdf import TSDFSnapshot, TSDFVolume


@dataclass
class InformationGain:
    """Gain of K candidate views.

    gain: (K,) int64 distinct gain voxels per view; gain_images: (K, h, w) float32 per-ray gain
    (voxels along each ray, for display) or None; depth_images: (K, h, w) float32 z-depth of the
    TSDF surface from each view (0: none) or None; rays: (K,) rays that reached the bbox.
    """

    gain: NDArray[np.int64]
    gain_images: NDArray[np.float32] | None = None
    depth_images: NDArray[np.float32] | None = None
    rays: NDArray[np.int64] | None = None


def bbox_voxel_mask(grid: GridTensors, bbox: Bbox) -> torch.Tensor:
    """(R, R, R) bool: voxels whose centres lie inside ``bbox`` (world, axis-aligned with the task
    frame: the task frame is a translation of the world)."""
    R, v = grid.resolution, grid.voxel_size
    T = grid.T_task_world()
    lo = T[:3, :3] @ bbox.lo + T[:3, 3]
    hi = T[:3, :3] @ bbox.hi + T[:3, 3]
    lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
    c = (torch.arange(R, device=grid.device, dtype=torch.float64) + 0.5) * v
    m = [(c >= lo[a]) & (c <= hi[a]) for a in range(3)]
    return m[0][:, None, None] & m[1][None, :, None] & m[2][None, None, :]


@torch.no_grad()
def information_gain(
    tsdf: TSDFVolume | TSDFSnapshot,
    bbox: Bbox,
    T_world_cam: NDArray[np.floating],
    intrinsics: CameraIntrinsics,
    step_voxels: float = 0.5,
    return_images: bool = True,
    render_depth: bool = False,
    near: float = 0.0,
    max_samples_per_chunk: int = 4_000_000,
    block_steps: int = 32,
) -> InformationGain:
    """Information gain of views ``T_world_cam`` ``(K, 4, 4)`` about the voxels in ``bbox``.

    ``intrinsics`` is the ray grid: pass a scaled-down camera (``intr.scaled(64, 48)``, or 1/10
    of the sensor resolution as Breyer et al.). Rays are cast from each camera centre through its
    pixel centres, from ``near`` metres (z-depth) on. ``return_images`` adds per-ray gain images,
    ``render_depth`` also ray-casts the TSDF surface (trilinear, :func:`raycast`) for display.
    ``block_steps``: samples per marching block (rays that have crossed a surface are dropped after
    each; 0 = one march over the whole ray, the reference the blocked march equals).
    """
    grid = GridTensors.of(tsdf)
    T = as_pose_batch(T_world_cam)
    K, H, W = len(T), intrinsics.height, intrinsics.width
    R, dev = grid.resolution, grid.device
    n_pix = H * W
    T_task_cam = torch.as_tensor(grid.T_task_world() @ T, dtype=torch.float32, device=dev)
    origins, dirs = camera_rays(T_task_cam, intrinsics)
    o = origins[:, None].expand(K, n_pix, 3).reshape(-1, 3)
    d = dirs.reshape(-1, 3)
    cube_n, cube_f = ray_box(o, d, torch.zeros(3, device=dev), torch.full((3,), grid.size, device=dev))
    Tt = grid.T_task_world()
    blo = torch.as_tensor(Tt[:3, :3] @ bbox.lo + Tt[:3, 3], dtype=torch.float32, device=dev)
    bhi = torch.as_tensor(Tt[:3, :3] @ bbox.hi + Tt[:3, 3], dtype=torch.float32, device=dev)
    box_n, box_f = ray_box(o, d, torch.minimum(blo, bhi), torch.maximum(blo, bhi))
    t0 = cube_n.clamp(min=near)
    t1 = torch.minimum(cube_f, box_f)
    live = torch.nonzero((box_n <= box_f) & (box_f > t0) & (t1 > t0)).squeeze(1)

    in_box = bbox_voxel_mask(grid, bbox).reshape(-1)
    gain_vox = (in_box & ((grid.weight.reshape(-1) <= 0) | (grid.tsdf.reshape(-1) < 0)))
    seen = torch.zeros(K * R**3, dtype=torch.bool, device=dev)
    per_ray = torch.zeros(K * n_pix, dtype=torch.float32, device=dev)
    step = step_voxels * grid.voxel_size
    dt = step / d.norm(dim=-1).clamp(min=1e-12)
    n_steps = torch.where(t1 >= t0, torch.floor((t1 - t0) / dt + 1e-4).long() + 1, torch.zeros_like(t0, dtype=torch.long))
    S = int(n_steps[live].max().item()) if len(live) else 0
    # march in blocks of ``block_steps`` samples, each overlapping the next by one sample (no
    # crossing is missed), dropping the rays that have crossed: most meet a surface early, and the
    # voxels a ray passes before its crossing are exactly those of one long march
    block = int(block_steps) if block_steps > 0 else max(S, 1)
    chunk = max(1, max_samples_per_chunk // (block + 1))
    alive = live
    for b0 in range(0, max(S, 1), block):
        alive = alive[n_steps[alive] > b0]
        if len(alive) == 0:
            break
        still: list[torch.Tensor] = []
        for c0 in range(0, len(alive), chunk):
            sel = alive[c0:c0 + chunk]
            ts = t0[sel] + b0 * dt[sel]
            te = t0[sel] + torch.minimum(n_steps[sel] - 1, torch.full_like(n_steps[sel], b0 + block)) * dt[sel]
            ms = march(grid, o[sel], d[sel], ts, te, step, mode="nearest")
            j, _ = first_crossing(ms, "any")
            s = torch.arange(ms.t.shape[1], device=dev)
            before = torch.where(j[:, None] >= 0, s[None] < j[:, None], torch.ones_like(ms.valid))
            if b0 > 0:  # the overlap sample was counted by the previous block
                before[:, 0] = False
            idx = ms.index
            ok = before & (idx >= 0)
            ok &= gain_vox[idx.clamp(min=0)]
            view = torch.div(sel, n_pix, rounding_mode="floor")
            seen[(view[:, None] * R**3 + idx)[ok]] = True
            if return_images:
                new = torch.ones_like(ok)
                new[:, 1:] = idx[:, 1:] != idx[:, :-1]
                if b0 > 0:
                    new[:, 0] = False
                per_ray[sel] += (ok & new).sum(1).to(per_ray.dtype)
            still.append(sel[j < 0])
        alive = torch.cat(still) if still else alive[:0]
    gain = seen.reshape(K, -1).sum(1).cpu().numpy().astype(np.int64)
    n_rays = torch.bincount(torch.div(live, n_pix, rounding_mode="floor"), minlength=K).cpu().numpy()
    images = per_ray.reshape(K, H, W).cpu().numpy() if return_images else None
    depth = raycast(grid, T, intrinsics).depth_numpy() if render_depth else None
    return InformationGain(gain, images, depth, n_rays.astype(np.int64))
