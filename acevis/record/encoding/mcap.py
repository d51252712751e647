"""Foxglove messages of an episode, per MCAP topic (the layout of :mod:`acevis.record.layout`):
pure builders for :class:`~acevis.record.McapSink`, which only writes what they return.

``start_messages`` / ``step_messages`` / ``end_messages`` give ``(topic, message)`` pairs in the
order they are logged (messages are Foxglove protobuf objects, or bytes for the acevis schemas);
the exact ``acevis.Record`` of a step refers to the depth image and TSDF by their index on their
topics, which only the writer knows: :func:`step_record` builds it from those indices.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import CameraIntrinsics
from acevis.core.records import EpisodeEnd, EpisodeStart, StepRecord
from acevis.record import layout as L
from acevis.record import proto
from acevis.record.draw import frustum_segments, gripper_segments
from acevis.record.encoding.common import depth_to_mm, surface_points
from acevis.record.palette import (
    BEST_GRASP_RGB,
    CHOSEN_RGB,
    OBJECT_RGB,
    TARGET_RGB,
    outcome_color,
    quality_colors,
    rgba,
    score_colors,
)
from acevis.record.serialize import end_to_doc, start_to_doc, step_to_doc
from acevis.record.transforms import matrix_to_quaternion

Message = tuple[str, Any]
"""``(topic, message)``."""


def _json(doc: Any) -> str:
    return json.dumps(doc, separators=(",", ":"), allow_nan=True)


# --- what the writer logs ------------------------------------------------------------------------

def start_messages(msg: EpisodeStart) -> list[Message]:
    """The exact EpisodeStart, world->base and the scene (object meshes, target bbox), at log time 0."""
    from foxglove.messages import SceneUpdate

    s = msg.setup
    arrays: list[NDArray[Any]] = []
    doc = start_to_doc(msg, arrays)
    entities = [_mesh_entity(o.name, o.vertices, o.faces, o.T_world_obj,
                             rgba(TARGET_RGB if o.is_target else OBJECT_RGB)) for o in s.scene]
    entities.append(_bbox_entity("target_bbox", s.target_bbox.lo, s.target_bbox.hi, rgba(TARGET_RGB)))
    return [
        (L.TOPIC_START, proto.encode_record("episode_start", _json(doc), arrays)),
        (L.TOPIC_TF, _frame_transform(L.FRAME_WORLD, L.FRAME_BASE, s.T_world_base, 0.0)),
        (L.TOPIC_SCENE, SceneUpdate(entities=[e for e in entities if e is not None])),
    ]


def step_messages(rec: StepRecord, depth_encoding: str = "32FC1", with_surface: bool = True) -> list[Message]:
    """Every display message of one step: transforms, calibration, the depth image
    (``depth_encoding`` "32FC1" metres or "16UC1" millimetres), the TSDF, its near-surface points
    (``with_surface``), the chosen view's imagined images, grasps, candidates and the summary."""
    obs = rec.observation
    stamp = float(obs.stamp)
    intr = obs.intrinsics
    out: list[Message] = [
        (L.TOPIC_TF, _frame_transform(L.FRAME_WORLD, L.FRAME_CAMERA, obs.T_world_cam, stamp)),
        (L.TOPIC_TF, _frame_transform(L.FRAME_WORLD, L.FRAME_TASK, rec.tsdf.T_world_task, stamp)),
    ]
    for i, c in enumerate(rec.candidates):
        out.append((L.TOPIC_TF, _frame_transform(L.FRAME_WORLD, L.frame_candidate(i), c.T_world_cam, stamp)))
    chosen = rec.chosen_view
    if chosen is not None:
        out.append((L.TOPIC_TF, _frame_transform(L.FRAME_WORLD, L.FRAME_CHOSEN, chosen.T_world_cam, stamp)))
    out.append((L.TOPIC_CALIB, _calibration(intr, L.FRAME_CAMERA, stamp)))
    out.append((L.TOPIC_DEPTH, depth_image(obs.depth, depth_encoding, L.FRAME_CAMERA, stamp)))
    out.append((L.TOPIC_TSDF, _voxel_grid(rec.tsdf.tsdf, rec.tsdf.weight, rec.tsdf.voxel_size, stamp)))
    if with_surface:
        out.append((L.TOPIC_SURFACE, _point_cloud(surface_points(rec.tsdf), stamp)))
    if chosen is not None and chosen.imagined_depth is not None:
        im = np.ascontiguousarray(chosen.imagined_depth, dtype="<f4")
        h, w = im.shape
        out.append((L.TOPIC_CHOSEN_CALIB, _calibration(intr.scaled(w, h), L.FRAME_CHOSEN, stamp)))
        out.append((L.TOPIC_CHOSEN_DEPTH, _raw32(im, L.FRAME_CHOSEN, stamp)))
    if chosen is not None and chosen.quality_map is not None:
        out.append((L.TOPIC_CHOSEN_QUALITY, _raw32(np.asarray(chosen.quality_map, "<f4"), L.FRAME_CHOSEN, stamp)))
    out.append((L.TOPIC_GRASPS, _grasps_update(rec)))
    out.append((L.TOPIC_CANDIDATES, _candidates_update(rec, intr)))
    out.append((L.TOPIC_METRICS, _summary(rec).SerializeToString()))
    return out


