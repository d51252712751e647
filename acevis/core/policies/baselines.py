"""Geometric baselines of the paper: initial-view, top-view, fixed-traj."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from acevis.core.loop import Plan, StepContext
from acevis.core.policies import register_policy
from acevis.core.policies.base import DetectorChoice, PolicyBase, make_detector
from acevis.core.records import CandidateView, EpisodeSetup, StopReason
from acevis.core.views import circle_views, overview, top_view


@dataclass
class InitialViewConfig(DetectorChoice):
    """Grasp from the initial view only (most grasp detectors' setting)."""


class InitialView(PolicyBase):
    name = "initial-view"

    def plan(self, ctx: StepContext) -> Plan:
        return Plan([], None, StopReason.POLICY_DONE)


@register_policy("initial-view", InitialViewConfig, "grasp from the initial view only")
def _make_initial(cfg: InitialViewConfig) -> InitialView:
    return InitialView(make_detector(cfg))


@dataclass
class TopViewConfig(DetectorChoice):
    """One top-down image (a typical tabletop setting)."""

    over: Literal["workspace", "target"] = "workspace"
    """Where the camera looks straight down from: 'workspace' (the paper's: "captured on the top of
    the workspace center", ``workspace_height`` above the table; the target is wherever it is in
    that image) or 'target' (``height`` above the target bbox centre: a stronger baseline that uses
    the target's box to place the camera)."""
    height: float = 0.3
    """over='target': camera height above the bbox centre (metres)."""
    workspace_height: float = 0.5
    """over='workspace': camera height above the table at the workspace centre (metres; 0.5 m sees
    the whole 30 cm workspace with the 42.5 deg camera)."""

    def __post_init__(self) -> None:
        from acevis.config import ConfigError, check_range

        super().__post_init__()
        if self.over not in ("workspace", "target"):
            raise ConfigError(f"TopViewConfig.over must be 'workspace' or 'target', got {self.over!r}")
        check_range("TopViewConfig", "height", self.height, 0.0, 3.0, lo_open=True)
        check_range("TopViewConfig", "workspace_height", self.workspace_height, 0.0, 3.0, lo_open=True)


class TopView(PolicyBase):
    name = "top-view"

    def __init__(self, cfg: TopViewConfig) -> None:
        super().__init__(make_detector(cfg))
        self.cfg = cfg
        self._warned = False

    def first_view(self, setup: EpisodeSetup) -> NDArray[np.float64]:
        ws = setup.info.get("workspace_center") if self.cfg.over == "workspace" else None
        if self.cfg.over == "workspace" and ws is None and not self._warned:
            self._warned = True
            warnings.warn("top-view: the source gives no workspace centre (info['workspace_center']): looking down "
                          "from above the target instead (over='target')", stacklevel=2)
        if ws is None:
            return top_view(setup.target_bbox, self.cfg.height)
        return overview(np.asarray(ws, dtype=np.float64), self.cfg.workspace_height)

    def plan(self, ctx: StepContext) -> Plan:
        return Plan([], None, StopReason.POLICY_DONE)


@register_policy("top-view", TopViewConfig, "one top-down view above the workspace centre (the paper's)")
def _make_top(cfg: TopViewConfig) -> TopView:
    return TopView(cfg)


@dataclass
class FixedTrajectoryConfig(DetectorChoice):
    """A fixed circle of views around the target, all fused, then grasp (no early stop)."""

    n_views: int = 4
    """Views on the circle."""
    polar_deg: float = 30.0
    """Angle of the views from the vertical (degrees): looking down at the target."""
    distance: float = 0.3
    """Distance beyond half the bbox height (metres)."""
    start_azimuth_deg: float = 180.0
    """Azimuth of the first view (degrees about +z from +x; 180 = the robot's side)."""

    def __post_init__(self) -> None:
        from acevis.config import check_ranges

        super().__post_init__()
        check_ranges(self, {"n_views": (1, 360, True), "polar_deg": (0.0, 90.0, False), "distance": (0.01, 2.0, False),
                            "start_azimuth_deg": (-3600.0, 3600.0, False)})


class FixedTrajectory(PolicyBase):
    name = "fixed-traj"
    stop_on_quality = False

    def __init__(self, cfg: FixedTrajectoryConfig) -> None:
        super().__init__(make_detector(cfg))
        self.cfg = cfg
        self.poses: NDArray[np.float64] = np.zeros((0, 4, 4))

    def reset(self, setup: EpisodeSetup, source) -> None:  # type: ignore[no-untyped-def]
        super().reset(setup, source)
        wanted = circle_views(
            setup.target_bbox, self.cfg.n_views, self.cfg.polar_deg, self.cfg.distance, self.cfg.start_azimuth_deg
        )
        recorded = source.recorded_views()
        if recorded is not None:  # a recorded session: its own views, in order
            self.poses = np.asarray(recorded)[: self.cfg.n_views]
            self.reachable = np.ones(len(self.poses), bool)
        else:
            res = source.resolve_views(wanted)
            self.poses, self.reachable = res.T_world_cam, np.asarray(res.reachable, bool)

    def first_view(self, setup: EpisodeSetup) -> NDArray[np.float64]:
        ok = np.flatnonzero(self.reachable)
        return self.poses[ok[0]] if len(ok) else self.poses[0]

    def plan(self, ctx: StepContext) -> Plan:
        ok = list(np.flatnonzero(self.reachable))
        cands = [CandidateView(self.poses[i], score=float(i), reachable=bool(self.reachable[i])) for i in range(len(self.poses))]
        nxt = ctx.step + 1
        if nxt >= len(ok):
            return Plan(cands, None, StopReason.POLICY_DONE)
        return Plan(cands, int(ok[nxt]), info={"trajectory_index": nxt})


@register_policy("fixed-traj", FixedTrajectoryConfig, "4 views on a circle looking down at 30 deg, then grasp")
def _make_fixed(cfg: FixedTrajectoryConfig) -> FixedTrajectory:
    return FixedTrajectory(cfg)
