"""The options of ``acevis datagen`` (:class:`DatagenConfig`) and their bounds: read by the
data generation (:mod:`acevis.train.datagen`) and by the scene labeller it runs
(:mod:`acevis.train.labeller`), so they live apart from both (no import circle)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

DATAGEN_RANGES: dict[str, tuple[float | None, float | None, bool]] = {
    "scenes": (1, 10_000_000, True), "seed": (0, 2**63 - 1, True), "scenes_per_shard": (1, 10_000, True),
    "targets_per_scene": (1, 16, True), "grasp_views": (1, 256, True), "extra_observations": (0, 256, True),
    "centres_per_view": (1, 4096, True), "n_angles": (1, 64, True), "max_trials_per_centre": (1, 64, True),
    "lift_speed": (1e-3, 10.0, False), "width": (16, 4096, True), "height": (16, 4096, True),
    "target_stride": (1, 64, True), "multi_tsdfs": (0, 256, True), "side_pairs": (0, 256, True),
    "polar_max_deg": (0.0, 89.0, False), "distance_min": (0.05, 2.0, False), "distance_max": (0.05, 2.0, False),
    "surface_spacing": (1e-4, 0.05, False),
}
"""Bounds of :class:`DatagenConfig`'s numbers (``--scenes -1``, ``--scenes-per-shard 0``: one line)."""


@dataclass
class DatagenConfig:
    """Options of ``acevis datagen``."""

    scenes: int = 100
    """Scenes in total (seeds seed .. seed + scenes - 1)."""
    seed: int = 0
    """First scene seed."""
    scenes_per_shard: int = 10
    """Scenes per shard file."""
    targets_per_scene: int = 2
    """Target objects labelled per scene (random, among the graspable ones)."""
    grasp_views: int = 6
    """Views per target whose grasps are labelled by physics (each is also an observation)."""
    extra_observations: int = 6
    """More observation-only views per target: rendered and fused, never labelled (the labels do
    not depend on the view that observes them, so each one adds training pairs for ~30 ms)."""
    centres_per_view: int = 64
    """Grasp centres per grasp view (acevis.core.centres, the inference sampler)."""
    n_angles: int = 6
    """In-plane angles per centre checked geometrically (evenly over the half turn)."""
    max_trials_per_centre: int = 2
    """Physics trials per centre at most (feasible angles, widest run first)."""
    lift_speed: float = 0.4
    """Trial lift speed (m/s): 0.4 gives the outcome of 0.2 on 98.7 % of 445 trials, 18 % faster."""
    width: int = 640
    """Rendered depth width (pixels) of the observations: the evaluation camera's."""
    height: int = 480
    """Rendered depth height (pixels) of the observations."""
    target_stride: int = 4
    """Depth-synthesis targets keep every n-th pixel of the noise-free render (640x480 -> 160x120)."""
    multi_tsdfs: int = 6
    """Multi-view TSDFs per target (2-4 of all rendered views fused each)."""
    side_pairs: int = 2
    """Per grasp view and input TSDF kind: how many TSDFs that did not see it pair with it."""
    polar_max_deg: float = 60.0
    """Views: largest angle from the vertical (the candidate views reach 60 deg)."""
    distance_min: float = 0.30
    """Views: nearest camera distance to the bbox centre (m)."""
    distance_max: float = 0.55
    """Views: farthest camera distance (m)."""
    noise: bool = True
    """Depth noise on the TSDF inputs, the evaluation's model (synthesis targets stay noise-free)."""
    surface_spacing: float = 0.0025
    """Spacing of the surface samples of the geometric rejection (m)."""
    renderer: str = "auto"
    """SAPIEN depth renderer: auto, vulkan or raycast (open3d)."""
    approach_contact: Literal["fail", "push"] = "fail"
    """A hand trial touching anything on the way in: 'fail' (VGN's labels) or 'push' (go on as the
    arm's execution does; the lift decides): :class:`acevis.sim.floating.TrialTiming`."""

    def __post_init__(self) -> None:
        from acevis.config import ConfigError, check_ranges

        check_ranges(self, DATAGEN_RANGES)
        if self.approach_contact not in ("fail", "push"):
            raise ConfigError(f"DatagenConfig.approach_contact must be 'fail' or 'push', got {self.approach_contact!r}")
        if self.distance_min > self.distance_max:
            raise ConfigError(f"DatagenConfig.distance_min ({self.distance_min}) exceeds distance_max ({self.distance_max})")
