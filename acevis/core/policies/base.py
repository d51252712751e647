"""Shared pieces of the built-in policies: detector choice and candidate-view generation."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from acevis.core.centres import CENTRE_FREE_TSDF
from acevis.core.grasp import GraspSet
from acevis.core.loop import GraspDetector, Plan, StepContext
from acevis.core.protocols import Source
from acevis.core.records import CandidateView, EpisodeSetup
from acevis.core.views import breyer_candidate_views, view_direction


@dataclass
class DetectorChoice:
    """Which grasp detector a policy uses."""

    detector: Literal["geometric", "model", "checked", "6dof"] = "geometric"
    """Grasp detector on the TSDF: 'geometric' (model-free antipodal), 'model' (the ACE-NBV network,
    approach = the current camera's axis), 'checked' (the network's grasps that pass the geometric
    detector's tests on the same TSDF, :mod:`acevis.core.checked`) or '6dof' (the learned GIGA-style
    network, any approach, VGN's selection: the baselines' own detector in ``--preset table1-paper``)."""
    checkpoint: str = ""
    """Model checkpoint for detector=model or checked ('' = the shipped one)."""
    detector_checkpoint: str = ""
    """Checkpoint of the 6-DoF network for detector=6dof ('' = the shipped one)."""
    detector_quality: Literal["calibrated", "raw"] = "calibrated"
    """detector=6dof: 'calibrated' (a success probability) or 'raw' (the network's sigmoid as trained
    on balanced labels: the scale of VGN's 0.9 threshold, the paper's rule)."""
    centre_free_tsdf: float = CENTRE_FREE_TSDF
    """Learned detectors (model, checked, 6dof): no grasp centre where the map observed a voxel with
    tsdf above this, i.e. in front of a surface, where the fingers would close on air (0 = the
    surface; 1 = no mask, as before 2026-12-24)."""

    def __post_init__(self) -> None:
        from acevis.config import check_range

        check_range(type(self).__name__, "centre_free_tsdf", self.centre_free_tsdf, -1.0, 1.0)
        nxt = getattr(super(), "__post_init__", None)  # the next config in a policy's bases (the views)
        if nxt is not None:
            nxt()


def behaviour_before_added(recorded: dict[str, Any]) -> dict[str, Any]:
    """For a policy config recorded before some :class:`DetectorChoice` fields existed: the values
    that reproduce what that run did (not today's defaults). ``centre_free_tsdf`` (2026-12-24):
    the 6-DoF detector masked centres above 0.5, the ACE network's detector none (1)."""
    if not recorded or "centre_free_tsdf" in recorded:
        return {}
    return {"centre_free_tsdf": 0.5 if recorded.get("detector") == "6dof" else 1.0}


@dataclass
class CandidateViewConfig:
    """The NBV candidate set (Breyer et al.): a sphere around the target bbox."""

    distance: float = 0.3
    """Radius of the view sphere beyond half the bbox height (metres)."""
    polar_deg: tuple[float, ...] = (15.0, 30.0)
    """Angles of the candidate views from the vertical (degrees)."""
    n_azimuth: int = 8
    """Azimuths per polar angle (every 360/n degrees)."""

    def __post_init__(self) -> None:
        from acevis.config import check_range

        name = type(self).__name__
        check_range(name, "distance", self.distance, 0.0, 2.0, lo_open=True)
        check_range(name, "n_azimuth", self.n_azimuth, 1, 360, integer=True)
        if not self.polar_deg:
            from acevis.config import ConfigError

            raise ConfigError(f"{name}.polar_deg needs at least one angle (degrees from vertical), got none")
        for a in self.polar_deg:
            check_range(name, "polar_deg", a, 0.0, 90.0)


def make_detector(choice: DetectorChoice, device: str = "cpu") -> GraspDetector:
    """The detector ``choice`` names: the geometric antipodal one, the ACE network's (model, checked)
    or the 6-DoF network's (lazy imports)."""
    kind = choice.detector
    if kind == "6dof":
        from acevis.core.grasp6d.detector import Grasp6DDetector, Grasp6DDetectorConfig

        return Grasp6DDetector(checkpoint=choice.detector_checkpoint or None, device=device,
                               cfg=Grasp6DDetectorConfig(quality=choice.detector_quality,
                                                         free_tsdf=choice.centre_free_tsdf))
    if kind == "geometric":
        from acevis.core.antipodal import AntipodalDetector

        return AntipodalDetector()
    if kind in ("model", "checked"):
        from acevis.core.imagine import ModelGraspDetector

        inner = ModelGraspDetector(checkpoint=choice.checkpoint or None, device=device,
                                   centre_free_tsdf=choice.centre_free_tsdf)
        if kind == "model":
            return inner
        from acevis.core.checked import CheckedModelDetector

        return CheckedModelDetector(inner)
    raise ValueError(f"unknown detector {kind!r}: choose 'geometric', 'model', 'checked' or '6dof'")


class PolicyBase:
    """Default behaviour: start at the setup's initial view, detect with ``self.detector``."""

    name = "base"
    stop_on_quality = True
    checkpoint_hash = ""

    def __init__(self, detector: GraspDetector) -> None:
        self.detector = detector
        # the learned detector's checkpoint (recorded with every episode; '' for model-free ones)
        self.checkpoint_hash = str(getattr(detector, "checkpoint_hash", "") or "")
        self.source: Source | None = None
        self.setup: EpisodeSetup | None = None

    def reset(self, setup: EpisodeSetup, source: Source) -> None:
        self.setup, self.source = setup, source

    def first_view(self, setup: EpisodeSetup) -> NDArray[np.float64]:
        return setup.T_world_cam0

    def detect(self, ctx: StepContext) -> GraspSet:
        return self.detector.detect(
            ctx.volume, ctx.setup.target_bbox, view_direction(ctx.observation.T_world_cam), ctx.generator
        )

    def rescore(self, ctx: StepContext, grasps: GraspSet) -> GraspSet:
        """``grasps`` judged again on the step's TSDF by this policy's detector, best first, with
        ``extras["index"]`` = each one's row in ``grasps`` (grasps the detector rejects drop out)."""
        det = self.detector
        if hasattr(det, "rescore"):  # the model detector (its features of this TSDF are cached)
            return det.rescore(ctx.volume, grasps, ctx.setup.target_bbox)
        if hasattr(det, "score"):
            return det.score(ctx.volume, grasps.poses, ctx.setup.target_bbox)
        out = grasps.sorted()
        out.extras = dict(out.extras, index=np.argsort(-grasps.qualities, kind="stable"))
        return out

    def plan(self, ctx: StepContext) -> Plan:  # pragma: no cover - abstract
        raise NotImplementedError


def candidate_poses(ctx: StepContext, cfg: CandidateViewConfig) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Candidate camera poses (K, 4, 4) resolved by the source, and which are reachable (K,).

    A recorded session can only be observed where it was recorded: then the candidates are the
    recorded views.
    """
    recorded = ctx.source.recorded_views()
    if recorded is not None:
        poses = np.asarray(recorded, dtype=np.float64)
        return poses, np.ones(len(poses), dtype=bool)
    wanted = breyer_candidate_views(ctx.setup.target_bbox, cfg.distance, cfg.polar_deg, cfg.n_azimuth)
    res = ctx.source.resolve_views(wanted)
    return res.T_world_cam, np.asarray(res.reachable, dtype=bool)


def scored_candidates(
    poses: NDArray[np.float64], reachable: NDArray[np.bool_], scores: NDArray[np.floating]
) -> list[CandidateView]:
    return [
        CandidateView(T_world_cam=poses[i], score=float(scores[i]), reachable=bool(reachable[i]))
        for i in range(len(poses))
    ]


def argmax_reachable(scores: NDArray[np.floating], reachable: NDArray[np.bool_]) -> int | None:
    if not reachable.any():
        return None
    s = np.where(reachable, np.asarray(scores, dtype=np.float64), -np.inf)
    return int(np.argmax(s))
