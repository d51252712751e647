"""The ACE-NBV network's configuration (one dataclass, stored inside every checkpoint)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any


@dataclass
class ModelConfig:
    """Architecture and rendering settings of :class:`acevis.core.model.ACENBVModel`.

    Lengths are in *normalised task units*: the TSDF cube spans [-0.5, 0.5]^3, so 1 unit = the cube
    side (0.30 m by default).
    """

    resolution: int = 40
    """TSDF voxels per side (input grid and tri-plane resolution)."""
    feat_dim: int = 32
    """Channels per tri-plane (a point feature has 3 * feat_dim = 96)."""
    unet_depth: int = 3
    """Levels of the 2D U-Net shared by the three planes (channels 32, 64, 128)."""
    unet_base: int = 32
    """Channels of the U-Net's first level (doubling per level)."""
    grasp_hidden: int = 128
    """Width of the grasp decoder's residual MLP."""
    grasp_blocks: int = 5
    """Residual blocks (two linear layers each) of the grasp decoder."""
    ray_t_min: float = -0.5
    """C_ray: first sample along the approach ray, relative to the grasp centre (towards the hand)."""
    ray_t_max: float = 0.2
    """C_ray: last sample along the approach ray (beyond the centre, into the object)."""
    ray_step: float = 0.1
    """C_ray: spacing of the ray samples (paper: 0.1)."""
    cuboid_side: float = 0.25
    """C_geo: side of the view-aligned cuboid around the grasp centre (paper: 0.25 = 7.5 cm)."""
    use_geo_ray: bool = True
    """Ablation (Table 1): False replaces C_ray and C_geo by the centre feature C_Gp alone."""
    use_nvs: bool = True
    """Ablation (Table 1): False drops the depth-synthesis branch (no geometry decoder, no depth loss)."""
    w_max: float = 0.08
    """Largest predicted opening width (metres)."""
    sdf_hidden: int = 64
    """Width of the geometry decoder MLP(96 -> SDF)."""
    sdf_layers: int = 3
    """Hidden layers of the geometry decoder."""
    init_variance: float = 0.3
    """NeuS: initial value of the learnt variance; inv_s = exp(10 * variance)."""
    n_uniform_train: int = 64
    """NeuS samples per ray when training: uniform ones..."""
    n_importance_train: int = 32
    """... plus this many per importance (up-sampling) step..."""
    n_up_steps_train: int = 4
    """... for this many steps (paper: 64 + 4 x 32)."""
    n_uniform_infer: int = 32
    """Uniform samples per ray at inference (imagined depth maps)."""
    n_importance_infer: int = 16
    """Importance samples per step at inference."""
    n_up_steps_infer: int = 1
    """Importance steps at inference (48 samples per ray in all; within 1 mm of 64 + 4 x 32 at the
    95th percentile on analytic scenes, see tests/test_model_render.py)."""
    up_sample_inv_s: float = 64.0
    """NeuS: fixed inv_s of the first up-sampling step (doubled at every further step)."""

    @property
    def point_dim(self) -> int:
        return 3 * self.feat_dim

    @property
    def n_ray(self) -> int:
        return int(round((self.ray_t_max - self.ray_t_min) / self.ray_step)) + 1

    @property
    def grasp_in_dim(self) -> int:
        """3 + 96 + 9 * 96 = 963 with the defaults; 3 + 96 without C_ray/C_geo."""
        return 3 + self.point_dim * (10 if self.use_geo_ray else 1)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> ModelConfig:
        known = {f.name for f in fields(ModelConfig)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"ModelConfig: unknown field(s) {unknown} (checkpoint from a newer acevis?)")
        return ModelConfig(**d)
