"""UR5e robot models placed the way LIBERO places its Panda.

LIBERO's problem classes prefix the requested robot with ``Mounted`` (table
scenes) or ``OnTheGround`` (floor scenes) and look the name up in robosuite's
robot registry. LIBERO ships those two variants for the Panda only; these are
the UR5e counterparts, with the same base offsets per arena so the arm stands
where the Panda stands and the scene's objects are in reach. Importing this
module registers them (robosuite's model metaclass registers every subclass).
"""

from __future__ import annotations

import numpy as np
from robosuite.models.robots.manipulators.ur5e_robot import UR5e
from robosuite.robots import ROBOT_CLASS_MAPPING
from robosuite.robots.single_arm import SingleArm

# A UR5e joint configuration with the gripper above the workspace, pointing down,
# comparable to LIBERO's Panda home pose.
_UR5E_HOME = np.array([0.0, -1.57, 1.57, -1.57, -1.57, 0.0])


# Base offsets per arena, as in LIBERO's two Panda variants.
_ARENA_OFFSETS = {
    "bins": (-0.5, -0.1, 0),
    "empty": (-0.6, 0, 0),
    "table": lambda table_length: (-0.16 - table_length / 2, 0, 0),
}


class MountedUR5e(UR5e):
    """UR5e on a mount at a LIBERO table (the Panda's ``MountedPanda`` offsets)."""

    init_qpos = _UR5E_HOME

    @property
    def base_xpos_offset(self):
        return {**_ARENA_OFFSETS,
                "study_table": lambda table_length: (-0.25 - table_length / 2, 0, 0),
                "kitchen_table": lambda table_length: (-0.16 - table_length / 2, 0, 0)}


class OnTheGroundUR5e(UR5e):
    """UR5e standing on the floor (LIBERO-Object's floor scenes), no mount."""

    init_qpos = _UR5E_HOME

    @property
    def default_mount(self):
        return None

    @property
    def base_xpos_offset(self):
        return {**_ARENA_OFFSETS,
                "coffee_table": lambda table_length: (-0.16 - table_length / 2, 0, 0.41),
                "living_room_table": lambda table_length: (-0.16 - table_length / 2, 0, 0.42)}


ROBOT_CLASS_MAPPING.update({"MountedUR5e": SingleArm, "OnTheGroundUR5e": SingleArm})
