"""The episode data model: what a source hands the loop and what the loop hands its sinks.

Everything the engine computes in one step is in a :class:`StepRecord`; sinks (Rerun, MCAP)
write these and readers give the same objects back. All poses are ``T_world_x`` (4, 4) float64,
depth images ``(H, W)`` float32 metres (0 = no return).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import Bbox, CameraIntrinsics
from acevis.core.grasp import Grasp, GraspSet
from acevis.core.tsdf import TSDFSnapshot


@dataclass
class Observation:
    """One depth frame: ``depth`` (H, W) float32 metres, its ``intrinsics``, ``T_world_cam`` (4, 4)
    and ``stamp`` (seconds on the source's clock: sim time or the bag's time)."""

    depth: NDArray[np.float32]
    intrinsics: CameraIntrinsics
    T_world_cam: NDArray[np.float64]
    stamp: float = 0.0


@dataclass
class SceneObject:
    """A scene object for display (ground truth only the simulator knows).

    vertices (V, 3) float32 and faces (F, 3) int32 in the object frame; ``T_world_obj`` (4, 4).
    """

    name: str
    vertices: NDArray[np.float32]
    faces: NDArray[np.int32]
    T_world_obj: NDArray[np.float64]
    is_target: bool = False


@dataclass
class EpisodeSetup:
    """What :meth:`Source.reset` returns.

    target_bbox: the target's box in the world (given to the planner);
    T_world_cam0: the initial camera pose; intrinsics: the depth camera;
    scene: ground-truth objects for display (empty for a recorded session);
    T_world_base: the robot base pose; info: anything else worth recording (scene seed, counts).
    """

    target_bbox: Bbox
    T_world_cam0: NDArray[np.float64]
    intrinsics: CameraIntrinsics
    seed: int = 0
    scene: list[SceneObject] = field(default_factory=list)
    T_world_base: NDArray[np.float64] = field(default_factory=lambda: np.eye(4))
    info: dict[str, Any] = field(default_factory=dict)


class GraspOutcome(str, enum.Enum):  # noqa: UP042 (str() and format() of members stay as they are)
    """How an episode ended."""

    SUCCESS = "success"
    """The target was lifted and held."""
    FAILURE = "failure"
    """A grasp was executed and did not lift the target (slipped, collided, missed)."""
    ABORTED = "aborted"
    """No grasp good enough was found within the view budget: nothing was executed."""
    NOT_EXECUTABLE = "not_executable"
    """A grasp was chosen but the source cannot execute it (e.g. a recorded session), or the arm
    cannot reach it; the outcome is unknown."""


class StopReason(str, enum.Enum):  # noqa: UP042
    """Why the loop stopped after a step (or ``CONTINUE`` when it went on)."""

    CONTINUE = "continue"
    QUALITY_REACHED = "quality_reached"
    """The best current grasp quality exceeded q_max."""
    MAX_VIEWS = "max_views"
    """T_max views were taken."""
    POLICY_DONE = "policy_done"
    """The policy has no further view to go to (single-view baselines, end of a fixed trajectory)."""
    NO_GAIN = "no_gain"
    """No candidate view promises anything (e.g. zero information gain everywhere)."""
    NO_CANDIDATES = "no_candidates"
    """Every candidate view was unreachable."""


@dataclass
class CandidateView:
    """A view the policy considered.

    T_world_cam (4, 4); score (policy-specific: max imagined quality, information gain, ...);
    reachable: whether the source can go there; imagined_depth (h, w) float32 metres and
    quality_map (h, w) float32 in [0, 1] (NaN where no candidate projects) when the policy
    imagines; extras: any per-view arrays worth logging.
    """

    T_world_cam: NDArray[np.float64]
    score: float
    reachable: bool = True
    imagined_depth: NDArray[np.float32] | None = None
    quality_map: NDArray[np.float32] | None = None
    extras: dict[str, Any] = field(default_factory=dict)


@dataclass
class StepRecord:
    """Everything computed in one step of the loop.

    step: 0-based index (step 0 is the initial view); observation: the frame integrated;
    tsdf: the fused volume after integration; grasps: grasps predicted on it for the target
    (world frame), best first isn't required: ``best_grasp`` indexes the best one;
    candidates: the views considered for the next step (empty when the loop stopped before
    planning); chosen: index into candidates of the next view, or None; stop_reason: why the loop
    stopped after this step or CONTINUE; timings: seconds per stage (integrate, detect, plan, ...);
    info: extra scalars (best quality, policy details).
    """

    step: int
    observation: Observation
    tsdf: TSDFSnapshot
    grasps: GraspSet
    best_grasp: int | None
    candidates: list[CandidateView]
    chosen: int | None
    stop_reason: StopReason
    timings: dict[str, float] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def best_quality(self) -> float:
        return float(self.grasps.qualities[self.best_grasp]) if self.best_grasp is not None else 0.0

    @property
    def chosen_view(self) -> CandidateView | None:
        return None if self.chosen is None else self.candidates[self.chosen]


@dataclass
class EpisodeStart:
    """First message of an episode: the setup plus everything that makes it reproducible.

    config: the resolved run config (plain JSON-able dict); versions: package versions;
    checkpoint_hash: of the model used ("" for model-free policies); git_commit.
    """

    episode_id: str
    policy: str
    setup: EpisodeSetup
    config: dict[str, Any] = field(default_factory=dict)
    versions: dict[str, str] = field(default_factory=dict)
    checkpoint_hash: str = ""
    git_commit: str = ""
    source: str = "sim"


@dataclass
class EpisodeEnd:
    """Last message: the executed grasp (world frame) if any, the outcome and totals."""

    outcome: GraspOutcome
    executed_grasp: Grasp | None
    n_views: int
    stop_reason: StopReason
    planning_time: float
    total_time: float
    info: dict[str, Any] = field(default_factory=dict)
