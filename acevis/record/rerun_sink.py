"""RerunSink: one Rerun recording (``.rrd``) per episode, with a default blueprint.

Entity paths and timelines are listed in :mod:`acevis.record.layout`. The recording uses its own
``rr.RecordingStream`` (never the global one) saved straight to the file; every step is flushed,
so a killed run leaves a file holding every finished step (without the footer Rerun writes on
close: ``rerun rrd verify --check-footers false`` accepts it, the viewer opens it).
"""

from __future__ import annotations

import json
import weakref
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import CameraIntrinsics
from acevis.core.records import EpisodeEnd, EpisodeStart, StepRecord
from acevis.record import layout as L
from acevis.record.draw import (
    BEST_GRASP_RGBA,
    CHOSEN_RGBA,
    OBJECT_RGBA,
    TARGET_RGBA,
    gripper_segments,
    quality_colors,
    quality_map_rgba,
    score_colors,
)
from acevis.record.mcap_sink import resolve_output


def encode_depth_png(depth: NDArray[np.floating]) -> bytes:
    """16-bit PNG of ``depth`` (H, W) metres as millimetres (0 = no return; clipped at 65.535 m)."""
    mm = np.clip(np.round(np.nan_to_num(np.asarray(depth, np.float64), nan=0.0) * 1000.0), 0, 65535).astype(np.uint16)
    try:
        import cv2

        ok, buf = cv2.imencode(".png", mm, [cv2.IMWRITE_PNG_COMPRESSION, 1])
        if ok:
            return buf.tobytes()
    except ImportError:
        pass
    import io

    from PIL import Image

    out = io.BytesIO()
    Image.fromarray(mm).save(out, format="PNG", compress_level=1)
    return out.getvalue()


