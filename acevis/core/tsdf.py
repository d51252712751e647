"""Truncated signed distance volume over the task cube, integrated with batched torch ops.

The volume is a ``R^3`` grid (default 40^3) over a cube of side ``size`` (default 0.30 m) whose
lower corner is the origin of the *task frame* ``T_world_task`` (axis-aligned with the world,
see :func:`acevis.core.geometry.task_frame_for_bbox`). Voxel ``[i, j, k]`` (i along x, j along y,
k along z) has its centre at ``((i + 0.5) v, (j + 0.5) v, (k + 0.5) v)`` in the task frame,
``v = size / R`` (the same layout as Open3D's ``UniformTSDFVolume``).

Values: ``tsdf`` in [-1, 1] is the signed distance *along the camera ray* (as Open3D measures it)
divided by the truncation distance (default 4 voxels), positive in front of surfaces;
``weight`` counts the observations of each voxel (0 = never observed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from acevis.core.geometry import CameraIntrinsics, invert, transform_points


class DepthImageError(ValueError):
    """A depth image that cannot be integrated (shape, dtype or values)."""


def validate_depth(depth: NDArray | torch.Tensor, intrinsics: CameraIntrinsics, name: str = "depth") -> None:
    """Raise :class:`DepthImageError` naming the problem if ``depth`` is not ``(..., H, W)`` finite metres.

    Zeros mean "no return" and are allowed; NaN or inf, negative values, and a shape other than
    the intrinsics' ``(height, width)`` are not.
    """
    shape = tuple(depth.shape)
    if len(shape) < 2 or shape[-2:] != (intrinsics.height, intrinsics.width):
        raise DepthImageError(
            f"{name}: shape {shape} does not match the camera intrinsics "
            f"(height={intrinsics.height}, width={intrinsics.width})"
        )
    d = torch.as_tensor(depth)
    if not torch.is_floating_point(d):
        raise DepthImageError(f"{name}: expected float metres, got dtype {d.dtype} (convert mm with / 1000)")
    if _validate_depth_kernel(d, name):
        return
    if not bool(torch.isfinite(d).all()):
        n_bad = int((~torch.isfinite(d)).sum())
        raise DepthImageError(f"{name}: {n_bad} pixels are NaN or inf; mark missing returns with 0")
    if d.numel() and float(d.min()) < 0:
        raise DepthImageError(f"{name}: {int((d < 0).sum())} pixels are negative (min {float(d.min()):.3f} m)")
    warn_implausible_depth(d, name)


def _validate_depth_kernel(d: torch.Tensor, name: str) -> bool:
    """:func:`validate_depth`'s value checks in one pass of the C kernel (:mod:`acevis.core.ckernel`),
    raising or warning as the torch code does; False (nothing checked) where the kernel is
    unavailable or ``d`` is not a contiguous float32 CPU tensor."""
    from acevis.core.ckernel import kernels

    lib = kernels()
    if lib is None or d.dtype != torch.float32 or d.device.type != "cpu" or not d.is_contiguous() or d.numel() == 0:
        return False
    H, W = d.shape[-2:]
    out = np.zeros(5, np.int64)
    mn = np.zeros(1, np.float32)
    lo, hi = PLAUSIBLE_DEPTH_M
    lib.depth_stats(d.data_ptr(), d.numel() // (H * W), H, W, lo, hi, out.ctypes.data, mn.ctypes.data)
    bad, neg, valid, le_hi, lt_lo = (int(x) for x in out)
    if bad:
        raise DepthImageError(f"{name}: {bad} pixels are NaN or inf; mark missing returns with 0")
    if neg:
        raise DepthImageError(f"{name}: {neg} pixels are negative (min {float(mn[0]):.3f} m)")
    if name in _warned_depth:
        return True
    # torch's median is the lower middle value, index (n - 1) // 2 of the sorted subsample: it lies
    # beyond hi iff at most that many values are <= hi, nearer than lo iff more than that are < lo
    mid = (valid - 1) // 2
    if valid == 0 or le_hi <= mid or lt_lo > mid:
        warn_implausible_depth(d, name)  # the rare case (or no subsample): the torch code says what it is
    return True


PLAUSIBLE_DEPTH_M = (0.05, 10.0)
"""A wrist or tabletop depth camera sees its scene between these distances (m)."""
_warned_depth: set[str] = set()


def warn_implausible_depth(depth: torch.Tensor, name: str = "depth") -> None:
    """Warn (once per ``name``) when the median valid depth lies outside :data:`PLAUSIBLE_DEPTH_M`:
    millimetres passed as metres (median ~500 "m") or a wrong scale give a silently empty TSDF."""
    import logging

    if name in _warned_depth:
        return
    sub = depth[..., ::4, ::4] if depth.ndim >= 2 else depth  # the median of every 16th pixel says as much
    valid = sub[sub > 0]
    if valid.numel() == 0:
        valid = depth[depth > 0]
    if valid.numel() == 0:
        return
    med = float(valid.float().median())
    lo, hi = PLAUSIBLE_DEPTH_M
    if med > hi:
        hint = " (millimetres? depth must be metres: divide by 1000)" if med > 100 else ""
        logging.getLogger("acevis").warning("%s: median depth %.3g m is beyond %g m%s", name, med, hi, hint)
        _warned_depth.add(name)
    elif med < lo:
        hint = " (a wrong scale? depth must be metres)"
        logging.getLogger("acevis").warning("%s: median depth %.3g m is nearer than %g m%s", name, med, lo, hint)
        _warned_depth.add(name)


@dataclass
class TSDFSnapshot:
    """An immutable copy of a volume: what a StepRecord stores and a recording replays.

    tsdf, weight: (R, R, R) float32; T_world_task: (4, 4); voxel_size in metres.
    """

    tsdf: NDArray[np.float32]
    weight: NDArray[np.float32]
    T_world_task: NDArray[np.float64]
    voxel_size: float
    trunc_voxels: float = 4.0

    @property
    def resolution(self) -> int:
        return int(self.tsdf.shape[0])

    @property
    def size(self) -> float:
        return self.voxel_size * self.resolution

    @property
    def origin(self) -> NDArray[np.float64]:
        """World position of the cube's lower corner."""
        return self.T_world_task[:3, 3]

    def to_volume(self, device: str | torch.device = "cpu") -> TSDFVolume:
        vol = TSDFVolume(self.T_world_task, self.resolution, self.size, self.trunc_voxels, device=device)
        vol.tsdf = torch.as_tensor(self.tsdf, device=vol.device).clone()
        vol.weight = torch.as_tensor(self.weight, device=vol.device).clone()
        return vol

    def surface_points(self, band: float = 0.5, world: bool = True) -> NDArray[np.float64]:
        """Centres ``(N, 3)`` of observed voxels with ``|tsdf| < band`` (near the surface)."""
        mask = (self.weight > 0) & (np.abs(self.tsdf) < band)
        idx = np.argwhere(mask)
        pts = (idx + 0.5) * self.voxel_size
        return transform_points(self.T_world_task, pts) if world else pts

    def surface_mesh(self, world: bool = True) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
        """Zero-level-set mesh ``(vertices (V, 3), faces (F, 3))`` by marching cubes over observed voxels.

        Returns empty arrays when the volume holds no surface.
        """
        from skimage.measure import marching_cubes

        observed = self.weight > 0
        if not observed.any() or self.tsdf[observed].min() > 0 or self.tsdf[observed].max() < 0:
            return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32)
        vol = np.where(observed, self.tsdf, 1.0).astype(np.float32)
        try:
            verts, faces, _, _ = marching_cubes(vol, level=0.0)
        except (ValueError, RuntimeError):
            return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32)
        # each vertex lies on a voxel edge: keep it only if both ends were observed (no walls
        # between observed space and the unknown)
        lo = np.clip(np.floor(verts).astype(int), 0, self.resolution - 1)
        hi = np.clip(np.ceil(verts).astype(int), 0, self.resolution - 1)
        v_ok = observed[lo[:, 0], lo[:, 1], lo[:, 2]] & observed[hi[:, 0], hi[:, 1], hi[:, 2]]
        f_ok = v_ok[faces].all(axis=1)
        faces = faces[f_ok]
        used = np.unique(faces)
        remap = np.full(len(verts), -1, np.int64)
        remap[used] = np.arange(len(used))
        verts, faces = verts[used], remap[faces]
        verts = (verts + 0.5) * self.voxel_size
        if world:
            verts = transform_points(self.T_world_task, verts)
        return verts.astype(np.float32), faces.astype(np.int32)


