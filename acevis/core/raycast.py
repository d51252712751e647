"""Ray casting through a TSDF, batched over views and pixels (torch).

Rays start at the camera centres of ``T_world_cam`` ``(K, 4, 4)`` (OpenCV axes) and pass through
the pixel centres of a pinhole camera (usually a scaled-down one, e.g. 40x30). Each ray is clipped
to the TSDF cube and sampled every ``step_voxels`` voxels; the surface is the first zero crossing
from + to - between two *observed* samples (the TSDF's weight > 0), as a depth camera would see it.
Depths are returned along the optical axis (z-depth, like depth images), 0 where a ray hits
nothing.

Sampling is either ``"trilinear"`` (grid_sample over the observed voxels only: the unobserved
ones, whose tsdf holds the initial 1, are left out of the average so they make no spurious
crossings) or ``"nearest"`` (the voxel containing the sample).

This module also holds the pieces the information gain and the grasp detector share:
:class:`GridTensors` (a volume or snapshot as tensors), :func:`camera_rays`, :func:`ray_box`,
:func:`march` and :func:`first_crossing`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray

from acevis.core.geometry import CameraIntrinsics, invert
from acevis.core.tsdf import TSDFSnapshot, TSDFVolume

SampleMode = Literal["trilinear", "nearest"]

_OBSERVED_FRACTION = 0.5
"""A trilinear sample counts as observed when at least this share of its interpolation weight
falls on observed voxels."""


@dataclass
class GridTensors:
    """The TSDF as torch tensors, whatever it came as (a live volume or a snapshot).

    tsdf, weight: (R, R, R) float32 on ``device``, index [i, j, k] = (x, y, z) in the task frame;
    T_world_task (4, 4) float64; voxel_size metres; trunc metres (truncation distance).
    """

    tsdf: torch.Tensor
    weight: torch.Tensor
    T_world_task: NDArray[np.float64]
    voxel_size: float
    trunc: float

    @staticmethod
    def of(tsdf: TSDFVolume | TSDFSnapshot | GridTensors, device: str | torch.device | None = None) -> GridTensors:
        if isinstance(tsdf, GridTensors):
            return tsdf
        if isinstance(tsdf, TSDFVolume):
            dev = tsdf.device if device is None else torch.device(device)
            return GridTensors(tsdf.tsdf.to(dev), tsdf.weight.to(dev), tsdf.T_world_task, tsdf.voxel_size, tsdf.trunc)
        if isinstance(tsdf, TSDFSnapshot):
            dev = torch.device("cpu" if device is None else device)
            return GridTensors(
                torch.as_tensor(tsdf.tsdf, dtype=torch.float32, device=dev),
                torch.as_tensor(tsdf.weight, dtype=torch.float32, device=dev),
                np.asarray(tsdf.T_world_task, dtype=np.float64),
                float(tsdf.voxel_size),
                float(tsdf.voxel_size * tsdf.trunc_voxels),
            )
        raise TypeError(f"expected a TSDFVolume or TSDFSnapshot, got {type(tsdf).__name__}")

    @property
    def resolution(self) -> int:
        return int(self.tsdf.shape[0])

    @property
    def size(self) -> float:
        return self.voxel_size * self.resolution

    @property
    def device(self) -> torch.device:
        return self.tsdf.device

    def T_task_world(self) -> NDArray[np.float64]:
        return invert(self.T_world_task)


def camera_rays(
    T_task_cam: torch.Tensor, intrinsics: CameraIntrinsics
) -> tuple[torch.Tensor, torch.Tensor]:
    """Ray origins ``(K, 3)`` and directions ``(K, H*W, 3)`` (task frame) of every pixel centre.

    Directions are scaled so that their camera-frame z is 1: the ray parameter is the z-depth.
    Pixels are in row-major order (v, then u).
    """
    dev, dt = T_task_cam.device, T_task_cam.dtype
    u = torch.arange(intrinsics.width, device=dev, dtype=dt)
    v = torch.arange(intrinsics.height, device=dev, dtype=dt)
    vv, uu = torch.meshgrid(v, u, indexing="ij")
    d_cam = torch.stack([(uu - intrinsics.cx) / intrinsics.fx, (vv - intrinsics.cy) / intrinsics.fy,
                         torch.ones_like(uu)], -1).reshape(-1, 3)
    dirs = torch.einsum("kij,nj->kni", T_task_cam[:, :3, :3], d_cam)
    return T_task_cam[:, :3, 3], dirs


def ray_box(origins: torch.Tensor, dirs: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Slab test: entry and exit parameters ``(...)`` of rays ``o + t d`` (``(..., 3)``) through the
    box ``[lo, hi]`` (3,); ``t_near > t_far`` where a ray misses."""
    inv = 1.0 / torch.where(dirs.abs() < 1e-12, torch.full_like(dirs, 1e-12), dirs)
    t0 = (lo - origins) * inv
    t1 = (hi - origins) * inv
    t_near = torch.minimum(t0, t1).amax(-1)
    t_far = torch.maximum(t0, t1).amin(-1)
    return t_near, t_far