def default_blueprint() -> Any:
    """3D scene | (real depth, imagined depth, quality map of the chosen view) over time series of
    the best grasp quality, the view scores and the stage timings."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="scene", contents=["+ /world/**", "- /world/chosen/quality_map"]),
            rrb.Vertical(
                rrb.Horizontal(
                    rrb.Spatial2DView(origin="/world/camera", contents="$origin/depth", name="real depth"),
                    rrb.Spatial2DView(origin="/world/chosen", contents="$origin/imagined_depth",
                                      name="imagined depth (chosen view)"),
                    rrb.Spatial2DView(origin="/world/chosen", contents="$origin/quality_map",
                                      name="quality map (chosen view)"),
                ),
                rrb.TimeSeriesView(origin="/metrics", name="best grasp quality", contents=["/metrics/best_quality"]),
                rrb.TimeSeriesView(origin="/metrics", name="view scores (max, chosen, every candidate)",
                                   contents=["/metrics/max_score", "/metrics/chosen_score", "/metrics/scores"]),
                rrb.TimeSeriesView(origin="/metrics/timings", name="stage timings (s)"),
                row_shares=[2, 1, 1, 1],
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=False,
    )


class RerunSink:
    """Sink writing ``<out>/episode.rrd`` (or the ``.rrd`` path given).

    path: an ``.rrd`` file or a folder (``episode.rrd`` in it), may contain ``{episode_id}``.
    depth_format: "png" (uint16 mm in a 16-bit PNG as ``EncodedDepthImage``, default, ~1 mm
    resolution), "u16" (raw uint16 mm ``DepthImage``) or "f32" (raw float32 metres: exact, large).
    tsdf_mesh: log the TSDF zero level set as a mesh every step; tsdf_points: also the near-surface
    voxel centres. candidate_images: also log every candidate's imagined depth and quality map under
    ``/imagined/<i>`` (off by default: 32 more images per step; the chosen one is always logged under
    ``/world/chosen``, and the .mcap holds every candidate's maps exactly).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        depth_format: str = "png",
        tsdf_mesh: bool = True,
        tsdf_points: bool = False,
        candidate_images: bool = False,
        blueprint: bool = True,
        application_id: str = "acevis",
    ) -> None:
        if depth_format not in ("png", "u16", "f32"):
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
        self._last_step = 0
        self._timing_keys: set[str] = set()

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

    def start(self, msg: EpisodeStart) -> None:
        import rerun as rr

        self._open(msg.episode_id)
        rec = self.rec
        s = msg.setup
        rec.send_recording_name(f"{msg.policy} seed {s.seed} ({msg.source})")
        rec.send_property("episode", rr.AnyValues(
            episode_id=msg.episode_id, policy=msg.policy, source=msg.source, seed=int(s.seed),
            checkpoint_hash=msg.checkpoint_hash, git_commit=msg.git_commit,
            config=json.dumps(msg.config, default=repr), versions=json.dumps(msg.versions, default=repr),
        ))
        rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log("/world/base", _transform(s.T_world_base), rr.TransformAxes3D(0.1), static=True)
        for o in s.scene:
            v, f = np.asarray(o.vertices, np.float32), np.asarray(o.faces, np.int32)
            if len(v) == 0:
                continue
            rgba = TARGET_RGBA if o.is_target else OBJECT_RGBA
            path = f"/world/scene/{_safe(o.name)}"
            rec.log(path, _transform(o.T_world_obj), static=True)
            rec.log(f"{path}/mesh", rr.Mesh3D(vertex_positions=v, triangle_indices=f, vertex_normals=_normals(v, f),
                                              albedo_factor=rgba), static=True)
        b = s.target_bbox
        rec.log("/world/target_bbox", rr.Boxes3D(mins=[b.lo], sizes=[b.size], colors=[TARGET_RGBA], labels=["target"],
                                                 radii=0.001), static=True)
        rec.log("/episode", rr.TextDocument(_episode_markdown(msg), media_type="text/markdown"), static=True)
        rec.log("/metrics/best_quality", rr.SeriesLines(names="best grasp quality", widths=2.0), static=True)
        rec.log("/metrics/max_score", rr.SeriesLines(names="max candidate score"), static=True)
        rec.log("/metrics/chosen_score", rr.SeriesLines(names="chosen view score"), static=True)
        rec.flush()

    def step(self, r: StepRecord) -> None:
        import rerun as rr

        if self.rec is None:
            raise RuntimeError("RerunSink.step called before start (or after close)")
        rec = self.rec
        self._last_step = r.step
        rec.set_time(L.RR_TIMELINE_STEP, sequence=int(r.step))
        rec.set_time(L.RR_TIMELINE_SIM, duration=float(r.observation.stamp))
        obs = r.observation
        intr = obs.intrinsics

        # observation
        rec.log("/world/camera", _transform(obs.T_world_cam), _pinhole(intr, 0.05))
        depth = np.asarray(obs.depth)
        if self.depth_format == "png":
            rec.log("/world/camera/depth", rr.EncodedDepthImage(blob=encode_depth_png(depth), media_type="image/png",
                                                               meter=1000.0))
        elif self.depth_format == "u16":
            mm = np.clip(np.round(np.nan_to_num(depth, nan=0.0) * 1000.0), 0, 65535).astype(np.uint16)
            rec.log("/world/camera/depth", rr.DepthImage(mm, meter=1000.0))
        else:
            rec.log("/world/camera/depth", rr.DepthImage(depth.astype(np.float32), meter=1.0))

        # TSDF
        ts = r.tsdf
        rec.log("/world/tsdf/bounds", rr.Boxes3D(mins=[ts.origin], sizes=[[ts.size] * 3], colors=[[120, 120, 120, 255]],
                                                 radii=0.0005))
        if self.tsdf_mesh:
            v, f = ts.surface_mesh()
            if len(f):
                rec.log("/world/tsdf/mesh", rr.Mesh3D(vertex_positions=v, triangle_indices=f,
                                                      vertex_normals=_normals(v, f),
                                                      albedo_factor=[110, 170, 230, 255]))
            else:
                rec.log("/world/tsdf/mesh", rr.Clear(recursive=False))
        if self.tsdf_points:
            rec.log("/world/tsdf/points", rr.Points3D(ts.surface_points(), radii=0.5 * ts.voxel_size,
                                                      colors=[[110, 170, 230, 255]]))

        # grasps
        g = r.grasps
        if len(g):
            seg = gripper_segments(g.poses, g.widths)  # (N, 4, 2, 3)
            cols = np.repeat(quality_colors(g.qualities), seg.shape[1], axis=0)
            rec.log("/world/grasps", rr.LineStrips3D(seg.reshape(-1, 2, 3), colors=cols, radii=0.0006),
                    rr.AnyValues(quality=g.qualities, width=g.widths))
        else:
            rec.log("/world/grasps", rr.Clear(recursive=False))
        if r.best_grasp is not None:
            b = r.best_grasp
            seg = gripper_segments(g.poses[b][None], g.widths[b:b + 1])[0]
            rec.log("/world/grasps/best", rr.LineStrips3D(seg, colors=[BEST_GRASP_RGBA], radii=0.0015,
                                                          labels=[f"best q={g.qualities[b]:.3f}"], show_labels=False),
                    rr.AnyValues(quality=float(g.qualities[b]), width=float(g.widths[b]), index=int(b)))
        else:
            rec.log("/world/grasps/best", rr.Clear(recursive=False))

        # candidates
        cands = r.candidates
        scores = np.array([c.score for c in cands], np.float64)
        if cands:
            cols = score_colors(scores, np.array([c.reachable for c in cands]))
        for i, c in enumerate(cands):
            path = f"/world/candidates/{i}"
            ci = _image_intrinsics(intr, c.imagined_depth)
            rec.log(path, _transform(c.T_world_cam), _pinhole(ci, 0.04, color=cols[i], line_width=0.0008),
                    rr.AnyValues(score=float(c.score), reachable=bool(c.reachable), chosen=i == r.chosen))
            if self.candidate_images:
                self._log_imagined(f"/imagined/{i}", c.imagined_depth, c.quality_map, pinhole=False)
        for i in range(len(cands), self._n_candidates):
            rec.log(f"/world/candidates/{i}", rr.Clear(recursive=True))
            if self.candidate_images:
                rec.log(f"/imagined/{i}", rr.Clear(recursive=True))
        self._n_candidates = len(cands)
        chosen = r.chosen_view
        if chosen is not None:
            ci = _image_intrinsics(intr, chosen.imagined_depth)
            rec.log("/world/chosen", _transform(chosen.T_world_cam), _pinhole(ci, 0.06, color=CHOSEN_RGBA, line_width=0.003),
                    rr.AnyValues(index=int(r.chosen), score=float(chosen.score)))
            self._log_imagined("/world/chosen", chosen.imagined_depth, chosen.quality_map, pinhole=True)
        else:
            rec.log("/world/chosen", rr.Clear(recursive=True))

        # metrics
        rec.log("/metrics/best_quality", rr.Scalars(float(r.best_quality)))
        rec.log("/metrics/n_grasps", rr.Scalars(float(len(g))))
        if cands and np.isfinite(scores).any():
            rec.log("/metrics/max_score", rr.Scalars(float(np.nanmax(scores))))
        if chosen is not None:
            rec.log("/metrics/chosen_score", rr.Scalars(float(chosen.score)))
        if cands:  # one entity, one series per candidate index
            rec.log("/metrics/scores", rr.Scalars(scores), rr.SeriesLines(names=[f"candidate {i}" for i in range(len(cands))]))
        for k, v in r.timings.items():
            rec.log(f"/metrics/timings/{_safe(k)}", rr.Scalars(float(v)))
        rec.log("/episode/log", rr.TextLog(
            f"step {r.step}: best quality {r.best_quality:.3f} over {len(g)} grasps; {len(cands)} candidates, "
            f"chosen {r.chosen}; {r.stop_reason.value}", level="INFO"))
        rec.flush()

    def _log_imagined(self, path: str, depth: NDArray[np.float32] | None, qmap: NDArray[np.float32] | None,
                      pinhole: bool) -> None:
        import rerun as rr

        rec = self.rec
        if depth is not None:
            rec.log(f"{path}/imagined_depth" if pinhole else f"{path}/depth",
                    rr.DepthImage(np.asarray(depth, np.float32), meter=1.0))
        if qmap is not None:
            rec.log(f"{path}/quality_map" if pinhole else f"{path}/quality", rr.Image(quality_map_rgba(qmap)),
                    rr.AnyValues(max_quality=float(np.nanmax(qmap)) if np.isfinite(qmap).any() else 0.0))

    def end(self, msg: EpisodeEnd) -> None:
        import rerun as rr

        if self.rec is None:
            raise RuntimeError("RerunSink.end called before start (or after close)")
        rec = self.rec
        rec.set_time(L.RR_TIMELINE_STEP, sequence=int(self._last_step))
        g = msg.executed_grasp
        if g is not None:
            seg = gripper_segments(g.pose[None], np.array([g.width]))[0]
            rec.log("/world/executed_grasp", rr.LineStrips3D(seg, colors=[CHOSEN_RGBA], radii=0.002,
                                                             labels=[f"executed: {msg.outcome.value}"]),
                    rr.AnyValues(quality=float(g.quality), width=float(g.width)))
        rec.log("/episode/log", rr.TextLog(
            f"episode end: {msg.outcome.value} after {msg.n_views} views ({msg.stop_reason.value}); planning "
            f"{msg.planning_time:.2f} s, total {msg.total_time:.2f} s",
            level="INFO" if msg.outcome.value == "success" else "WARN"))
        rec.send_property("outcome", rr.AnyValues(outcome=msg.outcome.value, n_views=int(msg.n_views),
                                                  stop_reason=msg.stop_reason.value,
                                                  planning_time=float(msg.planning_time),
                                                  total_time=float(msg.total_time)))
        rec.flush()


