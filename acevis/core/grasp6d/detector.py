"""The learned 6-DoF grasp detector of the baselines: :class:`Grasp6DNet` on the fused TSDF, grasps
selected as VGN does (Breyer et al. 2020, 2022), no tie to the camera.

Per call (:meth:`Grasp6DDetector.detect`):

1. query points = the centres of the task-grid voxels inside the target bbox grown by
   ``bbox_margin`` (a regular sub-grid, so the quality can be smoothed and its maxima found as in
   VGN); the network predicts quality, rotation and width at all of them in one batch;
2. the raw quality volume is smoothed by a Gaussian of ``smooth_sigma`` voxels (VGN: 1.0) and
   zeroed where a grasp centre cannot be: in front of an observed surface, tsdf above
   ``free_tsdf`` = 0 (the centre of our grasp frame sits between the finger pads, inside the
   object; VGN's frame origin is at the palm, so its mask keeps the free band outside the surface
   instead). Unobserved voxels stay allowed (a grasp may reach behind what the camera saw);
3. local maxima over ``nms_window`` voxels (VGN devel: 3) with quality above ``min_quality``;
4. active_grasp's filter: the fingertip point (``tip_offset`` along the approach from the
   centre; active_grasp tests 5 cm along its palm-origin frame) must lie inside the target bbox;
   reachability is the loop's (``LoopConfig.reachable_only``);
5. the calibrated quality of each maximum (Platt on held-out labels, as ACE's), best first.

Frames: results in the world frame (the task frame is axis-aligned with the world).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray

from acevis.core.centres import CENTRE_FREE_TSDF
from acevis.core.geometry import Bbox
from acevis.core.grasp import W_MAX, GraspSet
from acevis.core.grasp6d.network import Grasp6DNet
from acevis.core.tsdf import TSDFVolume


@dataclass
class Grasp6DDetectorConfig:
    """Selection settings of :class:`Grasp6DDetector` (VGN's defaults where VGN has one)."""

    bbox_margin: float = 0.015
    """Query voxels up to this far outside the target bbox (metres)."""
    smooth_sigma: float = 1.0
    """Gaussian smoothing of the raw quality volume (voxels; VGN 1.0; 0 = none)."""
    nms_window: int = 3
    """Local-maximum window (voxels; VGN devel 3, corl2020 4)."""
    min_quality: float = 0.05
    """Keep maxima whose calibrated quality is at least this (the loop's q_min/q_max decide stops)."""
    free_tsdf: float = CENTRE_FREE_TSDF
    """No grasp centre where a voxel is observed with tsdf above this (normalised, 1 = truncation,
    0 = the surface; :data:`acevis.core.centres.CENTRE_FREE_TSDF`). Measured with top-view
    (``--preset table1-paper``, dev seeds 5000000-5000149): 0.5 (the band VGN keeps) 78.7 %
    success, 0 84.0 %, 8 scenes better, 0 worse (the closed-on-nothing grasps centred on a top face)."""
    tip_offset: float = 0.0088
    """Fingertips along the approach from the grasp centre (metres), for the bbox test."""
    quality: str = "calibrated"
    """'calibrated' (Platt on held-out labels: a success probability) or 'raw' (the smoothed sigmoid
    of the network as trained on class-balanced labels: the scale VGN's 0.9 threshold reads)."""


def _gaussian_kernel(sigma: float) -> torch.Tensor:
    r = max(1, int(np.ceil(2.5 * sigma)))
    x = torch.arange(-r, r + 1, dtype=torch.float32)
    g = torch.exp(-0.5 * (x / sigma) ** 2)
    g = g / g.sum()
    return g


def smooth3d(vol: torch.Tensor, sigma: float) -> torch.Tensor:
    """Separable Gaussian blur of ``vol (D, H, W)`` with edge replication (scipy's mode 'nearest')."""
    if sigma <= 0:
        return vol
    g = _gaussian_kernel(sigma)
    r = (len(g) - 1) // 2
    x = vol[None, None]
    for axis in range(3):
        shape = [1, 1, 1, 1, 1]
        shape[2 + axis] = len(g)
        pad = [0, 0, 0, 0, 0, 0]
        pad[2 * (2 - axis)] = pad[2 * (2 - axis) + 1] = r
        x = F.conv3d(F.pad(x, pad, mode="replicate"), g.reshape(shape))
    return x[0, 0]


class Grasp6DDetector:
    """:class:`acevis.core.loop.GraspDetector` with the learned 6-DoF network (module docstring)."""

    def __init__(self, net: Grasp6DNet | None = None, checkpoint: str | Path | None = None,
                 device: str | torch.device = "cpu", cfg: Grasp6DDetectorConfig | None = None) -> None:
        if net is None:
            from acevis.core.grasp6d.checkpoint import load_grasp6d

            net = load_grasp6d(checkpoint, device=device)
        self.net = net.eval()
        self.cfg = cfg or Grasp6DDetectorConfig()
        self.device = torch.device(device)
        self._cache: tuple[tuple, torch.Tensor] | None = None

    @property
    def checkpoint_hash(self) -> str:
        return str(getattr(self.net, "checkpoint_hash", ""))

    def _planes(self, volume: TSDFVolume) -> torch.Tensor:
        from acevis.core.imagine import _fingerprint

        fp = _fingerprint(volume)
        if self._cache is None or self._cache[0] != fp:
            with torch.no_grad():
                grid = volume.network_input().to(self.device)[None]
                self._cache = (fp, self.net.encode(grid))
        return self._cache[1]

    def query_region(self, volume: TSDFVolume, bbox: Bbox) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Lowest and highest voxel index ``(3,)`` (inclusive) of the query sub-grid."""
        origin = volume.T_world_task[:3, 3]
        v, R = volume.voxel_size, volume.resolution
        lo = np.floor((np.asarray(bbox.lo) - self.cfg.bbox_margin - origin) / v - 0.5).astype(np.int64)
        hi = np.ceil((np.asarray(bbox.hi) + self.cfg.bbox_margin - origin) / v - 0.5).astype(np.int64)
        return np.clip(lo, 0, R - 1), np.clip(hi, 0, R - 1)

    @torch.no_grad()
    def predict_region(self, volume: TSDFVolume, bbox: Bbox) -> dict[str, torch.Tensor]:
        """Raw network outputs on the query sub-grid: ``q_logit (X, Y, Z)``, ``rotation (X, Y, Z, 3, 3)``,
        ``width (X, Y, Z)`` metres, ``index (X, Y, Z, 3)`` voxel indices."""
        lo, hi = self.query_region(volume, bbox)
        axes = [torch.arange(int(a), int(b) + 1) for a, b in zip(lo, hi, strict=True)]
        idx = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1)
        R = volume.resolution
        pts = ((idx.to(torch.float32) + 0.5) / R - 0.5).reshape(1, -1, 3).to(self.device)
        out = self.net.predict(self._planes(volume), pts)
        shape = tuple(idx.shape[:3])
        return {"q_logit": out["q_logit"].reshape(shape).cpu(), "rotation": out["rotation"].reshape(*shape, 3, 3).cpu(),
                "width": out["width"].reshape(shape).cpu(), "index": idx}

    def detect(self, volume: TSDFVolume, bbox: Bbox, view_dir: NDArray[np.float64] | None,
               generator: torch.Generator) -> GraspSet:
        """Grasps (world frame, best first) for the object in ``bbox``; ``view_dir`` is not used."""
        c = self.cfg
        p = self.predict_region(volume, bbox)
        raw = torch.sigmoid(p["q_logit"])
        q = smooth3d(raw, c.smooth_sigma)
        idx = p["index"]
        ix, iy, iz = idx[..., 0], idx[..., 1], idx[..., 2]
        tsdf = volume.tsdf.cpu()[ix, iy, iz]
        seen = volume.weight.cpu()[ix, iy, iz] > 0
        q = torch.where(seen & (tsdf > c.free_tsdf), torch.zeros_like(q), q)
        w = max(1, int(c.nms_window))
        # ties (a plateau, a peak between two voxel centres) keep one voxel: break them by position
        tie = q + 1e-6 * torch.arange(q.numel(), dtype=q.dtype).reshape(q.shape) / q.numel()
        pooled = F.max_pool3d(tie[None, None], w, stride=1, padding=w // 2)[0, 0][: q.shape[0], : q.shape[1], : q.shape[2]]
        keep = (tie >= pooled) & (q > 0)
        if not bool(keep.any()):
            return GraspSet.empty()
        qs = q[keep].clamp(1e-6, 1 - 1e-6)
        cal = self.net.calibration
        quality = qs if (cal.is_identity or c.quality == "raw") else cal.apply(torch.log(qs / (1 - qs)))
        rot = p["rotation"][keep].to(torch.float64).numpy()
        vox = idx[keep].to(torch.float64).numpy()
        centres = (vox + 0.5) * volume.voxel_size + volume.T_world_task[:3, 3]
        gs = GraspSet(centres, rot, np.clip(p["width"][keep].to(torch.float64).numpy(), 0.0, W_MAX),
                      quality.to(torch.float64).numpy(), {"raw_quality": qs.to(torch.float64).numpy()})
        tips = gs.centers + c.tip_offset * gs.rotations[:, :, 2]
        inside = np.all((tips >= np.asarray(bbox.lo)) & (tips <= np.asarray(bbox.hi)), axis=1)
        gs = gs.select(inside & (gs.qualities >= c.min_quality))
        return gs.sorted()
