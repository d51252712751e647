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

import json
import logging
import weakref
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import CameraIntrinsics
from acevis.core.records import EpisodeEnd, EpisodeStart, StepRecord
from acevis.record import layout as L
from acevis.record import proto
from acevis.record.draw import (
    BEST_GRASP_RGBA,
    CHOSEN_RGBA,
    OBJECT_RGBA,
    TARGET_RGBA,
    frustum_segments,
    gripper_segments,
    quality_colors,
    score_colors,
)
from acevis.record.serialize import end_to_doc, start_to_doc, step_to_doc
from acevis.record.transforms import matrix_to_quaternion

log = logging.getLogger(__name__)


def resolve_output(path: str | Path, default_name: str, suffix: str, episode_id: str) -> Path:
    """The file to write: ``path`` itself, ``path/default_name`` for a folder (existing, or given
    without the suffix), with ``{episode_id}`` substituted."""
    p = Path(str(path).replace("{episode_id}", episode_id))
    if p.is_dir() or p.suffix != suffix:
        p = p / default_name
    p.parent.mkdir(parents=True, exist_ok=True)
    return p


def _json(doc: Any) -> str:
    return json.dumps(doc, separators=(",", ":"), allow_nan=True)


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
        self._intrinsics: CameraIntrinsics | None = None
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
        from foxglove.messages import SceneUpdate

        s = msg.setup
        self._intrinsics = s.intrinsics
        self._writer.write_metadata(L.METADATA_START, _start_metadata(msg))
        arrays: list[NDArray[Any]] = []
        doc = start_to_doc(msg, arrays)
        self._log(L.TOPIC_START, proto.encode_record("episode_start", _json(doc), arrays), 0)
        self._log(L.TOPIC_TF, _frame_transform(L.FRAME_WORLD, L.FRAME_BASE, s.T_world_base, 0.0), 0)
        entities = [_mesh_entity(o.name, o.vertices, o.faces, o.T_world_obj,
                                 TARGET_RGBA if o.is_target else OBJECT_RGBA) for o in s.scene]
        entities.append(_bbox_entity("target_bbox", s.target_bbox.lo, s.target_bbox.hi, TARGET_RGBA))
        self._log(L.TOPIC_SCENE, SceneUpdate(entities=[e for e in entities if e is not None]), 0)
        self._flush()

    def step(self, rec: StepRecord) -> None:
        if self._writer is None:
            raise RuntimeError("McapSink.step called before start (or after close)")
        from foxglove.messages import RawImage

        t = self._time(rec.step)
        self._last_step = max(self._last_step, rec.step)
        obs = rec.observation
        stamp = float(obs.stamp)
        intr = obs.intrinsics
        tfs = [_frame_transform(L.FRAME_WORLD, L.FRAME_CAMERA, obs.T_world_cam, stamp),
               _frame_transform(L.FRAME_WORLD, L.FRAME_TASK, rec.tsdf.T_world_task, stamp)]
        for i, c in enumerate(rec.candidates):
            tfs.append(_frame_transform(L.FRAME_WORLD, L.frame_candidate(i), c.T_world_cam, stamp))
        chosen = rec.chosen_view
        if chosen is not None:
            tfs.append(_frame_transform(L.FRAME_WORLD, L.FRAME_CHOSEN, chosen.T_world_cam, stamp))
        for m in tfs:
            self._log(L.TOPIC_TF, m, t)
        self._log(L.TOPIC_CALIB, _calibration(intr, L.FRAME_CAMERA, stamp), t)

        depth = np.asarray(obs.depth)
        if self.depth_encoding == "32FC1":
            d = np.ascontiguousarray(depth, dtype="<f4")
            img = RawImage(timestamp=_ts(stamp), frame_id=L.FRAME_CAMERA, width=d.shape[1], height=d.shape[0],
                           encoding="32FC1", step=d.shape[1] * 4, data=d.tobytes())
        else:
            mm = np.clip(np.round(np.nan_to_num(depth, nan=0.0) * 1000.0), 0, 65535).astype("<u2")
            img = RawImage(timestamp=_ts(stamp), frame_id=L.FRAME_CAMERA, width=mm.shape[1], height=mm.shape[0],
                           encoding="16UC1", step=mm.shape[1] * 2, data=mm.tobytes())
        depth_i = self._log(L.TOPIC_DEPTH, img, t)
        tsdf_i = self._log(L.TOPIC_TSDF, _voxel_grid(rec.tsdf.tsdf, rec.tsdf.weight, rec.tsdf.voxel_size, stamp), t)
        if self.surface_points:
            self._log(L.TOPIC_SURFACE, _point_cloud(rec.tsdf.surface_points().astype(np.float32), stamp), t)

        if chosen is not None and chosen.imagined_depth is not None:
            im = np.ascontiguousarray(chosen.imagined_depth, dtype="<f4")
            h, w = im.shape
            self._log(L.TOPIC_CHOSEN_CALIB, _calibration(intr.scaled(w, h), L.FRAME_CHOSEN, stamp), t)
            self._log(L.TOPIC_CHOSEN_DEPTH, _raw32(im, L.FRAME_CHOSEN, stamp), t)
        if chosen is not None and chosen.quality_map is not None:
            self._log(L.TOPIC_CHOSEN_QUALITY, _raw32(np.asarray(chosen.quality_map, "<f4"), L.FRAME_CHOSEN, stamp), t)

        self._log(L.TOPIC_GRASPS, _grasps_update(rec), t)
        self._log(L.TOPIC_CANDIDATES, _candidates_update(rec, intr), t)
        self._log(L.TOPIC_METRICS, _summary(rec).SerializeToString(), t)

        arrays: list[NDArray[Any]] = []
        doc = step_to_doc(rec, arrays)
        doc["depth_ref"] = {"topic": L.TOPIC_DEPTH, "index": depth_i, "encoding": self.depth_encoding}
        doc["tsdf_ref"] = {"topic": L.TOPIC_TSDF, "index": tsdf_i}
        self._log(L.TOPIC_STEP, proto.encode_record("step", _json(doc), arrays), t)
        self._flush()

    def end(self, msg: EpisodeEnd) -> None:
        if self._writer is None:
            raise RuntimeError("McapSink.end called before start (or after close)")
        from foxglove.messages import SceneEntity, SceneUpdate

        t = self._time(self._last_step + 1)
        g = msg.executed_grasp
        if g is not None:
            self._log(L.TOPIC_EXECUTED, SceneUpdate(entities=[_lines_entity(
                "executed_grasp", gripper_segments(g.pose[None], np.array([g.width])).reshape(-1, 3),
                np.broadcast_to(BEST_GRASP_RGBA, (8, 4)), 0.006)]), t)
        else:
            self._log(L.TOPIC_EXECUTED, SceneUpdate(entities=[SceneEntity(id="executed_grasp",
                                                                          frame_id=L.FRAME_WORLD)]), t)
        arrays: list[NDArray[Any]] = []
        self._log(L.TOPIC_END, proto.encode_record("episode_end", _json(end_to_doc(msg, arrays)), arrays), t)
        self._writer.write_metadata(L.METADATA_END, {
            "outcome": msg.outcome.value, "n_views": str(msg.n_views), "stop_reason": msg.stop_reason.value,
            "planning_time": repr(float(msg.planning_time)), "total_time": repr(float(msg.total_time)),
        })
        self._ended = True
        self._flush()


