"""Panda gripper geometry as measured in the shipped URDF (``assets/panda``), in the grasp frame.

The simulator places the hand with :data:`SIM_GRIPPER` ``.T_hand_grasp()``: the grasp origin is
the centre of the finger pads, 0.1034 m from ``panda_hand`` along +z (the Franka TCP).
``acevis.core.gripper.PANDA_GRIPPER`` may carry older estimates; these numbers come from the
meshes (``tests/test_sim_assets.py`` checks them against ``finger.obj`` and ``hand.obj``).
"""

from __future__ import annotations

from acevis.core.gripper import GripperGeometry

FINGER_JOINT_Z = 0.0584
"""Finger joints' origin in ``panda_hand`` (m along +z)."""
PAD_Z_RANGE = (0.0945, 0.1121)
"""Flat pad region of the fingers in ``panda_hand`` z (m)."""
PALM_BOTTOM_Z = 0.066
"""Lowest point (towards the fingers) of the palm's collision hull in ``panda_hand`` z (m)."""

SIM_GRIPPER = GripperGeometry(
    max_width=0.08,
    finger_length=0.0462,  # visible below the palm: tip z 0.1122 - palm bottom 0.066 (full mesh 0.0538)
    tip_offset=0.0088,  # tip z 0.1122 - pad centre 0.1034
    finger_thickness=0.014,  # along y at the pad (0.024-0.026 near the root)
    finger_width=0.0175,  # along x at the pad (0.021 at the root)
    palm_size=(0.063, 0.204, 0.092),  # collision hull of hand.obj
    hand_to_grasp=0.1034,  # pad centre: finger joint 0.0584 + 0.045
)
"""Measured Panda gripper (metres, grasp frame)."""
