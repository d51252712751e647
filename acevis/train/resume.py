"""What ``--resume`` may not change: the options that decide which scenes are held out and which of
them are measured. A resumed run with another value would train on scenes it held out before, or
report metrics on another subset under the same run's name (both silent otherwise)."""

from __future__ import annotations

from pathlib import Path
from typing import Any


class ResumeConfigError(ValueError):
    """``--resume`` with a held-out split or measurement that differs from the run's own."""


def check_resume_config(saved: dict[str, Any] | None, cfg: Any, fields: tuple[str, ...], checkpoint: Path,
                        command: str) -> None:
    """Raise :class:`ResumeConfigError` naming the first of ``fields`` whose value in ``cfg`` differs
    from ``saved`` (the train_config recorded in ``checkpoint``); a checkpoint without one passes."""
    if not saved:
        return
    for name in fields:
        if name in saved and saved[name] != getattr(cfg, name):
            flag = "--" + name.replace("_", "-")
            raise ResumeConfigError(
                f"{command} --resume: {name} = {getattr(cfg, name)!r}, but the run in {checkpoint.parent} used "
                f"{saved[name]!r} (it decides the held-out scenes and what is measured): pass {flag} {saved[name]} "
                f"or start a new --out")


__all__ = ["ResumeConfigError", "check_resume_config"]