@dataclass
class MarchSamples:
    """Samples along N rays, S steps each (padded).

    t (N, S) ray parameter; value (N, S) tsdf at the sample; observed (N, S) bool; index (N, S)
    long flat voxel index ``(i * R + j) * R + k`` of the voxel containing the sample, -1 beyond
    the ray's end; valid (N, S) bool (inside the ray's [t0, t1]).
    """

    t: torch.Tensor
    value: torch.Tensor
    observed: torch.Tensor
    index: torch.Tensor
    valid: torch.Tensor


def march(
    grid: GridTensors,
    origins: torch.Tensor,
    dirs: torch.Tensor,
    t0: torch.Tensor,
    t1: torch.Tensor,
    step: float,
    mode: SampleMode = "trilinear",
    channels: torch.Tensor | None = None,
    with_index: bool = True,
) -> MarchSamples:
    """Sample N rays ``origins + t dirs`` (task frame, ``(N, 3)`` each) from ``t0`` to ``t1`` ``(N,)``
    every ``step`` metres of arc length. ``[t0, t1]`` must lie inside the cube (clip with
    :func:`ray_box`): samples are assigned to the nearest voxel within it.

    ``channels`` is the ``(2, R, R, R)`` stack from :func:`observed_channels` (computed when not
    given; pass it to reuse across calls). ``with_index=False`` skips the voxel indices (trilinear
    mode only; ``index`` is then empty).
    """
    R, v = grid.resolution, grid.voxel_size
    dev = origins.device
    n = origins.shape[0]
    norm = dirs.norm(dim=-1).clamp(min=1e-12)
    dt = step / norm  # (N,) parameter increment per step
    counts = torch.where(t1 >= t0, torch.floor((t1 - t0) / dt + 1e-4).long() + 1, torch.zeros_like(t0, dtype=torch.long))
    n_steps = max(int(counts.max().item()), 1) if n else 1
    s = torch.arange(n_steps, device=dev)
    valid = s[None] < counts[:, None]  # (N, S)
    t = torch.addcmul(t0[:, None], s[None].to(origins.dtype), dt[:, None])
    # continuous voxel coordinates (voxel i spans [i, i + 1)) as one affine map of t
    a = origins / v
    b = dirs / v
    need_index = with_index or mode == "nearest"
    flat = torch.empty((0,), dtype=torch.long, device=dev)
    if need_index:
        # callers clip rays to the cube, so samples are inside it up to rounding: clamp to the
        # border voxels instead of testing every sample
        f = torch.floor(a[:, None] + t[..., None] * b[:, None]).clamp_(0, R - 1)  # (N, S, 3)
        flat_f = (f[..., 0] * R + f[..., 1]) * R + f[..., 2]  # exact in float32 up to R = 256
        flat = torch.where(valid, flat_f, torch.full_like(flat_f, -1.0)).long()
    if mode == "nearest":
        # one gather: tsdf where observed, NaN where not
        vals = torch.where(grid.weight > 0, grid.tsdf, torch.full_like(grid.tsdf, float("nan"))).reshape(-1)
        value = vals.index_select(0, flat.clamp(min=0).reshape(-1)).reshape(flat.shape)
        observed = valid & ~torch.isnan(value)
        value = torch.nan_to_num(value, nan=1.0)
    elif mode == "trilinear":
        ch = observed_channels(grid) if channels is None else channels
        # grid_sample coordinates: order (k, j, i), centres at -1 ... +1 (align_corners)
        k = 2.0 / (R - 1)
        ag = (a.flip(-1) - 0.5) * k - 1.0
        bg = b.flip(-1) * k
        g = ag[:, None] + t[..., None] * bg[:, None]  # (N, S, 3)
        smp = F.grid_sample(ch[None], g.reshape(1, -1, 1, 1, 3), mode="bilinear", padding_mode="zeros",
                            align_corners=True).reshape(2, n, n_steps)
        frac = smp[1]
        value = smp[0] / frac.clamp(min=1e-6)
        observed = valid & (frac >= _OBSERVED_FRACTION)
    else:
        raise ValueError(f"march: mode must be 'trilinear' or 'nearest', got {mode!r}")
    return MarchSamples(t, value, observed, flat, valid)


