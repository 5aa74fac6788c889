"""The scripted demonstrator's scene: gripper geometry tables (no simulator) and what it reads
from a LIBERO scene."""

import pytest

from vivla.sim.scripted.scene import (
    PANDA,
    ROBOTIQ_85,
    GripperGeometry,
    UnsupportedTaskError,
    gripper_geometry,
)


def test_geometry_is_chosen_by_gripper_class():
    assert gripper_geometry("PandaGripper") is PANDA
    assert gripper_geometry("Robotiq85Gripper") is ROBOTIQ_85
    with pytest.raises(UnsupportedTaskError, match="'Robotiq140Gripper'"):
        gripper_geometry("Robotiq140Gripper")


def test_panda_numbers_are_the_measured_ones():
    # The values the Panda demonstrator was tuned and measured with (~1.0 on libero_object).
    assert PANDA == GripperGeometry(
        max_grasp_width=0.072, finger_gap=0.076, fingertip_below_site=0.010, finger_depth=0.035,
        hand_half=(0.105, 0.038), hand_bottom=0.03, finger_span=(0.030, 0.070),
        finger_half_v=0.013)


@pytest.mark.parametrize("g", [PANDA, ROBOTIQ_85], ids=["panda", "robotiq85"])
def test_geometry_is_consistent(g):
    assert g.max_grasp_width < g.finger_gap            # an object that fits leaves a margin
    assert g.finger_span[0] <= g.finger_gap / 2 < g.finger_span[1] <= g.hand_half[0]
    assert 0 < g.fingertip_below_site < g.hand_bottom


@pytest.mark.sim
def test_the_surface_below_a_plates_centre_is_its_floor_not_its_rim(spatial_env):
    from vivla.sim.scripted.scene import Scene

    spatial_env.reset(init_state_index=0, seed=0, settle_steps=10)
    scene = Scene(spatial_env)
    plate = scene.world_box("plate_1")
    floor = scene.surface_below(plate.center[:2], plate.hi[2] + 0.001)
    assert plate.lo[2] < floor < plate.hi[2] - 0.005   # measured: 1.1 cm below the rim
    beside = plate.lo[:2] - 0.05                        # the table next to the plate
    assert scene.surface_below(beside, plate.hi[2]) == pytest.approx(plate.lo[2], abs=0.003)
    assert scene.surface_below(plate.center[:2], plate.lo[2] - 2.0) is None   # nothing below


@pytest.mark.sim
@pytest.mark.parametrize("robot", ["Panda", "UR5e"])
def test_the_pad_gap_opens_to_the_tables_finger_gap_and_holds_at_zero(robot):
    """robosuite's grippers are rate-controlled: GRIP_HOLD keeps the fingers half open."""
    import numpy as np

    from vivla.sim.env import EnvSpec, LiberoEnv
    from vivla.sim.scripted.scene import GRIP_CLOSE, GRIP_HOLD, GRIP_OPEN, Scene

    with LiberoEnv(EnvSpec("libero_goal", 0, robot=robot, cameras=(), image_size=32)) as env:
        env.reset(init_state_index=0, seed=0, settle_steps=10)
        scene = Scene(env)

        def send(grip, n):
            for _ in range(n):
                env.step(np.array([0, 0, 0, 0, 0, 0, grip], dtype=np.float32))
            return scene.pad_gap()

        opened = send(GRIP_OPEN, 12)
        assert opened == pytest.approx(scene.gripper.finger_gap, abs=0.004)
        send(GRIP_CLOSE, 3)
        held = send(GRIP_HOLD, 6)
        assert 0.02 < held < opened - 0.01
        assert send(GRIP_HOLD, 6) == pytest.approx(held, abs=0.005)
        assert not scene.gripper_touches(scene.object_names()[0])
