"""Grasp execution with the Panda arm under physics (the end of an episode).

Given a world-frame grasp (+z approach, +y closing, origin between the finger pads), the hand goes
to ``T_world_grasp @ inv(T_hand_grasp)`` (:data:`acevis.sim.hand.SIM_GRIPPER`). The arm is placed
(kinematically: there is no motion planner) at the pre-grasp pose ``pregrasp_distance`` back along
the approach axis with the gripper open; touching anything there is a failure. It then moves along
the approach axis to the grasp under joint PD control (stiffness 1e4, damping 2e2, gravity
compensated every step), closes the fingers (40 N each), lifts ``lift_height`` along world +z and
holds. Success: the target rose by at least half the lift while touching a finger and the fingers
are not closed on nothing. The half-turn about the approach axis gives the same grasp: whichever of
the two the arm can reach (within joint limits, clear of the table) is used; if neither, the
outcome is ``NOT_EXECUTABLE``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.core.grasp import W_MAX, Grasp, flip_half_turn
from acevis.core.protocols import ExecutionResult
from acevis.core.records import GraspOutcome
from acevis.sim.contacts import touching_pairs
from acevis.sim.floating import CLOSED_EMPTY_WIDTH
from acevis.sim.hand import SIM_GRIPPER
from acevis.sim.poses import trans
from acevis.sim.robot import PREGRASP_CHECK_LINKS

WAYPOINTS = 10
"""IK waypoints along each straight segment (approach, lift)."""
MAX_JOINT_JUMP = 0.35
"""Largest change of any joint between consecutive waypoints (rad) before a plan is rejected."""
APPROACH_SPEED = 0.1
LIFT_SPEED = 0.15
CLOSE_TIME = 0.3
HOLD_TIME = 0.2


class ArmGraspExecutor:
    """Executes grasps with ``world.robot`` on ``world``'s scene."""

    def __init__(self, world: Any) -> None:
        self.world = world
        self.T_grasp_hand = np.linalg.inv(SIM_GRIPPER.T_hand_grasp())

    def _ids(self) -> tuple[set[int], set[int]]:
        """Entity ids of the links checked for collisions at the pre-grasp, and of the fingers
        (the robot is rebuilt at every reset)."""
        robot = self.world.robot
        return ({robot.links[n].entity.per_scene_id for n in PREGRASP_CHECK_LINKS},
                {f.entity.per_scene_id for f in robot.fingers})

    def _segment(self, T_from: NDArray[np.float64], T_to: NDArray[np.float64],
                 q_start: NDArray[np.float64]) -> list[NDArray[np.float64]] | None:
        """Joint waypoints (WAYPOINTS,) moving the hand on a straight line between two poses with
        the same orientation, starting from ``q_start`` (already at ``T_from``)."""
        robot = self.world.robot
        out = []
        q = q_start
        for k in range(1, WAYPOINTS + 1):
            T = T_to.copy()
            T[:3, 3] = T_from[:3, 3] + (T_to[:3, 3] - T_from[:3, 3]) * k / WAYPOINTS
            q_next = robot.ik_hand(T, [q], include_hand_clearance=False)
            if q_next is None or np.max(np.abs(q_next - q)) > MAX_JOINT_JUMP:
                return None
            out.append(q_next)
            q = q_next
        return out

    def plan(self, T_world_grasp: NDArray[np.float64]) -> tuple[NDArray[np.float64], list, list, bool] | None:
        """(q_pregrasp (7,), approach waypoints, lift waypoints, flipped) or None if unreachable."""
        cfg = self.world.config
        robot = self.world.robot
        for flipped in (False, True):
            T_g = T_world_grasp.copy()
            if flipped:
                T_g[:3, :3] = flip_half_turn(T_g[:3, :3])
            T_pre = T_g @ trans(z=-cfg.pregrasp_distance) @ self.T_grasp_hand
            T_at = T_g @ self.T_grasp_hand
            T_up = trans(z=cfg.lift_height) @ T_at
            q_pre = robot.ik_hand(T_pre, include_hand_clearance=False)
            if q_pre is None:
                continue
            approach = self._segment(T_pre, T_at, q_pre)
            if approach is None:
                continue
            lift = self._segment(T_at, T_up, approach[-1])
            if lift is None:
                continue
            return q_pre, approach, lift, flipped
        return None

    def _follow(self, waypoints: list[NDArray[np.float64]], q_start: NDArray[np.float64], seconds: float) -> None:
        w = self.world
        n = max(1, int(np.ceil(seconds / w.config.timestep)))
        path = np.vstack([q_start, *waypoints])
        s = np.linspace(0, len(waypoints), n + 1)[1:]
        for si in s:
            i = min(int(np.floor(si)), len(waypoints) - 1)
            frac = si - i
            w.robot.set_targets(path[i] + (path[i + 1] - path[i]) * frac)
            w.step(1)

    def execute(self, grasp: Grasp, target_name: str | None = None) -> ExecutionResult:
        """Execute ``grasp`` (world frame); success needs ``target_name`` lifted (any object if None)."""
        w, cfg = self.world, self.world.config
        t0 = time.perf_counter()
        T_world_grasp = np.asarray(grasp.pose, dtype=np.float64)
        info: dict[str, Any] = {"target": target_name, "grasp_width": float(grasp.width)}
        plan = self.plan(T_world_grasp)
        if plan is None:
            info.update(reason="ik_unreachable", seconds=time.perf_counter() - t0)
            return ExecutionResult(GraspOutcome.NOT_EXECUTABLE, info)
        q_pre, approach, lift, flipped = plan
        info["flipped"] = flipped
        check_ids, finger_ids = self._ids()
        w.robot.set_qpos(q_pre, W_MAX)
        w.step(1)
        if touching_pairs(w.scene, check_ids):
            info.update(reason="collision_pregrasp", seconds=time.perf_counter() - t0)
            return ExecutionResult(GraspOutcome.FAILURE, info)
        z0 = {o.name: o.T_world_obj[2, 3] for o in w.objects}
        self._follow(approach, q_pre, cfg.pregrasp_distance / APPROACH_SPEED)
        w.robot.set_targets(approach[-1], 0.0)
        w.step(int(round(CLOSE_TIME / cfg.timestep)))
        self._follow(lift, approach[-1], cfg.lift_height / LIFT_SPEED)
        w.step(int(round(HOLD_TIME / cfg.timestep)))
        width = w.robot.finger_width()
        touching = {b for _, b in touching_pairs(w.scene, finger_ids)}
        rises = {o.name: o.T_world_obj[2, 3] - z0[o.name] for o in w.objects}
        up = [o.name for o in w.objects if rises[o.name] > 0.5 * cfg.lift_height and o.entity.per_scene_id in touching]
        hand_err = float(np.linalg.norm(w.robot.fk_hand(w.robot.qpos())[:3, 3]
                                        - (w.robot.fk_hand(lift[-1])[:3, 3])))
        info.update(finger_width=width, lifted=up, target_rise=rises.get(target_name) if target_name else None,
                    hand_tracking_error=hand_err, seconds=time.perf_counter() - t0)
        if width < CLOSED_EMPTY_WIDTH:
            info["reason"] = "closed_empty"
        elif not up:
            info["reason"] = "slipped"
        elif target_name is not None and target_name not in up:
            info["reason"] = "lifted_other"
        else:
            info["reason"] = "success"
            return ExecutionResult(GraspOutcome.SUCCESS, info)
        return ExecutionResult(GraspOutcome.FAILURE, info)