def observed_channels(grid: GridTensors) -> torch.Tensor:
    """``(2, R, R, R)``: tsdf * observed and observed (0/1), for masked trilinear sampling."""
    obs = (grid.weight > 0).to(grid.tsdf.dtype)
    return torch.stack([grid.tsdf * obs, obs])


def first_crossing(ms: MarchSamples, kind: Literal["surface", "any"] = "surface") -> tuple[torch.Tensor, torch.Tensor]:
    """First sign change along each ray between two consecutive observed samples.

    ``kind="surface"``: from + to - (a surface seen from the front); ``"any"``: either way (also
    leaving an object through its observed front side). Returns ``(step (N,) long, t (N,))``: the
    index of the sample *after* the crossing (-1 where none) and the interpolated zero crossing's
    ray parameter (0 where none).
    """
    a, b = ms.value[:, :-1], ms.value[:, 1:]
    both = ms.observed[:, :-1] & ms.observed[:, 1:]
    down = (a > 0) & (b <= 0)
    cross = both & (down if kind == "surface" else down | ((a <= 0) & (b > 0)))
    n, s1 = cross.shape
    if s1 == 0:
        return torch.full((n,), -1, dtype=torch.long, device=ms.t.device), ms.t.new_zeros(n)
    has = cross.any(1)
    j = torch.argmax(cross.to(torch.uint8), dim=1)  # first True
    ar = torch.arange(n, device=ms.t.device)
    fa, fb = a[ar, j], b[ar, j]
    ta, tb = ms.t[ar, j], ms.t[ar, j + 1]
    denom = fa - fb
    w = torch.where(denom.abs() > 1e-9, fa / denom, torch.full_like(fa, 0.5)).clamp(0.0, 1.0)
    t_hit = torch.where(has, ta + w * (tb - ta), torch.zeros_like(ta))
    step = torch.where(has, j + 1, torch.full_like(j, -1))
    return step, t_hit


@dataclass
class RaycastResult:
    """What the TSDF shows from K views.

    depth: (K, H, W) float32 z-depth metres of the first + to - crossing (0: no surface);
    hit: (K, H, W) bool; voxel_indices: (K, H, W, S) long flat voxel indices
    ``(i * R + j) * R + k`` of the samples before the hit (-1 elsewhere), only when asked for.
    """

    depth: torch.Tensor
    hit: torch.Tensor
    voxel_indices: torch.Tensor | None = None

    def depth_numpy(self) -> NDArray[np.float32]:
        return self.depth.detach().cpu().numpy().astype(np.float32)


