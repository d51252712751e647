"""Floating-hand grasp trials on a settled scene: the ground-truth labeller (as VGN).

API (for data generation)::

    from acevis.sim import SimConfig, SimWorld, FloatingHandTrials

    world = SimWorld(SimConfig(width=160, height=120))
    world.reset(seed)                               # settled packed scene, objects obj_0..obj_k
    trials = FloatingHandTrials(world)              # make once, reuse across resets
    res = trials.run(grasps, target_name="obj_2")   # grasps: GraspSet in the WORLD frame
    res.success        # (N,) bool    the grasp lifted the target (any object if target_name=None)
    res.outcomes       # (N,) list of GraspOutcome.SUCCESS / FAILURE
    res.reasons        # (N,) list of str: "success", "collision_pregrasp", "collision_approach",
                       #   "closed_empty", "slipped", "lifted_other"
    res.widths         # (N,) float  finger opening after the lift (m)
    res.lifted         # (N,) list of str | None: the object that came up with the hand
    res.seconds        # wall time of the whole batch

Every trial starts from the same physics state (``physx_system.pack``/``unpack``), so trials are
independent (outcomes do not depend on the order; final widths may differ by ~1 mm) and the
scene is left exactly as it was, also if a trial raises. While trials run the arm is moved far
away; afterwards it is back where it was. The hand joins each new physics scene (every reset
builds one) on the first ``run`` after the reset (~5 ms) and waits 10 m above the table.
Typical cost: 20-40 ms per trial on this 2-core CPU; ``progress=True`` shows a tqdm bar.
Grasps can come from anywhere (e.g. sampled around the target, in the world frame); the grasp
``widths`` are not used (the hand always opens fully, as VGN).

One trial (grasp frame: +z approach, +y closing axis, origin between the finger pads; the hand
is placed with :data:`acevis.sim.hand.SIM_GRIPPER`): the hand appears at the pre-grasp pose
``pregrasp_distance`` (5 cm) back along -z, fully open (8 cm); any contact there -> failure
("collision_pregrasp"). It approaches the grasp pose at 0.2 m/s; any contact on the way ->
failure ("collision_approach", as VGN; ``TrialTiming.approach_contact="push"`` goes on as the arm
does). The fingers close (40 N each), the hand lifts
``lift_height`` (10 cm) along world +z, holds 0.1 s. Success: the target rose by at least half
the lift while touching a finger, and the fingers are not closed on nothing (opening > 2 mm).
Physics at ``SimConfig.timestep`` (1/240 s); ~330 steps per trial.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from acevis.core.grasp import W_MAX, GraspSet
from acevis.core.records import GraspOutcome
from acevis.sim.assets import PANDA_HAND_URDF, robot_urdf
from acevis.sim.contacts import touching_pairs
from acevis.sim.hand import SIM_GRIPPER
from acevis.sim.poses import trans
from acevis.sim.robot import disable_self_collisions

PARK_Z = 10.0
"""The idle floating hand waits this high above the table (m)."""
ARM_PARK = trans(0.0, 0.0, -20.0)
"""Where the arm's base goes while floating-hand trials run."""
CLOSED_EMPTY_WIDTH = 0.002
ApproachContact = Literal["fail", "push"]
"""What a trial does on a contact on the way in (:attr:`TrialTiming.approach_contact`)."""


@dataclass
class TrialTiming:
    """Durations (s of simulated time) and speeds of one trial's phases."""

    approach_speed: float = 0.2
    close_time: float = 0.25
    lift_speed: float = 0.2
    hold_time: float = 0.1
    contact_check_every: int = 3
    """Steps between contact checks during the approach."""
    early_exit: bool = True
    """End a trial as soon as its outcome is certain: the fingers closed on nothing (no lift can
    change that), and the closing phase ends once the fingers have stopped moving."""
    settled_finger_speed: float = 0.002
    """Closing: the fingers count as stopped below this opening speed (m/s) ..."""
    settled_finger_steps: int = 6
    """... for this many steps in a row (after at least a quarter of close_time)."""
    approach_contact: ApproachContact = "fail"
    """A contact on the way in: 'fail' ends the trial ("collision_approach", as VGN labels), 'push'
    goes on as the arm's execution does (it never stops on contact) and the lift decides. On the
    ACE network's best grasps the arm lifts 9-14 points more than a 'fail' hand at every tilt
    (docs/results/table1.md, the per-tilt section)."""


