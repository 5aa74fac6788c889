"""Contact start and end from point-cloud distances, the grasped object and its target."""

import numpy as np
import pytest

from tests.human2robot.shapes import box_points, pick_and_place_demo
from vivla.human2robot.contact import (
    ContactError,
    cloud_distance,
    contact_intervals,
    hand_object_distances,
    segment,
)


def test_cloud_distance_is_the_closest_pair():
    a = box_points((0.01, 0.01, 0.01))
    assert cloud_distance(a, a + (0.05, 0, 0)) == pytest.approx(0.03, abs=2e-3)
    assert cloud_distance(np.zeros((1, 3)), np.array([[0, 3.0, 4.0], [0, 0, 9.0]])) == 5.0


def test_contact_intervals_follow_the_papers_markers():
    d = np.array([5, 4, 0.5, 0.2, 0.1, 3, 2, 0.3, 0.4, 6])
    assert contact_intervals(d, 1.0) == [(2, 4), (7, 8)]
    assert contact_intervals(np.array([0.1, 0.1, 5.0]), 1.0) == [(0, 1)]     # on from the start
    assert contact_intervals(np.array([5.0, 0.1, 0.1]), 1.0) == [(1, 2)]     # on to the end
    assert contact_intervals(np.array([5.0, 6.0]), 1.0) == []


def test_a_pick_and_place_is_segmented_at_its_true_contact_frames():
    demo = pick_and_place_demo(t_touch=6, t_release=14)
    d = hand_object_distances(demo)
    assert d.shape == (20, 2) and d[0, 0] > 0.05 and d[10, 0] < 0.005
    seg = segment(demo, hand_eps=0.01)
    assert (seg.grasped, seg.target) == (0, 1)
    assert abs(seg.contact_start - 6) <= 1 and abs(seg.contact_end - 14) <= 1
    assert seg.target_distance < 0.01    # the box stands on the plate when the hand lets go


def test_a_demo_without_contact_says_how_close_the_hand_came():
    demo = pick_and_place_demo()
    demo.keypoints = demo.keypoints + (0.0, 0.0, 0.5)
    with pytest.raises(ContactError, match=r"box-demo: the hand never comes within 0.01 m of an "
                                           r"object \(closest: 'box' at 0\.\d+ m\)"):
        segment(demo, hand_eps=0.01)
