"""TSDF -> tri-plane features (GIGA-style encoder) and bilinear point-feature sampling.

Layouts (B = batch of volumes, C = feature channels, R = resolution):

* input grid ``(B, 1, R, R, R)`` indexed ``[i, j, k]`` = task-frame (x, y, z), as
  :meth:`acevis.core.tsdf.TSDFVolume.network_input` returns it;
* tri-plane ``(B, 3, C, R, R)``: plane 0 = xy (rows x, columns y), 1 = xz (rows x, columns z),
  2 = yz (rows y, columns z);
* points in normalised task coordinates ``n = p_task / size - 0.5`` in [-0.5, 0.5]^3 (voxel centres
  at ``(i + 0.5) / R - 0.5``).

The voxel features are averaged onto each plane along the remaining axis. That is GIGA's
``scatter_mean`` of voxel features onto the planes with zero padding (GIGA pads by 0.1, so a few
plane cells receive two voxels and the border none; without padding every plane cell is exactly one
voxel column and the scatter becomes a mean along an axis).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class _DoubleConv(nn.Module):
    def __init__(self, cin: int, cout: int) -> None:
        super().__init__()
        self.c1 = nn.Conv2d(cin, cout, 3, padding=1)
        self.c2 = nn.Conv2d(cout, cout, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.c2(F.relu(self.c1(x))))


class UNet2D(nn.Module):
    """U-Net with ``depth`` levels (channels base * 2^l), max-pool down, transposed-conv up, skip
    connections by concatenation and a final 1x1 conv back to ``channels``; no normalisation (as the
    Convolutional Occupancy Networks U-Net GIGA uses). Input/output ``(N, channels, H, W)`` with H, W
    divisible by 2^(depth-1)."""

    def __init__(self, channels: int, depth: int = 3, base: int = 32) -> None:
        super().__init__()
        widths = [base * 2**i for i in range(depth)]
        self.down = nn.ModuleList()
        cin = channels
        for w in widths:
            self.down.append(_DoubleConv(cin, w))
            cin = w
        self.up_t = nn.ModuleList()
        self.up_c = nn.ModuleList()
        for w in reversed(widths[:-1]):
            self.up_t.append(nn.ConvTranspose2d(cin, w, 2, stride=2))
            self.up_c.append(_DoubleConv(2 * w, w))
            cin = w
        self.out = nn.Conv2d(cin, channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = []
        for i, block in enumerate(self.down):
            x = block(x)
            if i < len(self.down) - 1:
                skips.append(x)
                x = F.max_pool2d(x, 2)
        for up_t, up_c in zip(self.up_t, self.up_c, strict=True):
            x = up_t(x)
            x = up_c(torch.cat([x, skips.pop()], 1))
        return self.out(x)


class _AxisMeans(torch.autograd.Function):
    """``(f.mean(4), f.mean(3), f.mean(2))`` of ``f (B, C, X, Y, Z)`` with one fused backward: the
    three broadcast gradients are summed in one pass instead of three expanded divisions and two
    additions over the 5-D tensor (~4x faster on CPU; the same values)."""

    @staticmethod
    def forward(ctx, f: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:  # type: ignore[override]
        ctx.shape = f.shape
        return f.mean(dim=4), f.mean(dim=3), f.mean(dim=2)

    @staticmethod
    def backward(ctx, g_xy: torch.Tensor | None, g_xz: torch.Tensor | None,  # type: ignore[override]
                 g_yz: torch.Tensor | None) -> torch.Tensor | None:
        B, C, X, Y, Z = ctx.shape
        out: torch.Tensor | None = None
        for g, dim, n in ((g_xy, 4, Z), (g_xz, 3, Y), (g_yz, 2, X)):
            if g is None:
                continue
            part = (g / n).unsqueeze(dim)
            out = part if out is None else (out.add_(part) if out.shape == ctx.shape else out + part)
        return None if out is None else out.expand(ctx.shape).contiguous()


def axis_means(f: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Means of ``f (B, C, X, Y, Z)`` along z, y and x: the xy ``(B, C, X, Y)``, xz ``(B, C, X, Z)``
    and yz ``(B, C, Y, Z)`` planes (differentiable; see :class:`_AxisMeans`)."""
    return _AxisMeans.apply(f)  # type: ignore[no-any-return]


