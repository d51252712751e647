"""McapSink: writes an episode to MCAP with Foxglove schemas plus exact acevis records.

Layout (topics, frames, log times) in :mod:`acevis.record.layout`. Foxglove (and Rerun's MCAP
loader) display the standard channels; :func:`acevis.record.open` rebuilds every
:class:`StepRecord` field exactly from ``/acevis/step`` plus the depth image (``/camera/depth``,
RawImage 32FC1) and the TSDF (``/world/tsdf``, VoxelGrid of float32) it refers to.

Robust to being killed: the writer finishes the current chunk and flushes the file after every
message group (start, each step, end), so a process killed with SIGKILL leaves a file that holds
every finished step (it lacks the summary section; :func:`acevis.record.open` reads it anyway,
and :func:`acevis.record.mcap_reader.recover` rewrites it as a complete file).
"""

from __future__ import annotations

import weakref
from pathlib import Path
from typing import Any

from acevis.core.records import EpisodeEnd, EpisodeStart, StepRecord
from acevis.record import layout as L
from acevis.record import proto
from acevis.record.encoding import mcap as E
from acevis.record.output import resolve_output


class McapSink:
    """Sink writing ``<out>/episode.mcap`` (or the ``.mcap`` path given).

    path: an ``.mcap`` file or a folder (``episode.mcap`` in it); may contain ``{episode_id}`` to
    write one file per episode when the sink sees several. compression: "zstd" (default), "lz4"
    or "none". chunk_size: target uncompressed chunk size in bytes (chunks are also closed after
    every step). depth_encoding: "32FC1" (exact float32 metres, default) or "16UC1" (millimetres;
    half the size, the reader then gives depth rounded to 1 mm). surface_points: also write the
    near-surface voxel centres as a PointCloud. step_period_ns: log-time spacing of steps.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        compression: str = "zstd",
        chunk_size: int = 1 << 20,
        depth_encoding: str = "32FC1",
        surface_points: bool = True,
        step_period_ns: int = L.STEP_PERIOD_NS,
        overwrite: bool = True,
    ) -> None:
        if compression not in ("zstd", "lz4", "none"):
            raise ValueError(f"McapSink: compression must be zstd, lz4 or none, got {compression!r}")
        if depth_encoding not in ("32FC1", "16UC1"):
            raise ValueError(f"McapSink: depth_encoding must be 32FC1 or 16UC1, got {depth_encoding!r}")
        self.path_spec = Path(path)
        self.compression = compression
        self.chunk_size = int(chunk_size)
        self.depth_encoding = depth_encoding
        self.surface_points = surface_points
        self.step_period_ns = int(step_period_ns)
        self.overwrite = overwrite
        self.path: Path | None = None
        self.paths: list[Path] = []
        self._writer: Any = None
        self._finalizer: Any = None
        self._ch: dict[str, Any] = {}
        self._counts: dict[str, int] = {}
        self._last_step = -1
        self._ended = False

    # --- lifecycle -------------------------------------------------------------------------------

    def _open(self, episode_id: str) -> None:
        import foxglove
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        if self._writer is not None:
            if "{episode_id}" not in str(self.path_spec):
                raise RuntimeError(
                    f"McapSink({self.path_spec}) holds one episode and got a second EpisodeStart; "
                    "give a path with {episode_id} to write one file per episode"
                )
            self._close_writer()
        self.path = resolve_output(self.path_spec, "episode.mcap", ".mcap", episode_id)
        self.paths.append(self.path)
        comp = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, "none": None}[self.compression]
        self._ctx = foxglove.Context()
        opts = MCAPWriteOptions(compression=comp, chunk_size=self.chunk_size, profile="")
        self._writer = foxglove.open_mcap(self.path, allow_overwrite=self.overwrite, context=self._ctx,
                                          writer_options=opts)
        self._finalizer = weakref.finalize(self, _close_quietly, self._writer)
        self._make_channels()
        self._counts = {}
        self._last_step = -1
        self._ended = False

    def _make_channels(self) -> None:
        import foxglove
        from foxglove import channels as fc

        ctx = self._ctx
        self._ch = {
            L.TOPIC_TF: fc.FrameTransformChannel(L.TOPIC_TF, context=ctx),
            L.TOPIC_CALIB: fc.CameraCalibrationChannel(L.TOPIC_CALIB, context=ctx),
            L.TOPIC_DEPTH: fc.RawImageChannel(L.TOPIC_DEPTH, context=ctx),
            L.TOPIC_CHOSEN_CALIB: fc.CameraCalibrationChannel(L.TOPIC_CHOSEN_CALIB, context=ctx),
            L.TOPIC_CHOSEN_DEPTH: fc.RawImageChannel(L.TOPIC_CHOSEN_DEPTH, context=ctx),
            L.TOPIC_CHOSEN_QUALITY: fc.RawImageChannel(L.TOPIC_CHOSEN_QUALITY, context=ctx),
            L.TOPIC_TSDF: fc.VoxelGridChannel(L.TOPIC_TSDF, context=ctx),
            L.TOPIC_SURFACE: fc.PointCloudChannel(L.TOPIC_SURFACE, context=ctx),
            L.TOPIC_SCENE: fc.SceneUpdateChannel(L.TOPIC_SCENE, context=ctx),
            L.TOPIC_GRASPS: fc.SceneUpdateChannel(L.TOPIC_GRASPS, context=ctx),
            L.TOPIC_CANDIDATES: fc.SceneUpdateChannel(L.TOPIC_CANDIDATES, context=ctx),
            L.TOPIC_EXECUTED: fc.SceneUpdateChannel(L.TOPIC_EXECUTED, context=ctx),
        }
        for topic, name in ((L.TOPIC_METRICS, "acevis.StepSummary"), (L.TOPIC_START, "acevis.Record"),
                            (L.TOPIC_STEP, "acevis.Record"), (L.TOPIC_END, "acevis.Record")):
            schema = foxglove.Schema(name=name, encoding="protobuf", data=proto.schema_data())
            self._ch[topic] = foxglove.Channel(topic, schema=schema, message_encoding="protobuf", context=ctx)

    def _log(self, topic: str, msg: Any, t: int) -> int:
        """Log ``msg`` on ``topic`` at log time ``t``; returns its index on that topic."""
        self._ch[topic].log(msg, log_time=t)
        i = self._counts.get(topic, 0)
        self._counts[topic] = i + 1
        return i

    def _flush(self) -> None:
        self._writer.flush()

    def _close_writer(self) -> None:
        if self._writer is not None:
            w, self._writer = self._writer, None
            if self._finalizer is not None:
                self._finalizer.detach()
            w.close()

    def close(self) -> None:
        """Finish the file (summary, index, footer). Safe to call more than once."""
        self._close_writer()

    def __enter__(self) -> McapSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- messages --------------------------------------------------------------------------------

    def _time(self, step: int) -> int:
        return (step + 1) * self.step_period_ns

    def start(self, msg: EpisodeStart) -> None:
        self._open(msg.episode_id)
        self._writer.write_metadata(L.METADATA_START, E.start_metadata(msg))
        for topic, m in E.start_messages(msg):
            self._log(topic, m, 0)
        self._flush()

    def step(self, rec: StepRecord) -> None:
        if self._writer is None:
            raise RuntimeError("McapSink.step called before start (or after close)")
        t = self._time(rec.step)
        self._last_step = max(self._last_step, rec.step)
        first: dict[str, int] = {}  # index of this step's first message on each topic
        for topic, m in E.step_messages(rec, self.depth_encoding, self.surface_points):
            first.setdefault(topic, self._log(topic, m, t))
        self._log(L.TOPIC_STEP, E.step_record(rec, first[L.TOPIC_DEPTH], first[L.TOPIC_TSDF], self.depth_encoding), t)
        self._flush()

    def end(self, msg: EpisodeEnd) -> None:
        if self._writer is None:
            raise RuntimeError("McapSink.end called before start (or after close)")
        t = self._time(self._last_step + 1)
        for topic, m in E.end_messages(msg):
            self._log(topic, m, t)
        self._writer.write_metadata(L.METADATA_END, E.end_metadata(msg))
        self._ended = True
        self._flush()


def _close_quietly(writer: Any) -> None:
    try:
        writer.close()
    except Exception:  # interpreter shutdown: best effort
        pass
