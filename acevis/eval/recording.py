"""Sinks for the episodes an evaluation records (``--log failures|all``): the recording layer's
``make_sinks`` (Rerun ``episode.rrd`` and/or MCAP ``episode.mcap`` in the episode's folder).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


class RecordingUnavailableError(RuntimeError):
    """``--log`` was asked for but the recording layer (acevis.record) is not installed/built."""


def check_recording_available() -> str:
    """Which formats ``--log`` writes ('rrd+mcap'); raises when the recording layer is missing."""
    try:
        from acevis.record import make_sinks  # noqa: F401
    except ImportError as e:
        raise RecordingUnavailableError(f"--log needs acevis.record ({e})") from e
    return "rrd+mcap"


def make_episode_sinks(folder: str | Path, threaded: bool = True, fmt: str = "both") -> Any:
    """A sink writing ``folder/episode.rrd`` and/or ``folder/episode.mcap`` (``fmt``: both, rrd,
    mcap); close it when done."""
    from acevis.record import make_sinks

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    kinds = {"both": ("rrd", "mcap"), "rrd": ("rrd",), "mcap": ("mcap",)}[fmt]
    return make_sinks(folder, kinds, threaded=threaded)


def warm_up_recording() -> None:
    """Import the recording backends now (Rerun's and the MCAP writer's imports take seconds)."""
    import importlib

    for mod in ("acevis.record.sinks", "acevis.record.rerun_sink", "acevis.record.mcap_sink"):
        try:
            importlib.import_module(mod)
        except ImportError:
            pass
