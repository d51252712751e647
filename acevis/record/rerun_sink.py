"""RerunSink: one Rerun recording (``.rrd``) per episode, with a default blueprint.

Entity paths and timelines are listed in :mod:`acevis.record.layout`. The recording uses its own
``rr.RecordingStream`` (never the global one) saved straight to the file; every step is flushed,
so a killed run leaves a file holding every finished step (without the footer Rerun writes on
close: ``rerun rrd verify --check-footers false`` accepts it, the viewer opens it).
"""

from __future__ import annotations

import weakref
from pathlib import Path
from typing import Any

from acevis.core.records import EpisodeEnd, EpisodeStart, StepRecord
from acevis.record import layout as L
from acevis.record.encoding import rrd as E
from acevis.record.encoding.rrd import default_blueprint
from acevis.record.output import resolve_output

__all__ = ["RerunSink", "default_blueprint"]


class RerunSink:
    """Sink writing ``<out>/episode.rrd`` (or the ``.rrd`` path given).

    path: an ``.rrd`` file or a folder (``episode.rrd`` in it), may contain ``{episode_id}``.
    depth_format: "png" (uint16 mm in a 16-bit PNG as ``EncodedDepthImage``, default, ~1 mm
    resolution), "u16" (raw uint16 mm ``DepthImage``) or "f32" (raw float32 metres: exact, large).
    tsdf_mesh: log the TSDF zero level set as a mesh every step; tsdf_points: also the near-surface
    voxel centres. candidate_images: log every candidate's imagined depth and quality map at every
    step under its candidate entity (``/world/candidates/<i>/imagined_depth``, ``.../quality_map``:
    drawn in its frustum, and in the blueprint's candidate panel, one tab per candidate; on by
    default, False leaves them to the .mcap and logs only the chosen view's under ``/world/chosen``).
    The default blueprint is written at the start and again, with one candidate tab more per new
    index, at the first step with more candidates than it shows.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        depth_format: str = "png",
        tsdf_mesh: bool = True,
        tsdf_points: bool = False,
        candidate_images: bool = True,
        blueprint: bool = True,
        application_id: str = "acevis",
    ) -> None:
        if depth_format not in E.DEPTH_FORMATS:
            raise ValueError(f"RerunSink: depth_format must be png, u16 or f32, got {depth_format!r}")
        self.path_spec = Path(path)
        self.depth_format = depth_format
        self.tsdf_mesh = tsdf_mesh
        self.tsdf_points = tsdf_points
        self.candidate_images = candidate_images
        self.blueprint = blueprint
        self.application_id = application_id
        self.path: Path | None = None
        self.paths: list[Path] = []
        self.rec: Any = None
        self._finalizer: Any = None
        self._n_candidates = 0
        self._blueprint_candidates = 0
        self._last_step = 0

    # --- lifecycle -------------------------------------------------------------------------------

    def _open(self, episode_id: str) -> None:
        import rerun as rr

        if self.rec is not None:
            if "{episode_id}" not in str(self.path_spec):
                raise RuntimeError(
                    f"RerunSink({self.path_spec}) holds one episode and got a second EpisodeStart; "
                    "give a path with {episode_id} to write one file per episode"
                )
            self._close_stream()
        self.path = resolve_output(self.path_spec, "episode.rrd", ".rrd", episode_id)
        self.paths.append(self.path)
        rec = rr.RecordingStream(self.application_id, recording_id=episode_id, send_properties=True)
        rec.save(self.path, default_blueprint=default_blueprint() if self.blueprint else None)
        self.rec = rec
        self._finalizer = weakref.finalize(self, _close_quietly, rec)
        self._n_candidates = 0
        self._blueprint_candidates = 0
        self._last_step = 0

    def _close_stream(self) -> None:
        if self.rec is not None:
            rec, self.rec = self.rec, None
            if self._finalizer is not None:
                self._finalizer.detach()
            rec.flush()
            rec.disconnect()

    def close(self) -> None:
        """Flush and finish the file (Rerun writes its footer). Safe to call more than once."""
        self._close_stream()

    def __enter__(self) -> RerunSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- messages --------------------------------------------------------------------------------

    def _log(self, entries: list[E.Entry]) -> None:
        for path, archetypes, static in entries:
            self.rec.log(path, *archetypes, static=static)

    def start(self, msg: EpisodeStart) -> None:
        self._open(msg.episode_id)
        self.rec.send_recording_name(E.recording_name(msg))
        self.rec.send_property("episode", E.start_properties(msg))
        self._log(E.start_entries(msg))
        self.rec.flush()

    def step(self, r: StepRecord) -> None:
        if self.rec is None:
            raise RuntimeError("RerunSink.step called before start (or after close)")
        self._last_step = r.step
        self.rec.set_time(L.RR_TIMELINE_STEP, sequence=int(r.step))
        self.rec.set_time(L.RR_TIMELINE_SIM, duration=float(r.observation.stamp))
        self._log(E.step_entries(r, self.depth_format, self.tsdf_mesh, self.tsdf_points, self.candidate_images,
                                 self._n_candidates))
        self._n_candidates = len(r.candidates)
        if self.blueprint and self.candidate_images and len(r.candidates) > self._blueprint_candidates:
            self._blueprint_candidates = len(r.candidates)  # the viewer opens with the last default sent
            self.rec.send_blueprint(default_blueprint(self._blueprint_candidates), make_active=False,
                                    make_default=True)
        self.rec.flush()

    def end(self, msg: EpisodeEnd) -> None:
        if self.rec is None:
            raise RuntimeError("RerunSink.end called before start (or after close)")
        self.rec.set_time(L.RR_TIMELINE_STEP, sequence=int(self._last_step))
        self._log(E.end_entries(msg))
        self.rec.send_property("outcome", E.end_properties(msg))
        self.rec.flush()


def _close_quietly(rec: Any) -> None:
    try:
        rec.flush()
        rec.disconnect()
    except Exception:  # interpreter shutdown: best effort
        pass
