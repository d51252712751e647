"""Where grasp centres are sampled: one distribution for data generation and for inference.

The model is trained on centres that lie on the target surface *visible from the grasp view*,
pushed ``0 .. max_depth_in`` metres behind it along the view, plus a share uniform in the target
bbox (:mod:`acevis.train.datagen`). Inference asks the same question: :func:`observed_surface`
extracts the target's observed surface from the fused TSDF (points on the zero level set inside
the bbox, with outward normals from the TSDF gradient), and :func:`sample_view_centres` draws, per
grasp view, surface points that face that view and pushes them along it.

Frames: everything is world frame; a view is the unit approach direction (camera +z).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from acevis.core.geometry import Bbox, invert, transform_points
from acevis.core.tsdf import TSDFSnapshot, TSDFVolume

SURFACE_FRACTION = 0.8
"""Share of centres drawn from the visible target surface (the rest uniform in the bbox)."""
MAX_DEPTH_IN = 0.045
"""Surface centres lie ``0 .. MAX_DEPTH_IN`` metres behind the surface along the grasp view."""
BBOX_MARGIN = 0.005
"""Uniform centres fill the target bbox grown by this margin (m)."""
CENTRE_FREE_TSDF = 0.0
"""Detectors ask for no grasp centre where the map observed a voxel with tsdf above this
(normalised: 0 = the surface, 1 = truncation and beyond): the centre of the grasp frame sits between
the finger pads, inside the object, so a centre in front of an observed surface closes on air (the
executed grasps that closed on nothing were centred there, docs/results/table1-paper.md). 1 turns
the mask off; unobserved voxels are always allowed (a grasp may reach behind what the camera saw)."""


@dataclass(frozen=True)
class CentreDistribution:
    """The grasp-centre distribution (shared by datagen and inference)."""

    surface_fraction: float = SURFACE_FRACTION
    max_depth_in: float = MAX_DEPTH_IN
    bbox_margin: float = BBOX_MARGIN

    def n_surface(self, n: int) -> int:
        return int(round(n * self.surface_fraction))


DEFAULT_CENTRES = CentreDistribution()


@dataclass
class SurfacePoints:
    """Observed target surface: ``points (M, 3)`` world on the zero level set and unit outward
    ``normals (M, 3)`` (pointing into free space, towards the cameras that saw them)."""

    points: NDArray[np.float64]
    normals: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.points)

    def within(self, bbox: Bbox) -> SurfacePoints:
        """The points inside ``bbox`` (world)."""
        keep = bbox.contains(self.points) if len(self.points) else np.zeros(0, bool)
        return SurfacePoints(self.points[keep], self.normals[keep])


def observed_surface(volume: TSDFVolume | TSDFSnapshot, bbox: Bbox | None = None, band: float = 0.5) -> SurfacePoints:
    """The observed surface in a TSDF: voxels with weight > 0 and ``|tsdf| < band`` (truncation
    units), moved onto the zero crossing along the TSDF gradient, kept where they land in ``bbox``
    (world; None keeps all). Empty when nothing there was observed."""
    if isinstance(volume, TSDFVolume):
        tsdf = volume.tsdf.detach().cpu().numpy()
        weight = volume.weight.detach().cpu().numpy()
        vs, trunc, T = volume.voxel_size, volume.trunc, volume.T_world_task
    else:
        tsdf, weight, vs, T = volume.tsdf, volume.weight, volume.voxel_size, volume.T_world_task
        trunc = volume.trunc_voxels * vs
    near = (weight > 0) & (np.abs(tsdf) < band)
    idx = np.argwhere(near)
    if len(idx) == 0:
        return SurfacePoints(np.zeros((0, 3)), np.zeros((0, 3)))
    world = transform_points(T, (idx + 0.5) * vs)
    parts: list[NDArray[np.float64]] = list(np.gradient(np.where(weight > 0, tsdf, 1.0).astype(np.float64)))
    grad = np.stack(parts, -1)  # (R, R, R, 3) per voxel
    g = grad[idx[:, 0], idx[:, 1], idx[:, 2]]
    norm = np.linalg.norm(g, axis=-1, keepdims=True)
    n_task = np.where(norm > 1e-9, g / np.maximum(norm, 1e-9), np.array([0.0, 0.0, 1.0]))
    n_world = n_task @ T[:3, :3].T
    sdf = tsdf[idx[:, 0], idx[:, 1], idx[:, 2]].astype(np.float64) * trunc
    surf = SurfacePoints(world - sdf[:, None] * n_world, n_world)
    return surf if bbox is None else surf.within(bbox)


def sample_view_centres(
    surface: SurfacePoints, bbox: Bbox, views: NDArray[np.floating], n: int, generator: torch.Generator | None = None,
    dist: CentreDistribution = DEFAULT_CENTRES, min_facing: float = 0.1,
) -> NDArray[np.float64]:
    """Grasp centres ``(K, n, 3)`` world for approach directions ``views (K, 3)``.

    Per view, ``surface_fraction`` of the centres are surface points facing it (outward normal .
    view < -``min_facing``; all points when none face it) pushed ``U(0, max_depth_in)`` along the
    view; the rest are uniform in the bbox grown by ``bbox_margin``. The uniform centres and the
    push depths are shared by all views, so views differ only where their visible surfaces do.
    With no observed surface every centre is uniform.
    """
    v = np.asarray(views, dtype=np.float64).reshape(-1, 3)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    K = len(v)
    n_s = dist.n_surface(n) if len(surface) else 0
    lo, hi = bbox.lo - dist.bbox_margin, bbox.hi + dist.bbox_margin
    u = torch.rand(n - n_s, 3, generator=generator, dtype=torch.float64).numpy()
    uniform = lo + u * (hi - lo)
    out = np.empty((K, n, 3))
    out[:, n_s:] = uniform[None]
    if n_s:
        facing = (surface.normals @ v.T).T < -min_facing  # (K, M)
        w = torch.from_numpy(np.where(facing.any(1, keepdims=True), facing, True).astype(np.float64))
        pick = torch.multinomial(w, n_s, replacement=True, generator=generator).numpy()  # (K, n_s)
        depth_in = torch.rand(n_s, generator=generator, dtype=torch.float64).numpy() * dist.max_depth_in
        out[:, :n_s] = surface.points[pick] + depth_in[None, :, None] * v[:, None, :]
    return out


def in_front_of_surface(volume: TSDFVolume | TSDFSnapshot, points_world: NDArray[np.floating],
                        free_tsdf: float = CENTRE_FREE_TSDF) -> NDArray[np.bool_]:
    """Which of ``points_world (..., 3)`` lie where the map observed space in front of a surface: the
    TSDF, trilinear over the observed voxels of the 8 around the point, above ``free_tsdf`` (see
    :data:`CENTRE_FREE_TSDF`). Points with no observed voxel among the 8, or outside the cube, are
    not. Returns ``(...)`` bool."""
    if isinstance(volume, TSDFVolume):
        tsdf, weight = volume.tsdf.detach().cpu().numpy(), volume.weight.detach().cpu().numpy()
    else:
        tsdf, weight = volume.tsdf, volume.weight
    from scipy.ndimage import map_coordinates

    P = np.asarray(points_world, dtype=np.float64)
    shape = P.shape[:-1]
    coords = (transform_points(invert(volume.T_world_task), P.reshape(-1, 3)) / volume.voxel_size - 0.5).T  # (3, N)
    seen = (weight > 0).astype(np.float64)  # float64, as the published runs' masks were computed
    num = map_coordinates(np.where(seen > 0, tsdf, 0.0).astype(np.float64), coords, order=1, mode="constant", cval=0.0)
    den = map_coordinates(seen, coords, order=1, mode="constant", cval=0.0)
    return ((den > 1e-9) & (num > free_tsdf * np.maximum(den, 1e-9))).reshape(shape)
