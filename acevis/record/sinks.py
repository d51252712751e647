"""Registry of the sinks a run writes, like the source registry (:mod:`acevis.sources`): each kind
is a name, the file it writes in the run's folder and a maker; :func:`make_sinks` builds the named
kinds, each on its own thread.

========  ================  ===============================================================
kind      file              sink
========  ================  ===============================================================
``rrd``   ``episode.rrd``   Rerun recording (:class:`acevis.record.rerun_sink.RerunSink`)
``mcap``  ``episode.mcap``  MCAP, Foxglove schemas + acevis channels (:class:`acevis.record.mcap_sink.McapSink`)
========  ================  ===============================================================

A new kind is one :func:`register_sink_kind` call with a function ``(path, **options) -> Sink``;
the writers are imported only when a sink is made. Where a sink given a path or a folder writes:
:func:`acevis.record.output.resolve_output`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from acevis.config import ConfigError
from acevis.core.protocols import MultiSink, Sink, ThreadedSink

SinkMaker = Callable[..., Sink]
"""``make(path, **options) -> Sink``: the sink writing ``path``."""


class UnknownSinkError(ConfigError):
    """A sink kind that is not registered (the message names the kinds there are)."""


@dataclass(frozen=True)
class SinkKind:
    """A registered kind of sink: its ``name`` (``rrd``), the ``file_name`` it writes in a run's
    folder (``episode.rrd``), a one-line ``summary`` and ``make(path, **options) -> Sink``."""

    name: str
    file_name: str
    summary: str
    make: SinkMaker


SINK_KINDS: dict[str, SinkKind] = {}
DEFAULT_SINKS: tuple[str, ...] = ("rrd", "mcap")
"""What a run writes unless told otherwise: both files."""


def register_sink_kind(name: str, file_name: str, summary: str) -> Callable[[SinkMaker], SinkMaker]:
    """Decorator: register ``make(path, **options) -> Sink`` as the sink kind ``name`` writing
    ``file_name`` in a run's folder."""

    def deco(make: SinkMaker) -> SinkMaker:
        if name in SINK_KINDS and SINK_KINDS[name].make is not make:
            raise ValueError(f"sink kind {name!r} registered twice")
        SINK_KINDS[name] = SinkKind(name, file_name, summary, make)
        return make

    return deco


def describe_sinks() -> str:
    """``rrd (episode.rrd: Rerun recording), mcap (...)`` for help and errors."""
    return ", ".join(f"{k.name} ({k.file_name}: {k.summary})" for k in SINK_KINDS.values())


def sink_kind(name: str) -> SinkKind:
    """The registered kind ``name``; :class:`UnknownSinkError` naming the kinds there are."""
    try:
        return SINK_KINDS[name]
    except KeyError:
        raise UnknownSinkError(f"unknown sink {name!r}; the sinks are: {describe_sinks()}") from None


@register_sink_kind("rrd", "episode.rrd", "Rerun recording")
def _rerun_sink(path: Path, **options: Any) -> Sink:
    from acevis.record.rerun_sink import RerunSink

    return RerunSink(path, **options)


@register_sink_kind("mcap", "episode.mcap", "MCAP with Foxglove schemas")
def _mcap_sink(path: Path, **options: Any) -> Sink:
    from acevis.record.mcap_sink import McapSink

    return McapSink(path, **options)


def make_sinks(
    out_dir: str | Path,
    kinds: Sequence[str] = DEFAULT_SINKS,
    threaded: bool = True,
    options: Mapping[str, Mapping[str, Any]] | None = None,
    max_queue: int = 64,
) -> MultiSink:
    """A :class:`MultiSink` of the sink ``kinds`` (registered names, default ``rrd`` and ``mcap``),
    each writing its file in ``out_dir`` (``out_dir/episode.rrd``, ``out_dir/episode.mcap``).

    With ``threaded`` each writer runs on its own :class:`ThreadedSink` thread, so slow writing
    never stalls the loop (up to ``max_queue`` queued messages each; ``close()`` drains them).
    ``out_dir`` may contain ``{episode_id}`` (one folder per episode when the sinks see several).
    ``options[kind]`` go to that kind's maker (e.g. ``{"mcap": {"compression": "lz4"}}``).
    Unknown kinds (in ``kinds`` or ``options``) raise :class:`UnknownSinkError` before any file is made.
    """
    out = Path(out_dir)
    chosen = [sink_kind(k) for k in kinds]
    opts = dict(options or {})
    for k in opts:
        sink_kind(k)
    sinks: list[Sink] = [k.make(out / k.file_name, **dict(opts.get(k.name, {}))) for k in chosen]
    if threaded:
        sinks = [ThreadedSink(s, max_queue=max_queue) for s in sinks]
    return MultiSink(sinks)
