"""The fields the detector samples over the task cube: S (tsdf with unobserved space classified),
O (share of observed voxels) and grad S; and the classification of unobserved voxels.

See :mod:`acevis.core.antipodal` for what the fields mean and how the stages use them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from acevis.core.antipodal.config import GeometricDetectorConfig
from acevis.core.raycast import GridTensors

SHALLOW_UNOBSERVED_TSDF = 0.25
"""Value of S at shallow unobserved voxels ('penalize' mode): free, about one voxel (on the default
grid) from a surface, so that trilinear samples between them and an observed surface stay small."""


@dataclass
class Fields:
    """Sampling fields over the task cube, read with ``grid_sample`` at *grid coordinates*
    (``g = M p_world + m`` in [-1, 1]^3, axis order (k, j, i); see :meth:`to_grid`).

    SO (1, 2, R, R, R): S and O (one ``grid_sample`` reads both), grad (1, 3, R, R, R) of S in task
    axes per metre.
    """

    SO: torch.Tensor
    grad: torch.Tensor
    M: torch.Tensor  # (3, 3) world -> grid coordinates (linear part)
    m: torch.Tensor  # (3,)
    R_tw: torch.Tensor  # (3, 3) task <- world rotation
    trunc: float

    def to_grid(self, p_world: torch.Tensor) -> torch.Tensor:
        """Grid coordinates (..., 3) of world points (..., 3)."""
        return p_world @ self.M.T + self.m

    def dir_to_grid(self, d_world: torch.Tensor) -> torch.Tensor:
        """Grid displacement (..., 3) per metre along world directions (..., 3)."""
        return d_world @ self.M.T

    @staticmethod
    def _sample(field: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        shape = g.shape[:-1]
        n = int(np.prod(shape)) if len(shape) else 1
        if n == 0:
            return field.new_zeros(shape + (field.shape[1],))
        out = torch.nn.functional.grid_sample(field, g.reshape(1, n, 1, 1, 3), mode="bilinear",
                                              padding_mode="border", align_corners=True)
        return out.reshape(field.shape[1], n).T.reshape(shape + (field.shape[1],))

    def s_at(self, g: torch.Tensor) -> torch.Tensor:
        """S at grid points (..., 3) -> (...)."""
        return self._sample(self.SO[:, :1], g)[..., 0]

    def o_at(self, g: torch.Tensor) -> torch.Tensor:
        """O at grid points (..., 3) -> (...)."""
        return self._sample(self.SO[:, 1:], g)[..., 0]

    def so_at(self, g: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """S and O at grid points (..., 3) -> two (...) tensors, one sampling pass."""
        so = self._sample(self.SO, g)
        return so[..., 0], so[..., 1]

    def normal_at(self, g: torch.Tensor) -> torch.Tensor:
        """Unit outward normals (world) (..., 3) at grid points (..., 3) (zero where the gradient vanishes)."""
        grad = self._sample(self.grad, g) @ self.R_tw  # task -> world (row vectors times R_tw = R_wt applied)
        return torch.nn.functional.normalize(grad, dim=-1, eps=1e-9)


def ball_dilate(mask: torch.Tensor, radius_voxels: float) -> torch.Tensor:
    """Voxels (R, R, R) bool within ``radius_voxels`` (Euclidean, centre to centre) of a True voxel
    of ``mask``: an exact squared distance transform truncated at the radius, separable over the
    three axes (3 (2n + 1) shifted minima, n = floor(radius))."""
    n = int(math.floor(radius_voxels))
    if n < 1:
        return mask.clone()
    big = float(3 * (n + 1) ** 2)
    d2 = torch.where(mask, 0.0, big).to(torch.float32)
    R = mask.shape
    for axis in range(3):
        pad = [0, 0, 0, 0, 0, 0]
        pad[2 * (2 - axis)] = pad[2 * (2 - axis) + 1] = n  # F.pad lists the last axis first
        padded = torch.nn.functional.pad(d2[None, None], pad, value=big)[0, 0]
        out = d2
        for k in range(-n, n + 1):
            if k == 0:
                continue
            out = torch.minimum(out, padded.narrow(axis, n + k, R[axis]) + float(k * k))
        d2 = out
    return d2 <= radius_voxels**2 + 1e-6


def unobserved_classes(grid: GridTensors, deep_distance: float, hidden_distance: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Split the grid's unobserved voxels (weight 0) into obstacles and the rest.

    Returns ``(observed, hidden)``, both (R, R, R) bool on the grid's device. An unobserved voxel
    with an observed free voxel (weight > 0, tsdf >= 0) within ``deep_distance`` metres is a
    *shadow* (the thin unobserved wedges beside objects). The others are *deep*: ``hidden`` (an
    obstacle) when an observed occupied voxel (tsdf < 0) lies within ``hidden_distance`` (inside
    an object or right behind a seen surface) or anywhere above it in its column (under a seen
    surface: the inside of an object standing on the table, however far from its seen faces,
    and the table itself). What is left is *remote*: deep unknown space with no seen surface
    near it or above it, i.e. outside the cameras' fields of view (above the scene at the edge of
    a close-up top view) or far inside a large shadow. Shadow and remote are not obstacles.
    Distances are Euclidean between voxel centres; columns run along the task frame's z (world up).
    """
    observed = grid.weight > 0
    occupied = observed & (grid.tsdf < 0)
    deep = ~observed & ~ball_dilate(observed & (grid.tsdf >= 0), deep_distance / grid.voxel_size)
    under = torch.flip(torch.cummax(torch.flip(occupied.to(torch.int8), [2]), dim=2).values, [2]) > 0
    return observed, deep & (under | ball_dilate(occupied, hidden_distance / grid.voxel_size))


def build_fields(grid: GridTensors, config: GeometricDetectorConfig) -> Fields:
    """The :class:`Fields` of ``grid`` with unobserved voxels counted as ``config.unobserved`` says."""
    observed, deep = unobserved_classes(grid, config.deep_unobserved, config.hidden_distance)
    obs = observed.to(torch.float32)
    if config.unobserved == "occupied":
        S = torch.where(observed, grid.tsdf, -torch.ones_like(grid.tsdf))
    elif config.unobserved == "penalize":
        unobs = torch.where(deep, -torch.ones_like(grid.tsdf), torch.full_like(grid.tsdf, SHALLOW_UNOBSERVED_TSDF))
        S = torch.where(observed, grid.tsdf, unobs)
    else:
        raise ValueError(f"GeometricDetectorConfig.unobserved must be 'penalize' or 'occupied', got {config.unobserved!r}")
    gx, gy, gz = torch.gradient(S, spacing=grid.voxel_size)
    T_tw = grid.T_task_world()
    R = grid.resolution
    scale = 2.0 / ((R - 1) * grid.voxel_size)
    perm = np.array([[0, 0, 1], [0, 1, 0], [1, 0, 0]], dtype=np.float64)  # (i, j, k) -> (k, j, i)
    M = scale * perm @ T_tw[:3, :3]
    m = perm @ (T_tw[:3, 3] / grid.voxel_size - 0.5) * (2.0 / (R - 1)) - 1.0
    f32: dict[str, Any] = dict(dtype=torch.float32, device=grid.device)
    return Fields(
        torch.stack([S, obs])[None].contiguous(), torch.stack([gx, gy, gz])[None].contiguous(),
        torch.as_tensor(M, **f32), torch.as_tensor(m, **f32), torch.as_tensor(T_tw[:3, :3], **f32), grid.trunc,
    )
