"""SimWorld: the tabletop scene of one process (table, Panda, packed clutter) and its depth camera.

World frame: table top at z = 0, the Panda's base (``panda_link0``) at the origin facing +x, the
square workspace (``SimConfig.workspace_center``/``workspace_size``) in front of it. Objects are
named ``obj_<i>``; the segmentation labels are 0 = nothing, 1 = table, 2 + i = ``obj_<i>``.

Physics and rendering live in separate SAPIEN scenes (:mod:`acevis.sim.engine`): every
:meth:`SimWorld.reset` builds a fresh physics-only scene (table, robot, objects; ~10 ms, so the
same seed settles bit-identically whatever ran before), while the render bodies sit in the
process's one render scene and get the physics poses before each render. The robot is never
drawn. One SimWorld at a time per process; :meth:`SimWorld.close` removes its render bodies.
:attr:`SimWorld.scene` (the physics scene) and :attr:`SimWorld.robot` are replaced at every reset:
look them up, don't keep them.

Usage::

    world = SimWorld(SimConfig(width=160, height=120))
    world.reset(seed=3)                       # sample, drop, settle; objects that leave go
    frame = world.render(T_world_cam)         # DepthFrame: depth (H, W) float32 m, labels (H, W)
    frame.visible_pixels()                    # {"obj_0": 812, ...}
    depth = world.render_depth(T_world_cam, noise=False)
    state = world.save_state(); ...; world.restore_state(state)
"""

from __future__ import annotations

import logging
import weakref
from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import CameraIntrinsics
from acevis.core.records import SceneObject
from acevis.sim.clutter import PlacedObject, sample_packed_layout
from acevis.sim.config import SimConfig
from acevis.sim.engine import RENDER_FIX_HINT, Engine, get_engine, new_physics_scene
from acevis.sim.noise import DepthNoise
from acevis.sim.objects import SimObject
from acevis.sim.poses import rpy_deg_pose, to_sapien
from acevis.sim.render_bodies import OBJECT_LABEL0, TABLE_LABEL, RenderBodies
from acevis.sim.render_raycast import MeshInstance
from acevis.sim.robot import HOME_QPOS, PandaArm
from acevis.sim.shapes import box_mesh

log = logging.getLogger(__name__)

TABLE_HALF = (0.65, 0.6, 0.025)
"""Table box half extents (m); its top is the plane z = 0."""
TABLE_CENTER = (0.45, 0.0, -0.025)
"""Table box centre: near edge at x = -0.2, so the robot base stands on the table by its edge."""
T_WORLD_TABLE = np.array([[1.0, 0, 0, TABLE_CENTER[0]], [0, 1.0, 0, TABLE_CENTER[1]],
                          [0, 0, 1.0, TABLE_CENTER[2]], [0, 0, 0, 1.0]])


@dataclass
class DepthFrame:
    """One rendered frame: ``depth`` (H, W) float32 metres (0 = no return), ``labels`` (H, W) int32
    segmentation (0 nothing, 1 table, 2 + i object i; all 0 when rendered without segmentation),
    ``names`` label -> name, and the camera."""

    depth: NDArray[np.float32]
    labels: NDArray[np.int32]
    names: dict[int, str]
    T_world_cam: NDArray[np.float64]
    intrinsics: CameraIntrinsics
    noisy: bool = False
    info: dict[str, Any] = field(default_factory=dict)

    def visible_pixels(self) -> dict[str, int]:
        """Visible pixel count of every object (0 for unseen ones), table excluded."""
        counts = np.bincount(self.labels.ravel(), minlength=max(self.names, default=0) + 1)
        return {n: int(counts[lab]) for lab, n in self.names.items() if lab >= OBJECT_LABEL0}


_ACTIVE: weakref.ReferenceType[SimWorld] | None = None


