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
        xy = f.mean(dim=4)  # (B, C, X, Y)
        xz = f.mean(dim=3)  # (B, C, X, Z)
        yz = f.mean(dim=2)  # (B, C, Y, Z)
        planes = torch.stack([xy, xz, yz], 1).reshape(B * 3, C, R, R)
        planes = self.unet(planes)
        return planes.reshape(B, 3, C, R, R)


# plane p samples the task coordinates (_ROWS[p], _COLS[p])
_ROWS = (0, 0, 1)
_COLS = (1, 2, 2)


def _plane_grid(points: torch.Tensor) -> torch.Tensor:
    """grid_sample grids ``(B, 3, N, 2)`` (x -> columns, y -> rows, in [-1, 1]) for the 3 planes."""
    return torch.stack(
        [torch.stack([points[..., _COLS[p]], points[..., _ROWS[p]]], -1) for p in range(3)], 1
    ) * 2.0


def sample_triplane_cf(planes: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Channels-first point features ``(B, 3, C, N)``: bilinear samples of the xy, xz, yz planes.

    planes: ``(B, 3, C, R, R)``; points: ``(B, N, 3)`` normalised task coordinates. Points outside
    the cube take the border value (``padding_mode="border"``); plane cells are centred on their
    voxel column (``align_corners=False``). This is grid_sample's native output layout (no copy).
    """
    B, _, C, R, _ = planes.shape
    if points.ndim != 3 or points.shape[0] != B or points.shape[2] != 3:
        raise ValueError(f"sample_triplane: points must be (B={B}, N, 3), got {tuple(points.shape)}")
    N = points.shape[1]
    out = F.grid_sample(
        planes.reshape(B * 3, C, R, R), _plane_grid(points).reshape(B * 3, 1, N, 2),
        mode="bilinear", padding_mode="border", align_corners=False,
    )  # (B*3, C, 1, N)
    return out.reshape(B, 3, C, N)


def sample_triplane(planes: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Point features ``(B, N, 3 C)`` = concat (xy, xz, yz) of bilinear plane samples (see
    :func:`sample_triplane_cf` for the channels-first version the decoders use)."""
    B, N = points.shape[:2]
    return sample_triplane_cf(planes, points).reshape(B, -1, N).transpose(1, 2)
