"""SAPIEN simulation layer: tabletop, packed clutter, Panda with a wrist depth camera, IK, grasp
execution, floating-hand grasp trials, and the :class:`SimSource` episode source.

Public API (heavy modules load on first attribute access; ``SimConfig`` needs no SAPIEN):

- :class:`SimConfig` (``acevis.sim.config``) every knob, one docstring per field
- :class:`SimSource` (``acevis.sim.source``) the :class:`~acevis.core.protocols.Source`
- :class:`SimWorld`, :class:`DepthFrame` (``acevis.sim.world``) scene, reset, rendering
- :class:`FloatingHandTrials`, :class:`TrialResults` (``acevis.sim.floating``) ground-truth labels
- :class:`ArmGraspExecutor` (``acevis.sim.execute``) grasping with the arm
- :class:`PandaArm` (``acevis.sim.robot``) IK and the wrist camera
- :data:`SIM_GRIPPER` (``acevis.sim.hand``) the gripper geometry measured in the URDF
- :data:`RENDER_FIX_HINT` (``acevis.sim.engine``) what to do when no Vulkan device is found
"""

from __future__ import annotations

import importlib
from typing import Any

from acevis.sim.config import SimConfig

_LAZY = {
    "SimSource": "acevis.sim.source",
    "SimWorld": "acevis.sim.world",
    "DepthFrame": "acevis.sim.world",
    "SimObject": "acevis.sim.objects",
    "FloatingHandTrials": "acevis.sim.floating",
    "TrialResults": "acevis.sim.floating",
    "TrialTiming": "acevis.sim.floating",
    "ArmGraspExecutor": "acevis.sim.execute",
    "PandaArm": "acevis.sim.robot",
    "SIM_GRIPPER": "acevis.sim.hand",
    "RENDER_FIX_HINT": "acevis.sim.engine",
    "DepthNoise": "acevis.sim.noise",
    "initial_camera_pose": "acevis.sim.targets",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'acevis.sim' has no attribute {name!r}")


__all__ = ["SimConfig", *_LAZY]
