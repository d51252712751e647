"""The Franka Panda arm in the shared SAPIEN scene: loading, drives, inverse kinematics with joint
limits, and the wrist camera's pose.

Frames: ``T_world_base`` is the pose of ``panda_link0`` (the origin by default); ``T_world_hand``
the pose of ``panda_hand`` (+z approach, +y the left finger's opening direction);
``T_hand_cam`` the wrist camera (OpenCV axes) rigidly mounted on the hand. Joint vectors ``q`` are
the 7 arm joints (radians); finger opening is the gripper width in metres (0..0.08).

Pinocchio's CLIK ignores joint limits, so every IK answer is wrapped by 2 pi where that helps and
then checked against the URDF limits; an answer must also keep all link origins beyond the
shoulder ``min_link_height`` above the table.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.sim.assets import PANDA_URDF, robot_urdf
from acevis.sim.poses import from_sapien, pose_error, rot_z, to_sapien

PREGRASP_CHECK_LINKS: tuple[str, ...] = ("panda_link5", "panda_link6", "panda_link7", "panda_hand",
                                         "panda_leftfinger", "panda_rightfinger")
"""The links the arm's execution checks for contacts at the pre-grasp (:mod:`acevis.sim.execute`)."""

HOME_QPOS = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
"""Franka's "ready" pose: hand ~0.59 m above the table at x ~0.31, pointing down."""

ARM_STIFFNESS = 1e4
ARM_DAMPING = 2e2
FINGER_STIFFNESS = 1e3
FINGER_DAMPING = 1e2
FINGER_FORCE = 40.0
"""Finger drive force limit (N) per finger."""

IK_POS_TOL = 1e-3
"""An IK answer counts only if the link lands within 1 mm ..."""
IK_ROT_TOL = np.deg2rad(0.5)
"""... and 0.5 degrees of the target."""

ROBOT_COLLISION_GROUP = 1 << 30
"""Bit set in collision group 2 of every robot shape (robot links never collide with each other)."""


def roll_sequence(n: int) -> NDArray[np.float64]:
    """``n`` roll angles about the optical axis, nearest to 0 first: 0, +d, -d, +2d, ... (d = 2 pi / n)."""
    d = 2 * np.pi / n
    out = [0.0]
    k = 1
    while len(out) < n:
        out.append(k * d)
        if len(out) < n:
            out.append(-k * d)
        k += 1
    return np.array(out)


def disable_self_collisions(articulation: Any, group_id: int) -> None:
    """Robot links never collide with each other (the convex hulls of neighbouring links overlap)."""
    for link in articulation.links:
        for shape in link.collision_shapes:
            g = list(shape.collision_groups)
            g[2] |= ROBOT_COLLISION_GROUP
            g[3] = group_id
            shape.set_collision_groups(g)


@dataclass
class CameraSolution:
    """Result of :meth:`PandaArm.solve_camera` for K requested poses: ``q`` (K, 7) (NaN where
    unreachable), ``ok`` (K,) bool, ``T_world_cam`` (K, 4, 4) the reachable pose (the request
    turned about its optical axis by ``roll`` (K,) radians), the request itself where unreachable."""

    q: NDArray[np.float64]
    ok: NDArray[np.bool_]
    T_world_cam: NDArray[np.float64]
    roll: NDArray[np.float64]