def _close_quietly(writer: Any) -> None:
    try:
        writer.close()
    except Exception:  # interpreter shutdown: best effort
        pass


# --- message builders ----------------------------------------------------------------------------

def _start_metadata(msg: EpisodeStart) -> dict[str, str]:
    from acevis import __version__
    from acevis.record.serialize import FORMAT_VERSION

    s = msg.setup
    return {
        "format_version": str(FORMAT_VERSION),
        "acevis_version": __version__,
        "episode_id": msg.episode_id,
        "policy": msg.policy,
        "source": msg.source,
        "seed": str(s.seed),
        "config": json.dumps(msg.config, default=repr),
        "versions": json.dumps(msg.versions, default=repr),
        "checkpoint_hash": msg.checkpoint_hash,
        "git_commit": msg.git_commit,
        "target_bbox": ",".join(repr(float(v)) for v in s.target_bbox.to_list()),
        "intrinsics": json.dumps(s.intrinsics.to_dict()),
    }


def _ts(stamp: float) -> Any:
    from foxglove.messages import Timestamp

    ns = max(0, int(round(float(stamp) * 1e9)))
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _frame_transform(parent: str, child: str, T: NDArray[np.floating], stamp: float) -> Any:
    from foxglove.messages import FrameTransform, Quaternion, Vector3

    T = np.asarray(T, np.float64)
    q = matrix_to_quaternion(T[:3, :3])
    return FrameTransform(timestamp=_ts(stamp), parent_frame_id=parent, child_frame_id=child,
                          translation=Vector3(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
                          rotation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))


def _calibration(intr: CameraIntrinsics, frame: str, stamp: float) -> Any:
    from foxglove.messages import CameraCalibration

    fx, fy, cx, cy = intr.fx, intr.fy, intr.cx, intr.cy
    return CameraCalibration(
        timestamp=_ts(stamp), frame_id=frame, width=intr.width, height=intr.height, distortion_model="plumb_bob",
        D=[0.0] * 5, K=[fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0], R=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
        P=[fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0])


