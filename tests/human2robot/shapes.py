"""Point clouds of simple shapes, and a pick-and-place demonstration made of them."""

import numpy as np

from vivla.human2robot.demo_format import HumanDemo, HumanDemoMeta
from vivla.human2robot.hand import pinch_keypoints

DOWN = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])   # grip frame approaching from above


def box_points(half: tuple[float, float, float], n: int = 1500, seed: int = 0) -> np.ndarray:
    """Points on the surface of a box centred at the origin."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-1, 1, (n, 3)) * half
    face = rng.integers(0, 3, n)
    pts[np.arange(n), face] = np.where(rng.random(n) < 0.5, -1, 1) * np.asarray(half)[face]
    return pts


def pose(xyz) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = xyz
    return m


def pick_and_place_demo(t_touch=6, t_release=14, length=20) -> HumanDemo:
    """A right hand comes down on a 4 x 4 x 8 cm box at the origin from frame 0, closes on it
    from ``t_touch``, carries it 20 cm along y onto a plate and lets go after ``t_release``."""
    box, plate = box_points((0.02, 0.02, 0.04)), box_points((0.08, 0.08, 0.005), seed=1)
    grasp_z = 0.02
    keypoints, poses = [], []
    for t in range(length):
        if t < t_touch:      # approach from 10 cm above the grasp, open
            s = t / t_touch
            p, w = np.array([0.0, 0.0, grasp_z + 0.10 * (1 - s)]), 0.08
            box_at = np.zeros(3)
        elif t <= t_release:  # carry, closed on the box (4 cm)
            s = (t - t_touch) / max(t_release - t_touch, 1)
            p, w = np.array([0.0, 0.2 * s, grasp_z + 0.05 * np.sin(np.pi * s)]), 0.04
            box_at = p - (0, 0, grasp_z)
        else:                # release: open and go up
            p = np.array([0.0, 0.2, grasp_z + 0.02 * (t - t_release)])
            w, box_at = 0.09, np.array([0.0, 0.2, 0.0])
        keypoints.append(pinch_keypoints(p, DOWN, w))
        poses.append([pose(box_at), pose((0.0, 0.2, -0.045))])
    meta = HumanDemoMeta.model_validate({
        "format": "vivla-human-demo/1", "instruction": "put the box on the plate", "hand": "right",
        "fps": 20, "camera": {"width": 16, "height": 16,
                              "intrinsics": [[20, 0, 8], [0, 20, 8], [0, 0, 1]],
                              "world_from_camera": np.eye(4).tolist()},
        "objects": [{"name": "box", "geometry": "box.ply"}, {"name": "plate", "geometry": "plate.ply"}],
        "truth": {"contact_start": t_touch, "contact_end": t_release, "grasped_object": "box",
                  "target_object": "plate"}})
    return HumanDemo(meta, np.stack(keypoints), np.asarray(poses), {"box": box, "plate": plate},
                     np.zeros((length, 16, 16, 3), np.uint8), name="box-demo")
