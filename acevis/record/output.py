"""Where a sink given a path or a folder writes (the Rerun and MCAP sinks share it; imports
nothing else of acevis, so the sinks and :mod:`acevis.record.sinks` form no import circle)."""

from __future__ import annotations

from pathlib import Path


def resolve_output(path: str | Path, default_name: str, suffix: str, episode_id: str) -> Path:
    """The file to write: ``path`` itself, ``path/default_name`` for a folder (existing, or given
    without the suffix), with ``{episode_id}`` substituted; its folder is created."""
    p = Path(str(path).replace("{episode_id}", episode_id))
    if p.is_dir() or p.suffix != suffix:
        p = p / default_name
    p.parent.mkdir(parents=True, exist_ok=True)
    return p