def step_record(rec: StepRecord, depth_index: int, tsdf_index: int, depth_encoding: str) -> bytes:
    """The exact ``acevis.Record`` of a step; its depth image and TSDF are message ``depth_index`` on
    :data:`~acevis.record.layout.TOPIC_DEPTH` and ``tsdf_index`` on ``TOPIC_TSDF``."""
    arrays: list[NDArray[Any]] = []
    doc = step_to_doc(rec, arrays)
    doc["depth_ref"] = {"topic": L.TOPIC_DEPTH, "index": depth_index, "encoding": depth_encoding}
    doc["tsdf_ref"] = {"topic": L.TOPIC_TSDF, "index": tsdf_index}
    return proto.encode_record("step", _json(doc), arrays)


def end_messages(msg: EpisodeEnd) -> list[Message]:
    """The executed grasp (coloured by its outcome; an empty entity when none) and the exact EpisodeEnd."""
    from foxglove.messages import SceneEntity, SceneUpdate

    g = msg.executed_grasp
    if g is not None:
        executed = SceneUpdate(entities=[_lines_entity(
            "executed_grasp", gripper_segments(g.pose[None], np.array([g.width])).reshape(-1, 3),
            np.broadcast_to(rgba(outcome_color(msg.outcome.value)), (8, 4)), 0.006)])
    else:
        executed = SceneUpdate(entities=[SceneEntity(id="executed_grasp", frame_id=L.FRAME_WORLD)])
    arrays: list[NDArray[Any]] = []
    return [(L.TOPIC_EXECUTED, executed),
            (L.TOPIC_END, proto.encode_record("episode_end", _json(end_to_doc(msg, arrays)), arrays))]


def start_metadata(msg: EpisodeStart) -> dict[str, str]:
    """The ``acevis`` metadata record: format, versions, seed, config, provenance, bbox, intrinsics."""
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


def end_metadata(msg: EpisodeEnd) -> dict[str, str]:
    """The ``acevis.end`` metadata record: outcome, views, stop reason, times."""
    return {
        "outcome": msg.outcome.value, "n_views": str(msg.n_views), "stop_reason": msg.stop_reason.value,
        "planning_time": repr(float(msg.planning_time)), "total_time": repr(float(msg.total_time)),
    }


def depth_image(depth: NDArray[np.floating], encoding: str, frame: str, stamp: float) -> Any:
    """RawImage of ``depth`` (H, W) metres: "32FC1" exact float32 metres or "16UC1" millimetres."""
    from foxglove.messages import RawImage

    if encoding == "32FC1":
        return _raw32(np.asarray(depth), frame, stamp)
    if encoding != "16UC1":
        raise ValueError(f"depth encoding must be 32FC1 or 16UC1, got {encoding!r}")
    mm = np.ascontiguousarray(depth_to_mm(depth), "<u2")
    return RawImage(timestamp=_ts(stamp), frame_id=frame, width=mm.shape[1], height=mm.shape[0],
                    encoding="16UC1", step=mm.shape[1] * 2, data=mm.tobytes())


# --- Foxglove message pieces ---------------------------------------------------------------------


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
                 color: NDArray[np.uint8]) -> Any:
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
    tri = TriangleListPrimitive(pose=pose, points=pts, color=_color(color), indices=f.reshape(-1).tolist())
    return SceneEntity(id=f"object/{eid}", frame_id=L.FRAME_WORLD, triangles=[tri])


def _bbox_entity(eid: str, lo: NDArray[np.float64], hi: NDArray[np.float64], color: NDArray[np.uint8]) -> Any:
    from foxglove.messages import CubePrimitive, Pose, Quaternion, SceneEntity, Vector3

    c, s = (lo + hi) / 2.0, hi - lo
    translucent = np.array(color, np.uint8)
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
    cols = np.repeat(rgba(quality_colors(g.qualities)), seg.shape[1] * 2, axis=0)
    entities = [_lines_entity("grasps", seg.reshape(-1, 3), cols, 0.002)]
    if rec.best_grasp is not None:
        b = rec.best_grasp
        meta = [KeyValuePair(key="quality", value=repr(float(g.qualities[b]))),
                KeyValuePair(key="width", value=repr(float(g.widths[b]))), KeyValuePair(key="index", value=str(b))]
        entities.append(_lines_entity("best_grasp", seg[b].reshape(-1, 3), np.broadcast_to(rgba(BEST_GRASP_RGB), (8, 4)),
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
    cols = np.repeat(rgba(score_colors(scores, reach)), seg.shape[1] * 2, axis=0)
    texts = [TextPrimitive(pose=Pose(position=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                                     orientation=Quaternion(w=1.0)),
                           billboard=True, font_size=12.0, scale_invariant=True,
                           color=Color(r=1.0, g=1.0, b=1.0, a=1.0), text=f"{i}: {s:.3g}")
             for i, (p, s) in enumerate(zip(T[:, :3, 3].tolist(), scores.tolist(), strict=True))]
    ent = _lines_entity("candidates", seg.reshape(-1, 3), cols, 0.0015, texts=texts)
    if rec.chosen is not None:
        chosen = _lines_entity("chosen", frustum_segments(T[rec.chosen], intr, depth=0.06).reshape(-1, 3),
                               np.broadcast_to(rgba(CHOSEN_RGB), (16, 4)), 0.004)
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
