"""Load what a recorded session offers the engine: depth frames, camera info, TF, camera poses.

:func:`load_session` reads a bag (:mod:`acevis.bag.reader`), picks the depth topic
(:func:`acevis.bag.depth.resolve_depth_topic`; when the default topics were not recorded,
the bag's only depth topic and its CameraInfo: :func:`pick_topics`), builds the TF tree from /tf and
/tf_static, and poses every depth frame: ``T_base_cam`` (4, 4) at the frame's header stamp,
looked up with the tolerance ``tf_tolerance_s`` (see :mod:`acevis.bag.tf_buffer`: each moving
transform is interpolated between samples at most 2 x tolerance apart, or held from a sample
within the tolerance; a frame with neither is skipped and counted, never given a far pose).

Problems are collected as :class:`Finding` rather than raised, so that ``acevis inspect-bag`` can
list them all; :class:`~acevis.bag.source.BagSource` raises the first blocking one.
Only files that cannot be read at all raise :class:`~acevis.bag.reader.BagError` here.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.bag.depth import (
    COMPRESSED,
    IMAGE,
    DepthTopic,
    depth_candidates,
    depth_like_topics,
    depth_metres,
    encoding_of,
    resolve_depth_topic,
)
from acevis.bag.reader import BagContents, read_bag
from acevis.bag.tf_buffer import TFBuffer, TransformLookupError
from acevis.bag.writer import BagTopics
from acevis.core.geometry import CameraIntrinsics, rotation_angle
from acevis.record.mcap_reader import RawMessage

TF_TOLERANCE_S = 0.05
"""Default time tolerance (s) between a depth frame's stamp and the /tf samples that pose it: a
camera moving 0.1 m/s moves 5 mm in that time (BagSource's default view-matching tolerance)."""


@dataclass
class Finding:
    """Something a session lacks (``blocking``: the engine cannot run on it) or should warn about."""

    code: str
    message: str
    blocking: bool = True


@dataclass
class BagSession:
    """A loaded session (see module docstring). Images are in file order; ``stamps`` (N,) int64 ns
    are their header stamps (the log time when a header has none); ``posed`` lists the indices of
    the images that have a camera pose, ``poses`` (K, 4, 4) their ``T_base_cam``; ``skipped`` the
    lookup errors of the others."""

    path: Path
    contents: BagContents
    topics: BagTopics
    depth: DepthTopic | None = None
    images: list[RawMessage] = field(default_factory=list)
    stamps: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    frame_ids: list[str] = field(default_factory=list)
    encodings: dict[str, int] = field(default_factory=dict)
    info: Any = None
    intrinsics: CameraIntrinsics | None = None
    tf: TFBuffer = field(default_factory=TFBuffer)
    camera_frame: str = ""
    base_frame: str = ""
    posed: list[int] = field(default_factory=list)
    poses: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 4, 4)))
    skipped: list[str] = field(default_factory=list)
    outcome: dict[str, Any] | None = None
    t0_ns: int = 0
    picked: dict[str, str] = field(default_factory=dict)
    """Topics read in place of unrecorded defaults (:func:`pick_topics`): CLI flag -> topic."""
    pick_note: str | None = None
    """One line saying which topics were picked and why (None: the defaults or the named ones were read)."""
    findings: list[Finding] = field(default_factory=list)
    _first_image: Any = None

    @property
    def blocking(self) -> list[Finding]:
        return [f for f in self.findings if f.blocking]

    @property
    def warnings(self) -> list[Finding]:
        return [f for f in self.findings if not f.blocking]

    def decode_image(self, i: int) -> Any:
        if i == 0 and self._first_image is not None:
            return self._first_image
        assert self.depth is not None
        return self.contents.decoder(self.depth.topic)(self.images[i].data)

    def depth_m(self, i: int) -> NDArray[np.float32]:
        """Depth (H, W) float32 metres of image ``i`` (0 = no return); raises DepthMessageError."""
        assert self.depth is not None and self.intrinsics is not None
        return depth_metres(
            self.decode_image(i),
            self.depth.msgtype,
            depth_scale=self.topics.depth_scale,
            width=self.intrinsics.width,
            height=self.intrinsics.height,
            where=f"{self.path}: {self.depth.topic} frame {i}",
            info_name=self.topics.info_topic,
        )


CAMERA_INFO = "sensor_msgs/msg/CameraInfo"


@dataclass(frozen=True)
class TopicPick:
    """What :func:`pick_topics` chose: ``topics`` (the input with the picked names), ``picked``
    (CLI flag -> topic, e.g. ``{"--depth-topic": "/camera/camera/depth/image_rect_raw"}``),
    ``note`` (one line naming them) and ``problem`` (a blocking one-line finding listing the
    candidates when the choice is ambiguous)."""

    topics: BagTopics
    picked: dict[str, str]
    note: str | None = None
    problem: Finding | None = None


