"""Geometry of the Franka Panda parallel gripper, in the grasp frame (see :mod:`acevis.core.grasp`).

Grasp frame: origin midway between the finger pads, +z approach (towards the object, the
fingertips lie at +z), +y the closing axis. The simulator places the hand so that its fingers
match this geometry; the geometric detector checks collisions against it; viewers draw it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class GripperGeometry:
    """Dimensions in metres, grasp frame."""

    max_width: float = 0.08
    """Largest opening between the finger pads."""
    finger_length: float = 0.0462
    """Along z, from the finger root (palm bottom) to the tip."""
    tip_offset: float = 0.0088
    """Fingertips sit at z = +tip_offset (the grasp centre is this far behind the tips)."""
    finger_thickness: float = 0.014
    """Along y, each finger (at the pad)."""
    finger_width: float = 0.0175
    """Along x, each finger (at the pad)."""
    palm_size: tuple[float, float, float] = (0.063, 0.204, 0.092)
    """Hand body (x, y, z); it lies behind the finger roots."""
    hand_to_grasp: float = 0.1034
    """Distance along z from the Panda hand frame (``panda_hand``) to the grasp centre (Franka's TCP,
    the centre of the finger pads). All values measured from the vendored meshes (acevis/sim/assets)."""

    @property
    def finger_root_z(self) -> float:
        return self.tip_offset - self.finger_length

    def T_hand_grasp(self) -> NDArray[np.float64]:
        """Pose of the grasp frame in the ``panda_hand`` frame (same axes, offset along z)."""
        T = np.eye(4)
        T[2, 3] = self.hand_to_grasp
        return T

    def palm_box(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        sx, sy, sz = self.palm_size
        return np.array([0.0, 0.0, self.finger_root_z - sz / 2]), np.array([sx / 2, sy / 2, sz / 2])


PANDA_GRIPPER = GripperGeometry()