class TriPlaneEncoder(nn.Module):
    """Conv3d(1 -> C) on the TSDF, mean onto the xy/xz/yz planes, one U-Net shared by the planes.

    ``forward(grid (B, 1, R, R, R)) -> planes (B, 3, C, R, R)``.
    """

    def __init__(self, feat_dim: int = 32, unet_depth: int = 3, unet_base: int = 32) -> None:
        super().__init__()
        self.feat_dim = feat_dim
        self.conv_in = nn.Conv3d(1, feat_dim, 3, padding=1)
        self.unet = UNet2D(feat_dim, unet_depth, unet_base)

    def forward(self, grid: torch.Tensor) -> torch.Tensor:
        if grid.ndim == 4:
            grid = grid[:, None]
        if grid.ndim != 5 or grid.shape[1] != 1:
            raise ValueError(f"TriPlaneEncoder: expected a (B, 1, R, R, R) grid, got {tuple(grid.shape)}")
        f = F.relu(self.conv_in(grid))  # (B, C, X, Y, Z)
        B, C, R = f.shape[0], f.shape[1], f.shape[2]
        xy, xz, yz = axis_means(f)  # (B, C, X, Y), (B, C, X, Z), (B, C, Y, Z)
        planes = torch.stack([xy, xz, yz], 1).reshape(B * 3, C, R, R)
        planes = self.unet(planes)
        return planes.reshape(B, 3, C, R, R)


# plane p samples the task coordinates (rows, columns) = (x, y), (x, z), (y, z). The flat index
# of a plane cell (row r, column c) in :func:`plane_table` is p (R+1)^2 + r (R+1) + c, a linear map
# of the point's integer voxel coordinates (x, y, z): the columns of _CELL_INDEX, scaled by R+1.
_POINTS_PER_SLICE = 1 << 16
"""Points per embedding-bag call: the output slice (65k x 96 floats) stays cache-resident; larger
calls run slower per point on a 2 MB-L2 CPU (measured), so longer inputs are sliced."""


def plane_table(planes: torch.Tensor) -> torch.Tensor:
    """The tri-plane as one channels-last lookup table ``(B * 3 * (R+1)^2, C)``: row
    ``(b, p, r, c)`` = ``planes[b, p, :, r, c]``, with the last row and column of every plane
    repeated once (so a bilinear corner ``+1`` never leaves the plane: ``padding_mode="border"``)."""
    B, _, C, R, _ = planes.shape
    t = planes.permute(0, 1, 3, 4, 2)  # (B, 3, R, R, C)
    t = torch.cat([t, t[:, :, :, -1:]], 3)
    t = torch.cat([t, t[:, :, -1:]], 2)  # (B, 3, R+1, R+1, C)
    return t.reshape(-1, C)


def _bilinear_bags(points: torch.Tensor, R: int) -> tuple[torch.Tensor, torch.Tensor]:
    """For ``points (B, N, 3)`` normalised task coordinates: the 4 corner rows of every (point,
    plane) in :func:`plane_table` and their bilinear weights, both ``(B * N * 3, 4)`` ordered
    (b, point, plane). grid_sample's convention: ``align_corners=False`` (cell centres at
    ``(i + 0.5) / R - 0.5``), coordinates clamped to the border cells."""
    B, N, _ = points.shape
    S = R + 1
    pix = (points * R).add_((R - 1) * 0.5).clamp_(0, R - 1)  # (B, N, 3) continuous voxel coordinates
    i0 = pix.floor()
    frac = pix.sub_(i0)
    cell = torch.tensor([[S, S, 0], [1, 0, S], [0, 1, 1]], dtype=points.dtype, device=points.device)
    base = torch.arange(B * 3, dtype=torch.int32, device=points.device).view(B, 1, 3) * (S * S)
    corner00 = (i0.reshape(-1, 3) @ cell).int().view(B, N, 3).add_(base)
    idx = (corner00.unsqueeze(-1) + torch.tensor([0, 1, S, S + 1], dtype=torch.int32, device=points.device)).view(-1, 4)
    gf = torch.cat([1.0 - frac, frac], -1).view(-1, 6)  # (1-fx, 1-fy, 1-fz, fx, fy, fz)
    # per plane (rows a, columns b): corners (r0 c0, r0 c1, r1 c0, r1 c1) = (ga gb, ga fb, fa gb, fa fb)
    rows = torch.tensor([0, 0, 3, 3, 0, 0, 3, 3, 1, 1, 4, 4], device=points.device)
    cols = torch.tensor([1, 4, 1, 4, 2, 5, 2, 5, 2, 5, 2, 5], device=points.device)
    w = (gf.index_select(1, rows) * gf.index_select(1, cols)).view(-1, 4)
    return idx, w


