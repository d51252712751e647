"""Panda gripper geometry as measured in the shipped URDF (``assets/panda``), in the grasp frame.

The simulator places the hand with :data:`SIM_GRIPPER` ``.T_hand_grasp()``: the grasp origin is
the centre of the finger pads, 0.1034 m from ``panda_hand`` along +z (the Franka TCP).
``acevis.core.gripper.PANDA_GRIPPER`` holds these numbers, measured from the
meshes (``tests/test_sim_assets.py`` checks them against ``finger.obj`` and ``hand.obj``).
"""

from __future__ import annotations

from acevis.core.gripper import PANDA_GRIPPER

FINGER_JOINT_Z = 0.0584
"""Finger joints' origin in ``panda_hand`` (m along +z)."""
PAD_Z_RANGE = (0.0945, 0.1121)
"""Flat pad region of the fingers in ``panda_hand`` z (m)."""
PALM_BOTTOM_Z = 0.066
"""Lowest point (towards the fingers) of the palm's collision hull in ``panda_hand`` z (m)."""

SIM_GRIPPER = PANDA_GRIPPER
"""Measured Panda gripper (metres, grasp frame): the same numbers the detectors and viewers use
(finger length 0.0462 below the palm, tip 0.0088 beyond the pad centre, pad 0.014 x 0.0175,
palm hull 0.063 x 0.204 x 0.092, pad centre 0.1034 from ``panda_hand``)."""
