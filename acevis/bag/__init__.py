"""Recorded real sessions: ROS 2 bags (MCAP or sqlite3 storage) read and written without ROS.

A source beside :mod:`acevis.sim` (both give the engine a :class:`~acevis.core.protocols.Source`);
it builds on :mod:`acevis.record` (the MCAP scanner, the record format), never the reverse.

Public API (heavy backends are imported on first use)::

    from acevis.bag import BagSource, BagTopics, write_bag, inspect_bag

    src = BagSource("session.mcap", bbox)         # a recorded ROS 2 session as a Source
    write_bag("sim.mcap", observations)           # observations as a ROS 2 bag (MCAP)
    report = inspect_bag("session.mcap")          # what the bag offers (acevis inspect-bag)

Modules: :mod:`~acevis.bag.reader` (rosbag2 MCAP and sqlite3 storage), :mod:`~acevis.bag.depth`
and :mod:`~acevis.bag.depth_codecs` (depth messages, compressedDepth), :mod:`~acevis.bag.tf_buffer`
(TF lookups), :mod:`~acevis.bag.session` (frames posed by TF), :mod:`~acevis.bag.source`
(:class:`BagSource`), :mod:`~acevis.bag.writer` (topics/frames and the MCAP writer),
:mod:`~acevis.bag.rosbags_writer` (sqlite3 or MCAP through ``rosbags``), :mod:`~acevis.bag.report`
(the inspect-bag report), :mod:`~acevis.bag.export` (``acevis export-bag``).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from acevis.bag.reader import BagError
    from acevis.bag.report import inspect_bag
    from acevis.bag.source import BagSource
    from acevis.bag.writer import BagTopics, write_bag

_LAZY = {
    "BagSource": "acevis.bag.source",
    "BagError": "acevis.bag.reader",
    "BagTopics": "acevis.bag.writer",
    "write_bag": "acevis.bag.writer",
    "inspect_bag": "acevis.bag.report",
}

__all__ = ["BagError", "BagSource", "BagTopics", "inspect_bag", "write_bag"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'acevis.bag' has no attribute {name!r}")