def _namespace(topic: str) -> str:
    """``/camera/camera/depth/image_rect_raw`` -> ``/camera/camera/depth``."""
    return topic.rstrip("/").rsplit("/", 1)[0]


def pick_topics(topics: dict[str, str], tp: BagTopics, where: str | Path = "") -> TopicPick:
    """The depth and camera-info topics to read when the configured ones were not recorded.

    ``topics``: the bag's topic -> type. Only a topic left at its :class:`BagTopics` default (and
    ``tp.pick_topics``) is replaced: depth by the bag's only depth topic
    (:func:`~acevis.bag.depth.depth_candidates`), camera info by the only CameraInfo, or,
    among several, the one in the depth topic's namespace (``/camera/camera/depth/camera_info``
    for ``/camera/camera/depth/image_rect_raw``). Two or more candidates and no rule to choose
    give ``problem``: one line listing them and the flag that chooses."""
    default = BagTopics()
    if not tp.pick_topics:
        return TopicPick(tp, {})
    picked: dict[str, str] = {}
    how: list[str] = []
    problem: Finding | None = None
    depth = tp.depth_topic
    if depth == default.depth_topic and resolve_depth_topic(topics, depth) is None:
        cands = depth_candidates(topics)
        if len(cands) > 1:
            return TopicPick(
                tp,
                {},
                problem=Finding(
                    "depth_topic",
                    f"{where}: no topic {depth}, and {len(cands)} depth topics to choose from: "
                    f"{', '.join(cands)}; pass --depth-topic one of them",
                ),
            )
        if cands:
            depth = picked["--depth-topic"] = cands[0]
            how.append(f"depth {depth} (the only depth topic)")
    info = tp.info_topic
    if info == default.info_topic and info not in topics:
        infos = sorted(t for t, ty in topics.items() if ty == CAMERA_INFO)
        near = [t for t in infos if _namespace(t) == _namespace(depth)]
        if len(infos) == 1:
            info, why = infos[0], "the only CameraInfo"
        elif len(near) == 1:
            info, why = near[0], f"the CameraInfo beside {depth}"
        elif infos:
            problem = Finding(
                "info_topic",
                f"{where}: no topic {tp.info_topic}, and {len(infos)} CameraInfo topics, "
                f"{'none' if not near else 'several'} in {_namespace(depth)}/: {', '.join(infos)}; "
                "pass --info-topic one of them",
            )
        if info != tp.info_topic:
            picked["--info-topic"] = info
            how.append(f"camera info {info} ({why})")
    if not picked:
        return TopicPick(tp, {}, problem=problem)
    unrecorded = " and ".join(
        t for t, f in ((default.depth_topic, "--depth-topic"), (default.info_topic, "--info-topic")) if f in picked
    )
    note = f"picked {' and '.join(how)}; the default {unrecorded} {'is' if len(picked) == 1 else 'are'} not recorded"
    return TopicPick(dataclasses.replace(tp, depth_topic=depth, info_topic=info), picked, note, problem)


def _stamp_ns(header: Any, fallback: int) -> int:
    ns = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
    return ns if ns > 0 else fallback


