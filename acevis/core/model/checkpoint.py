"""Saving and loading ACE-NBV checkpoints, with integrity checks and clear errors.

A checkpoint is one ``torch.save`` file (loaded with ``weights_only=True``) holding::

    {"format": "acevis-ace-nbv", "version": 1, "config": ModelConfig as dict,
     "state_dict": {...}, "state_sha256": hash of the tensors, "meta": {...},
     "calibration": QualityCalibration as dict (optional; absent = identity),
     "content_sha256": hash of tensors + config + calibration (files since 2026-12-24)}

``meta`` carries what made it: data hash, training config, epoch, metrics, git commit. The shipped
default lives at :data:`DEFAULT_CHECKPOINT` (package data) with a ``.sha256`` sidecar holding the
file's SHA-256; :func:`load_model` verifies both hashes and names the file and what mismatched.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import pickle
import warnings
from dataclasses import fields
from pathlib import Path
from typing import Any

import torch

from acevis.core.model.calibration import QualityCalibration
from acevis.core.model.config import ModelConfig
from acevis.core.model.network import ACENBVModel

FORMAT = "acevis-ace-nbv"
VERSION = 1
DEFAULT_CHECKPOINT = Path(__file__).with_name("weights") / "ace_nbv.pt"
"""The checkpoint shipped with acevis (trained by ``acevis datagen`` + ``acevis train``, see CARD.md)."""


class CheckpointError(RuntimeError):
    """A checkpoint file that is missing, corrupt, or does not match the model it claims to be."""


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def check_sidecar(path: Path, what: str = "checkpoint") -> None:
    """:class:`CheckpointError` when ``path`` has a ``.sha256`` sidecar its bytes do not match."""
    sidecar = path.with_name(path.name + ".sha256")
    if not sidecar.is_file():
        return
    want = (sidecar.read_text().split() or [""])[0].strip().lower()
    got = _file_sha256(path)
    if got != want:
        raise CheckpointError(f"{what} {path}: SHA-256 {got[:16]}... does not match {sidecar.name} ({want[:16]}...): "
                              "the file is corrupt or was replaced without updating its hash")


def state_sha256(state_dict: dict[str, torch.Tensor]) -> str:
    """SHA-256 over the names, dtypes, shapes and bytes of a state dict (order independent)."""
    h = hashlib.sha256()
    for k in sorted(state_dict):
        t = state_dict[k].detach().cpu().contiguous()
        h.update(f"{k}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def content_sha256(state_dict: dict[str, torch.Tensor], config: dict[str, Any], calibration: dict[str, Any] | None) -> str:
    """SHA-256 over the tensors (:func:`state_sha256`), the config and the calibration (canonical
    JSON, its free-text ``info`` left out): a flipped bit in a Platt slope is caught like one in the
    weights."""
    h = hashlib.sha256(state_sha256(state_dict).encode())
    h.update(json.dumps(_plain(config), sort_keys=True).encode())
    cal = {k: v for k, v in (calibration or {}).items() if k != "info"}
    h.update(json.dumps(_plain(cal), sort_keys=True).encode())
    return h.hexdigest()


def _plain(obj: Any) -> Any:
    """JSON round trip: meta must hold only plain types to load with ``weights_only=True``."""

    def default(o: Any) -> Any:
        if hasattr(o, "tolist"):
            return o.tolist()
        return str(o)

    return json.loads(json.dumps(obj, default=default))


def save_checkpoint(path: str | Path, model: ACENBVModel, meta: dict[str, Any] | None = None,
                    extra: dict[str, Any] | None = None, write_sidecar: bool = True) -> str:
    """Write ``model`` (+ ``meta``, + ``extra`` e.g. optimizer state for resuming, + the model's
    calibration when it is not the identity) atomically to ``path``; also ``path.sha256`` when
    ``write_sidecar``. Returns the file's SHA-256."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sd = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    meta = _plain(meta or {})
    obj: dict[str, Any] = {
        "format": FORMAT, "version": VERSION, "config": model.cfg.to_dict(),
        "state_dict": sd, "state_sha256": state_sha256(sd), "meta": meta,
    }
    if extra:
        obj["extra"] = extra
    cal = getattr(model, "calibration", None)
    if cal is not None and not cal.is_identity:
        obj["calibration"] = _plain(cal.to_dict())
    obj["content_sha256"] = content_sha256(sd, obj["config"], obj.get("calibration"))
    return write_checkpoint_file(path, obj, write_sidecar)


