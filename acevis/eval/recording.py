"""Sinks for the episodes an evaluation records (``--log failures|all``).

Uses the recording layer's ``make_sinks`` (Rerun ``episode.rrd`` + MCAP ``episode.mcap`` in the
episode's folder); when that layer only offers a Rerun sink, records ``.rrd`` alone.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


class RecordingUnavailableError(RuntimeError):
    """``--log`` was asked for but the recording layer (acevis.record) is not installed/built."""


def check_recording_available() -> str:
    """Which formats ``--log`` will write ('rrd+mcap' or 'rrd'); raises if none."""
    try:
        import acevis.record as rec
    except ImportError as e:
        raise RecordingUnavailableError(f"--log needs acevis.record ({e})") from e
    if hasattr(rec, "make_sinks"):
        return "rrd+mcap"
    try:
        from acevis.record.rerun_sink import RerunSink  # noqa: F401
    except ImportError as e:
        raise RecordingUnavailableError(
            "--log needs acevis.record.make_sinks (or at least acevis.record.rerun_sink.RerunSink); "
            f"neither is available: {e}"
        ) from e
    return "rrd"


def make_episode_sinks(folder: str | Path, threaded: bool = True, fmt: str = "both") -> Any:
    """A sink writing ``folder/episode.rrd`` and/or ``folder/episode.mcap`` (``fmt``: both, rrd,
    mcap); close it when done."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    import acevis.record as rec

    if hasattr(rec, "make_sinks"):
        return rec.make_sinks(folder, rrd=fmt in ("both", "rrd"), mcap=fmt in ("both", "mcap"), threaded=threaded)
    from acevis.core.protocols import ThreadedSink
    from acevis.record.rerun_sink import RerunSink

    sink: Any = RerunSink(folder / "episode.rrd")
    return ThreadedSink(sink) if threaded else sink


def warm_up_recording() -> None:
    """Import the recording backends now (Rerun's and the MCAP writer's imports take seconds)."""
    import importlib

    for mod in ("acevis.record.sinks", "acevis.record.rerun_sink", "acevis.record.mcap_sink"):
        try:
            importlib.import_module(mod)
        except ImportError:
            pass