def load_session(
    path: str | Path, topics: BagTopics | None = None, *, tf_tolerance_s: float = TF_TOLERANCE_S
) -> BagSession:
    """Read and pose a recorded session (see module docstring); problems are in ``findings``."""
    tp = topics or BagTopics()
    path = Path(path)
    tol = int(round(float(tf_tolerance_s) * 1e9))

    def wanted(t: BagTopics) -> set[str]:
        twin = t.depth_topic.rstrip("/") + "/compressedDepth"
        return {t.depth_topic, twin, t.info_topic, t.tf_topic, t.tf_static_topic, t.outcome_topic}

    bag = read_bag(path, wanted(tp), allow_truncated=True)
    pick = pick_topics(bag.topics, tp, path)
    if pick.picked:  # the picked topics' messages were not kept by the first read
        tp = pick.topics
        bag = read_bag(path, wanted(tp), allow_truncated=True)
    twin = tp.depth_topic.rstrip("/") + "/compressedDepth"
    s = BagSession(path, bag, tp, tf=TFBuffer(tolerance_ns=tol, max_gap_ns=2 * tol))
    s.picked, s.pick_note = pick.picked, pick.note
    add = s.findings.append
    if pick.problem is not None:
        add(pick.problem)
    present = ", ".join(f"{t} ({ty})" for t, ty in sorted(bag.topics.items())) or "none"
    s.depth = resolve_depth_topic(bag.topics, tp.depth_topic)
    if bag.truncated:
        n = sum(m.topic == (s.depth.topic if s.depth else tp.depth_topic) for m in bag.messages)
        add(
            Finding(
                "truncated",
                f"{bag.damaged or path}: the file is truncated or corrupt ({bag.problem}); {n} depth "
                f"frames on {s.depth.topic if s.depth else tp.depth_topic} precede the damage",
            )
        )
    if s.depth is None and not (pick.problem and pick.problem.code == "depth_topic"):
        hint = depth_like_topics(bag.topics)
        add(
            Finding(
                "depth_topic",
                f"{path}: no topic {tp.depth_topic} with depth images (sensor_msgs/msg/Image, or "
                f"CompressedImage on {twin}); topics present: {present}"
                + (f" (depth-like: {', '.join(hint)}: pass --depth-topic)" if hint else ""),
            )
        )
    if tp.info_topic not in bag.topics and not (pick.problem and pick.problem.code == "info_topic"):
        add(
            Finding(
                "info_topic",
                f"{path}: no topic {tp.info_topic} with camera info (sensor_msgs/msg/CameraInfo); "
                f"topics present: {present}",
            )
        )
    if tp.tf_topic not in bag.topics and tp.tf_static_topic not in bag.topics:
        add(
            Finding(
                "tf",
                f"{path}: neither {tp.tf_topic} nor {tp.tf_static_topic} is present, so the camera poses are "
                f"unknown; topics present: {present}",
            )
        )
    expected: dict[str, tuple[str, ...]] = {
        tp.info_topic: (CAMERA_INFO,),
        tp.tf_topic: ("tf2_msgs/msg/TFMessage",),
        tp.tf_static_topic: ("tf2_msgs/msg/TFMessage",),
    }
    if s.depth is not None:
        expected[s.depth.topic] = (IMAGE, COMPRESSED)
    usable: set[str] = set()
    for t, want in expected.items():
        if t not in bag.topics:
            continue
        enc = bag.encodings.get(t, "cdr")
        if enc != "cdr" or not bag.can_decode(t):
            add(
                Finding(
                    "encoding",
                    f"{path}: topic {t} is {enc!r}-encoded with schema {bag.topics[t]!r}; expected a "
                    "ROS 2 (cdr) message",
                )
            )
        elif bag.topics[t] not in want:
            add(Finding("type", f"{path}: topic {t} holds {bag.topics[t]}, expected {' or '.join(want)}"))
        else:
            usable.add(t)
    if s.depth is not None and s.depth.topic not in usable:
        s.depth = None
    _read_messages(s, usable)
    if s.depth is not None:
        _pose_frames(s)
    return s


def _read_messages(s: BagSession, usable: set[str]) -> None:
    tp, bag = s.topics, s.contents
    infos: list[Any] = []
    for m in bag.messages:
        if m.topic not in usable and m.topic != tp.outcome_topic:
            continue
        if m.topic in (tp.tf_topic, tp.tf_static_topic):
            static = m.topic == tp.tf_static_topic
            for tr in bag.decoder(m.topic)(m.data).transforms:
                t, q = tr.transform.translation, tr.transform.rotation
                try:
                    s.tf.add(
                        tr.header.frame_id,
                        tr.child_frame_id,
                        np.array([t.x, t.y, t.z], np.float64),
                        np.array([q.x, q.y, q.z, q.w], np.float64),
                        _stamp_ns(tr.header, m.log_time),
                        static,
                    )
                except TransformLookupError as e:
                    s.findings.append(Finding("tf_tree", f"{s.path}: {m.topic}: {e}"))
        elif s.depth is not None and m.topic == s.depth.topic:
            s.images.append(m)
        elif m.topic == tp.info_topic and not infos:
            infos.append(bag.decoder(m.topic)(m.data))
        elif m.topic == tp.outcome_topic and bag.can_decode(m.topic):
            try:
                s.outcome = json.loads(bag.decoder(m.topic)(m.data).data)
            except (json.JSONDecodeError, AttributeError, TypeError) as e:
                s.findings.append(
                    Finding("outcome", f"{s.path}: ignoring unreadable outcome on {m.topic} ({e})", False)
                )
    s.t0_ns = min((m.log_time for m in bag.messages), default=0)
    if s.depth is not None and not s.images:
        s.findings.append(Finding("no_images", f"{s.path}: topic {s.depth.topic} holds no messages"))
        s.depth = None
    if tp.info_topic in usable and not infos:
        s.findings.append(Finding("no_info", f"{s.path}: topic {tp.info_topic} holds no messages"))
    if infos:
        s.info = infos[0]
        K = np.asarray(s.info.k, np.float64).reshape(3, 3)
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            s.findings.append(
                Finding(
                    "intrinsics", f"{s.path}: {tp.info_topic} has an invalid camera matrix K={K.tolist()}"
                )
            )
        else:
            s.intrinsics = CameraIntrinsics(
                int(s.info.width),
                int(s.info.height),
                float(K[0, 0]),
                float(K[1, 1]),
                float(K[0, 2]),
                float(K[1, 2]),
            )
        d = np.asarray(s.info.d, np.float64)
        if d.size and np.abs(d).max() > 1e-6:
            s.findings.append(
                Finding(
                    "distortion",
                    f"{s.path}: camera distortion {d.tolist()} is ignored (use the rectified depth image)",
                    False,
                )
            )