def write_checkpoint_file(path: Path, obj: dict[str, Any], write_sidecar: bool = True) -> str:
    """``torch.save`` of ``obj`` to ``path`` atomically (a temporary file replaces it), and its
    ``.sha256`` sidecar when ``write_sidecar``; returns the file's SHA-256."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)
    digest = hashlib.sha256(buf.getvalue()).hexdigest()
    if write_sidecar:
        path.with_name(path.name + ".sha256").write_text(f"{digest}  {path.name}\n")
    return digest


def load_checkpoint(path: str | Path | None = None, verify: bool = True) -> dict[str, Any]:
    """Read and check a checkpoint dict (see module docstring); ``path=None`` = the shipped default.

    Raises :class:`CheckpointError` naming the file for: missing file, unreadable/truncated file,
    pickled objects other than tensors and plain data (never run), wrong format or version, file
    hash != ``.sha256`` sidecar (when one exists), and with ``verify``: tensor hash !=
    ``state_sha256``, a config with unknown fields, wrong types, negative counts or non-finite
    numbers, weights whose names or shapes do not match the model the config describes.
    """
    path = Path(path) if path is not None else DEFAULT_CHECKPOINT
    if not path.is_file():
        hint = " (the shipped checkpoint is missing: reinstall acevis or train one with `acevis train`)" \
            if path == DEFAULT_CHECKPOINT else ""
        raise CheckpointError(f"checkpoint {path}: no such file{hint}")
    if verify:
        check_sidecar(path)
    try:
        with warnings.catch_warnings():  # torch warns about pickle protocols of files it then refuses
            warnings.filterwarnings("ignore", message="Detected pickle protocol", category=UserWarning)
            obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many types for a damaged zip/pickle
        raise _read_error(path, e) from e
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        fmt = obj.get("format") if isinstance(obj, dict) else type(obj).__name__
        raise CheckpointError(f"checkpoint {path}: format {fmt!r} is not {FORMAT!r}")
    if obj.get("version") != VERSION:
        raise CheckpointError(f"checkpoint {path}: version {obj.get('version')!r}, this acevis reads {VERSION}")
    for key in ("config", "state_dict", "state_sha256"):
        if key not in obj:
            raise CheckpointError(f"checkpoint {path}: field {key!r} is missing")
    if not isinstance(obj["state_dict"], dict) or not all(isinstance(v, torch.Tensor) for v in obj["state_dict"].values()):
        raise CheckpointError(f"checkpoint {path}: field 'state_dict' is not a dict of tensors")
    if verify:
        got = state_sha256(obj["state_dict"])
        if got != obj["state_sha256"]:
            raise CheckpointError(f"checkpoint {path}: weights hash {got[:16]}... != stored state_sha256 "
                                  f"{str(obj['state_sha256'])[:16]}...: the weights were altered or damaged")
        cfg = check_config(obj["config"], path)
        with torch.device("meta"):  # shapes only, no memory
            expected = ACENBVModel(cfg).state_dict()
        problem = _weights_mismatch(expected, obj["state_dict"])
        if problem:
            raise CheckpointError(f"checkpoint {path}: weights do not match its config ({problem})")
        try:
            QualityCalibration.from_dict(obj.get("calibration"))
        except (TypeError, ValueError, KeyError) as e:
            raise CheckpointError(f"checkpoint {path}: field 'calibration': {e}") from e
        if "content_sha256" in obj:  # files written before it existed are covered by their .sha256 sidecar
            try:
                got = content_sha256(obj["state_dict"], obj["config"], obj.get("calibration"))
            except (TypeError, ValueError) as e:
                raise CheckpointError(f"checkpoint {path}: field 'calibration' or 'config' cannot be hashed ({e})") from e
            if got != obj["content_sha256"]:
                raise CheckpointError(f"checkpoint {path}: content hash {got[:16]}... != stored content_sha256 "
                                      f"{str(obj['content_sha256'])[:16]}...: weights, config or calibration were altered")
    return obj


def _read_error(path: Path, e: Exception) -> CheckpointError:
    """One line for what ``torch.load(weights_only=True)`` raised (torch's own messages span lines)."""
    text = str(e)
    if isinstance(e, pickle.UnpicklingError) and "Weights only load failed" in text:
        return CheckpointError(f"checkpoint {path}: refused: it holds pickled objects other than tensors and plain "
                               "data, which could run code if loaded unsafely (nothing in it was run); a damaged file "
                               "or not an acevis checkpoint")
    if path.stat().st_size == 0:
        return CheckpointError(f"checkpoint {path}: the file is empty")
    first = next((ln.strip() for ln in text.splitlines() if ln.strip()), "")
    what = f"{type(e).__name__}: {first[:200]}" if first else type(e).__name__
    return CheckpointError(f"checkpoint {path}: cannot be read ({what}); the file is truncated or not a torch checkpoint")


def check_config(d: Any, path: str | Path = "<memory>") -> ModelConfig:
    """The :class:`ModelConfig` a checkpoint's ``config`` field describes; :class:`CheckpointError`
    names the field for unknown names, wrong types, negative counts or non-finite numbers."""
    if not isinstance(d, dict):
        raise CheckpointError(f"checkpoint {path}: field 'config' is a {type(d).__name__}, not a dict")
    try:
        cfg = ModelConfig.from_dict(d)
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {path}: field 'config': {e}") from e
    default = ModelConfig()
    for f in fields(ModelConfig):
        v, want = getattr(cfg, f.name), type(getattr(default, f.name))
        where = f"checkpoint {path}: field 'config.{f.name}'"
        if want is bool and not isinstance(v, bool):
            raise CheckpointError(f"{where} must be true or false, got {v!r}")
        if want is int and (isinstance(v, bool) or not isinstance(v, int) or v < 0):
            raise CheckpointError(f"{where} must be a whole number >= 0, got {v!r}")
        if want is float and (isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v)):
            raise CheckpointError(f"{where} must be a finite number, got {v!r}")
    return cfg


