"""Recordings: Rerun and MCAP sinks, readers that give the logged records back.

Public API (heavy backends are imported on first use)::

    from acevis.record import McapSink, RerunSink, make_sinks, open, read_rrd

    sinks = make_sinks("out/ep0")                 # ThreadedSink(RerunSink) + ThreadedSink(McapSink)
    run_episode(source, policy, seed, sinks); sinks.close()
    ep = open("out/ep0/episode.mcap")             # Episode(start, steps, end): the records, exactly
    rrd = read_rrd("out/ep0/episode.rrd")         # entity paths, depth images, scalars of the .rrd

Layouts (topics, frames, entity paths, timelines): :mod:`acevis.record.layout`. What the sinks
write is built by the pure encoders of :mod:`acevis.record.encoding` (record -> messages), in the
colours of :mod:`acevis.record.palette` (the web app uses the same). Recorded ROS 2 sessions (bags)
are read and written by :mod:`acevis.bag`, which imports this package, never the reverse.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from acevis.record.mcap_reader import Episode, read_episode, recover
    from acevis.record.mcap_sink import McapSink
    from acevis.record.rerun_sink import RerunSink
    from acevis.record.rrd_reader import RrdContents, read_rrd, verify_rrd
    from acevis.record.serialize import RecordFormatError
    from acevis.record.sinks import make_sinks

_LAZY = {
    "McapSink": "acevis.record.mcap_sink",
    "RerunSink": "acevis.record.rerun_sink",
    "Episode": "acevis.record.mcap_reader",
    "read_episode": "acevis.record.mcap_reader",
    "recover": "acevis.record.mcap_reader",
    "read_rrd": "acevis.record.rrd_reader",
    "verify_rrd": "acevis.record.rrd_reader",
    "RrdContents": "acevis.record.rrd_reader",
    "RecordFormatError": "acevis.record.serialize",
    "make_sinks": "acevis.record.sinks",
}

__all__ = [
    "Episode", "McapSink", "RecordFormatError", "RerunSink", "RrdContents", "make_sinks", "open", "read_episode",
    "read_rrd", "recover", "verify_rrd",
]


def open(path: str | Path) -> Episode:  # noqa: A001 - the documented name
    """The :class:`Episode` recorded in an acevis ``.mcap`` (or a run folder holding ``episode.mcap``).

    Truncated files (a killed run) give every finished step and ``end=None``.
    """
    from acevis.record.mcap_reader import read_episode

    p = Path(path)
    if p.suffix == ".rrd":
        mcap = p.with_suffix(".mcap")
        hint = f" (open {mcap} instead)" if mcap.exists() else ""
        raise ValueError(f"{p}: .rrd files are for the Rerun viewer; acevis.record.open reads the .mcap{hint}; "
                         "use acevis.record.read_rrd to inspect an .rrd")
    return read_episode(p)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'acevis.record' has no attribute {name!r}")
