"""The sinks a run writes: ``<out>/episode.rrd`` and ``<out>/episode.mcap``, each on its own thread
(where a sink given a path or a folder writes: :func:`acevis.record.output.resolve_output`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from acevis.core.protocols import MultiSink, Sink, ThreadedSink


def make_sinks(
    out_dir: str | Path,
    rrd: bool = True,
    mcap: bool = True,
    threaded: bool = True,
    rerun_options: dict[str, Any] | None = None,
    mcap_options: dict[str, Any] | None = None,
    max_queue: int = 64,
) -> MultiSink:
    """A :class:`MultiSink` writing ``out_dir/episode.rrd`` (Rerun) and/or ``out_dir/episode.mcap``.

    With ``threaded`` each writer runs on its own :class:`ThreadedSink` thread, so slow writing
    never stalls the loop (up to ``max_queue`` queued messages each; ``close()`` drains them).
    ``out_dir`` may contain ``{episode_id}`` (one folder per episode when the sinks see several).
    ``rerun_options``/``mcap_options`` go to :class:`RerunSink`/:class:`McapSink`.
    """
    out = Path(out_dir)
    sinks: list[Sink] = []
    if rrd:
        from acevis.record.rerun_sink import RerunSink

        sinks.append(RerunSink(out / "episode.rrd", **(rerun_options or {})))
    if mcap:
        from acevis.record.mcap_sink import McapSink

        sinks.append(McapSink(out / "episode.mcap", **(mcap_options or {})))
    if threaded:
        sinks = [ThreadedSink(s, max_queue=max_queue) for s in sinks]
    return MultiSink(sinks)
