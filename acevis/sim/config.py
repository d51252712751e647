"""Configuration of the SAPIEN simulation layer (pure dataclass: importing it needs no SAPIEN).

:func:`acevis.config.add_config_arguments` turns :class:`SimConfig` into ``--sim-...`` options.
World frame: table top at z = 0, the Panda's base at the origin facing +x, the workspace in front
of it. Lengths are metres, angles degrees where the field name says ``_deg``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Literal

from acevis.core.geometry import CameraIntrinsics

Renderer = Literal["auto", "vulkan", "raycast"]


@dataclass(frozen=True)
class SimConfig:
    """SAPIEN tabletop scene, Panda with a wrist depth camera, clutter and grasp execution."""

    width: int = 640
    """Depth image width in pixels (the D435 depth stream is 640x480; lower it for data generation)."""
    height: int = 480
    """Depth image height in pixels."""
    fov_y_deg: float = 42.5
    """Vertical field of view of the depth camera in degrees (D435 depth at 640x480: ~42.5)."""
    near: float = 0.05
    """Near clipping distance (m): closer surfaces give no depth (0)."""
    far: float = 3.0
    """Far clipping distance (m): farther surfaces give no depth (0)."""
    renderer: Renderer = "auto"
    """Depth renderer: vulkan (SAPIEN, lavapipe on CPU), raycast (open3d RaycastingScene over the
    same meshes), or auto (vulkan, falling back to raycast with a warning when no device is found)."""
    noise: bool = True
    """Add the depth noise model to observations (ground_truth_depth is always noise-free)."""
    noise_sigma: float = 0.0005
    """Noise: Gaussian standard deviation at zero range (m)."""
    noise_sigma_z2: float = 0.0025
    """Noise: standard deviation growth with range squared (m per m^2), like a stereo camera
    (D435: ~0.08 px subpixel error, 50 mm baseline)."""
    noise_dropout: float = 0.005
    """Noise: fraction of valid pixels randomly set to 0 (no return)."""
    scenes: str = "packed"
    """Scene set: packed (random packed clutter, Table 1), hard (the five hard families of
    acevis.sim.hard_scenes, seed s -> family s % 5; Table 2) or hard:FAMILY (one of shelf,
    overhang, cubby, tall-neighbours, corner)."""
    min_objects: int = 4
    """Fewest objects a packed scene asks for."""
    max_objects: int = 8
    """Most objects a packed scene asks for."""
    workspace_center: tuple[float, ...] = (0.40, 0.0)
    """Workspace centre (x, y) in the world (m); the robot base is at the origin."""
    workspace_size: float = 0.30
    """Side of the square workspace the objects are placed in (m)."""
    object_density: float = 400.0
    """Object density (kg/m^3)."""
    friction: float = 0.8
    """Static and dynamic friction coefficient of objects, table and fingers."""
    initial_view_distance: float = 0.50
    """Initial camera pose: distance (m) from the point above the workspace centre it looks at."""
    initial_view_polar_deg: float = 30.0
    """Initial camera pose: angle from the vertical; the camera is on the robot's side (-x)."""
    initial_view_target_height: float = 0.05
    """Initial camera pose: height (m) above the table of the point it looks at."""
    min_target_pixels: int = 200
    """Target selection: fewest visible pixels (counted at 640x480, scaled with the image area) an
    object needs in the initial view to be the target; the target is the least visible such object."""
    max_target_visible_fraction: float = 0.9
    """Target selection: the target must be partly occluded, its visible pixels at most this
    fraction of what it shows when rendered alone from the initial view (1 disables the check)."""
    max_reset_tries: int = 20
    """Scenes generated per reset until one has a valid target (else reset raises)."""
    camera_mount_xyz: tuple[float, ...] = (0.065, 0.0, 0.04)
    """Wrist camera position in the ``panda_hand`` frame (m): beside the palm, like a D435 on a
    bracket on the hand."""
    camera_mount_rpy: tuple[float, ...] = (0.0, 0.0, -90.0)
    """Wrist camera orientation in the ``panda_hand`` frame (roll, pitch, yaw in degrees, xyz
    static axes); the camera's optical axis (+z) is the hand's approach axis. With the default
    mount 96 percent of Breyer's candidate views over the workspace are reachable without changing
    their roll (97 percent with 8 rolls)."""
    ik_rolls: int = 8
    """Rolls about the optical axis tried when a camera pose is not reachable as requested."""
    min_link_height: float = 0.03
    """Reachability: every link origin beyond the shoulder must stay this high above the table (m)."""
    timestep: float = 1.0 / 240.0
    """Physics time step (s)."""
    settle_max_steps: int = 720
    """Most physics steps spent letting a new scene come to rest."""
    pregrasp_distance: float = 0.05
    """Grasp execution: the pre-grasp pose is this far back along the approach axis (m)."""
    lift_height: float = 0.10
    """Grasp execution: lift the grasped object this high (m) along world +z."""

    def __post_init__(self) -> None:
        for name in ("workspace_center", "camera_mount_xyz", "camera_mount_rpy"):  # lists from JSON
            v = getattr(self, name)
            if isinstance(v, list | tuple):
                object.__setattr__(self, name, tuple(float(x) for x in v))

        from acevis.config import ConfigError

        def bad(name: str, why: str) -> ConfigError:
            return ConfigError(f"SimConfig.{name}: {why}, got {getattr(self, name)!r}")

        from acevis.sim.hard_scenes import scene_set_names

        if self.scenes not in scene_set_names():
            raise bad("scenes", f"must be one of {', '.join(scene_set_names())}")

        for name in ("width", "height", "min_objects", "max_objects", "ik_rolls", "max_reset_tries", "settle_max_steps"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise bad(name, "must be a positive integer")
        if not 1.0 <= self.fov_y_deg <= 170.0:
            raise bad("fov_y_deg", "must be in [1, 170] degrees")
        if not 0.0 < self.near < self.far <= 100.0:
            raise ConfigError(f"SimConfig.near/far: need 0 < near < far <= 100 m, got near={self.near!r} far={self.far!r}")
        if self.renderer not in ("auto", "vulkan", "raycast"):
            raise bad("renderer", "must be one of 'auto', 'vulkan', 'raycast'")
        for name, hi in (("noise_sigma", 0.1), ("noise_sigma_z2", 1.0), ("min_link_height", 0.5),
                         ("object_density", 1e5), ("friction", 10.0)):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 <= v <= hi):
                raise bad(name, f"must be a finite number in [0, {hi:g}]")
        if not 0.0 <= self.noise_dropout < 1.0:
            raise bad("noise_dropout", "must be in [0, 1)")
        if self.min_objects > self.max_objects:
            raise ConfigError(f"SimConfig.min_objects ({self.min_objects}) exceeds max_objects ({self.max_objects})")
        if self.max_objects > 16:
            raise bad("max_objects", "must be at most 16 (a 0.30 m workspace holds no more)")
        if len(self.workspace_center) != 2 or not all(math.isfinite(x) and abs(x) <= 2.0 for x in self.workspace_center):
            raise bad("workspace_center", "needs two finite numbers x,y within 2 m of the robot base")
        if not (math.isfinite(self.initial_view_target_height) and 0.0 <= self.initial_view_target_height <= 0.5):
            raise bad("initial_view_target_height", "must be in [0, 0.5] m")
        if not 0.1 <= self.workspace_size <= 0.6:
            raise bad("workspace_size", "must be in [0.1, 0.6] m")
        for name, lim in (("camera_mount_xyz", 0.5), ("camera_mount_rpy", 360.0)):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(x) and abs(x) <= lim for x in v):
                raise bad(name, f"needs three finite numbers of at most {lim:g} in size")
        if not 0.1 <= self.initial_view_distance <= 1.2:
            raise bad("initial_view_distance", "must be in [0.1, 1.2] m")
        if not 0.0 <= self.initial_view_polar_deg < 90.0:
            raise bad("initial_view_polar_deg", "must be in [0, 90) degrees")
        if not 0.0 < self.max_target_visible_fraction <= 1.0:
            raise bad("max_target_visible_fraction", "must be in (0, 1]")
        if self.min_target_pixels < 1:
            raise bad("min_target_pixels", "must be >= 1")
        if not 1e-4 <= self.timestep <= 0.02:
            raise bad("timestep", "must be in [1e-4, 0.02] s")
        if not 0.0 < self.pregrasp_distance <= 0.2:
            raise bad("pregrasp_distance", "must be in (0, 0.2] m")
        if not 0.0 < self.lift_height <= 0.3:
            raise bad("lift_height", "must be in (0, 0.3] m")

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """The depth camera (square pixels, centred principal point)."""
        return CameraIntrinsics.from_fov(self.width, self.height, self.fov_y_deg)

    @property
    def min_target_pixels_scaled(self) -> int:
        """:attr:`min_target_pixels` at this resolution (at least 1)."""
        return max(1, round(self.min_target_pixels * self.width * self.height / (640 * 480)))

    def replace(self, **changes: object) -> SimConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]