def as_pose_batch(T_world_cam: NDArray[np.floating]) -> NDArray[np.float64]:
    """Camera poses as a (K, 4, 4) float64 batch (a single (4, 4) becomes K = 1)."""
    T = np.asarray(T_world_cam, dtype=np.float64)
    if T.shape == (4, 4):
        T = T[None]
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"T_world_cam must be (K, 4, 4) or (4, 4), got shape {T.shape}")
    return T


@torch.no_grad()
def raycast(
    tsdf: TSDFVolume | TSDFSnapshot | GridTensors,
    T_world_cam: NDArray[np.floating],
    intrinsics: CameraIntrinsics,
    step_voxels: float = 0.5,
    mode: SampleMode = "trilinear",
    return_voxels: bool = False,
    near: float = 0.0,
    far: float = 10.0,
    max_samples_per_chunk: int = 4_000_000,
) -> RaycastResult:
    """Render the TSDF's surface from ``T_world_cam`` ``(K, 4, 4)`` (or one ``(4, 4)``) with
    ``intrinsics`` (any resolution; a scaled-down camera keeps it cheap).

    Rays are clipped to the cube and to ``[near, far]`` z-depth and sampled every
    ``step_voxels`` voxels. ``return_voxels`` adds the flat indices of the voxels each ray passed
    before its hit (all its voxels in the cube when it hits nothing).
    """
    grid = GridTensors.of(tsdf)
    T = as_pose_batch(T_world_cam)
    K, H, W = len(T), intrinsics.height, intrinsics.width
    o, d, t0, t1, dt, n_steps = _rays(grid, T, intrinsics, step_voxels, near, far)
    if not return_voxels and mode in ("trilinear", "nearest"):
        got = march_kernel(grid, o, d, t0, dt, n_steps, step_voxels, mode, "surface")
        if got is not None:
            j, t_hit = got
            return RaycastResult(t_hit.reshape(K, H, W), (j >= 0).reshape(K, H, W), None)
    return _raycast_torch(grid, K, H, W, o, d, t0, t1, dt, n_steps, step_voxels, mode, return_voxels,
                          max_samples_per_chunk)


def _rays(grid: GridTensors, T: NDArray[np.float64], intrinsics: CameraIntrinsics, step_voxels: float, near: float,
          far: float) -> tuple[torch.Tensor, ...]:
    """Every pixel's ray of every view, clipped to the cube and ``[near, far]``: origins and
    directions ``(N, 3)``, ``t0``, ``t1``, the parameter step ``dt`` and the sample count ``(N,)``."""
    K = len(T)
    dev = grid.device
    T_task_cam = torch.as_tensor(grid.T_task_world() @ T, dtype=torch.float32, device=dev)
    origins, dirs = camera_rays(T_task_cam, intrinsics)
    n_pix = intrinsics.height * intrinsics.width
    o = origins[:, None].expand(K, n_pix, 3).reshape(-1, 3)
    d = dirs.reshape(-1, 3)
    lo = torch.zeros(3, device=dev)
    hi = torch.full((3,), grid.size, device=dev)
    t_near, t_far = ray_box(o, d, lo, hi)
    t0 = t_near.clamp(min=near)
    t1 = t_far.clamp(max=far)
    step = step_voxels * grid.voxel_size
    dt = step / d.norm(dim=-1).clamp(min=1e-12)
    n_steps = torch.where(t1 > t0, torch.floor((t1 - t0) / dt + 1e-4).long() + 1, torch.zeros_like(t0, dtype=torch.long))
    return o, d, t0, t1, dt, n_steps


