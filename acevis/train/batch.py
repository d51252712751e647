"""Training batches: B samples, each encoded once, with G grasps and N depth rays per sample.

:class:`BatchBuilder` turns sample indices of a :class:`GraspDataset` into tensors (normalised task
frame, see :mod:`acevis.core.model.encoder`), balancing positives and negatives per sample and
optionally rotating whole samples by k x 90 deg about the cube's vertical axis (an exact voxel
permutation, so the TSDF, cameras, grasps and labels stay consistent).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from acevis.core.grasp import rotation_from_view_angle, view_angle_from_rotation
from acevis.train.dataset import GraspDataset


@dataclass
class Batch:
    """grids (B, 1, R, R, R); grasps (B, G): centre/view (B, G, 3) normalised task frame, angle,
    width (m), label, mask; rays (B, N): o, d (B, N, 3), depth (z-depth in normalised units),
    mask, in_target (the true surface point lies in the target bbox); unseen (B,) the grasp view was
    not fused into the input TSDF; sample (B,) dataset sample indices; ptype (B,) pair types."""

    grids: torch.Tensor
    g_centre: torch.Tensor
    g_view: torch.Tensor
    g_angle: torch.Tensor
    g_width: torch.Tensor
    g_label: torch.Tensor
    g_mask: torch.Tensor
    r_o: torch.Tensor
    r_d: torch.Tensor
    r_depth: torch.Tensor
    r_mask: torch.Tensor
    r_in_target: torch.Tensor
    unseen: torch.Tensor
    sample: torch.Tensor
    ptype: torch.Tensor

    def to(self, device: str | torch.device) -> Batch:
        return Batch(**{k: v.to(device) for k, v in self.__dict__.items()})


def rot90_grid(grid: NDArray, k: int) -> NDArray:
    """The grid of the scene rotated by ``k`` x 90 deg about +z through the cube centre:
    ``new[R-1-j, i, :] = old[i, j, :]`` per quarter turn."""
    g = grid
    for _ in range(k % 4):
        g = g[:, ::-1].transpose(1, 0, 2)
    return np.ascontiguousarray(g)


def rot90_pose(k: int, size: float) -> NDArray[np.float64]:
    """``T (4, 4)`` rotating task-frame points by ``k`` x 90 deg about the vertical line through the
    cube centre."""
    a = 0.5 * np.pi * (k % 4)
    c, s = np.cos(a), np.sin(a)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    ctr = np.array([size / 2, size / 2, 0.0])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = ctr - R @ ctr
    return T


class BatchBuilder:
    """Builds :class:`Batch` es from a dataset (see module docstring)."""

    def __init__(self, ds: GraspDataset, grasps_per_sample: int = 16, rays_per_sample: int = 128,
                 pos_fraction: float = 0.5, augment: bool = True, seed: int = 0,
                 target_ray_fraction: float = 0.5) -> None:
        self.ds = ds
        self.target_ray_fraction = float(target_ray_fraction)
        self.G = int(grasps_per_sample)
        self.N = int(rays_per_sample)
        self.pos_fraction = float(pos_fraction)
        self.augment = augment
        self.rng = np.random.default_rng(seed)
        intr = ds.intrinsics
        v, u = np.mgrid[0 : intr.height, 0 : intr.width]
        self._dirs_cam = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u, float)], -1).reshape(-1, 3)
        self._unseen = np.array([
            ds.sample_view[i] not in set(ds.tsdf_views[ds.sample_tsdf[i]].tolist()) for i in range(ds.n_samples)
        ], dtype=bool)

    def _pick_grasps(self, lab: NDArray[np.uint8], balanced: bool, G: int) -> NDArray[np.int64]:
        n = len(lab)
        if n == 0:
            return np.zeros(0, np.int64)
        if not balanced:
            return self.rng.choice(n, size=min(G, n), replace=False) if n > G else np.arange(n)
        pos, neg = np.flatnonzero(lab > 0), np.flatnonzero(lab == 0)
        n_pos = int(round(G * self.pos_fraction)) if len(pos) and len(neg) else (G if len(pos) else 0)
        take = []
        if n_pos:
            take.append(self.rng.choice(pos, size=n_pos, replace=len(pos) < n_pos))
        if G - n_pos:
            take.append(self.rng.choice(neg, size=G - n_pos, replace=len(neg) < G - n_pos))
        return np.concatenate(take)

    def build(self, samples: NDArray[np.integer], train: bool = True, all_grasps: bool = False,
              rays: str = "random", max_rays: int | None = None) -> Batch:
        """A batch for dataset ``samples``. ``train``: balanced grasps + augmentation; ``all_grasps``:
        every grasp of the view (padded, no balancing); ``rays``: "random" (N valid rays, a
        ``target_ray_fraction`` of them from the target bbox when it is visible) or "target" (up to
        ``max_rays`` rays whose true point lies in the target bbox)."""
        ds, size = self.ds, self.ds.size
        samples = np.asarray(samples, dtype=np.int64)
        B = len(samples)
        per = []
        for s in samples:
            t_idx, v_idx = int(ds.sample_tsdf[s]), int(ds.sample_view[s])
            sc = int(ds.tsdf_scene[t_idx])
            grid = ds.grid(t_idx)
            T_cam = ds.view_T_task_cam[v_idx].astype(np.float64)
            sl = ds.view_grasp_slice(v_idx)
            lab = ds.grasp_label[sl]
            G_s = len(lab) if all_grasps else self.G
            gi = np.arange(len(lab)) if all_grasps else self._pick_grasps(lab, train, self.G)
            cen = ds.grasp_centre[sl][gi].astype(np.float64)
            ang = ds.grasp_angle[sl][gi].astype(np.float64)
            wid = ds.grasp_width[sl][gi].astype(np.float64)
            lab = lab[gi]
            view = np.broadcast_to(T_cam[:3, 2], cen.shape).copy()
            bb = ds.scene_target_bbox[sc].astype(np.float64)
            k = int(self.rng.integers(4)) if (train and self.augment) else 0
            if k:
                Tr = rot90_pose(k, size)
                grid = rot90_grid(grid, k)
                T_cam = Tr @ T_cam
                cen = cen @ Tr[:3, :3].T + Tr[:3, 3]
                if len(gi):
                    Rg = Tr[:3, :3] @ rotation_from_view_angle(view, ang)
                    view, ang = view_angle_from_rotation(Rg)
                corners = np.array([[bb[i], bb[j], bb[k]] for i in (0, 3) for j in (1, 4) for k in (2, 5)])
                corners = corners @ Tr[:3, :3].T + Tr[:3, 3]
                bb = np.concatenate([corners.min(0), corners.max(0)])
            # rays: pixels whose true surface point lies in the cube (or in the target bbox)
            depth = ds.view_depth[v_idx].astype(np.float32).reshape(-1)
            dirs_task = self._dirs_cam @ T_cam[:3, :3].T
            pts = T_cam[:3, 3] + dirs_task * depth[:, None]
            valid = (depth > 0) & np.all((pts > 1e-3) & (pts < size - 1e-3), -1)
            in_t = valid & np.all((pts >= bb[:3]) & (pts <= bb[3:]), -1)
            if rays == "target":
                cand = np.flatnonzero(in_t)
                nmax = max_rays or len(cand)
                ri = cand if len(cand) <= nmax else self.rng.choice(cand, nmax, replace=False)
            else:  # a share from the target bbox (what grasping needs to imagine), the rest anywhere
                cand = np.flatnonzero(valid)
                tgt = np.flatnonzero(in_t)
                n_t = min(len(tgt), int(round(self.N * self.target_ray_fraction)))
                ri_t = self.rng.choice(tgt, size=n_t, replace=False) if n_t else tgt[:0]
                rest = np.setdiff1d(cand, ri_t, assume_unique=True)
                n_r = min(self.N - n_t, len(rest))
                ri = np.concatenate([ri_t, self.rng.choice(rest, size=n_r, replace=False) if n_r else rest[:0]])
            per.append(dict(grid=grid, cen=cen, view=view, ang=ang, wid=wid, lab=lab, G=G_s, T_cam=T_cam,
                            d=dirs_task[ri], t=depth[ri] / size, in_t=in_t[ri]))
        G = max([p["G"] for p in per] + [1])
        Nr = max([len(p["t"]) for p in per] + [1])
        out = {k: np.zeros(s, dt) for k, s, dt in (
            ("g_centre", (B, G, 3), np.float32), ("g_view", (B, G, 3), np.float32), ("g_angle", (B, G), np.float32),
            ("g_width", (B, G), np.float32), ("g_label", (B, G), np.float32), ("g_mask", (B, G), bool),
            ("r_o", (B, Nr, 3), np.float32), ("r_d", (B, Nr, 3), np.float32), ("r_depth", (B, Nr), np.float32),
            ("r_mask", (B, Nr), bool), ("r_in_target", (B, Nr), bool))}
        out["g_view"][..., 2] = -1.0  # padding: any unit vector
        out["r_d"][..., 2] = 1.0
        grids = np.stack([p["grid"] for p in per])[:, None]
        for b, p in enumerate(per):
            n = len(p["lab"])
            out["g_centre"][b, :n] = p["cen"] / size - 0.5
            out["g_view"][b, :n] = p["view"]
            out["g_angle"][b, :n] = p["ang"]
            out["g_width"][b, :n] = p["wid"]
            out["g_label"][b, :n] = p["lab"]
            out["g_mask"][b, :n] = True
            m = len(p["t"])
            out["r_o"][b, :] = p["T_cam"][:3, 3] / size - 0.5
            out["r_d"][b, :m] = p["d"]
            out["r_depth"][b, :m] = p["t"]
            out["r_mask"][b, :m] = True
            out["r_in_target"][b, :m] = p["in_t"]
        t = {k: torch.from_numpy(v) for k, v in out.items()}
        return Batch(grids=torch.from_numpy(grids), unseen=torch.from_numpy(self._unseen[samples]),
                     sample=torch.from_numpy(samples), ptype=torch.from_numpy(ds.sample_type[samples].astype(np.int64)), **t)
