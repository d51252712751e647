"""Breyer et al. 2022 (active_grasp): next view by information gain about the target.

For every reachable candidate view, rays are cast through the TSDF and the distinct voxels inside
the target bbox that are still unobserved or lie behind a surface ("rear side") are counted
before the ray hits an observed surface. Utility = normalised gain - normalised travel cost; the
policy stops when the best gain falls below ``min_gain`` voxels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from acevis.core.loop import Plan, StepContext
from acevis.core.policies import register_policy
from acevis.core.policies.base import (
    CandidateViewConfig,
    DetectorChoice,
    PolicyBase,
    argmax_reachable,
    candidate_poses,
    make_detector,
)
from acevis.core.records import CandidateView, StopReason


@dataclass
class BreyerIGConfig(DetectorChoice, CandidateViewConfig):
    """Information-gain NBV (Breyer et al. 2022)."""

    downsample: int = 10
    """Cast one ray per downsample x downsample pixels of the depth camera."""
    min_gain: float = 10.0
    """Stop when the best candidate's gain is below this many voxels."""
    cost_weight: float = 1.0
    """Weight of the normalised travel distance in the utility (0: gain only, as active_grasp, whose
    cost is a constant)."""
    render_depth: bool = True
    """Also ray-cast each candidate's depth image of the TSDF (logged; does not change the choice)."""

    def __post_init__(self) -> None:
        from acevis.config import check_ranges

        super().__post_init__()
        check_ranges(self, {"downsample": (1, 1000, True), "min_gain": (-1e9, 1e9, False), "cost_weight": (0.0, 1e6, False)})


class BreyerIG(PolicyBase):
    name = "breyer-ig"

    def __init__(self, cfg: BreyerIGConfig) -> None:
        super().__init__(make_detector(cfg))
        self.cfg = cfg

    def plan(self, ctx: StepContext) -> Plan:
        from acevis.core.information_gain import information_gain

        poses, reachable = candidate_poses(ctx, self.cfg)
        if not reachable.any():
            return Plan([CandidateView(p, 0.0, False) for p in poses], None, StopReason.NO_CANDIDATES)
        intr = ctx.observation.intrinsics
        small = intr.scaled(max(1, intr.width // self.cfg.downsample), max(1, intr.height // self.cfg.downsample))
        ig = information_gain(ctx.volume, ctx.setup.target_bbox, poses, small, render_depth=self.cfg.render_depth)
        gains = np.asarray(ig.gain, dtype=np.float64)
        here = ctx.observation.T_world_cam[:3, 3]
        costs = np.linalg.norm(poses[:, :3, 3] - here, axis=1)
        g_sum = gains[reachable].sum()
        c_sum = costs[reachable].sum()
        utility = (gains / g_sum if g_sum > 0 else gains) - self.cfg.cost_weight * (costs / c_sum if c_sum > 0 else costs)
        chosen = argmax_reachable(utility, reachable)
        cands = []
        for i in range(len(poses)):
            extras = {"gain": float(gains[i]), "cost": float(costs[i]), "utility": float(utility[i])}
            img = ig.gain_images[i] if ig.gain_images is not None else None
            cands.append(
                CandidateView(poses[i], float(gains[i]), bool(reachable[i]), quality_map=None,
                              imagined_depth=(ig.depth_images[i] if ig.depth_images is not None else None),
                              extras={**extras, **({"gain_image": img} if img is not None else {})})
            )
        info = {"max_gain": float(gains[reachable].max())}
        if chosen is None:
            return Plan(cands, None, StopReason.NO_CANDIDATES, info)
        if gains[chosen] < self.cfg.min_gain:
            return Plan(cands, None, StopReason.NO_GAIN, info)
        return Plan(cands, chosen, info=info)


@register_policy("breyer-ig", BreyerIGConfig, "Breyer et al.: information gain about the target's unobserved voxels")
def _make(cfg: BreyerIGConfig) -> BreyerIG:
    return BreyerIG(cfg)