def skip_field(grid: GridTensors, mode: SampleMode) -> torch.Tensor:
    """``uint8`` chessboard distance (in cells, capped at 255) to the nearest cell where a sample can be
    observed with tsdf <= 0, the second sample of any crossing: for ``"nearest"`` the ``R^3`` voxels
    (observed, tsdf <= 0), for ``"trilinear"`` the ``(R+1)^3`` cells of grid_sample's 2x2x2 corner
    blocks (``floor`` of the sample's grid coordinate + 1) with such a voxel among their corners.
    A trilinear sample whose observed corners all hold tsdf > 0 interpolates to > 0 (or is not
    observed), so a march may step over cells far from any seed without missing a crossing. The
    seed test is ``tsdf < 1e-20`` (not ``<= 0``): a tiny positive value times a small weight could
    round to 0."""
    from acevis.core.ckernel import kernels

    lib = kernels()
    assert lib is not None
    R = grid.resolution
    n = R + 1 if mode == "trilinear" else R
    tsdf = grid.tsdf.detach().to("cpu", torch.float32).contiguous()
    weight = grid.weight.detach().to("cpu", torch.float32).contiguous()
    seed = np.empty((n, n, n), np.uint8)
    lib.skip_seeds(tsdf.data_ptr(), weight.data_ptr(), R, 1 if mode == "trilinear" else 0, seed.ctypes.data)
    dist = np.empty_like(seed)
    work = np.empty((n + 2) ** 3, np.uint8)
    lib.chessboard_distance(seed.ctypes.data, dist.ctypes.data, work.ctypes.data, n, n, n)
    return torch.from_numpy(dist)


def march_kernel(grid: GridTensors, o: torch.Tensor, d: torch.Tensor, t0: torch.Tensor, dt: torch.Tensor,
                 n_steps: torch.Tensor, step_voxels: float, mode: SampleMode,
                 kind: Literal["surface", "any"] = "surface", skip: bool = True,
                 threads: int | None = None) -> tuple[torch.Tensor, torch.Tensor] | None:
    """:func:`first_crossing` of :func:`march` over whole rays (``t = t0 + s dt``, ``s < n_steps``), in
    the C kernel (:mod:`acevis.core.ckernel`) with empty-space skipping (:func:`skip_field`; ``skip``
    False evaluates every sample): the same samples, the same float32 arithmetic as torch's, so the
    same steps and crossings. Returns ``(step, t)`` as :func:`first_crossing` does, or None when the
    kernel is unavailable (no C compiler, ``ACEVIS_CKERNEL=0``) or the grid is not on the CPU.
    Rays are split over ``threads`` (default torch's count; the kernel releases the GIL)."""
    from acevis.core.ckernel import kernels

    lib = kernels()
    if lib is None or grid.device.type != "cpu":
        return None
    R, v = grid.resolution, grid.voxel_size
    a = o / v
    b = d / v
    if mode == "trilinear":
        k = 2.0 / (R - 1)
        ag = ((a.flip(-1) - 0.5) * k - 1.0).contiguous()
        bg = (b.flip(-1) * k).contiguous()
        ch = observed_channels(grid).contiguous()
    elif mode == "nearest":
        ag, bg = a.contiguous(), b.contiguous()
        ch = torch.zeros(1)
    else:
        raise ValueError(f"march: mode must be 'trilinear' or 'nearest', got {mode!r}")
    tsdf = grid.tsdf.contiguous()
    weight = grid.weight.contiguous()
    dist = skip_field(grid, mode) if skip else None
    t0c, dtc = t0.contiguous(), dt.contiguous()
    cnt = n_steps.to(torch.int64).contiguous()
    n = int(o.shape[0])
    step_out = torch.empty(n, dtype=torch.int64)
    t_out = torch.empty(n, dtype=torch.float32)
    nearest = 1 if mode == "nearest" else 0
    surface = 1 if kind == "surface" else 0

    def run(lo: int, hi: int) -> None:
        if hi <= lo:
            return

        def ptr(x: torch.Tensor, row: int = 0) -> int:
            return int(x.data_ptr()) + row * x.stride(0) * x.element_size()

        lib.march_first_crossing(ch.data_ptr(), tsdf.data_ptr(), weight.data_ptr(), R, nearest,
                                 None if dist is None else dist.data_ptr(), float(step_voxels), surface,
                                 ptr(ag, lo), ptr(bg, lo), ptr(t0c, lo), ptr(dtc, lo), ptr(cnt, lo), hi - lo,
                                 ptr(step_out, lo), ptr(t_out, lo))

    n_threads = max(1, int(torch.get_num_threads() if threads is None else threads))
    if n_threads == 1 or n < 4096:
        run(0, n)
    else:
        from concurrent.futures import ThreadPoolExecutor

        bounds = np.linspace(0, n, n_threads + 1).astype(int)
        with ThreadPoolExecutor(n_threads) as ex:
            list(ex.map(lambda i: run(int(bounds[i]), int(bounds[i + 1])), range(n_threads)))
    return step_out, t_out