class PandaArm:
    """The Panda (7 arm joints + 2 finger joints) with a wrist camera at ``T_hand_cam``, in a
    physics-only ``scene`` (no render bodies: cameras never see the robot)."""

    def __init__(self, scene: Any, T_hand_cam: NDArray[np.float64], *, friction: float = 0.8,
                 min_link_height: float = 0.03, group_id: int = 1) -> None:
        loader = scene.create_urdf_loader()
        loader.fix_root_link = True
        loader.set_material(friction, friction, 0.0)
        self.articulation = loader.load(str(robot_urdf(PANDA_URDF, visuals=False)))
        self.articulation.set_name("panda")
        self.links = {link.name: link for link in self.articulation.links}
        names = [link.name for link in self.articulation.links]
        self.hand_index = names.index("panda_hand")
        self._link_index = {n: i for i, n in enumerate(names)}
        self._hull_cache: dict[tuple[str, float], NDArray[np.float64]] = {}
        self.hand = self.links["panda_hand"]
        self.fingers = [self.links["panda_leftfinger"], self.links["panda_rightfinger"]]
        self.joints = self.articulation.active_joints
        self._check_links = [names.index(f"panda_link{i}") for i in range(3, 8)] + [self.hand_index]
        disable_self_collisions(self.articulation, group_id)
        for j in self.joints[:7]:
            j.set_drive_properties(ARM_STIFFNESS, ARM_DAMPING, force_limit=500.0)
            j.set_friction(0.0)
        for j in self.joints[7:]:
            j.set_drive_properties(FINGER_STIFFNESS, FINGER_DAMPING, force_limit=FINGER_FORCE)
            j.set_friction(0.0)
        for link in self.articulation.links:
            link.set_disable_gravity(False)
        self.qlimits = np.asarray(self.articulation.get_qlimits(), dtype=np.float64)[:9]
        self.pin = self.articulation.create_pinocchio_model()
        self.T_hand_cam = np.asarray(T_hand_cam, dtype=np.float64)
        self.T_cam_hand = np.linalg.inv(self.T_hand_cam)
        self.min_link_height = float(min_link_height)
        self.set_qpos(HOME_QPOS, 0.08)

    # ------------------------------------------------------------------ state
    @property
    def T_world_base(self) -> NDArray[np.float64]:
        return from_sapien(self.articulation.get_root_pose())

    def set_base_pose(self, T_world_base: NDArray[np.float64]) -> None:
        """Move the fixed base (e.g. far away while a floating hand works in the workspace)."""
        self.articulation.set_root_pose(to_sapien(T_world_base))

    def qpos(self) -> NDArray[np.float64]:
        """Arm joints (7,)."""
        return np.asarray(self.articulation.get_qpos(), dtype=np.float64)[:7]

    def finger_width(self) -> float:
        """Current opening between the finger pads (m)."""
        return float(np.sum(np.asarray(self.articulation.get_qpos(), dtype=np.float64)[7:9]))

    def set_qpos(self, q: NDArray[np.floating], width: float | None = None) -> None:
        """Teleport the arm to ``q`` (7,) (and the fingers to ``width`` m), zero velocity, drive
        targets set to hold it there."""
        full = np.asarray(self.articulation.get_qpos(), dtype=np.float64).copy()
        full[:7] = q
        if width is not None:
            full[7:9] = np.clip(width / 2, 0.0, 0.04)
        self.articulation.set_qpos(full.astype(np.float32))
        self.articulation.set_qvel(np.zeros(len(full), dtype=np.float32))
        self.set_targets(full[:7], float(full[7] + full[8]))

    def set_targets(self, q: NDArray[np.floating], width: float | None = None) -> None:
        """Drive targets: arm joints ``q`` (7,), fingers to opening ``width`` (m)."""
        for j, v in zip(self.joints[:7], q, strict=True):
            j.set_drive_target(float(v))
        if width is not None:
            for j in self.joints[7:]:
                j.set_drive_target(float(np.clip(width / 2, 0.0, 0.04)))

    def compensate_gravity(self) -> None:
        """Feed-forward gravity and Coriolis torques (call before every physics step)."""
        self.articulation.set_qf(self.articulation.compute_passive_force(True, True))

    # ------------------------------------------------------------------ kinematics
    def _full(self, q: NDArray[np.floating]) -> NDArray[np.float64]:
        return np.concatenate([np.asarray(q, dtype=np.float64), [0.04, 0.04]])

    def fk_hand(self, q: NDArray[np.floating]) -> NDArray[np.float64]:
        """``T_world_hand`` (4, 4) at arm joints ``q`` (7,)."""
        self.pin.compute_forward_kinematics(self._full(q))
        return self.T_world_base @ from_sapien(self.pin.get_link_pose(self.hand_index))

    def fk_camera(self, q: NDArray[np.floating]) -> NDArray[np.float64]:
        """``T_world_cam`` (4, 4) of the wrist camera at ``q`` (7,)."""
        return self.fk_hand(q) @ self.T_hand_cam

    def _wrap_into_limits(self, q: NDArray[np.float64]) -> NDArray[np.float64] | None:
        lo, hi = self.qlimits[:7, 0], self.qlimits[:7, 1]
        q = q.copy()
        for shift in (2 * np.pi, -2 * np.pi):
            fix = (q < lo) if shift > 0 else (q > hi)
            cand = q + shift
            q = np.where(fix & (cand >= lo) & (cand <= hi), cand, q)
        if np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9):
            return q
        return None

    def clearance_ok(self, q: NDArray[np.floating], include_hand: bool = True) -> bool:
        """All link origins beyond the shoulder (and the hand's, if ``include_hand``) above
        ``min_link_height``."""
        self.pin.compute_forward_kinematics(self._full(q))
        T_wb = self.T_world_base
        idx = self._check_links if include_hand else self._check_links[:-1]
        for i in idx:
            p = T_wb @ from_sapien(self.pin.get_link_pose(i))
            if p[2, 3] < self.min_link_height:
                return False
        return True

    def link_surface_points(self, q: NDArray[np.floating], links: tuple[str, ...] = PREGRASP_CHECK_LINKS,
                            spacing: float = 0.008) -> NDArray[np.float64]:
        """Points on the collision hulls of ``links`` with the arm at ``q`` (7,) and the fingers open,
        ``(N, 3)`` world frame, about ``spacing`` m apart (sampled once per link, deterministic)."""
        self.pin.compute_forward_kinematics(self._full(q))
        T_wb = self.T_world_base
        out = []
        for name in links:
            local = self._hull_points(name, spacing)
            T = T_wb @ from_sapien(self.pin.get_link_pose(self._link_index[name]))
            out.append(local @ T[:3, :3].T + T[:3, 3])
        return np.concatenate(out) if out else np.zeros((0, 3))

    def _hull_points(self, name: str, spacing: float) -> NDArray[np.float64]:
        cache = self._hull_cache
        key = (name, float(spacing))
        if key not in cache:
            rng = np.random.default_rng(0)
            pts = []
            for shape in self.links[name].collision_shapes:
                V = np.asarray(shape.get_vertices(), dtype=np.float64) * np.asarray(shape.get_scale(), dtype=np.float64)
                F = np.asarray(shape.get_triangles(), dtype=np.int64)
                T = from_sapien(shape.get_local_pose())
                a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
                area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
                n = np.maximum(1, np.ceil(area / spacing**2)).astype(np.int64)
                tri = np.repeat(np.arange(len(F)), n)
                u, v = rng.random(len(tri)), rng.random(len(tri))
                flip = u + v > 1
                u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
                p = a[tri] + u[:, None] * (b - a)[tri] + v[:, None] * (c - a)[tri]
                pts.append(np.concatenate([V, p]) @ T[:3, :3].T + T[:3, 3])
            cache[key] = np.concatenate(pts) if pts else np.zeros((0, 3))
        return cache[key]

    def ik_hand(self, T_world_hand: NDArray[np.floating], inits: list[NDArray[np.floating]] | None = None,
                include_hand_clearance: bool = True, max_iterations: int = 300) -> NDArray[np.float64] | None:
        """Arm joints (7,) that put ``panda_hand`` at ``T_world_hand`` (4, 4) within 1 mm / 0.5 deg,
        inside the joint limits and clear of the table, or None. Starts CLIK from each of ``inits``
        (default: the current joints, then :data:`HOME_QPOS`)."""
        T_base_hand = np.linalg.inv(self.T_world_base) @ np.asarray(T_world_hand, dtype=np.float64)
        target = to_sapien(T_base_hand)
        mask = np.array([1] * 7 + [0, 0], dtype=np.int32)
        for q0 in inits if inits is not None else [self.qpos(), HOME_QPOS]:
            q, _, _ = self.pin.compute_inverse_kinematics(
                self.hand_index, target, initial_qpos=self._full(q0), active_qmask=mask,
                eps=1e-5, max_iterations=max_iterations,
            )
            qa = self._wrap_into_limits(np.asarray(q, dtype=np.float64)[:7])
            if qa is None:
                continue
            dp, da = pose_error(self.fk_hand(qa), T_world_hand)
            if dp > IK_POS_TOL or da > IK_ROT_TOL:
                continue
            if not self.clearance_ok(qa, include_hand_clearance):
                continue
            return qa
        return None

    def solve_camera(self, T_world_cam: NDArray[np.floating], n_rolls: int = 8) -> CameraSolution:
        """Arm joints that put the wrist camera at each of ``T_world_cam`` (K, 4, 4) (a single
        (4, 4) counts as K = 1), trying ``n_rolls`` rolls about the optical axis (nearest to the request first). Nothing moves."""
        T = np.asarray(T_world_cam, dtype=np.float64).reshape(-1, 4, 4)
        K = len(T)
        q_out = np.full((K, 7), np.nan)
        ok = np.zeros(K, dtype=bool)
        T_out = T.copy()
        roll_out = np.zeros(K)
        current = self.qpos()
        rolls = roll_sequence(n_rolls)
        for k in range(K):
            for roll in rolls:
                Tc = T[k] @ rot_z(roll)
                q = self.ik_hand(Tc @ self.T_cam_hand, [current, HOME_QPOS])
                if q is not None:
                    q_out[k], ok[k], T_out[k], roll_out[k] = q, True, self.fk_camera(q), roll
                    break
        return CameraSolution(q_out, ok, T_out, roll_out)