def _close_quietly(rec: Any) -> None:
    try:
        rec.flush()
        rec.disconnect()
    except Exception:  # interpreter shutdown: best effort
        pass


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in str(name)) or "_"


def _transform(T: NDArray[np.floating]) -> Any:
    import rerun as rr

    T = np.asarray(T, np.float64)
    return rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3])


def _pinhole(intr: CameraIntrinsics, plane: float, **kw: Any) -> Any:
    import rerun as rr

    return rr.Pinhole(image_from_camera=intr.K, resolution=[intr.width, intr.height], image_plane_distance=plane, **kw)


def _image_intrinsics(intr: CameraIntrinsics, img: NDArray[np.floating] | None) -> CameraIntrinsics:
    if img is None:
        return intr
    h, w = np.shape(img)[:2]
    return intr if (w, h) == (intr.width, intr.height) else intr.scaled(w, h)


def _normals(v: NDArray[np.float32], f: NDArray[np.int32]) -> NDArray[np.float32]:
    """Area-weighted vertex normals (V, 3)."""
    v64 = np.asarray(v, np.float64)
    fn = np.cross(v64[f[:, 1]] - v64[f[:, 0]], v64[f[:, 2]] - v64[f[:, 0]])
    n = np.zeros_like(v64)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return n.astype(np.float32)


def _episode_markdown(msg: EpisodeStart) -> str:
    s = msg.setup
    lines = [
        f"# Episode {msg.episode_id}",
        f"- policy: **{msg.policy}**, source: {msg.source}, seed: {s.seed}",
        f"- target bbox: {[round(v, 4) for v in s.target_bbox.to_list()]}",
        f"- camera: {s.intrinsics.width}x{s.intrinsics.height}, fx {s.intrinsics.fx:.1f}",
        f"- checkpoint: `{msg.checkpoint_hash or '-'}`, git: `{msg.git_commit or '-'}`",
        "", "## config", "```json", json.dumps(msg.config, indent=2, default=repr), "```",
        "", "## versions", "```json", json.dumps(msg.versions, indent=2, default=repr), "```",
    ]
    return "\n".join(lines)