def _pose_frames(s: BagSession) -> None:
    assert s.depth is not None
    tp, decode = s.topics, s.contents.decoder(s.depth.topic)
    stamps, frame_ids = [], []
    for k, m in enumerate(s.images):
        img = decode(m.data)
        if k == 0:
            s._first_image = img
        stamps.append(_stamp_ns(img.header, m.log_time))
        frame_ids.append(str(img.header.frame_id).lstrip("/"))
        label = encoding_of(img, s.depth.msgtype)
        s.encodings[label] = s.encodings.get(label, 0) + 1
    s.stamps, s.frame_ids = np.asarray(stamps, np.int64), frame_ids
    cam, header_frame = tp.camera_frame.lstrip("/"), frame_ids[0]
    if cam not in s.tf.frames:
        if tp.camera_frame_required:
            s.findings.append(
                Finding(
                    "camera_frame",
                    f"{s.path}: camera frame {cam!r} is not in /tf or /tf_static "
                    f"(frames: {', '.join(sorted(s.tf.frames)) or 'none'}; the images say "
                    f"{header_frame!r})",
                )
            )
            return
        if header_frame in s.tf.frames:
            s.findings.append(
                Finding(
                    "camera_frame_fallback",
                    f"{s.path}: camera frame {cam!r} not in TF, using the images' frame_id {header_frame!r}",
                    False,
                )
            )
            cam = header_frame
    s.camera_frame, s.base_frame = cam, tp.base_frame.lstrip("/")
    poses = []
    for k, ns in enumerate(stamps):
        try:
            poses.append(s.tf.lookup(s.base_frame, cam, ns))
            s.posed.append(k)
        except TransformLookupError as e:
            s.skipped.append(str(e))
    s.poses = np.stack(poses) if poses else np.zeros((0, 4, 4))
    tol = s.tf.tolerance_ns * 1e-9
    if not s.posed:
        first = s.skipped[0] if s.skipped else "?"
        s.findings.append(
            Finding(
                "no_pose",
                f"{s.path}: no depth frame has a camera pose: {first} (looking up "
                f"{s.base_frame!r} <- {cam!r} within {tol:.3f} s of each frame's stamp; set "
                "BagTopics.base_frame / camera_frame, or a larger tf tolerance)",
            )
        )
    elif s.skipped:
        s.findings.append(
            Finding(
                "stale_tf",
                f"{s.path}: {len(s.skipped)} of {len(stamps)} depth frames skipped: no "
                f"transform {s.base_frame} <- {cam} within {tol:.3f} s of their stamps (first: "
                f"{s.skipped[0]})",
                False,
            )
        )


def select_moving(
    poses: NDArray[np.float64], min_translation: float, min_rotation_rad: float, max_frames: int | None = None
) -> list[int]:
    """Indices into ``poses`` (K, 4, 4) of the frames kept when a frame is kept only once the camera
    moved ``min_translation`` m or turned ``min_rotation_rad`` since the last kept one (both 0: all)."""
    kept: list[int] = []
    for k, T in enumerate(poses):
        if kept and min_translation + min_rotation_rad > 0:
            last = poses[kept[-1]]
            moved = float(np.linalg.norm(T[:3, 3] - last[:3, 3]))
            turned = float(rotation_angle(last[:3, :3], T[:3, :3]))
            if moved < min_translation and turned < min_rotation_rad:
                continue
        kept.append(k)
        if max_frames is not None and len(kept) >= max_frames:
            break
    return kept


def frames_seeing(
    T_base_cam: NDArray[np.float64], intr: CameraIntrinsics, point: NDArray[np.floating]
) -> NDArray[np.bool_]:
    """(K,) bool: ``point`` (3,) in the base frame lies in front of camera k and inside its image."""
    T = np.asarray(T_base_cam, np.float64).reshape(-1, 4, 4)
    R, t = T[:, :3, :3], T[:, :3, 3]
    p = np.einsum("kji,kj->ki", R, np.asarray(point, np.float64)[None] - t)  # R^T (x - t): camera coordinates
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intr.fx * p[:, 0] / z + intr.cx
        v = intr.fy * p[:, 1] / z + intr.cy
    return (z > 1e-3) & (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
