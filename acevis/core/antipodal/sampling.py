"""Stage 1 of the detector: candidate grasps (centres, approach directions, in-plane angles)."""

from __future__ import annotations

import math

import numpy as np
import torch
from numpy.typing import NDArray

from acevis.core.antipodal.candidates import Candidates
from acevis.core.antipodal.config import GeometricDetectorConfig
from acevis.core.antipodal.fields import Fields
from acevis.core.geometry import Bbox
from acevis.core.grasp import rotation_from_view_angle
from acevis.core.raycast import GridTensors


def approach_directions(tilt_deg: tuple[float, ...], n_azimuth: int) -> NDArray[np.float64]:
    """Unit approach directions (M, 3), world: straight down first, then each tilt from straight
    down at ``n_azimuth`` azimuths (approach z = -cos(tilt))."""
    dirs = [np.array([0.0, 0.0, -1.0])]
    for tilt in tilt_deg:
        if tilt <= 0:
            continue
        th = math.radians(tilt)
        for k in range(n_azimuth):
            ph = 2 * math.pi * k / n_azimuth
            dirs.append(np.array([math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), -math.cos(th)]))
    return np.stack(dirs)


def as_generator(generator: torch.Generator | np.random.Generator | int | None) -> torch.Generator:
    """A torch generator from a torch or numpy generator or a seed (None: seed 0)."""
    if isinstance(generator, torch.Generator):
        return generator
    if isinstance(generator, np.random.Generator):
        return torch.Generator().manual_seed(int(generator.integers(0, 2**62)))
    return torch.Generator().manual_seed(0 if generator is None else int(generator))


def sample_candidates(
    grid: GridTensors, fields: Fields, config: GeometricDetectorConfig, dirs: NDArray[np.float64], bbox: Bbox,
    view_dir: NDArray | None, gen: torch.Generator,
) -> Candidates:
    """``config.num_candidates`` candidates on the grid's device: centres near the observed target
    surface (moved inward along the normal) and uniform in ``bbox`` (world); approaches from ``dirs``
    (M, 3) world (:func:`approach_directions`, straight down first) and along ``view_dir`` (3,)
    world when it does not point up; in-plane angles uniform on [0, pi) or, for part of the surface
    centres, with the closing axis along the surface normal."""
    c = config
    N = c.num_candidates
    dev = grid.device
    lo = torch.as_tensor(bbox.lo, dtype=torch.float32)
    hi = torch.as_tensor(bbox.hi, dtype=torch.float32)
    # surface voxels of the target: observed, at or just behind a surface, centre in the bbox
    v = grid.voxel_size
    surf = (grid.weight > 0) & (grid.tsdf <= 0.0) & (grid.tsdf > -0.75)
    idx = torch.nonzero(surf).to(torch.float32).cpu()
    T_wt = torch.as_tensor(grid.T_world_task, dtype=torch.float32)
    pts = ((idx + 0.5) * v) @ T_wt[:3, :3].T + T_wt[:3, 3]
    pts = pts[((pts >= lo) & (pts <= hi)).all(1)]
    n_surf = int(round(N * c.surface_fraction)) if len(pts) else 0
    n_uni = N - n_surf
    centres = torch.empty((N, 3))
    normals = torch.zeros((N, 3))
    has_normal = torch.zeros(N, dtype=torch.bool)
    if n_surf:
        pick = torch.randint(len(pts), (n_surf,), generator=gen)
        p = pts[pick] + (torch.rand((n_surf, 3), generator=gen) - 0.5) * v
        n = fields.normal_at(fields.to_grid(p.to(dev))).cpu()
        depth = torch.rand(n_surf, generator=gen) * c.max_inward_offset
        centres[:n_surf] = p - n * depth[:, None]
        normals[:n_surf] = n
        has_normal[:n_surf] = n.norm(dim=1) > 0.5
    centres[n_surf:] = lo + torch.rand((n_uni, 3), generator=gen) * (hi - lo)

    # approach directions: [view?, top-down, tilted...] with the configured shares
    dirs_t = torch.as_tensor(dirs, dtype=torch.float32)
    n_tilt = len(dirs_t) - 1
    probs = [c.top_down_fraction] + [(1.0 - c.top_down_fraction) / max(n_tilt, 1)] * n_tilt
    source = [0] + [1] * n_tilt
    if view_dir is not None:
        vd = np.asarray(view_dir, dtype=np.float64).reshape(3)
        nv = np.linalg.norm(vd)
        if nv > 1e-9 and vd[2] / nv < 0.2:  # an approach from below the horizon is no use on a table
            dirs_t = torch.cat([torch.as_tensor(vd / nv, dtype=torch.float32)[None], dirs_t])
            probs = [c.view_fraction] + [p_ * (1.0 - c.view_fraction) for p_ in probs]
            source = [2] + source
    pr = torch.as_tensor(probs, dtype=torch.float64)
    choice = torch.multinomial(pr / pr.sum(), N, replacement=True, generator=gen)
    approach = dirs_t[choice]
    src = torch.as_tensor(source)[choice]

    # in-plane angles: uniform on [0, pi), or closing axis along the surface normal
    angle = torch.rand(N, generator=gen).to(torch.float64) * math.pi
    aligned = has_normal & (torch.rand(N, generator=gen) < c.normal_aligned_fraction)
    rot = rotation_from_view_angle(approach.numpy(), angle.numpy())
    if aligned.any():
        a = approach[aligned].to(torch.float64)
        n = normals[aligned].to(torch.float64)
        n_p = n - (n * a).sum(1, keepdim=True) * a
        ok = n_p.norm(dim=1) > 0.3  # normal nearly along the approach: no preferred axis
        y = torch.nn.functional.normalize(n_p, dim=1)
        rot0 = torch.as_tensor(rotation_from_view_angle(a.numpy(), np.zeros(len(a))))
        x0, y0 = rot0[:, :, 0], rot0[:, :, 1]
        ang = torch.remainder(torch.atan2(-(y * x0).sum(1), (y * y0).sum(1)), math.pi)
        ang = torch.where(ok, ang, angle[aligned])
        rot[aligned.numpy()] = rotation_from_view_angle(a.numpy(), ang.numpy())
    return Candidates(centres.to(dev), torch.as_tensor(rot, dtype=torch.float32, device=dev), src.to(dev),
                      torch.arange(N, device=dev))
