"""Inference precision of the grasp decoder's matmuls: fp32, or bfloat16 where the CPU has it natively.

The grasp decoder's residual MLP is ~60 % of an imagination call (16 views x 512 centres). On a
CPU with native bf16 dot products (x86 AVX512_BF16 or AMX) oneDNN runs it in bfloat16 (fp32
accumulation) about 3x faster; the imagined qualities move by at most ~0.002 (tests/test_model_precision.py
bounds them on the bench scene; docs in the model card). Training always runs fp32.

``ACEVIS_PRECISION`` (``auto``, ``fp32`` or ``bf16``) chooses it for every consumer that loads a
checkpoint with :func:`acevis.core.model.load_model` (the policies, detector, calibration, web
app, bench); ``auto`` (the default) is bf16 on a CPU with native bf16 and fp32 otherwise (and on
any other device). Recordings and eval ``config.json`` name the precision used
(:func:`acevis.provenance.provenance`).
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any, Literal

import torch

Precision = Literal["fp32", "bf16"]
PRECISION_ENV = "ACEVIS_PRECISION"
CHOICES = ("auto", "fp32", "bf16")
DTYPES: dict[str, torch.dtype] = {"fp32": torch.float32, "bf16": torch.bfloat16}


@functools.cache
def native_bf16() -> bool:
    """Whether this CPU has native bf16 dot products (Linux: the ``avx512_bf16`` or ``amx_bf16``
    flag in /proc/cpuinfo). Elsewhere False: emulated bf16 is slower than fp32."""
    try:
        flags = Path("/proc/cpuinfo").read_text(errors="replace")
    except OSError:
        return False
    words = set(flags.split())
    return bool({"avx512_bf16", "amx_bf16"} & words)


def resolve_precision(choice: str | None = None, device: str | torch.device = "cpu") -> Precision:
    """``choice`` (default: ``$ACEVIS_PRECISION``, else ``auto``) as ``fp32`` or ``bf16``: ``auto``
    -> bf16 on a CPU with :func:`native_bf16`, fp32 otherwise. Raises ValueError naming the value
    (and the variable when it came from there)."""
    from_env = choice is None
    value = (os.environ.get(PRECISION_ENV, "auto") if from_env else str(choice)).strip().lower()
    if value not in CHOICES:
        where = f"{PRECISION_ENV}={value!r}" if from_env else f"precision {value!r}"
        raise ValueError(f"{where}: must be one of {', '.join(CHOICES)}")
    if value == "auto":
        return "bf16" if torch.device(device).type == "cpu" and native_bf16() else "fp32"
    return value  # type: ignore[return-value]


def set_inference_precision(model: Any, choice: str | None = None) -> Precision:
    """Set ``model``'s grasp-decoder matmul dtype from ``choice`` (see :func:`resolve_precision`) and
    its ``inference_precision`` attribute; returns the resolved precision."""
    device = next(model.parameters()).device
    prec = resolve_precision(choice, device)
    model.grasp_decoder.inference_dtype = DTYPES[prec]
    setattr(model, "inference_precision", prec)  # noqa: B010 (an attribute for recordings)
    return prec
