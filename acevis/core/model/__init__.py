"""The ACE-NBV network and its checkpoints.

Public API: :class:`ModelConfig`, :class:`ACENBVModel` (encode / predict_grasps / render),
:func:`load_model`, :func:`save_checkpoint`, :func:`checkpoint_hash`, :data:`DEFAULT_CHECKPOINT`.
"""

from acevis.core.model.checkpoint import (
    DEFAULT_CHECKPOINT,
    CheckpointError,
    checkpoint_hash,
    load_checkpoint,
    load_model,
    save_checkpoint,
)
from acevis.core.model.config import ModelConfig
from acevis.core.model.network import ACENBVModel, grid_sdf_fn, model_flops

__all__ = [
    "ACENBVModel",
    "CheckpointError",
    "DEFAULT_CHECKPOINT",
    "ModelConfig",
    "checkpoint_hash",
    "grid_sdf_fn",
    "load_checkpoint",
    "load_model",
    "model_flops",
    "save_checkpoint",
]
