"""A GIGA-style 6-DoF grasp network: fused TSDF -> tri-plane features -> quality, rotation and width
at any query point, with no view input (Jiang et al. 2021; the detector of the baselines).

Unlike the ACE-NBV network (:mod:`acevis.core.model`), whose grasp decoder is told the approach
direction (the grasp view), this one predicts the whole grasp orientation at a point, as GIGA and
VGN do: one grasp per point, its quality, its approach and closing axes and its opening width.

Frames and units: points in normalised task coordinates ``n = p_task / size - 0.5`` in
[-0.5, 0.5]^3 (:mod:`acevis.core.model.encoder`); rotations in the task frame, columns (x, y, z)
of the grasp frame of :mod:`acevis.core.grasp` (+z approach, +y closing axis); widths in metres.

Rotation output: the approach axis and the closing axis as two 3-vectors made orthonormal by
Gram-Schmidt (the continuous "6D" representation; GIGA regresses a quaternion). The parallel-jaw
gripper is symmetric under a half turn about the approach, which flips the closing axis, so the
rotation loss uses ``|<y, y*>|``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from acevis.core.model.calibration import QualityCalibration
from acevis.core.model.encoder import TriPlaneEncoder, sample_triplane


@dataclass
class Grasp6DConfig:
    """Architecture of :class:`Grasp6DNet` (stored inside every checkpoint)."""

    resolution: int = 40
    """TSDF voxels per side (input grid and tri-plane resolution)."""
    feat_dim: int = 32
    """Channels per tri-plane (a point feature has 3 * feat_dim)."""
    unet_depth: int = 3
    """Levels of the 2D U-Net shared by the three planes."""
    unet_base: int = 32
    """Channels of the U-Net's first level (doubling per level)."""
    hidden: int = 128
    """Width of the decoder's residual MLP."""
    blocks: int = 4
    """Residual blocks of the decoder (two linear layers each), as GIGA's decoders."""
    w_max: float = 0.08
    """Largest predicted opening width (metres)."""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> Grasp6DConfig:
        known = {f.name for f in fields(Grasp6DConfig)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"Grasp6DConfig: unknown field(s) {unknown} (checkpoint from a newer acevis?)")
        return Grasp6DConfig(**d)


class _Block(nn.Module):
    def __init__(self, width: int) -> None:
        super().__init__()
        self.a = nn.Linear(width, width)
        self.b = nn.Linear(width, width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.b(F.relu(self.a(F.relu(x))))


def orthonormal_axes(raw: torch.Tensor) -> torch.Tensor:
    """``raw (..., 6)`` = (approach, closing) unnormalised -> rotations ``(..., 3, 3)`` with columns
    (x, y, z): z the unit approach, y the closing axis made orthogonal to it, x = y cross z."""
    z = F.normalize(raw[..., 0:3], dim=-1, eps=1e-8)
    y = raw[..., 3:6]
    y = F.normalize(y - (y * z).sum(-1, keepdim=True) * z, dim=-1, eps=1e-8)
    x = torch.cross(y, z, dim=-1)
    return torch.stack([x, y, z], -1)


class Grasp6DNet(nn.Module):
    """TSDF ``(B, 1, R, R, R)`` -> planes; ``predict(planes, points (B, N, 3))`` -> grasps.

    ``predict`` returns ``q_logit (B, N)``, ``quality (B, N)`` (calibrated unless training),
    ``quality_raw (B, N)``, ``rotation (B, N, 3, 3)`` task frame, ``width (B, N)`` metres.
    """

    def __init__(self, cfg: Grasp6DConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg or Grasp6DConfig()
        c = self.cfg
        self.encoder = TriPlaneEncoder(c.feat_dim, c.unet_depth, c.unet_base)
        self.inp = nn.Linear(3 + 3 * c.feat_dim, c.hidden)
        self.trunk = nn.Sequential(*[_Block(c.hidden) for _ in range(c.blocks)])
        self.head = nn.Linear(c.hidden, 1 + 6 + 1)
        self.calibration = QualityCalibration()
        """Raw logit -> success probability (identity until a calibration is fitted)."""

    def encode(self, grid: torch.Tensor) -> torch.Tensor:
        R = self.cfg.resolution
        if tuple(grid.shape[-3:]) != (R, R, R):
            raise ValueError(f"Grasp6DNet.encode: grid {tuple(grid.shape)} does not match resolution {R}")
        return self.encoder(grid)

    def predict(self, planes: torch.Tensor, points: torch.Tensor) -> dict[str, torch.Tensor]:
        B, N = points.shape[:2]
        f = sample_triplane(planes, points).reshape(B, N, -1)
        h = F.relu(self.trunk(self.inp(torch.cat([points, f], -1))))
        out = self.head(h)
        q_logit = out[..., 0]
        raw = torch.sigmoid(q_logit)
        cal = self.calibration
        quality = raw if (self.training or cal.is_identity) else cal.apply(q_logit)
        return {"q_logit": q_logit, "quality_raw": raw, "quality": quality,
                "rotation": orthonormal_axes(out[..., 1:7]),
                "width": torch.sigmoid(out[..., 7]) * self.cfg.w_max}

    def forward(self, grid: torch.Tensor, points: torch.Tensor) -> dict[str, torch.Tensor]:
        return self.predict(self.encode(grid), points)


def grasp6d_losses(out: dict[str, torch.Tensor], label: torch.Tensor, rotation: torch.Tensor, width: torch.Tensor,
                   mask: torch.Tensor, w_rotation: float = 1.0, w_width: float = 1.0,
                   w_max: float = 0.08) -> dict[str, torch.Tensor]:
    """GIGA's loss on a batch: quality BCE on every masked grasp; on the successful ones, the rotation
    (approach ``1 - <z, z*>`` plus closing axis ``1 - |<y, y*>|``, half-turn symmetric) and the width
    (squared error in units of ``w_max``). ``label, width, mask (B, N)``; ``rotation (B, N, 3, 3)``."""
    m = mask.float()
    n = m.sum().clamp(min=1.0)
    bce = (F.binary_cross_entropy_with_logits(out["q_logit"], label.float(), reduction="none") * m).sum() / n
    pos = m * (label > 0.5).float()
    npos = pos.sum().clamp(min=1.0)
    R = out["rotation"]
    z_err = 1.0 - (R[..., :, 2] * rotation[..., :, 2]).sum(-1)
    y_err = 1.0 - (R[..., :, 1] * rotation[..., :, 1]).sum(-1).abs()
    rot = ((z_err + y_err) * pos).sum() / npos
    wid = (((out["width"] - width) / w_max) ** 2 * pos).sum() / npos
    total = bce + w_rotation * rot + w_width * wid
    return {"total": total, "quality": bce, "rotation": rot, "width": wid}
