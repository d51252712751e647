"""The training loss of ACE-NBV (paper Sec. 4.4): L = L_q + [y=1](L_r + L_w) + L_S.

* ``L_q``: binary cross-entropy of the quality logit against the trial label;
* ``L_r``: 1 - cosine similarity of the predicted and true in-plane rotation, both as
  ``(cos 2a, sin 2a)``: invariant to the gripper's half-turn (a -> a + pi), positives only;
* ``L_w``: squared error of the width divided by ``w_max`` (i.e. in [0, 1]), positives only;
* ``L_S``: L1 between rendered and true depth (normalised units: cube side = 1), on valid rays.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from acevis.core.model.grasp_decoder import rot_from_angle


@dataclass
class LossWeights:
    quality: float = 1.0
    rotation: float = 1.0
    width: float = 1.0
    depth: float = 1.0


def rotation_loss(rot_pred: torch.Tensor, angle_true: torch.Tensor) -> torch.Tensor:
    """``1 - <rot_pred, (cos 2a, sin 2a)>`` per element ``(...)``; rot_pred ``(..., 2)`` unit vectors."""
    return 1.0 - (rot_pred * rot_from_angle(angle_true)).sum(-1)


def grasp_losses(
    pred: dict[str, torch.Tensor], label: torch.Tensor, angle: torch.Tensor, width: torch.Tensor,
    mask: torch.Tensor, w_max: float = 0.08,
) -> dict[str, torch.Tensor]:
    """Per-term grasp losses averaged over ``mask`` (quality) and ``mask & label`` (rotation, width).

    pred: the grasp decoder's output (``q_logit``, ``rot``, ``width``) ``(B, G, ...)``; label, angle,
    width, mask: ``(B, G)``.
    """
    m = mask.float()
    n = m.sum().clamp(min=1.0)
    lq = (F.binary_cross_entropy_with_logits(pred["q_logit"], label.float(), reduction="none") * m).sum() / n
    pos = (mask & (label > 0.5)).float()
    npos = pos.sum().clamp(min=1.0)
    lr = (rotation_loss(pred["rot"], angle) * pos).sum() / npos
    lw = ((((pred["width"] - width) / w_max) ** 2) * pos).sum() / npos
    return {"quality": lq, "rotation": lr, "width": lw}


def depth_loss(depth_pred: torch.Tensor, depth_true: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean L1 over ``mask``; all ``(B, R)`` in the same units."""
    m = mask.float()
    return ((depth_pred - depth_true).abs() * m).sum() / m.sum().clamp(min=1.0)


def total_loss(terms: dict[str, torch.Tensor], w: LossWeights) -> torch.Tensor:
    out = w.quality * terms["quality"] + w.rotation * terms["rotation"] + w.width * terms["width"]
    if "depth" in terms:
        out = out + w.depth * terms["depth"]
    return out
