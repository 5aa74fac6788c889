"""Grasp optimisation against a box: feasible grasps are kept, collisions and misses refused."""

import numpy as np
import pytest

from tests.human2robot.shapes import DOWN, box_points, pose
from vivla.config import GraspSearchParams
from vivla.human2robot.grasp import (
    GraspError,
    check_grasp,
    in_grip_frame,
    optimise_grasp,
    rotation_about,
    rotation_angle,
)
from vivla.sim.scripted.scene import PANDA

BOX = box_points((0.02, 0.02, 0.04))   # 4 x 4 x 8 cm, centre at the origin


def _grip(xyz, rot=DOWN):
    m = pose(xyz)
    m[:3, :3] = rot
    return m


def test_the_checks_tell_a_good_grasp_from_collisions_and_misses():
    def why(xyz, points=BOX):
        return check_grasp(in_grip_frame(points, _grip(xyz)), PANDA, 8)

    assert why((0, 0, 0.02)) == ""                      # straddles the box 2 cm below its top
    assert why((0.035, 0, 0.02)) == "finger collision"  # a finger comes down on the box
    assert why((0, 0, -0.01)) == "palm collision"       # too deep: the palm meets the top
    assert why((0, 0, 0.2)) == "object not between the jaws"
    wide = box_points((0.05, 0.02, 0.04))
    assert why((0, 0, 0.02), wide) == "finger collision"
    assert check_grasp(in_grip_frame(box_points((0.037, 0.02, 0.04)), _grip((0, 0, 0.02))),
                       PANDA, 8) == "object 0.074 m wide between the jaws"


def test_the_optimum_fixes_a_colliding_hand_grasp_and_stays_close_to_it():
    rng = np.random.default_rng(0)
    hand = _grip((0.03, 0.004, 0.02))      # a finger on the box: infeasible as it is
    box_pose = pose((0.3, -0.1, 0.5))
    moved = hand.copy()
    moved[:3, 3] += box_pose[:3, 3]
    res = optimise_grasp(moved, BOX, box_pose, PANDA, GraspSearchParams(candidates=300), rng)
    assert not res.hand_feasible and 0 < res.feasible < res.drawn == 300
    local = in_grip_frame(BOX @ box_pose[:3, :3].T + box_pose[:3, 3], res.pose)
    assert check_grasp(local, PANDA, 8) == ""
    assert np.linalg.norm(res.pose[:3, 3] - moved[:3, 3]) < 0.04
    assert np.degrees(rotation_angle(res.pose[:3, :3], DOWN)) < 45
    np.testing.assert_allclose(box_pose @ res.object_from_grasp, res.pose, atol=1e-12)


def test_a_feasible_hand_grasp_is_kept_when_nothing_is_better():
    res = optimise_grasp(_grip((0, 0, 0.02)), BOX, np.eye(4), PANDA, GraspSearchParams(candidates=64),
                         np.random.default_rng(1))
    assert res.hand_feasible
    # the hand's grasp is centred on the box: no candidate is more stable, and every other
    # one is further away, so it is kept
    np.testing.assert_allclose(res.pose, _grip((0, 0, 0.02)), atol=1e-12)


def test_no_feasible_grasp_names_the_demo_and_the_reasons():
    with pytest.raises(GraspError, match=r"soup-3: none of 32 grasps near the hand's is feasible "
                                         r"\(object not between the jaws: 32\)"):
        optimise_grasp(_grip((0, 0, 0.5)), BOX, np.eye(4), PANDA, GraspSearchParams(candidates=32),
                       np.random.default_rng(0), where="soup-3")


def test_rotations():
    r = rotation_about([0, 0, 1], np.pi / 2)
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    assert rotation_angle(np.eye(3), r) == pytest.approx(np.pi / 2)