def _raw32(img: NDArray[np.float32], frame: str, stamp: float) -> Any:
    from foxglove.messages import RawImage

    a = np.ascontiguousarray(img, dtype="<f4")
    return RawImage(timestamp=_ts(stamp), frame_id=frame, width=a.shape[1], height=a.shape[0], encoding="32FC1",
                    step=a.shape[1] * 4, data=a.tobytes())


def _voxel_grid(tsdf: NDArray[np.float32], weight: NDArray[np.float32], voxel: float, stamp: float) -> Any:
    """VoxelGrid in the task frame: slices along z, rows along y, columns along x; each cell holds
    (tsdf, weight) float32. Our grids are [i, j, k] = (x, y, z), hence the transpose."""
    from foxglove.messages import (
        PackedElementField,
        PackedElementFieldNumericType,
        Pose,
        Quaternion,
        VoxelGrid,
    )
    from foxglove.messages import Vector3 as V3

    nx, ny, nz = tsdf.shape
    cells = np.stack([np.asarray(tsdf, "<f4").transpose(2, 1, 0), np.asarray(weight, "<f4").transpose(2, 1, 0)], -1)
    f32 = PackedElementFieldNumericType.Float32
    return VoxelGrid(
        timestamp=_ts(stamp), frame_id=L.FRAME_TASK,
        pose=Pose(position=V3(x=0.0, y=0.0, z=0.0), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
        row_count=ny, column_count=nx, cell_size=V3(x=voxel, y=voxel, z=voxel),
        slice_stride=ny * nx * 8, row_stride=nx * 8, cell_stride=8,
        fields=[PackedElementField(name="tsdf", offset=0, type=f32), PackedElementField(name="weight", offset=4, type=f32)],
        data=np.ascontiguousarray(cells).tobytes(),
    )


def _point_cloud(points: NDArray[np.float32], stamp: float) -> Any:
    from foxglove.messages import (
        PackedElementField,
        PackedElementFieldNumericType,
        PointCloud,
        Pose,
        Quaternion,
        Vector3,
    )

    f32 = PackedElementFieldNumericType.Float32
    return PointCloud(
        timestamp=_ts(stamp), frame_id=L.FRAME_WORLD,
        pose=Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
        point_stride=12, fields=[PackedElementField(name=n, offset=4 * i, type=f32) for i, n in enumerate("xyz")],
        data=np.ascontiguousarray(points, "<f4").tobytes(),
    )


def _color(c: NDArray[np.uint8]) -> Any:
    from foxglove.messages import Color

    return Color(r=float(c[0]) / 255, g=float(c[1]) / 255, b=float(c[2]) / 255, a=float(c[3]) / 255)


def _lines_entity(eid: str, points: NDArray[np.float64], colors: NDArray[np.uint8], thickness: float,
                  **extra: Any) -> Any:
    """A SceneEntity of one LINE_LIST primitive: ``points`` (2M, 3) world, per-point ``colors`` (2M, 4);
    ``extra``: more SceneEntity fields (texts, metadata)."""
    from foxglove.messages import Color, LinePrimitive, LinePrimitiveLineType, Point3, SceneEntity

    pts = [Point3(x=x, y=y, z=z) for x, y, z in np.asarray(points, np.float64).tolist()]
    cf = (np.asarray(colors, np.float64) / 255.0).tolist()
    cols = [Color(r=r, g=g, b=b, a=a) for r, g, b, a in cf]
    line = LinePrimitive(type=LinePrimitiveLineType.LineList, thickness=thickness, scale_invariant=False,
                         points=pts, colors=cols)
    return SceneEntity(id=eid, frame_id=L.FRAME_WORLD, lines=[line] if pts else [], **extra)


def _mesh_entity(eid: str, vertices: NDArray[np.floating], faces: NDArray[np.integer], T_world_obj: NDArray[np.floating],
                 rgba: NDArray[np.uint8]) -> Any:
    from foxglove.messages import Point3, Pose, Quaternion, SceneEntity, TriangleListPrimitive, Vector3

    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    if len(v) == 0 or len(f) == 0:
        return None
    T = np.asarray(T_world_obj, np.float64)
    q = matrix_to_quaternion(T[:3, :3])
    pose = Pose(position=Vector3(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
                orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))
    pts = [Point3(x=x, y=y, z=z) for x, y, z in v.tolist()]
    tri = TriangleListPrimitive(pose=pose, points=pts, color=_color(rgba), indices=f.reshape(-1).tolist())
    return SceneEntity(id=f"object/{eid}", frame_id=L.FRAME_WORLD, triangles=[tri])


def _bbox_entity(eid: str, lo: NDArray[np.float64], hi: NDArray[np.float64], rgba: NDArray[np.uint8]) -> Any:
    from foxglove.messages import CubePrimitive, Pose, Quaternion, SceneEntity, Vector3

    c, s = (lo + hi) / 2.0, hi - lo
    translucent = rgba.copy()
    translucent[3] = 60
    cube = CubePrimitive(pose=Pose(position=Vector3(x=float(c[0]), y=float(c[1]), z=float(c[2])),
                                   orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
                         size=Vector3(x=float(s[0]), y=float(s[1]), z=float(s[2])), color=_color(translucent))
    ent = SceneEntity(id=eid, frame_id=L.FRAME_WORLD, cubes=[cube])
    return ent


def _grasps_update(rec: StepRecord) -> Any:
    from foxglove.messages import KeyValuePair, SceneEntity, SceneUpdate

    g = rec.grasps
    seg = gripper_segments(g.poses, g.widths)  # (N, 4, 2, 3)
    cols = np.repeat(quality_colors(g.qualities), seg.shape[1] * 2, axis=0)
    entities = [_lines_entity("grasps", seg.reshape(-1, 3), cols, 0.002)]
    if rec.best_grasp is not None:
        b = rec.best_grasp
        meta = [KeyValuePair(key="quality", value=repr(float(g.qualities[b]))),
                KeyValuePair(key="width", value=repr(float(g.widths[b]))), KeyValuePair(key="index", value=str(b))]
        entities.append(_lines_entity("best_grasp", seg[b].reshape(-1, 3), np.broadcast_to(BEST_GRASP_RGBA, (8, 4)),
                                      0.005, metadata=meta))
    else:
        entities.append(SceneEntity(id="best_grasp", frame_id=L.FRAME_WORLD))
    return SceneUpdate(entities=entities)


def _candidates_update(rec: StepRecord, intr: CameraIntrinsics) -> Any:
    from foxglove.messages import Color, Pose, Quaternion, SceneEntity, SceneUpdate, TextPrimitive, Vector3

    cands = rec.candidates
    if not cands:
        return SceneUpdate(entities=[SceneEntity(id="candidates", frame_id=L.FRAME_WORLD),
                                     SceneEntity(id="chosen", frame_id=L.FRAME_WORLD)])
    T = np.stack([c.T_world_cam for c in cands])
    scores = np.array([c.score for c in cands], np.float64)
    reach = np.array([c.reachable for c in cands], bool)
    seg = frustum_segments(T, intr, depth=0.04)  # (K, 8, 2, 3)
    cols = np.repeat(score_colors(scores, reach), seg.shape[1] * 2, axis=0)
    texts = [TextPrimitive(pose=Pose(position=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                                     orientation=Quaternion(w=1.0)),
                           billboard=True, font_size=12.0, scale_invariant=True,
                           color=Color(r=1.0, g=1.0, b=1.0, a=1.0), text=f"{i}: {s:.3g}")
             for i, (p, s) in enumerate(zip(T[:, :3, 3].tolist(), scores.tolist(), strict=True))]
    ent = _lines_entity("candidates", seg.reshape(-1, 3), cols, 0.0015, texts=texts)
    if rec.chosen is not None:
        chosen = _lines_entity("chosen", frustum_segments(T[rec.chosen], intr, depth=0.06).reshape(-1, 3),
                               np.broadcast_to(CHOSEN_RGBA, (16, 4)), 0.004)
    else:
        chosen = SceneEntity(id="chosen", frame_id=L.FRAME_WORLD)
    return SceneUpdate(entities=[ent, chosen])


def _summary(rec: StepRecord) -> Any:
    msg = proto.message_class("StepSummary")(
        step=int(rec.step), sim_time=float(rec.observation.stamp), best_quality=float(rec.best_quality),
        best_grasp=-1 if rec.best_grasp is None else int(rec.best_grasp),
        chosen=-1 if rec.chosen is None else int(rec.chosen), stop_reason=rec.stop_reason.value,
        n_grasps=len(rec.grasps), n_candidates=len(rec.candidates),
        chosen_score=float(rec.chosen_view.score) if rec.chosen_view is not None else float("nan"),
    )
    msg.scores.extend(float(c.score) for c in rec.candidates)
    msg.reachable.extend(bool(c.reachable) for c in rec.candidates)
    for k, v in rec.timings.items():
        msg.timings.add(stage=str(k), seconds=float(v))
    return msg