class SimWorld:
    """The process's tabletop scene. See the module docstring."""

    def __init__(self, config: SimConfig | None = None) -> None:
        global _ACTIVE
        self.config = config or SimConfig()
        other = _ACTIVE() if _ACTIVE is not None else None
        if other is not None and not other.closed:
            raise RuntimeError("acevis.sim: one SimWorld per process (they share one SAPIEN render scene); "
                               "close() the existing one first")
        import sapien

        self._sapien = sapien
        self.engine: Engine = get_engine()
        self.closed: bool = False
        self.T_hand_cam = rpy_deg_pose(self.config.camera_mount_xyz, self.config.camera_mount_rpy)
        self.objects: list[SimObject] = []
        self.seed: int | None = None
        self.sim_steps = 0
        self.generation = 0
        """Counts physics scenes: +1 at every reset (helpers that add bodies check it)."""
        self._robot_detached_generation = -1
        """The generation whose physics scene the arm was taken out of (:meth:`detach_robot`)."""
        self.noise = DepthNoise(self.config.noise_sigma, self.config.noise_sigma_z2, self.config.noise_dropout)
        self.noise_rng = np.random.default_rng(0)
        self._table_mesh = box_mesh(np.array(TABLE_HALF))
        self.bodies = RenderBodies(self.engine, self.config.renderer, self._table_mesh, T_WORLD_TABLE)
        """The render side: render bodies in the process's render scene and the depth renderer."""
        self._new_physics()
        self.bodies.reindex(self.objects)
        _ACTIVE = weakref.ref(self)

    # ------------------------------------------------------------------ construction
    @property
    def renderer_name(self) -> str:
        """The depth renderer in use: 'vulkan' or 'raycast' (no Vulkan device)."""
        return self.bodies.name

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """The configured depth camera."""
        return self.config.intrinsics

    @property
    def sim_time(self) -> float:
        """Simulated seconds since the last reset."""
        return self.sim_steps * self.config.timestep

    def _new_physics(self) -> None:
        """A fresh physics scene with the table and the robot at home."""
        sapien = self._sapien
        self.scene = new_physics_scene(self.config.timestep)
        self._material = sapien.physx.PhysxMaterial(self.config.friction, self.config.friction, 0.0)
        entity = sapien.Entity()
        entity.set_name("table")
        body = sapien.physx.PhysxRigidStaticComponent()
        body.attach(sapien.physx.PhysxCollisionShapeBox(np.array(TABLE_HALF, dtype=np.float32), self._material))
        entity.add_component(body)
        entity.set_pose(to_sapien(T_WORLD_TABLE))
        self.scene.add_entity(entity)
        self.table_entity = entity
        self.robot = PandaArm(self.scene, self.T_hand_cam, friction=self.config.friction,
                              min_link_height=self.config.min_link_height)
        self.generation += 1

    def _spawn(self, placed: PlacedObject, label: int) -> SimObject:
        sapien = self._sapien
        entity = sapien.Entity()
        entity.set_name(placed.name)
        body = (sapien.physx.PhysxRigidStaticComponent() if placed.static
                else sapien.physx.PhysxRigidDynamicComponent())
        shape = sapien.physx.PhysxCollisionShapeConvexMesh(
            np.asarray(placed.shape.vertices, dtype=np.float32), np.ones(3, dtype=np.float32), self._material)
        shape.set_density(self.config.object_density)
        body.attach(shape)
        entity.add_component(body)
        T0 = placed.initial_pose()
        entity.set_pose(to_sapien(T0))
        self.scene.add_entity(entity)
        obj = SimObject(placed.name, label, placed.shape, entity, body, static=placed.static)
        self.bodies.add(obj, T0)
        return obj

    # ------------------------------------------------------------------ episodes
    def clear(self) -> None:
        """Remove every clutter object (render bodies; the physics scene goes at the next reset)."""
        for obj in self.objects:
            self.bodies.remove(obj)
            self.scene.remove_entity(obj.entity)
        self.objects = []
        self.bodies.reindex(self.objects)

    def reset(self, seed: int, attempt: int = 0) -> list[SimObject]:
        """A new packed scene for ``(seed, attempt)``: fresh physics, the robot at home, 4-8 random
        objects (``SimConfig.min_objects``/``max_objects``) placed without overlap, dropped and
        settled; objects that end outside the workspace are removed. Same arguments -> the same
        scene, bit for bit, in any process."""
        cfg = self.config
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(attempt), 0x5EED]))
        n = int(rng.integers(cfg.min_objects, cfg.max_objects + 1))
        layout = sample_packed_layout(rng, n, np.asarray(cfg.workspace_center), cfg.workspace_size)
        self.load_layout(layout)
        self.seed = int(seed)
        self.noise_rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(attempt), 0xD0D0]))
        return self.objects

    def load_layout(self, layout: list[PlacedObject], settle: bool = True, drop_outside: bool = True) -> list[SimObject]:
        """Replace the clutter by ``layout`` (e.g. one box for a test) in a fresh physics scene,
        robot at home; settle and remove objects that end outside the workspace unless told not to."""
        names = [p.name for p in layout]
        if len(set(names)) != len(names) or "table" in names:
            raise ValueError(f"load_layout: object names must be unique and not 'table', got {names}")
        for obj in self.objects:
            self.bodies.remove(obj)
        self.objects = []
        self._new_physics()
        self.robot.set_qpos(HOME_QPOS, 0.08)
        self.objects = [self._spawn(p, OBJECT_LABEL0 + i) for i, p in enumerate(layout)]
        self.seed = None
        self.sim_steps = 0
        if settle:
            self.settle()
        if drop_outside:
            self._drop_outside()
        self.bodies.reindex(self.objects)
        return self.objects

    def settle(self, max_steps: int | None = None, check_every: int = 12, min_steps: int = 48) -> int:
        """Step physics until every object rests (|v| < 5 mm/s, |w| < 0.05 rad/s) or ``max_steps``
        (default ``SimConfig.settle_max_steps``). Returns the steps taken."""
        max_steps = self.config.settle_max_steps if max_steps is None else max_steps
        steps = 0
        while steps < max_steps:
            self.step(check_every)
            steps += check_every
            if steps >= min_steps and self._at_rest():
                break
        return steps

    def _at_rest(self) -> bool:
        for o in self.objects:
            if o.static:
                continue
            if np.linalg.norm(o.body.get_linear_velocity()) > 0.005 or np.linalg.norm(o.body.get_angular_velocity()) > 0.05:
                return False
        return True

    def _drop_outside(self) -> None:
        lo = np.asarray(self.config.workspace_center) - self.config.workspace_size / 2
        hi = lo + self.config.workspace_size
        keep = []
        for o in self.objects:
            p = o.T_world_obj[:3, 3]
            if o.static or (np.all(p[:2] >= lo) and np.all(p[:2] <= hi) and p[2] > 0.0):
                keep.append(o)
            else:
                log.debug("dropping %s: left the workspace (at %s)", o.name, np.round(p, 3))
                self.bodies.remove(o)
                self.scene.remove_entity(o.entity)
        self.objects = keep

    def step(self, n: int = 1, gravity_compensation: bool = True) -> None:
        """Advance physics ``n`` steps (the arm's gravity is compensated before each)."""
        for _ in range(n):
            if gravity_compensation:
                self.robot.compensate_gravity()
            self.scene.step()
        self.sim_steps += n

    def object(self, name: str) -> SimObject:
        """The object called ``name``."""
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(f"no object {name!r} in the scene (have {[o.name for o in self.objects]})")

    @property
    def object_names(self) -> list[str]:
        return [o.name for o in self.objects]

    @property
    def movable_objects(self) -> list[SimObject]:
        """The objects that are not fixtures (the possible targets)."""
        return [o for o in self.objects if not o.static]

    def object_poses(self) -> dict[str, NDArray[np.float64]]:
        """``T_world_obj`` (4, 4) of every object."""
        return {o.name: o.T_world_obj for o in self.objects}

    def label_names(self) -> dict[int, str]:
        return {TABLE_LABEL: "table", **{o.label: o.name for o in self.objects}}

    def detach_robot(self) -> None:
        """Take the arm out of the current physics scene until the next reset (floating-hand
        labelling: a parked but simulated arm costs ~60 us of every physics step). The arm's
        methods must not be used again before :meth:`reset`."""
        if self._robot_detached_generation == self.generation:
            return
        for link in self.robot.articulation.links:
            self.scene.remove_entity(link.entity)
        self._robot_detached_generation = self.generation

    def save_state(self) -> bytes:
        """Physics state of every body and articulation (``physx_system.pack``); valid until the
        set of bodies changes (the next reset)."""
        return self.scene.physx_system.pack()

    def restore_state(self, state: bytes) -> None:
        """Restore a :meth:`save_state` snapshot (poses, velocities, joint positions). A snapshot of
        another set of bodies (one taken before a body or articulation joined the scene) is refused:
        PhysX would unpack it into the wrong bodies without a word."""
        system = self.scene.physx_system
        if len(state) != len(system.pack()):
            raise ValueError(f"SimWorld.restore_state: the snapshot ({len(state)} bytes) is of another set of bodies "
                             f"than the scene now holds; save the state after every body has joined")
        system.unpack(state)

    def scene_objects(self, target: str | None = None) -> list[SceneObject]:
        """The table and the objects for display (meshes in their frames and current poses)."""
        v, f = self._table_mesh
        out = [SceneObject("table", v.astype(np.float32), f.astype(np.int32), T_WORLD_TABLE.copy())]
        for o in self.objects:
            out.append(SceneObject(o.name, o.shape.vertices.copy(), o.shape.faces.copy(), o.T_world_obj,
                                   is_target=o.name == target))
        return out

    # ------------------------------------------------------------------ rendering
    def mesh_instances(self, only: Collection[str] | None = None) -> list[MeshInstance]:
        """The table and objects (or just those named in ``only``) as meshes at their current poses,
        for :class:`~acevis.sim.render_raycast.RaycastDepthRenderer` or any other consumer."""
        return self.bodies.mesh_instances(self.objects, only)

    def render(self, T_world_cam: NDArray[np.floating], intrinsics: CameraIntrinsics | None = None,
               noise: bool | None = None, only: Collection[str] | None = None,
               segmentation: bool = True) -> DepthFrame:
        """Render from a free camera at ``T_world_cam`` (4, 4) (OpenCV axes; the robot is not moved).

        intrinsics: default the configured camera (any resolution works); noise: add the depth
        noise model (default ``SimConfig.noise``; seeded per reset); only: draw just these bodies
        (object names and/or "table"); segmentation: False skips the labels (all 0), which saves
        reading a second picture."""
        T = np.asarray(T_world_cam, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"render: T_world_cam must be a finite (4, 4) pose, got shape {T.shape}")
        intr = intrinsics or self.intrinsics
        cfg = self.config
        depth, labels = self.bodies.render(T, intr, cfg.near, cfg.far, self.objects, only, segmentation)
        use_noise = cfg.noise if noise is None else noise
        if use_noise:
            depth = self.noise.apply(depth, self.noise_rng)
        return DepthFrame(depth, labels, self.label_names(), T, intr, noisy=bool(use_noise),
                          info={"renderer": self.renderer_name})

    def render_depth(self, T_world_cam: NDArray[np.floating], intrinsics: CameraIntrinsics | None = None,
                     noise: bool | None = None) -> NDArray[np.float32]:
        """Depth (H, W) float32 metres from a free camera at ``T_world_cam`` (see :meth:`render`)."""
        return self.render(T_world_cam, intrinsics, noise, segmentation=False).depth

    # ------------------------------------------------------------------ teardown
    def close(self) -> None:
        """Remove this world's render bodies and cameras from the shared render scene (idempotent)."""
        if self.closed:
            return
        self.bodies.close(self.objects)
        self.objects = []
        self.scene = None
        self.closed = True

    def __enter__(self) -> SimWorld:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


__all__ = ["DepthFrame", "RENDER_FIX_HINT", "SimObject", "SimWorld", "OBJECT_LABEL0", "TABLE_LABEL"]
