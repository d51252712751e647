"""What makes a run reproducible: package versions and the git commit."""

from __future__ import annotations

import functools
import subprocess
from importlib import metadata
from pathlib import Path

PACKAGES = ("acevis", "numpy", "torch", "sapien", "open3d", "rerun-sdk", "foxglove-sdk", "mcap", "viser")


@functools.cache
def package_versions() -> dict[str, str]:
    out: dict[str, str] = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    import platform

    out["python"] = platform.python_version()
    return out


@functools.cache
def git_commit() -> str:
    """The commit of the acevis checkout (with ``-dirty`` if modified), or "" outside git."""
    root = Path(__file__).resolve().parent.parent
    try:
        sha = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=5).stdout.strip()
        if not sha:
            return ""
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return sha + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return ""


def provenance() -> dict[str, object]:
    """Versions, commit, and the grasp decoder's inference precision this process resolves
    (``fp32``/``bf16``: :mod:`acevis.core.model.precision`)."""
    from acevis.core.model.precision import resolve_precision

    precision: str
    try:
        precision = resolve_precision()
    except ValueError as e:
        precision = f"invalid ({e})"
    return {"versions": package_versions(), "git_commit": git_commit(), "inference_precision": precision}