@dataclass
class TrialResults:
    """Outcome of N grasp trials (see the module docstring)."""

    success: NDArray[np.bool_]
    outcomes: list[GraspOutcome]
    reasons: list[str]
    widths: NDArray[np.float64]
    lifted: list[str | None]
    seconds: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.success)


class FloatingHand:
    """The Panda hand on six virtual joints (x, y, z, then rx, ry, rz moving axes), no gravity."""

    def __init__(self, scene: Any, friction: float = 0.8) -> None:
        loader = scene.create_urdf_loader()
        loader.fix_root_link = True
        loader.set_material(friction, friction, 0.0)
        self.articulation = loader.load(str(robot_urdf(PANDA_HAND_URDF, visuals=False)))
        self.articulation.set_name("floating_hand")
        disable_self_collisions(self.articulation, group_id=2)
        for link in self.articulation.links:
            link.set_disable_gravity(True)
        self.joints = self.articulation.active_joints  # 6 virtual + 2 fingers
        for j in self.joints[:6]:
            j.set_drive_properties(1e4, 2e2, force_limit=1e3)
            j.set_friction(0.0)
        for j in self.joints[6:]:
            j.set_drive_properties(1e3, 1e2, force_limit=40.0)
            j.set_friction(0.0)
        links = {link.name: link for link in self.articulation.links}
        self.hand_links = [links["panda_hand"], links["panda_leftfinger"], links["panda_rightfinger"]]
        self.finger_ids = {links["panda_leftfinger"].entity.per_scene_id, links["panda_rightfinger"].entity.per_scene_id}
        self.ids = {link.entity.per_scene_id for link in self.hand_links}
        self.park()

    @staticmethod
    def joint_values(T_world_hand: NDArray[np.floating]) -> NDArray[np.float64]:
        """Virtual joint values (6,) that put ``panda_hand`` at ``T_world_hand`` (4, 4)."""
        from transforms3d.euler import mat2euler

        T = np.asarray(T_world_hand, dtype=np.float64)
        return np.concatenate([T[:3, 3], mat2euler(T[:3, :3], "rxyz")])

    def teleport(self, q6: NDArray[np.floating], width: float) -> None:
        """Place the hand at virtual joints ``q6`` with the fingers at opening ``width``; hold it."""
        half = float(np.clip(width / 2, 0.0, 0.04))
        q = np.concatenate([q6, [half, half]]).astype(np.float32)
        self.articulation.set_qpos(q)
        self.articulation.set_qvel(np.zeros(8, dtype=np.float32))
        self.set_targets(q6)
        self.set_width_target(width)

    def set_targets(self, q6: NDArray[np.floating]) -> None:
        for j, v in zip(self.joints[:6], q6, strict=True):
            j.set_drive_target(float(v))

    def set_position_targets(self, xyz: NDArray[np.floating]) -> None:
        """Drive targets of the three translation joints only (the rotation targets stay)."""
        for j, v in zip(self.joints[:3], xyz, strict=True):
            j.set_drive_target(float(v))

    def set_width_target(self, width: float) -> None:
        for j in self.joints[6:]:
            j.set_drive_target(float(np.clip(width / 2, 0.0, 0.04)))

    def width(self) -> float:
        q = self.articulation.get_qpos()
        return float(q[6] + q[7])

    def park(self) -> None:
        self.teleport(np.array([0.0, 0.0, PARK_Z, 0.0, 0.0, 0.0]), W_MAX)


