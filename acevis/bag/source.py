"""BagSource: a recorded real session (ROS 2 bag) as a :class:`~acevis.core.protocols.Source`.

The recorded depth frames are the only observable views: :meth:`BagSource.recorded_views` lists
their camera poses (base frame = world), :meth:`observe` snaps a requested pose to the recorded
frame it matches (position within ``pos_tol``, optical axis within ``angle_tol``; the roll about
the optical axis is free, as for any look-at view) and raises :class:`UnreachableViewError`
otherwise, :meth:`resolve_views` marks only recorded poses reachable, and :meth:`execute` reports
``NOT_EXECUTABLE`` unless the bag carries an outcome (``BagTopics.outcome_topic``).

Accepts a ``.mcap`` file, a rosbag2 folder in MCAP or sqlite3 storage (``metadata.yaml`` +
``*.mcap`` / ``*.db3``), with depth as ``sensor_msgs/Image`` (16UC1, 32FC1) or image_transport
``compressedDepth`` (PNG or RVL; ``<depth_topic>/compressedDepth`` is found by itself). No ROS
install: see :mod:`acevis.bag.session` for how frames are read and posed, including the
time tolerance between depth and /tf stamps (``tf_tolerance_s``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.bag.depth import SUPPORTED_ENCODINGS, DepthMessageError
from acevis.bag.reader import BagError
from acevis.bag.session import TF_TOLERANCE_S, load_session, select_moving
from acevis.bag.writer import BagTopics
from acevis.core.geometry import Bbox
from acevis.core.grasp import Grasp
from acevis.core.protocols import ExecutionResult, ResolvedViews, UnreachableViewError
from acevis.core.records import EpisodeSetup, GraspOutcome, Observation
from acevis.record.mcap_reader import RawMessage

log = logging.getLogger(__name__)

__all__ = ["SUPPORTED_ENCODINGS", "BagError", "BagSource", "BagTopics", "RecordedFrame"]


@dataclass
class RecordedFrame:
    """One usable depth frame: ``T_base_cam`` (4, 4), stamp (ns, bag clock), its raw message."""

    T_base_cam: NDArray[np.float64]
    stamp_ns: int
    raw: RawMessage
    frame_id: str


class BagSource:
    """Replay a recorded session (see module docstring).

    path: ``.mcap`` file or rosbag2 folder (MCAP or sqlite3); target_bbox: the target in
    ``topics.base_frame`` (None: taken from the bag's ``acevis`` metadata, as written by ``acevis
    export-bag``); topics: topic/frame names; min_translation / min_rotation_deg: keep a frame only
    when the camera moved this much since the last kept one (drops the many near-identical frames
    of a 30 Hz stream; 0 keeps all); max_frames: cap on kept frames; pos_tol / angle_tol_deg: how
    close a requested pose must be to a recorded one; tf_tolerance_s: how far (s) from a /tf
    sample a frame's pose may be taken (frames beyond it are skipped and counted in
    ``skipped_frames``, with one warning); allow_truncated: use what a truncated file holds instead
    of failing.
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
        tf_tolerance_s: float = TF_TOLERANCE_S,
        allow_truncated: bool = False,
    ) -> None:
        self.path = Path(path)
        self.topics = topics or BagTopics()
        self.name = f"bag:{self.path.name}"
        self.pos_tol = float(pos_tol)
        self.angle_tol = float(np.deg2rad(angle_tol_deg))
        self.tf_tolerance_s = float(tf_tolerance_s)
        self.executed: list[Grasp] = []
        self._load(min_translation, np.deg2rad(min_rotation_deg), max_frames, allow_truncated)
        self.target_bbox = target_bbox if target_bbox is not None else self._bbox_from_metadata()
        self.frames_seeing_bbox = self._frames_seeing(self.target_bbox)
        if self.frames_seeing_bbox == 0:
            log.warning(
                "%s: the target bbox %s (in %s) is outside every one of the %d recorded views: a wrong bbox, "
                "or a bbox in another frame?",
                self.path,
                self.target_bbox.to_list(),
                self.topics.base_frame,
                len(self.frames),
            )

    def _frames_seeing(self, bbox: Bbox) -> int:
        """How many recorded frames have the bbox centre in front of the camera and inside the image."""
        from acevis.bag.session import frames_seeing

        return int(frames_seeing(self._T, self.intrinsics, bbox.center).sum())

    # --- loading ---------------------------------------------------------------------------------

    def _load(self, min_t: float, min_r: float, max_frames: int | None, allow_truncated: bool) -> None:
        if self.tf_tolerance_s < 0 or not np.isfinite(self.tf_tolerance_s):
            raise BagError(
                f"{self.path}: the tf tolerance (tf_tolerance_s, --tf-tolerance) must be a finite number of seconds "
                f">= 0, got {self.tf_tolerance_s!r}"
            )
        s = load_session(self.path, self.topics, tf_tolerance_s=self.tf_tolerance_s)
        for f in s.blocking:
            if (
                f.code == "truncated" and allow_truncated
            ):  # the caller asked for it (run/view warn what is dropped)
                log.debug("%s (using what precedes it)", f.message)
                continue
            if f.code == "truncated":
                raise BagError(
                    f"{f.message}. Pass allow_truncated=True to use them, or repair it (mcap recover)"
                )
            raise BagError(f.message)
        if s.pick_note:  # the one line saying which topics stand in for the unrecorded defaults
            log.warning("%s: %s", self.path, s.pick_note)
        if s.depth is not None and s.depth.note:  # WARNING so that the CLI (no logging set up) shows it
            log.warning("%s: %s", self.path, s.depth.note)
        for f in s.warnings:
            log.warning("%s", f.message)
        assert s.depth is not None and s.intrinsics is not None
        self.session = s
        self.topics = s.topics  # with the picked depth / info topics, if any
        self.metadata = s.contents.metadata
        self.bag_topics = s.contents.topics
        self.storage = s.contents.storage
        self.depth_topic = s.depth.topic
        self.tf = s.tf
        self.intrinsics = s.intrinsics
        self.camera_frame = s.camera_frame
        self.recorded_outcome = s.outcome
        self.t0_ns = s.t0_ns
        self.skipped_frames = len(s.skipped)
        kept = select_moving(s.poses, min_t, min_r, max_frames)
        self._image_index = [s.posed[k] for k in kept]
        self.frames = [
            RecordedFrame(s.poses[k], int(s.stamps[i]), s.images[i], s.frame_ids[i])
            for k, i in zip(kept, self._image_index, strict=True)
        ]
        self._T = np.stack([f.T_base_cam for f in self.frames])
        self._cache: dict[int, NDArray[np.float32]] = {}
        self.encoding = next(iter(s.encodings)) if s.encodings else "?"

    def _bbox_from_metadata(self) -> Bbox:
        md = self.metadata.get("acevis", {})
        if "target_bbox" in md:
            try:
                return Bbox.parse(md["target_bbox"])
            except ValueError as e:
                raise BagError(f"{self.path}: the target_bbox in the bag's acevis metadata: {e}") from e
        raise BagError(
            f"{self.path}: no target bbox given and none stored in the bag; pass "
            f"--bbox x0,y0,z0,x1,y1,z1 (metres, in {self.topics.base_frame})"
        )

    def depth(self, i: int) -> NDArray[np.float32]:
        """Depth (H, W) float32 metres of recorded frame ``i`` (0 = no return)."""
        if i not in self._cache:
            try:
                self._cache[i] = self.session.depth_m(self._image_index[i])
            except DepthMessageError as e:  # names the file, topic and message index in the topic
                raise BagError(str(e)) from e
        return self._cache[i]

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
            info={
                "bag": str(self.path),
                "n_views": len(self.frames),
                "depth_topic": self.depth_topic,
                "storage": self.storage,
                "encoding": self.encoding,
                "base_frame": self.topics.base_frame,
                "camera_frame": self.camera_frame,
                "bag_start_ns": int(self.t0_ns),
            },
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
                f"{np.rad2deg(self.angle_tol):.1f} deg); a recorded session can only be observed at recorded_views()"
            )
        f = self.frames[i]
        return Observation(
            self.depth(i), self.intrinsics, f.T_base_cam.copy(), (f.stamp_ns - self.t0_ns) * 1e-9
        )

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
        info: dict[str, Any] = {
            "source": self.name,
            "grasp_center": np.round(grasp.center, 4).tolist(),
            "grasp_quality": float(grasp.quality),
            "reason": "recorded session: grasps cannot be executed (not executed)",
        }
        if self.recorded_outcome is not None:
            info["session_outcome"] = str(self.recorded_outcome.get("outcome"))
            info.update(
                {
                    f"session_{k}": v
                    for k, v in (self.recorded_outcome.get("info") or {}).items()
                    if isinstance(v, bool | int | float | str)
                }
            )
        return ExecutionResult(GraspOutcome.NOT_EXECUTABLE, info)

    def close(self) -> None:
        self._cache.clear()
