"""The process's one SAPIEN scene (lavapipe compiles shaders again for every fresh scene and
rebuilt scenes leak, so acevis keeps one per process and adds/removes bodies in it).

:func:`get_engine` creates it on first use: the ``minimal`` camera shader (fast depth), PhysX with
enhanced determinism (same seed -> same settled scene, whatever was simulated before), and a render
system when a Vulkan device exists. Without one, SAPIEN raises "failed to find a rendering
device": the engine then runs physics only and :attr:`Engine.render_error` says how to fix it.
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
    """``scene``: the shared ``sapien.Scene``; ``render_error``: why it has no renderer (None if it has)."""

    scene: Any
    render_error: str | None
    owner: object | None = None

    @property
    def can_render(self) -> bool:
        return self.render_error is None


_ENGINE: Engine | None = None
TIMESTEP = 1.0 / 240.0


def _is_no_device(e: BaseException) -> bool:
    return "rendering device" in str(e) or "vulkan" in str(e).lower()


def get_engine(timestep: float = TIMESTEP) -> Engine:
    """The process-wide :class:`Engine` (created on first call)."""
    global _ENGINE
    if _ENGINE is not None:
        _ENGINE.scene.set_timestep(timestep)
        return _ENGINE
    import sapien

    sapien.physx.set_scene_config(enable_enhanced_determinism=True, enable_pcm=True, enable_tgs=True,
                                  bounce_threshold=2.0, cpu_workers=0)
    sapien.physx.set_shape_config(contact_offset=0.004, rest_offset=0.0)
    sapien.physx.set_body_config(solver_position_iterations=20, solver_velocity_iterations=1,
                                 sleep_threshold=0.002)
    render_error: str | None = None
    try:
        sapien.render.set_camera_shader_dir("minimal")
        scene = sapien.Scene()
    except RuntimeError as e:
        if not _is_no_device(e):
            raise
        render_error = f"{e}. {RENDER_FIX_HINT}"
        scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
    scene.set_timestep(timestep)
    _ENGINE = Engine(scene, render_error)
    return _ENGINE