class TSDFVolume:
    """A TSDF over the task cube (see module docstring); integration is batched over frames."""

    def __init__(
        self,
        T_world_task: NDArray[np.floating],
        resolution: int = 40,
        size: float = 0.30,
        trunc_voxels: float = 4.0,
        max_depth: float = 3.0,
        device: str | torch.device = "cpu",
    ) -> None:
        self.T_world_task = np.asarray(T_world_task, dtype=np.float64).copy()
        self.resolution = int(resolution)
        self.size = float(size)
        self.voxel_size = self.size / self.resolution
        self.trunc_voxels = float(trunc_voxels)
        self.trunc = self.trunc_voxels * self.voxel_size
        self.max_depth = float(max_depth)
        self.device = torch.device(device)
        shape = (self.resolution,) * 3
        self.tsdf = torch.ones(shape, dtype=torch.float32, device=self.device)
        self.weight = torch.zeros(shape, dtype=torch.float32, device=self.device)
        r = torch.arange(self.resolution, dtype=torch.float32, device=self.device)
        ii, jj, kk = torch.meshgrid(r, r, r, indexing="ij")
        self._centres_task = (torch.stack([ii, jj, kk], -1).reshape(-1, 3) + 0.5) * self.voxel_size

    def reset(self) -> None:
        self.tsdf.fill_(1.0)
        self.weight.zero_()

    @classmethod
    def fuse(cls, T_world_task: NDArray[np.floating], grids: list[tuple[torch.Tensor, torch.Tensor]]) -> TSDFVolume:
        """The volume whose observations are those of several volumes over the same cube:
        ``grids`` = ``[(tsdf, weight), ...]`` ``(R, R, R)`` each (e.g. ``(vol.tsdf, vol.weight)`` of
        single-view volumes). The weight-averaged sum :meth:`integrate` computes for a batch of the
        same frames, so a view rendered once serves every fused combination it is part of; one
        grid gives a copy of it. Unobserved voxels keep tsdf 1, weight 0."""
        if not grids:
            raise ValueError("TSDFVolume.fuse: no grids to fuse")
        R = int(grids[0][0].shape[0])
        vol = cls(T_world_task, resolution=R)
        if len(grids) == 1:
            vol.tsdf, vol.weight = grids[0][0].clone(), grids[0][1].clone()
            return vol
        wsum = torch.stack([w for _, w in grids]).sum(0)
        tsum = torch.stack([t * w for t, w in grids]).sum(0)
        vol.weight = wsum
        vol.tsdf = torch.where(wsum > 0, tsum / wsum.clamp(min=1.0), torch.ones_like(wsum))
        return vol

    def voxel_centres(self, world: bool = False) -> NDArray[np.float64]:
        """Voxel centres ``(R^3, 3)`` in C order of ``[i, j, k]``, task frame (or world)."""
        c = self._centres_task.cpu().numpy().astype(np.float64)
        return transform_points(self.T_world_task, c) if world else c

    @torch.no_grad()
    def integrate(
        self,
        depth: NDArray | torch.Tensor,
        intrinsics: CameraIntrinsics,
        T_world_cam: NDArray[np.floating],
        name: str = "depth",
    ) -> None:
        """Fuse depth images into the volume (``name`` is how errors and warnings call them).

        depth: (H, W) or (B, H, W) float metres (0 = no return); T_world_cam: (4, 4) or (B, 4, 4),
        OpenCV camera axes. All B frames share ``intrinsics``. Equivalent to integrating them one
        after another (weights are 1 per observation, so the running average is a sum).
        """
        validate_depth(depth, intrinsics, name)
        d = torch.as_tensor(depth, dtype=torch.float32, device=self.device)
        if d.ndim == 2:
            d = d[None]
        T = np.asarray(T_world_cam, dtype=np.float64).reshape(-1, 4, 4)
        if T.shape[0] != d.shape[0]:
            raise ValueError(f"integrate: {d.shape[0]} depth images but {T.shape[0]} camera poses")
        T_cam_task = torch.as_tensor(invert(T) @ self.T_world_task, dtype=torch.float32, device=self.device)
        if self._integrate_kernel(d, intrinsics, T_cam_task):
            return
        p = torch.einsum("bij,nj->bni", T_cam_task[:, :3, :3], self._centres_task) + T_cam_task[:, None, :3, 3]
        z = p[..., 2]
        fx, fy, cx, cy = intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy
        zs = z.clamp(min=1e-6)
        x_n = p[..., 0] / zs
        y_n = p[..., 1] / zs
        u = torch.round(x_n * fx + cx).long()
        v = torch.round(y_n * fy + cy).long()
        H, W = intrinsics.height, intrinsics.width
        inside = (z > 1e-6) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        b_idx = torch.arange(d.shape[0], device=self.device)[:, None].expand_as(u)
        ds = torch.zeros_like(z)
        ds[inside] = d[b_idx[inside], v[inside], u[inside]]
        valid = inside & (ds > 1e-3) & (ds < self.max_depth)
        sdf = (ds - z) * torch.sqrt(1.0 + x_n**2 + y_n**2)
        valid &= sdf >= -self.trunc
        tsdf_obs = torch.clamp(sdf / self.trunc, max=1.0)
        add_w = valid.float().sum(0)
        add_v = torch.where(valid, tsdf_obs, torch.zeros_like(tsdf_obs)).sum(0)
        w0 = self.weight.reshape(-1)
        t0 = self.tsdf.reshape(-1)
        w1 = w0 + add_w
        upd = add_w > 0
        t1 = torch.where(upd, (t0 * w0 + add_v) / w1.clamp(min=1.0), t0)
        self.tsdf = t1.reshape(self.tsdf.shape)
        self.weight = w1.reshape(self.weight.shape)

    def _integrate_kernel(self, d: torch.Tensor, intrinsics: CameraIntrinsics, T_cam_task: torch.Tensor) -> bool:
        """:meth:`integrate` in the C kernel (:mod:`acevis.core.ckernel`: one pass over the voxels, no
        per-voxel temporaries); False where it is unavailable (no compiler, ``ACEVIS_CKERNEL=0``, a
        non-CPU device), and the torch code runs."""
        from acevis.core.ckernel import kernels

        lib = kernels()
        if lib is None or self.device.type != "cpu":
            return False
        d = d.contiguous()
        T = T_cam_task.contiguous()
        c = self._centres_task.contiguous()
        t0, w0 = self.tsdf.contiguous(), self.weight.contiguous()
        t1, w1 = torch.empty_like(t0), torch.empty_like(w0)
        sums = torch.empty((2, c.shape[0]), dtype=torch.float32)
        B, H, W = d.shape
        lib.tsdf_integrate(d.data_ptr(), B, H, W, T.data_ptr(), c.data_ptr(), c.shape[0], intrinsics.fx, intrinsics.fy,
                           intrinsics.cx, intrinsics.cy, self.max_depth, self.trunc, t0.data_ptr(), w0.data_ptr(),
                           t1.data_ptr(), w1.data_ptr(), sums[0].data_ptr(), sums[1].data_ptr())
        self.tsdf, self.weight = t1, w1  # new tensors, as the torch code makes: earlier references keep their values
        return True

    def snapshot(self) -> TSDFSnapshot:
        return TSDFSnapshot(
            self.tsdf.detach().cpu().numpy().copy(),
            self.weight.detach().cpu().numpy().copy(),
            self.T_world_task.copy(),
            self.voxel_size,
            self.trunc_voxels,
        )

    def network_input(self) -> torch.Tensor:
        """``(1, R, R, R)`` float32 grid as VGN/GIGA feed their networks: near-surface voxels hold
        ``(tsdf + 1) / 2`` in (0, 1), everything else (free beyond truncation, unobserved) 0."""
        near = (self.weight > 0) & (self.tsdf.abs() < 0.98)
        return torch.where(near, 0.5 * (self.tsdf + 1.0), torch.zeros_like(self.tsdf))[None]
