"""A tiny Source over an analytic scene (spheres on a table), exact depth, no simulator.

Used to test the loop and the policies' logic; the SAPIEN source has its own tests.
"""

from __future__ import annotations

import numpy as np

from acevis.core.analytic import render_spheres
from acevis.core.geometry import Bbox, CameraIntrinsics, look_at
from acevis.core.grasp import Grasp
from acevis.core.protocols import ExecutionResult, ResolvedViews, UnreachableViewError
from acevis.core.records import EpisodeSetup, GraspOutcome, Observation


class AnalyticSource:
    """Target sphere at (0.5, 0, 0.03) r=3 cm, an occluder sphere in front of it (towards -x)."""

    name = "analytic"

    def __init__(self, intr: CameraIntrinsics | None = None, reach_radius: float = 0.9) -> None:
        self.intr = intr or CameraIntrinsics.from_fov(80, 60, 42.5)
        self.centers = np.array([[0.5, 0.0, 0.03], [0.42, 0.0, 0.05]])
        self.radii = np.array([0.03, 0.05])
        self.reach_radius = reach_radius
        self.observed: list[np.ndarray] = []
        self.executed: list[Grasp] = []
        self.t = 0.0

    def reset(self, seed: int) -> EpisodeSetup:
        self.observed.clear()
        self.executed.clear()
        c, r = self.centers[0], self.radii[0]
        return EpisodeSetup(
            target_bbox=Bbox.from_arrays(c - r, c + r),
            T_world_cam0=look_at([0.15, 0.0, 0.25], c),
            intrinsics=self.intr,
            seed=seed,
        )

    def _reachable(self, T: np.ndarray) -> bool:
        return float(np.linalg.norm(T[:3, 3])) <= self.reach_radius

    def resolve_views(self, T_world_cam: np.ndarray) -> ResolvedViews:
        T = np.asarray(T_world_cam).reshape(-1, 4, 4)
        return ResolvedViews(T.copy(), np.array([self._reachable(x) for x in T]))

    def recorded_views(self):
        return None

    def observe(self, T_world_cam: np.ndarray) -> Observation:
        if not self._reachable(T_world_cam):
            raise UnreachableViewError(f"camera at {T_world_cam[:3, 3]} is out of reach")
        self.observed.append(np.asarray(T_world_cam))
        self.t += 1.0
        return Observation(render_spheres(self.intr, T_world_cam, self.centers, self.radii), self.intr,
                           np.asarray(T_world_cam, float), self.t)

    def execute(self, grasp: Grasp) -> ExecutionResult:
        self.executed.append(grasp)
        near = np.linalg.norm(grasp.center - self.centers[0]) < self.radii[0]
        return ExecutionResult(GraspOutcome.SUCCESS if near else GraspOutcome.FAILURE, {"distance": 0.0})

    def close(self) -> None:
        pass
