"""SimSource: the SAPIEN scene as an acevis :class:`~acevis.core.protocols.Source`.

Usage::

    from acevis.sim import SimConfig, SimSource

    src = SimSource(SimConfig(noise=True))
    setup = src.reset(seed=0)            # EpisodeSetup: target_bbox, T_world_cam0, intrinsics, scene
    obs = src.observe(setup.T_world_cam0)  # arm moves (IK), wrist camera renders noisy depth
    views = src.resolve_views(candidates)  # (K, 4, 4) -> reachable poses (roll may change) + mask
    result = src.execute(grasp)            # ExecutionResult(SUCCESS | FAILURE | NOT_EXECUTABLE, info)
    src.close()

``Observation.stamp`` is the episode clock (:attr:`SimSource.clock`): the settle time, plus for
each view a nominal arm motion (travel / 0.25 m/s + 0.1 s), plus the grasp's simulated time.

``observe`` accepts any look-at pose: when the pose is not reachable with its own roll about the
optical axis it tries others (like ``resolve_views``); the observation carries the pose the camera
actually took (within 1 mm of the request). An unreachable pose raises
:class:`~acevis.core.protocols.UnreachableViewError`.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.core.grasp import Grasp
from acevis.core.protocols import ExecutionResult, ResolvedViews, UnreachableViewError
from acevis.core.records import EpisodeSetup, GraspOutcome, Observation
from acevis.sim.clutter import PlacedObject
from acevis.sim.config import SimConfig
from acevis.sim.hard_scenes import family_of, make_instance
from acevis.sim.targets import TargetChoice, initial_camera_pose, select_target

CAMERA_SPEED = 0.25
"""Nominal camera speed (m/s) between views: the arm is teleported, the clock advances as if it moved."""
CAMERA_SETTLE_TIME = 0.1
"""Nominal time (s) per view to stop and take the picture."""


def describe_pose(T: NDArray[np.floating]) -> str:
    """Position and optical axis of a camera pose, for error messages."""
    T = np.asarray(T, dtype=np.float64)
    p, z = T[:3, 3], T[:3, 2]
    return f"camera at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m looking along ({z[0]:.2f}, {z[1]:.2f}, {z[2]:.2f})"


class SimSource:
    """Episodes on the SAPIEN tabletop with the Panda's wrist camera (see the module docstring)."""

    name = "sim"

    def __init__(self, config: SimConfig | None = None) -> None:
        from acevis.sim.execute import ArmGraspExecutor
        from acevis.sim.world import SimWorld

        self.config = config or SimConfig()
        self.world = SimWorld(self.config)
        self.executor = ArmGraspExecutor(self.world)
        requested = initial_camera_pose(self.config)
        sol = self.world.robot.solve_camera(requested, self.config.ik_rolls)
        if not sol.ok[0]:
            raise ValueError(f"SimConfig initial view unreachable: {describe_pose(requested)}; change "
                             f"initial_view_distance/initial_view_polar_deg")
        self.T_world_cam0 = sol.T_world_cam[0]
        self.q_cam0 = sol.q[0]
        self._default_cam0 = (self.T_world_cam0, self.q_cam0)
        self.family: str | None = None
        """The hard scene family of the current episode (None: packed clutter)."""
        self.target: TargetChoice | None = None
        self.setup: EpisodeSetup | None = None
        self._executed = False
        self.clock = 0.0
        """Episode time (s): settling, then a nominal arm motion per view, then the grasp's physics."""
        self._last_cam = self.T_world_cam0
        self._resolved: list[tuple[NDArray[np.float64], NDArray[np.float64]]] = []
        """(T_world_cam (4, 4), joints (7,)) of each reachable pose of the last :meth:`resolve_views`."""
        self._last_reset: tuple[int, int, TargetChoice] | None = None
        """(seed, attempt, target) of the last packed :meth:`reset`: a reset of the same seed reuses them."""

    # ------------------------------------------------------------------ episodes
    def _choose_target(self) -> TargetChoice | None:
        cfg = self.config
        return select_target(self.world, self.T_world_cam0, cfg.min_target_pixels_scaled,
                             cfg.max_target_visible_fraction)

    def reset(self, seed: int) -> EpisodeSetup:
        """A packed scene for ``seed`` with a partly occluded target (scenes are redrawn, up to
        ``max_reset_tries``, until one has a target), or with ``SimConfig.scenes`` hard, the hard
        family's instance (:mod:`acevis.sim.hard_scenes`); the arm waits at home."""
        t0 = time.perf_counter()
        w, cfg = self.world, self.config
        family = family_of(cfg.scenes, seed)
        if family is not None:
            return self._reset_hard(family, int(seed), t0)
        self.T_world_cam0, self.q_cam0 = self._default_cam0
        self.family = None
        if self._last_reset is not None and self._last_reset[0] == int(seed):
            # the same seed again (an evaluation's view-budget replays): the scene of (seed, attempt)
            # is the same bit for bit, so its target and the redrawn attempts before it are known
            _, known_attempt, known = self._last_reset
            w.reset(seed, known_attempt)
            return self._start(known, int(seed), known_attempt, t0)
        choice = None
        attempt = 0
        for attempt in range(cfg.max_reset_tries):
            w.reset(seed, attempt)
            if w.objects:
                choice = self._choose_target()
            if choice is not None:
                break
        if choice is None:
            raise RuntimeError(f"SimSource.reset(seed={seed}): no scene with a partly visible, partly "
                               f"occluded target in {cfg.max_reset_tries} tries (min_target_pixels="
                               f"{cfg.min_target_pixels}, max_target_visible_fraction={cfg.max_target_visible_fraction})")
        self._last_reset = (int(seed), attempt, choice)
        return self._start(choice, int(seed), attempt, t0)

    def _reset_hard(self, family: str, seed: int, t0: float) -> EpisodeSetup:
        """The hard instance of ``family`` for ``seed``: redrawn (up to ``max_reset_tries``) while
        physics lost its target, the perturbed initial view is unreachable, or the target shows
        fewer than ``min_target_pixels`` from it."""
        w, cfg = self.world, self.config
        why = ""
        for attempt in range(cfg.max_reset_tries):
            inst = make_instance(family, seed, attempt, cfg.workspace_center)
            w.load_layout(inst.layout)
            w.seed = seed
            if inst.target not in w.object_names:
                why = "the target left the workspace while settling"
                continue
            requested = initial_camera_pose(cfg, inst.d_polar_deg, inst.d_azimuth_deg, inst.d_distance)
            sol = w.robot.solve_camera(requested, cfg.ik_rolls)
            if not sol.ok[0]:
                why = f"the perturbed initial view is unreachable ({describe_pose(requested)})"
                continue
            choice = self._given_target(inst.target, sol.T_world_cam[0])
            if choice.visible < cfg.min_target_pixels_scaled:
                why = f"the target shows {choice.visible} pixels from the initial view"
                continue
            self.T_world_cam0, self.q_cam0 = sol.T_world_cam[0], sol.q[0]
            self.family = family
            w.noise_rng = np.random.default_rng(np.random.SeedSequence([seed, attempt, 0xD0D0]))
            return self._start(choice, seed, attempt, t0)
        raise RuntimeError(f"SimSource.reset(seed={seed}): no usable {family} instance in {cfg.max_reset_tries} "
                           f"tries (last: {why})")

    def reset_layout(self, layout: list[PlacedObject], target: str, seed: int = 0) -> EpisodeSetup:
        """An episode on a given layout (tests, demos): ``layout`` is placed, settled (nothing is
        dropped) and ``target`` (one of its names) is the target, occluded or not."""
        t0 = time.perf_counter()
        w = self.world
        self.T_world_cam0, self.q_cam0 = self._default_cam0
        self.family = None
        w.load_layout(layout, drop_outside=False)
        w.object(target)  # KeyError naming the objects if absent
        choice = self._given_target(target, self.T_world_cam0)
        w.noise_rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0, 0xD0D0]))
        return self._start(choice, int(seed), 0, t0)

    def _given_target(self, target: str, T_world_cam: NDArray[np.float64]) -> TargetChoice:
        """``target`` as seen from ``T_world_cam`` (4, 4): its visible pixels, the fraction of its
        silhouette they are (rendered alone), and every object's visible pixels."""
        w = self.world
        counts = w.render(T_world_cam, noise=False).visible_pixels()
        alone = w.render(T_world_cam, noise=False, only=[target]).visible_pixels()[target]
        return TargetChoice(target, counts[target], counts[target] / max(alone, 1), counts)

    def _start(self, choice: TargetChoice, seed: int, attempt: int, t0: float) -> EpisodeSetup:
        w = self.world
        self.target = choice
        self._executed = False
        self.clock = w.sim_time
        self._last_cam = w.robot.fk_camera(w.robot.qpos())
        self._resolved = []
        target = w.object(choice.name)
        self.setup = EpisodeSetup(
            target_bbox=target.bbox(),
            T_world_cam0=self.T_world_cam0.copy(),
            intrinsics=w.intrinsics,
            seed=seed,
            scene=w.scene_objects(target=choice.name),
            T_world_base=w.robot.T_world_base,
            info={
                "source": "sim",
                # the table top (z = 0) at the centre of the area objects are placed in
                "workspace_center": [float(w.config.workspace_center[0]), float(w.config.workspace_center[1]), 0.0],
                "workspace_size": float(w.config.workspace_size),
                "n_objects": len(w.objects),
                "objects": [o.name for o in w.objects],
                "object_kinds": [o.shape.kind for o in w.objects],
                "fixtures": [o.name for o in w.objects if o.static],
                "scene_family": self.family or "packed",
                "target": choice.name,
                "target_visible_pixels": choice.visible,
                "target_visible_fraction": choice.visible_fraction,
                "visible_pixels": choice.counts,
                "scene_attempt": attempt,
                "clock_start": self.clock,
                "renderer": w.renderer_name,
                "reset_seconds": time.perf_counter() - t0,
            },
        )
        return self.setup

    # ------------------------------------------------------------------ views
    def resolve_views(self, T_world_cam: NDArray[np.float64]) -> ResolvedViews:
        """Reachability of camera poses (K, 4, 4): the pose the arm can take (roll about the optical
        axis possibly changed) and whether it can at all. Nothing moves."""
        T = np.asarray(T_world_cam, dtype=np.float64).reshape(-1, 4, 4)
        sol = self.world.robot.solve_camera(T, self.config.ik_rolls)
        # a pose reported reachable is reached with these joints: solving its (1 mm / 0.5 deg off)
        # forward kinematics again can fall just outside the IK tolerance or the table clearance.
        # Kept for every resolve_views call until the arm moves (a policy may resolve twice per step)
        self._resolved += [(sol.T_world_cam[k].copy(), sol.q[k].copy()) for k in np.flatnonzero(sol.ok)]
        return ResolvedViews(sol.T_world_cam, sol.ok)

    def move_camera(self, T_world_cam: NDArray[np.float64]) -> NDArray[np.float64]:
        """Put the arm where the wrist camera is at ``T_world_cam`` (4, 4) (any roll); returns the
        pose reached. A pose a :meth:`resolve_views` since the last move returned as reachable is
        reached with the joints it found. Raises :class:`UnreachableViewError`."""
        T = np.asarray(T_world_cam, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"observe: T_world_cam must be a finite (4, 4) pose, got shape {T.shape}")
        q = next((q for T_res, q in self._resolved if np.allclose(T_res, T, rtol=0.0, atol=1e-9)), None)
        if q is None:
            sol = self.world.robot.solve_camera(T, self.config.ik_rolls)
            if not sol.ok[0]:
                raise UnreachableViewError(f"the Panda cannot reach this view ({describe_pose(T)}) with any of "
                                           f"{self.config.ik_rolls} rolls about the optical axis")
            q = sol.q[0]
        self.world.robot.set_qpos(q)
        self._resolved = []
        return self.world.robot.fk_camera(q)

    def observe(self, T_world_cam: NDArray[np.float64]) -> Observation:
        """Move the arm so the wrist camera is at ``T_world_cam`` and take a depth image (noisy
        unless ``SimConfig.noise`` is off). ``Observation.T_world_cam`` is the pose reached."""
        T_reached = self.move_camera(T_world_cam)
        depth = self.world.render_depth(T_reached)
        travel = float(np.linalg.norm(T_reached[:3, 3] - self._last_cam[:3, 3]))
        self.clock += CAMERA_SETTLE_TIME + travel / CAMERA_SPEED
        self._last_cam = T_reached
        return Observation(depth, self.world.intrinsics, T_reached, stamp=self.clock)

    def ground_truth_depth(self, T_world_cam: NDArray[np.float64]) -> NDArray[np.float32]:
        """Noise-free depth (H, W) float32 metres from a free camera at ``T_world_cam`` (no IK)."""
        return self.world.render_depth(T_world_cam, noise=False)

    def recorded_views(self) -> NDArray[np.float64] | None:
        return None

    @property
    def T_hand_cam(self) -> NDArray[np.float64]:
        """The wrist camera's mount on the Panda hand (4, 4): ``T_world_cam = T_world_hand @ T_hand_cam``."""
        return np.array(self.world.T_hand_cam, dtype=np.float64)

    # ------------------------------------------------------------------ grasping
    def grasp_reachable(self, grasp: Grasp) -> bool:
        """Whether the arm can execute ``grasp`` (world frame): inverse kinematics of its pre-grasp,
        approach and lift (:meth:`acevis.sim.execute.ArmGraspExecutor.plan`; no collision check,
        nothing moves). For ``LoopConfig.reachable_only``."""
        return self.executor.plan(np.asarray(grasp.pose, dtype=np.float64)) is not None

    def pregrasp_points(self, grasp: Grasp) -> NDArray[np.float64] | None:
        """Points on the links the execution checks at the pre-grasp, with the arm at the pre-grasp
        joints the execution would use, ``(N, 3)`` world frame; None if ``grasp`` is unreachable.
        For ``LoopConfig.clear_pregrasp`` (tested against the fused map, :mod:`acevis.core.clearance`)."""
        plan = self.executor.plan(np.asarray(grasp.pose, dtype=np.float64))
        return None if plan is None else self.world.robot.link_surface_points(plan[0])

    def execute(self, grasp: Grasp) -> ExecutionResult:
        """Execute a world-frame grasp on the target with the arm (physics); once per episode."""
        if self.target is None:
            raise RuntimeError("SimSource.execute: call reset(seed) first")
        if self._executed:
            raise RuntimeError("SimSource.execute: a grasp was already executed this episode; reset first")
        self._executed = True
        steps0 = self.world.sim_steps
        result = self.executor.execute(grasp, self.target.name)
        self.clock += (self.world.sim_steps - steps0) * self.config.timestep
        result.info["stamp"] = self.clock
        result.info.setdefault("outcome", result.outcome.value)
        return result

    def close(self) -> None:
        self.world.close()

    def __enter__(self) -> SimSource:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


__all__ = ["GraspOutcome", "SimSource", "describe_pose"]