def _weights_mismatch(want: dict[str, torch.Tensor], sd: dict[str, torch.Tensor]) -> str:
    """What differs between the tensors a model expects and a state dict ("" when they match)."""
    missing = sorted(set(want) - set(sd))
    unexpected = sorted(set(sd) - set(want))
    shapes = [f"{k}: file {tuple(sd[k].shape)} vs model {tuple(want[k].shape)}"
              for k in sorted(set(want) & set(sd)) if tuple(sd[k].shape) != tuple(want[k].shape)]
    parts = []
    if missing:
        parts.append(f"missing {missing[:5]}{' ...' if len(missing) > 5 else ''}")
    if unexpected:
        parts.append(f"unexpected {unexpected[:5]}{' ...' if len(unexpected) > 5 else ''}")
    if shapes:
        parts.append(f"{len(shapes)} shape mismatch(es): " + "; ".join(shapes[:5]) + ("; ..." if len(shapes) > 5 else ""))
    return ", ".join(parts)


def model_from_checkpoint(obj: dict[str, Any], path: str | Path = "<memory>") -> ACENBVModel:
    """Build the model a checkpoint dict describes; a config/weights mismatch names the tensors."""
    cfg = check_config(obj.get("config"), path)
    model = ACENBVModel(cfg)
    sd = obj["state_dict"]
    problem = _weights_mismatch(model.state_dict(), sd)
    if problem:
        raise CheckpointError(f"checkpoint {path}: weights do not match its config ({problem})")
    model.load_state_dict(sd)
    try:
        model.calibration = QualityCalibration.from_dict(obj.get("calibration"))
    except ValueError as e:
        raise CheckpointError(f"checkpoint {path}: field 'calibration': {e}") from e
    return model


def load_model(path: str | Path | None = None, device: str | torch.device = "cpu", verify: bool = True,
               precision: str | None = None) -> ACENBVModel:
    """The model in ``path`` (default: the shipped checkpoint), in eval mode on ``device``.

    Attributes set on the model: ``checkpoint_path``, ``checkpoint_hash`` (file SHA-256),
    ``checkpoint_meta``, ``calibration`` (identity when the file has none) and
    ``inference_precision`` (``precision``, default ``$ACEVIS_PRECISION`` or auto: see
    :mod:`acevis.core.model.precision`).
    """
    from acevis.core.model.precision import set_inference_precision

    path = Path(path) if path is not None else DEFAULT_CHECKPOINT
    obj = load_checkpoint(path, verify=verify)
    model = model_from_checkpoint(obj, path)
    setattr(model, "checkpoint_path", str(path))  # noqa: B010 (attributes for recordings)
    setattr(model, "checkpoint_hash", _file_sha256(path))  # noqa: B010
    setattr(model, "checkpoint_meta", dict(obj.get("meta", {})))  # noqa: B010
    model = model.to(device).eval()
    set_inference_precision(model, precision)
    return model


def read_metadata(path: str | Path | None = None) -> dict[str, Any]:
    """What a checkpoint says about itself, read safely (``weights_only=True``, hashes checked):
    ``config``, ``meta`` (data, training, metrics, commit) and ``calibration``."""
    obj = load_checkpoint(path)
    return {"config": obj["config"], "meta": obj.get("meta", {}), "calibration": obj.get("calibration")}


def checkpoint_hash(path: str | Path | None = None) -> str:
    """SHA-256 (hex) of a checkpoint file (default: the shipped one), for recordings' metadata."""
    path = Path(path) if path is not None else DEFAULT_CHECKPOINT
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path}: no such file")
    return _file_sha256(path)
