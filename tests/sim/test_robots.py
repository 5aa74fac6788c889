"""The UR5e variants LIBERO's problem classes look up (``Mounted``, ``OnTheGround``): registered,
and standing where LIBERO stands its Panda. No simulator is built: robosuite's robot models
are MJCF trees."""

from __future__ import annotations

import numpy as np
import pytest

TABLE_LENGTHS = (0.8, 1.0, 1.6)


def _offsets(model) -> dict[str, np.ndarray]:
    """A model's base offset per arena, a table-length-dependent one at several lengths."""
    out = {}
    for arena, offset in model.base_xpos_offset.items():
        out[arena] = np.array([offset(n) for n in TABLE_LENGTHS] if callable(offset)
                              else [offset] * len(TABLE_LENGTHS), float)
    return out


@pytest.mark.parametrize("variant", ["Mounted", "OnTheGround"])
def test_a_ur5e_variant_stands_where_libero_stands_its_panda(variant):
    from libero.libero.envs import robots as libero_robots

    from vivla.sim import robots

    ur5e, panda = getattr(robots, f"{variant}UR5e")(), getattr(libero_robots, f"{variant}Panda")()
    ours, theirs = _offsets(ur5e), _offsets(panda)
    assert ours.keys() == theirs.keys()
    for arena in theirs:
        np.testing.assert_allclose(ours[arena], theirs[arena], err_msg=f"{variant} on {arena}")
    assert ur5e.default_mount == panda.default_mount
    assert ur5e.init_qpos.shape == (6,) and ur5e.default_gripper == "Robotiq85Gripper"


def test_importing_the_module_registers_both_variants_as_single_arms():
    from robosuite.models.robots.robot_model import REGISTERED_ROBOTS
    from robosuite.robots import ROBOT_CLASS_MAPPING
    from robosuite.robots.single_arm import SingleArm

    from vivla.sim import robots

    for name in ("MountedUR5e", "OnTheGroundUR5e"):
        assert REGISTERED_ROBOTS[name] is getattr(robots, name)
        assert ROBOT_CLASS_MAPPING[name] is SingleArm