class _WeightedBags(torch.autograd.Function):
    """``F.embedding_bag(idx, table, per_sample_weights=w, mode="sum")`` whose backward w.r.t.
    ``table`` is one sparse (table rows x bags) @ dense product instead of embedding_bag's dense
    backward (a sort and a row-by-row accumulation: ~1.8x slower on CPU for the depth branch's
    150k bags); the same gradient up to float summation order."""

    @staticmethod
    def forward(ctx, table: torch.Tensor, idx: torch.Tensor, w: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        ctx.save_for_backward(table, idx, w)
        return F.embedding_bag(idx, table, per_sample_weights=w, mode="sum")

    @staticmethod
    def backward(ctx, g: torch.Tensor) -> tuple[torch.Tensor | None, None, torch.Tensor | None]:  # type: ignore[override]
        table, idx, w = ctx.saved_tensors
        g_table = g_w = None
        if ctx.needs_input_grad[0]:
            n_bags, k = idx.shape
            bags = torch.arange(n_bags, device=g.device).repeat_interleave(k)
            wt = torch.sparse_coo_tensor(torch.stack([idx.reshape(-1).long(), bags]), w.reshape(-1),
                                         size=(table.shape[0], n_bags), check_invariants=False)
            g_table = torch.sparse.mm(wt, g.contiguous())
        if ctx.needs_input_grad[2]:
            g_w = (table[idx.long()] * g[:, None, :]).sum(-1)
        return g_table, None, g_w


def sample_triplane(planes: torch.Tensor, points: torch.Tensor, table: torch.Tensor | None = None) -> torch.Tensor:
    """Point features ``(B, N, 3, C)`` (channels-last: xy, xz, yz plane samples of each point).

    planes: ``(B, 3, C, R, R)``; points: ``(B, N, 3)`` normalised task coordinates. Bilinear with
    grid_sample's conventions (cells centred on their voxel column, ``align_corners=False``;
    points outside the cube take the border value) but computed as a weighted embedding-bag sum of
    contiguous 4 x C rows of :func:`plane_table`: 2-3x faster than ``F.grid_sample`` on CPU (which
    reads each channel from a separate plane), identical to it within float rounding (tested), and
    differentiable w.r.t. ``planes``. ``table``: :func:`plane_table` of ``planes`` when the caller
    samples the same planes several times.
    """
    B, _, C, R, _ = planes.shape
    if points.ndim != 3 or points.shape[0] != B or points.shape[2] != 3:
        raise ValueError(f"sample_triplane: points must be (B={B}, N, 3), got {tuple(points.shape)}")
    table = plane_table(planes) if table is None else table
    N = points.shape[1]
    fast = _sample_kernel(table, B, R, C, points, 1)
    if fast is not None:
        return fast
    parts = []
    for i in range(0, max(N, 1), _POINTS_PER_SLICE):
        idx, w = _bilinear_bags(points[:, i : i + _POINTS_PER_SLICE], R)
        parts.append(_WeightedBags.apply(table, idx, w).view(B, -1, 3, C))
    return parts[0] if len(parts) == 1 else torch.cat(parts, 1)


def _sample_kernel(table: torch.Tensor, B: int, R: int, C: int, points: torch.Tensor, group: int) -> torch.Tensor | None:
    """:func:`sample_triplane` in the C kernel (:mod:`acevis.core.ckernel`: the same bilinear weights
    and embedding-bag sums, without the index and weight tensors), max-pooled over runs of ``group``
    points: ``(B, N / group, 3, C)``; None where it does not apply (autograd needs the graph, not a
    float32 CPU tensor, no compiler)."""
    if (torch.is_grad_enabled() and (table.requires_grad or points.requires_grad)) or table.dtype != torch.float32 \
            or points.dtype != torch.float32 or table.device.type != "cpu" or C > 256:
        return None
    from acevis.core.ckernel import kernels

    lib = kernels()
    if lib is None:
        return None
    tab = table.detach().contiguous()
    pts = points.detach().contiguous()
    N = pts.shape[1]
    out = torch.empty((B, N // group, 3, C), dtype=torch.float32)
    lib.triplane_sample(tab.data_ptr(), B, R, C, pts.data_ptr(), N, group, out.data_ptr())
    return out


def sample_triplane_max(planes: torch.Tensor, points: torch.Tensor, group: int,
                        table: torch.Tensor | None = None) -> torch.Tensor:
    """The max of :func:`sample_triplane` over runs of ``group`` consecutive points (``N`` a multiple
    of it): ``(B, N / group, 3 * C)``, the C_ray max-pool, in one pass where the kernel applies."""
    B, _, C, R, _ = planes.shape
    table = plane_table(planes) if table is None else table
    N = points.shape[1]
    if N % group:
        raise ValueError(f"sample_triplane_max: {N} points are not runs of {group}")
    fast = _sample_kernel(table, B, R, C, points, group)
    if fast is not None:
        return fast.reshape(B, N // group, 3 * C)
    return sample_triplane(planes, points, table).reshape(B, N // group, group, 3 * C).amax(2)