class FloatingHandTrials:
    """Runs grasp trials with a floating hand on ``world``'s current settled scene."""

    def __init__(self, world: Any, timing: TrialTiming | None = None, detach_arm: bool = False) -> None:
        self.world = world
        self.timing = timing or TrialTiming()
        self.detach_arm = bool(detach_arm)
        """Remove the arm from the physics scene instead of parking it (data generation: the arm is
        not used again before the next reset; same outcomes, ~15 % faster)."""
        self.T_grasp_hand = np.linalg.inv(SIM_GRIPPER.T_hand_grasp())
        self._hand: FloatingHand | None = None
        self._generation = -1

    @property
    def hand(self) -> FloatingHand:
        """The floating hand in the world's current physics scene (added after each reset, ~5 ms)."""
        if self._hand is None or self._generation != self.world.generation:
            self._hand = FloatingHand(self.world.scene, self.world.config.friction)
            self._generation = self.world.generation
        return self._hand

    def run(self, grasps: GraspSet, target_name: str | None = None, progress: bool = False) -> TrialResults:
        """Trial every grasp of ``grasps`` (world frame) on the current scene; see the module docstring."""
        w = self.world
        if target_name is not None:
            w.object(target_name)  # raises KeyError naming the objects if absent
        t0 = time.perf_counter()
        n = len(grasps)
        hand = self.hand
        state0 = w.save_state()
        try:
            if self.detach_arm:
                w.detach_robot()
                state0 = w.save_state()
            else:
                w.robot.set_base_pose(ARM_PARK)
            state = w.save_state()
            success = np.zeros(n, dtype=bool)
            reasons: list[str] = []
            widths = np.zeros(n)
            lifted: list[str | None] = []
            it = range(n)
            if progress:
                from tqdm import tqdm

                it = tqdm(it, desc="grasp trials", unit="grasp")
            for i in it:
                w.restore_state(state)
                ok, reason, width, up = self._trial(grasps.poses[i], target_name)
                success[i], widths[i] = ok, width
                reasons.append(reason)
                lifted.append(up)
        finally:
            w.restore_state(state0)
            hand.park()
        outcomes = [GraspOutcome.SUCCESS if s else GraspOutcome.FAILURE for s in success]
        return TrialResults(success, outcomes, reasons, widths, lifted, time.perf_counter() - t0)

    def _step(self, n: int = 1) -> None:
        step = self.world.scene.physx_system.step
        for _ in range(n):
            step()

    def _close(self, hand: FloatingHand, dt: float) -> None:
        """Step while the fingers close: ``close_time``, or (early_exit) until they stop moving."""
        tm = self.timing
        n_close = max(1, int(round(tm.close_time / dt)))
        if not tm.early_exit:
            self._step(n_close)
            return
        still, prev = 0, hand.width()
        for k in range(1, n_close + 1):
            self._step(1)
            wd = hand.width()
            still = still + 1 if abs(wd - prev) / dt < tm.settled_finger_speed else 0
            prev = wd
            if still >= tm.settled_finger_steps and k >= n_close // 4:
                return

    def _trial(self, T_world_grasp: NDArray[np.float64], target: str | None) -> tuple[bool, str, float, str | None]:
        w, hand, tm = self.world, self.hand, self.timing
        cfg = w.config
        dt = cfg.timestep
        T_pre = T_world_grasp @ trans(z=-cfg.pregrasp_distance) @ self.T_grasp_hand
        T_grasp_hand = T_world_grasp @ self.T_grasp_hand
        q_pre = hand.joint_values(T_pre)
        q_grasp = hand.joint_values(T_grasp_hand)
        q_grasp[3:] = q_pre[3:]  # same orientation: avoid euler branch jumps
        hand.teleport(q_pre, W_MAX)
        self._step(1)
        if touching_pairs(w.scene, hand.ids):
            return False, "collision_pregrasp", hand.width(), None
        # approach along the grasp's +z
        n_app = max(1, int(np.ceil(cfg.pregrasp_distance / tm.approach_speed / dt)))
        for k in range(1, n_app + 1):  # the rotation targets are q_pre's (set by teleport) throughout
            hand.set_position_targets((q_pre + (q_grasp - q_pre) * (k / n_app))[:3])
            self._step(1)
            if tm.approach_contact == "fail" and (k % tm.contact_check_every == 0 or k == n_app):
                if touching_pairs(w.scene, hand.ids):
                    return False, "collision_approach", hand.width(), None
        z0 = {o.name: o.T_world_obj[2, 3] for o in w.objects}
        hand.set_width_target(0.0)
        self._close(hand, dt)
        if tm.early_exit and hand.width() < CLOSED_EMPTY_WIDTH:
            return False, "closed_empty", hand.width(), None
        n_lift = max(1, int(np.ceil(cfg.lift_height / tm.lift_speed / dt)))
        hand.set_position_targets(q_grasp[:3])  # x, y (and the rotations) stay q_grasp's while z rises
        for k in range(1, n_lift + 1):
            hand.joints[2].set_drive_target(float(q_grasp[2] + cfg.lift_height * k / n_lift))
            self._step(1)
        self._step(max(1, int(round(tm.hold_time / dt))))
        width = hand.width()
        touching = {b for _, b in touching_pairs(w.scene, hand.finger_ids)}
        up = [o for o in w.objects if o.T_world_obj[2, 3] - z0[o.name] > 0.5 * cfg.lift_height
              and o.entity.per_scene_id in touching]
        lifted = up[0].name if up else None
        if width < CLOSED_EMPTY_WIDTH:
            return False, "closed_empty", width, None
        if lifted is None:
            return False, "slipped", width, None
        if target is not None and all(o.name != target for o in up):
            return False, "lifted_other", width, lifted
        return True, "success", width, target if target is not None else lifted
