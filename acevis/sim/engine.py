"""SAPIEN scenes of one process.

Two kinds, for two reasons:

* **one render scene per process** (:func:`get_engine`): lavapipe compiles shaders again for every
  fresh render scene and rebuilt render scenes leak, so acevis keeps one alive and only adds and
  removes render bodies and cameras in it. It holds no physics (its PhysX system stays empty).
  Created with the ``minimal`` camera shader (fast depth). Without a Vulkan device SAPIEN raises
  "failed to find a rendering device": the engine then has no render scene and
  :attr:`Engine.render_error` says how to fix it.
* **a fresh physics scene per episode** (:func:`new_physics_scene`): PhysX carries internal state
  across removed bodies, so a reused physics scene settles the same layout up to ~0.2 mm
  differently depending on history; a fresh PhysX scene (with enhanced determinism) is
  bit-identical for the same seed in any process, whatever ran before. Physics-only scenes cost
  ~10 ms to fill and do not leak.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

log = logging.getLogger(__name__)

RENDER_FIX_HINT = (
    "SAPIEN found no Vulkan rendering device (on a CPU-only Debian 12 machine Mesa's lavapipe must be "
    ">= 24.3). Fix: run `scripts/setup.sh`, or as root add the bookworm-backports suite and "
    "`apt-get install -y -t bookworm-backports mesa-vulkan-drivers libvulkan1`. "
    "Meanwhile acevis can render depth with open3d ray casting (SimConfig.renderer='raycast')."
)


@dataclass
class Engine:
    """``render_scene``: the shared render-only ``sapien.Scene`` (None without a Vulkan device);
    ``render_error``: why there is none."""

    render_scene: Any | None
    render_error: str | None

    @property
    def can_render(self) -> bool:
        return self.render_scene is not None


_ENGINE: Engine | None = None
_PHYSICS_CONFIGURED = False


def _is_no_device(e: BaseException) -> bool:
    text = str(e).lower()
    return "rendering device" in text or "vulkan" in text


def configure_physics() -> None:
    """Process-wide PhysX settings (before any physics scene): enhanced determinism, single
    thread, 4 mm contact offset, 20 position iterations."""
    global _PHYSICS_CONFIGURED
    if _PHYSICS_CONFIGURED:
        return
    import sapien

    sapien.physx.set_scene_config(enable_enhanced_determinism=True, enable_pcm=True, enable_tgs=True,
                                  bounce_threshold=2.0, cpu_workers=0)
    sapien.physx.set_shape_config(contact_offset=0.004, rest_offset=0.0)
    sapien.physx.set_body_config(solver_position_iterations=20, solver_velocity_iterations=1,
                                 sleep_threshold=0.002)
    _PHYSICS_CONFIGURED = True


def get_engine() -> Engine:
    """The process-wide :class:`Engine` (its render scene is created on the first call)."""
    global _ENGINE
    if _ENGINE is not None:
        return _ENGINE
    import sapien

    configure_physics()
    try:
        sapien.render.set_camera_shader_dir("minimal")
        # Probe the device with the render system alone: a sapien.Scene() whose constructor raises
        # is half-built, and its __del__ then segfaults now and then.
        render_system = sapien.render.RenderSystem()
    except RuntimeError as e:
        if not _is_no_device(e):
            raise
        _ENGINE = Engine(None, f"{e}. {RENDER_FIX_HINT}")
        return _ENGINE
    _ENGINE = Engine(sapien.Scene([sapien.physx.PhysxCpuSystem(), render_system]), None)
    return _ENGINE


def new_physics_scene(timestep: float) -> Any:
    """A fresh physics-only ``sapien.Scene`` (no render system) stepping at ``timestep`` seconds."""
    import sapien

    configure_physics()
    scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
    scene.set_timestep(timestep)
    return scene
