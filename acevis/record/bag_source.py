"""BagSource: a recorded real session (ROS 2 bag in MCAP) as a :class:`~acevis.core.protocols.Source`.

The recorded depth frames are the only observable views: :meth:`BagSource.recorded_views` lists
their camera poses (base frame = world), :meth:`observe` snaps a requested pose to the recorded
frame it matches (position within ``pos_tol``, optical axis within ``angle_tol``; the roll about
the optical axis is free, as for any look-at view) and raises :class:`UnreachableViewError`
otherwise, :meth:`resolve_views` marks only recorded poses reachable, and :meth:`execute` reports
``NOT_EXECUTABLE`` unless the bag carries an outcome (``BagTopics.outcome_topic``).

Accepts a ``.mcap`` file or a rosbag2 folder (``metadata.yaml`` + ``*.mcap``). No ROS install:
messages are decoded with ``mcap_ros2`` from the definitions stored in the file.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import Bbox, CameraIntrinsics, rotation_angle
from acevis.core.grasp import Grasp
from acevis.core.protocols import ExecutionResult, ResolvedViews, UnreachableViewError
from acevis.core.records import EpisodeSetup, GraspOutcome, Observation
from acevis.record.bag import BagTopics
from acevis.record.mcap_reader import RawMessage, scan_mcap
from acevis.record.serialize import RecordFormatError
from acevis.record.tf_buffer import TFBuffer, TransformLookupError

log = logging.getLogger(__name__)

SUPPORTED_ENCODINGS = ("16UC1", "mono16", "32FC1")


class BagError(ValueError):
    """A bag that cannot be replayed; the message names the file and the problem."""


@dataclass
class RecordedFrame:
    """One usable depth frame: ``T_base_cam`` (4, 4), stamp (ns, bag clock), its raw message."""

    T_base_cam: NDArray[np.float64]
    stamp_ns: int
    raw: RawMessage
    frame_id: str


def _bag_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    if path.is_dir():
        files = sorted(path.glob("*.mcap"), key=lambda p: (len(p.name), p.name))
        if files:
            return files
        if list(path.glob("*.db3")):
            raise BagError(f"{path}: a rosbag2 folder in sqlite3 storage; only MCAP is supported "
                           f"(convert it: ros2 bag convert -i {path} -o out.yaml with storage_id: mcap)")
        raise BagError(f"{path}: folder without .mcap files")
    raise BagError(f"{path}: no such file or folder")


def _stamp_ns(header: Any, fallback: int) -> int:
    ns = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
    return ns if ns > 0 else fallback


class BagSource:
    """Replay a recorded session (see module docstring).

    path: ``.mcap`` file or rosbag2 folder; target_bbox: the target in ``topics.base_frame``
    (None: taken from the bag's ``acevis`` metadata, as written by ``acevis export-bag``);
    topics: topic/frame names; min_translation / min_rotation_deg: keep a frame only when the
    camera moved this much since the last kept one (drops the many near-identical frames of a
    30 Hz stream; 0 keeps all); max_frames: cap on kept frames; pos_tol / angle_tol_deg: how close
    a requested pose must be to a recorded one; allow_truncated: use what a truncated file
    holds instead of failing.
    """

    def __init__(
        self,
        path: str | Path,
        target_bbox: Bbox | None = None,
        topics: BagTopics | None = None,
        *,
        min_translation: float = 0.01,
        min_rotation_deg: float = 5.0,
        max_frames: int | None = None,
        pos_tol: float = 0.005,
        angle_tol_deg: float = 3.0,
        tf_tolerance_s: float = 0.1,
        allow_truncated: bool = False,
    ) -> None:
        self.path = Path(path)
        self.topics = topics or BagTopics()
        self.name = f"bag:{self.path.name}"
        self.pos_tol = float(pos_tol)
        self.angle_tol = float(np.deg2rad(angle_tol_deg))
        self.executed: list[Grasp] = []
        self._load(min_translation, np.deg2rad(min_rotation_deg), max_frames, int(tf_tolerance_s * 1e9),
                   allow_truncated)
        self.target_bbox = target_bbox if target_bbox is not None else self._bbox_from_metadata()
        self.frames_seeing_bbox = self._frames_seeing(self.target_bbox)
        if self.frames_seeing_bbox == 0:
            log.warning("%s: the target bbox %s (in %s) is outside every one of the %d recorded views: a wrong bbox, "
                        "or a bbox in another frame?", self.path, self.target_bbox.to_list(), self.topics.base_frame,
                        len(self.frames))

    def _frames_seeing(self, bbox: Bbox) -> int:
        """How many recorded frames have the bbox centre in front of the camera and inside the image."""
        c = bbox.center
        n = 0
        for T in self._T:
            p = np.linalg.inv(T) @ np.append(c, 1.0)
            if p[2] <= 1e-3:
                continue
            u = self.intrinsics.fx * p[0] / p[2] + self.intrinsics.cx
            v = self.intrinsics.fy * p[1] / p[2] + self.intrinsics.cy
            n += int(0 <= u < self.intrinsics.width and 0 <= v < self.intrinsics.height)
        return n

    # --- loading ---------------------------------------------------------------------------------

    def _load(self, min_t: float, min_r: float, max_frames: int | None, tf_tol: int, allow_truncated: bool) -> None:
        from mcap_ros2.decoder import DecoderFactory

        tp = self.topics
        files = _bag_files(self.path)
        wanted = {tp.depth_topic, tp.info_topic, tp.tf_topic, tp.tf_static_topic, tp.outcome_topic}
        msgs: list[RawMessage] = []
        self.metadata: dict[str, dict[str, str]] = {}
        topics: dict[str, str] = {}
        channels: dict[str, Any] = {}
        schemas: dict[str, Any] = {}
        for f in files:
            try:
                scan = scan_mcap(f, wanted)
            except RecordFormatError as e:
                raise BagError(f"{f}: not an MCAP file or corrupt from the start ({e})") from e
            if scan.truncated and not allow_truncated:
                n = sum(m.topic == tp.depth_topic for m in scan.messages)
                raise BagError(
                    f"{f}: the file is truncated or corrupt ({scan.problem}); {n} depth frames on {tp.depth_topic} "
                    "precede the damage. Pass allow_truncated=True to use them, or repair it (mcap recover)")
            msgs += scan.messages
            self.metadata.update(scan.metadata)
            topics.update(scan.topics)
            for ch in scan.channels.values():
                channels[ch.topic] = ch
                schemas[ch.topic] = scan.schemas.get(ch.schema_id)
        self.bag_topics = topics
        present = ", ".join(f"{t} ({s})" for t, s in sorted(topics.items())) or "none"
        for t, what in ((tp.depth_topic, "depth images (sensor_msgs/msg/Image)"),
                        (tp.info_topic, "camera info (sensor_msgs/msg/CameraInfo)")):
            if t not in topics:
                raise BagError(f"{self.path}: no topic {t} with {what}; topics present: {present}")
        if tp.tf_topic not in topics and tp.tf_static_topic not in topics:
            raise BagError(f"{self.path}: neither {tp.tf_topic} nor {tp.tf_static_topic} is present, so the camera "
                           f"poses are unknown; topics present: {present}")
        factory = DecoderFactory()
        decoders: dict[str, Any] = {}
        for topic in wanted & set(topics):
            ch, sch = channels[topic], schemas[topic]
            if ch.message_encoding != "cdr" or sch is None:
                raise BagError(f"{self.path}: topic {topic} is {ch.message_encoding!r}-encoded with schema "
                               f"{getattr(sch, 'name', None)!r}; expected a ROS 2 (cdr) message")
            decoders[topic] = factory.decoder_for("cdr", sch)
        expected = {tp.depth_topic: "sensor_msgs/msg/Image", tp.info_topic: "sensor_msgs/msg/CameraInfo",
                    tp.tf_topic: "tf2_msgs/msg/TFMessage", tp.tf_static_topic: "tf2_msgs/msg/TFMessage"}
        for t, want in expected.items():
            if t in topics and topics[t] not in (want, want.replace("/msg/", "/")):
                raise BagError(f"{self.path}: topic {t} holds {topics[t]}, expected {want}")

        self.tf = TFBuffer(tolerance_ns=tf_tol)
        images: list[RawMessage] = []
        infos: list[Any] = []
        self.recorded_outcome: dict[str, Any] | None = None
        for m in msgs:
            if m.topic in (tp.tf_topic, tp.tf_static_topic):
                static = m.topic == tp.tf_static_topic
                for tr in decoders[m.topic](m.data).transforms:
                    t, q = tr.transform.translation, tr.transform.rotation
                    self.tf.add(tr.header.frame_id, tr.child_frame_id, [t.x, t.y, t.z], [q.x, q.y, q.z, q.w],
                                _stamp_ns(tr.header, m.log_time), static)
            elif m.topic == tp.depth_topic:
                images.append(m)
            elif m.topic == tp.info_topic and not infos:
                infos.append(decoders[m.topic](m.data))
            elif m.topic == tp.outcome_topic:
                try:
                    self.recorded_outcome = json.loads(decoders[m.topic](m.data).data)
                except (json.JSONDecodeError, AttributeError) as e:
                    log.warning("%s: ignoring unreadable outcome on %s (%s)", self.path, m.topic, e)
        if not images:
            raise BagError(f"{self.path}: topic {tp.depth_topic} holds no messages")
        if not infos:
            raise BagError(f"{self.path}: topic {tp.info_topic} holds no messages")
        self.intrinsics = self._intrinsics(infos[0])
        self._decode_image = decoders[tp.depth_topic]

        # camera frame: the configured one, else the images' own frame_id
        first = self._decode_image(images[0].data)
        cam = tp.camera_frame.lstrip("/")
        header_frame = str(first.header.frame_id).lstrip("/")
        if cam not in self.tf.frames:
            if tp.camera_frame_required:
                raise BagError(f"{self.path}: camera frame {cam!r} is not in /tf or /tf_static (frames: "
                               f"{', '.join(sorted(self.tf.frames)) or 'none'}; the images say {header_frame!r})")
            if header_frame in self.tf.frames:
                log.warning("%s: camera frame %r not in TF, using the images' frame_id %r", self.path, cam, header_frame)
                cam = header_frame
        self.camera_frame = cam
        base = tp.base_frame.lstrip("/")
        t_first = min(m.log_time for m in msgs)
        self.t0_ns = t_first

        frames: list[RecordedFrame] = []
        last: NDArray[np.float64] | None = None
        errors: list[str] = []
        for m in images:
            img = self._decode_image(m.data) if m is not images[0] else first
            ns = _stamp_ns(img.header, m.log_time)
            try:
                T = self.tf.lookup(base, cam, ns)
            except TransformLookupError as e:
                errors.append(str(e))
                continue
            if last is not None and min_t + min_r > 0:
                moved = np.linalg.norm(T[:3, 3] - last[:3, 3])
                turned = float(rotation_angle(last[:3, :3], T[:3, :3]))
                if moved < min_t and turned < min_r:
                    continue
            frames.append(RecordedFrame(T, ns, m, str(img.header.frame_id)))
            last = T
            if max_frames is not None and len(frames) >= max_frames:
                break
        if not frames:
            raise BagError(f"{self.path}: no depth frame has a camera pose: {errors[0] if errors else '?'} "
                           f"(looking up {base!r} <- {cam!r}; set BagTopics.base_frame / camera_frame)")
        if errors:
            log.warning("%s: %d of %d depth frames skipped without a transform (first: %s)", self.path, len(errors),
                        len(images), errors[0])
        self.frames = frames
        self._T = np.stack([f.T_base_cam for f in frames])
        self._cache: dict[int, NDArray[np.float32]] = {}
        self.encoding = str(first.encoding)

    def _intrinsics(self, info: Any) -> CameraIntrinsics:
        K = np.asarray(info.k, np.float64).reshape(3, 3)
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise BagError(f"{self.path}: {self.topics.info_topic} has an invalid camera matrix K={K.tolist()}")
        d = np.asarray(info.d, np.float64)
        if d.size and np.abs(d).max() > 1e-6:
            log.warning("%s: camera distortion %s is ignored (use the rectified depth image)", self.path, d.tolist())
        return CameraIntrinsics(int(info.width), int(info.height), float(K[0, 0]), float(K[1, 1]), float(K[0, 2]),
                                float(K[1, 2]))

    def _bbox_from_metadata(self) -> Bbox:
        md = self.metadata.get("acevis", {})
        if "target_bbox" in md:
            return Bbox.parse(md["target_bbox"])
        raise BagError(f"{self.path}: no target bbox given and none stored in the bag; pass "
                       f"--bbox x0,y0,z0,x1,y1,z1 (metres, in {self.topics.base_frame})")

    def depth(self, i: int) -> NDArray[np.float32]:
        """Depth (H, W) float32 metres of recorded frame ``i`` (0 = no return)."""
        if i not in self._cache:
            self._cache[i] = self._convert(self._decode_image(self.frames[i].raw.data), i)
        return self._cache[i]

    def _convert(self, img: Any, i: int) -> NDArray[np.float32]:
        enc = str(img.encoding)
        h, w, step = int(img.height), int(img.width), int(img.step)
        where = f"{self.path}: {self.topics.depth_topic} frame {i}"
        if enc not in SUPPORTED_ENCODINGS:
            raise BagError(f"{where}: unsupported depth encoding {enc!r}; supported: {', '.join(SUPPORTED_ENCODINGS)} "
                           "(16UC1 in millimetres or 32FC1 in metres)")
        if (w, h) != (self.intrinsics.width, self.intrinsics.height):
            raise BagError(f"{where}: image is {w}x{h} but {self.topics.info_topic} says "
                           f"{self.intrinsics.width}x{self.intrinsics.height}")
        bpp = 4 if enc == "32FC1" else 2
        buf = np.frombuffer(bytes(img.data), np.uint8)
        if step < w * bpp or len(buf) < h * step:
            raise BagError(f"{where}: {len(buf)} bytes cannot hold {w}x{h} {enc} with step {step}")
        rows = np.ascontiguousarray(buf[: h * step].reshape(h, step)[:, : w * bpp])
        dt = np.dtype(("<" if not img.is_bigendian else ">") + ("f4" if bpp == 4 else "u2"))
        a = rows.view(dt).reshape(h, w)
        if bpp == 2:
            d = (a.astype(np.float64) * self.topics.depth_scale).astype(np.float32)
        else:
            d = a.astype(np.float32)
            d[~np.isfinite(d) | (d < 0)] = 0.0
        return d

    # --- Source protocol -------------------------------------------------------------------------

    def reset(self, seed: int) -> EpisodeSetup:
        self.executed.clear()
        return EpisodeSetup(
            target_bbox=self.target_bbox,
            T_world_cam0=self._T[0].copy(),
            intrinsics=self.intrinsics,
            seed=seed,
            scene=[],
            T_world_base=np.eye(4),
            info={"bag": str(self.path), "n_views": len(self.frames), "depth_topic": self.topics.depth_topic,
                  "encoding": self.encoding, "base_frame": self.topics.base_frame, "camera_frame": self.camera_frame,
                  "bag_start_ns": int(self.t0_ns)},
        )

    def recorded_views(self) -> NDArray[np.float64]:
        """Camera poses ``T_base_cam`` (K, 4, 4) of the recorded frames (base frame = world)."""
        return self._T.copy()

    def match(self, T_world_cam: NDArray[np.floating]) -> tuple[int, float, float]:
        """Nearest recorded frame to a pose: ``(index, distance m, optical-axis angle rad)``.

        Distance ranks first; the roll about the optical axis is ignored."""
        T = np.asarray(T_world_cam, np.float64)
        d = np.linalg.norm(self._T[:, :3, 3] - T[:3, 3], axis=1)
        cosang = np.clip(self._T[:, :3, 2] @ T[:3, 2], -1.0, 1.0)
        ang = np.arccos(cosang)
        i = int(np.argmin(d / max(self.pos_tol, 1e-9) + ang / max(self.angle_tol, 1e-9)))
        return i, float(d[i]), float(ang[i])

    def _matches(self, d: float, ang: float) -> bool:
        return d <= self.pos_tol and ang <= self.angle_tol

    def observe(self, T_world_cam: NDArray[np.float64]) -> Observation:
        i, d, ang = self.match(T_world_cam)
        if not self._matches(d, ang):
            raise UnreachableViewError(
                f"{self.path.name}: the camera at {np.round(np.asarray(T_world_cam)[:3, 3], 3).tolist()} is not one of "
                f"the {len(self.frames)} recorded views (nearest: view {i}, {d * 100:.1f} cm and "
                f"{np.rad2deg(ang):.1f} deg away; tolerance {self.pos_tol * 100:.1f} cm / "
                f"{np.rad2deg(self.angle_tol):.1f} deg); a recorded session can only be observed at recorded_views()")
        f = self.frames[i]
        return Observation(self.depth(i), self.intrinsics, f.T_base_cam.copy(), (f.stamp_ns - self.t0_ns) * 1e-9)

    def resolve_views(self, T_world_cam: NDArray[np.float64]) -> ResolvedViews:
        T = np.asarray(T_world_cam, np.float64).reshape(-1, 4, 4)
        out = T.copy()
        ok = np.zeros(len(T), bool)
        for k, Tk in enumerate(T):
            i, d, ang = self.match(Tk)
            if self._matches(d, ang):
                ok[k] = True
                out[k] = self._T[i]
        return ResolvedViews(out, ok)

    def execute(self, grasp: Grasp) -> ExecutionResult:
        """A recorded session cannot execute grasps: the outcome is always ``not_executable``.

        When the bag holds the outcome of the grasp executed *during the session* (``acevis
        export-bag`` writes one), it is passed on in ``info`` as ``session_outcome`` (and
        ``session_<key>`` for its details) for reference; it says nothing about ``grasp``."""
        self.executed.append(grasp)
        info: dict[str, Any] = {"source": self.name, "grasp_center": np.round(grasp.center, 4).tolist(),
                                "grasp_quality": float(grasp.quality),
                                "reason": "recorded session: grasps cannot be executed (not executed)"}
        if self.recorded_outcome is not None:
            info["session_outcome"] = str(self.recorded_outcome.get("outcome"))
            info.update({f"session_{k}": v for k, v in (self.recorded_outcome.get("info") or {}).items()
                         if isinstance(v, bool | int | float | str)})
        return ExecutionResult(GraspOutcome.NOT_EXECUTABLE, info)

    def close(self) -> None:
        self._cache.clear()
