"""Saving and loading 6-DoF detector checkpoints (:class:`Grasp6DNet`), with integrity checks.

One ``torch.save`` file, loaded with ``weights_only=True``::

    {"format": "acevis-grasp6d", "version": 1, "config": Grasp6DConfig as dict, "state_dict": {...},
     "calibration": QualityCalibration as dict, "content_sha256": ..., "meta": {...}}

``content_sha256`` covers the tensors *and* the calibration and the config (a flipped bit in the
Platt slope is caught like one in the weights); the shipped file also has a ``.sha256`` sidecar
of the whole file. Errors name the file and what did not match.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import torch

from acevis.core.grasp6d.network import Grasp6DConfig, Grasp6DNet
from acevis.core.model.calibration import QualityCalibration
from acevis.core.model.checkpoint import (
    CheckpointError,
    _file_sha256,
    _plain,
    _read_error,
    _weights_mismatch,
    check_sidecar,
    content_sha256,
    write_checkpoint_file,
)

FORMAT = "acevis-grasp6d"
VERSION = 1
DEFAULT_GRASP6D_CHECKPOINT = Path(__file__).with_name("weights") / "grasp6d.pt"
"""The 6-DoF detector shipped with acevis (``acevis datagen`` + ``acevis train-6dof``, see the card)."""


def save_grasp6d(path: str | Path, net: Grasp6DNet, meta: dict[str, Any] | None = None,
                 extra: dict[str, Any] | None = None, write_sidecar: bool = True) -> str:
    """Write ``net`` (+ ``meta``, + ``extra`` such as optimizer state) atomically; returns the file's SHA-256."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sd = {k: v.detach().cpu() for k, v in net.state_dict().items()}
    cfg, cal = net.cfg.to_dict(), _plain(net.calibration.to_dict())
    obj: dict[str, Any] = {"format": FORMAT, "version": VERSION, "config": cfg, "state_dict": sd, "calibration": cal,
                           "content_sha256": content_sha256(sd, cfg, cal), "meta": _plain(meta or {})}
    if extra:
        obj["extra"] = extra
    return write_checkpoint_file(path, obj, write_sidecar)


def load_grasp6d_checkpoint(path: str | Path | None = None) -> dict[str, Any]:
    """The checked checkpoint dict; :class:`CheckpointError` naming the file for a missing or
    unreadable file, pickled code, a wrong format, a sidecar or content hash mismatch, or weights that
    do not fit the config."""
    path = Path(path) if path is not None else DEFAULT_GRASP6D_CHECKPOINT
    if not path.is_file():
        raise CheckpointError(f"6-DoF checkpoint {path}: no such file (train one with `acevis train-6dof`)")
    check_sidecar(path, "6-DoF checkpoint")
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Detected pickle protocol", category=UserWarning)
            obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many types for a damaged zip/pickle
        raise _read_error(path, e) from e
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        fmt = obj.get("format") if isinstance(obj, dict) else type(obj).__name__
        raise CheckpointError(f"6-DoF checkpoint {path}: format {fmt!r} is not {FORMAT!r}")
    if obj.get("version") != VERSION:
        raise CheckpointError(f"6-DoF checkpoint {path}: version {obj.get('version')!r}, this acevis reads {VERSION}")
    for key in ("config", "state_dict", "calibration", "content_sha256"):
        if key not in obj:
            raise CheckpointError(f"6-DoF checkpoint {path}: field {key!r} is missing")
    sd = obj["state_dict"]
    if not isinstance(sd, dict) or not all(isinstance(v, torch.Tensor) for v in sd.values()):
        raise CheckpointError(f"6-DoF checkpoint {path}: field 'state_dict' is not a dict of tensors")
    if not isinstance(obj["config"], dict) or not isinstance(obj["calibration"], dict):
        raise CheckpointError(f"6-DoF checkpoint {path}: fields 'config' and 'calibration' must be dicts")
    got = content_sha256(sd, obj["config"], obj["calibration"])
    if got != obj["content_sha256"]:
        raise CheckpointError(f"6-DoF checkpoint {path}: content hash {got[:16]}... != stored content_sha256 "
                              f"{str(obj['content_sha256'])[:16]}...: weights, config or calibration were altered")
    return obj


def grasp6d_from_checkpoint(obj: dict[str, Any], path: str | Path = "<memory>") -> Grasp6DNet:
    try:
        cfg = Grasp6DConfig.from_dict(obj["config"])
        net = Grasp6DNet(cfg)
        problem = _weights_mismatch(net.state_dict(), obj["state_dict"])
        if problem:
            raise CheckpointError(f"6-DoF checkpoint {path}: weights do not match its config ({problem})")
        net.load_state_dict(obj["state_dict"])
        net.calibration = QualityCalibration.from_dict(obj.get("calibration"))
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"6-DoF checkpoint {path}: {e}") from e
    return net


def load_grasp6d(path: str | Path | None = None, device: str | torch.device = "cpu") -> Grasp6DNet:
    """The network in ``path`` (default: the shipped one), in eval mode; sets ``checkpoint_path``,
    ``checkpoint_hash`` (file SHA-256) and ``checkpoint_meta``."""
    path = Path(path) if path is not None else DEFAULT_GRASP6D_CHECKPOINT
    obj = load_grasp6d_checkpoint(path)
    net = grasp6d_from_checkpoint(obj, path)
    obj_meta = obj.get("meta", {})
    setattr(net, "checkpoint_path", str(path))  # noqa: B010
    setattr(net, "checkpoint_hash", _file_sha256(path))  # noqa: B010
    setattr(net, "checkpoint_meta", dict(obj_meta))  # noqa: B010
    return net.to(device).eval()