def _raycast_torch(grid: GridTensors, K: int, H: int, W: int, o: torch.Tensor, d: torch.Tensor, t0: torch.Tensor,
                   t1: torch.Tensor, dt: torch.Tensor, n_steps: torch.Tensor, step_voxels: float, mode: SampleMode,
                   return_voxels: bool, max_samples_per_chunk: int) -> RaycastResult:
    """:func:`raycast` in torch: block marches (the path for voxel lists, other devices and machines
    without a C compiler)."""
    dev = grid.device
    N = o.shape[0]
    depth = torch.zeros(N, device=dev)
    hit = torch.zeros(N, dtype=torch.bool, device=dev)
    step = step_voxels * grid.voxel_size
    ch = observed_channels(grid) if mode == "trilinear" else None
    S = int(n_steps.max().item()) if N else 0
    voxels = torch.full((N, max(S, 1)), -1, dtype=torch.long, device=dev) if return_voxels else None
    # march in blocks of steps (each block overlaps the next by one sample so no crossing is
    # missed) and drop the rays that have hit: most rays stop well before leaving the cube
    block = 32
    alive = torch.nonzero(n_steps > 0).squeeze(1)
    chunk = max(1, max_samples_per_chunk // (block + 1))
    for b0 in range(0, max(S, 1), block):
        if len(alive) == 0:
            break
        alive = alive[n_steps[alive] > b0]
        still: list[torch.Tensor] = []
        for c0 in range(0, len(alive), chunk):
            sel = alive[c0:c0 + chunk]
            ts = t0[sel] + b0 * dt[sel]
            te = t0[sel] + (torch.minimum(n_steps[sel] - 1, torch.full_like(n_steps[sel], b0 + block)) * dt[sel])
            ms = march(grid, o[sel], d[sel], ts, te, step, mode, ch, with_index=return_voxels)
            j, t_hit = first_crossing(ms, "surface")
            got = j >= 0
            depth[sel[got]] = t_hit[got]
            hit[sel[got]] = True
            if voxels is not None:
                # samples of this block before the hit (the block's last sample is the next one's first)
                idx = ms.index[:, :block]
                s_ = torch.arange(idx.shape[1], device=dev)
                before = torch.where(got[:, None], s_[None] < j[:, None], torch.ones_like(idx, dtype=torch.bool))
                w = min(block, S - b0, idx.shape[1])
                voxels[sel, b0:b0 + w] = torch.where(before, idx, torch.full_like(idx, -1))[:, :w]
            still.append(sel[~got])
        alive = torch.cat(still) if still else alive[:0]
    if voxels is not None:
        voxels = voxels.reshape(K, H, W, -1)
    return RaycastResult(depth.reshape(K, H, W), hit.reshape(K, H, W), voxels)
