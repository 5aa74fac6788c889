"""Human2Robot: robot demonstrations from human hand videos (the paper's expert-agent pair
data generation).

Layers, each importing only the ones above it in this list:

- ``hand``: the 21 hand keypoints (MANO order, as HaMeR gives them) and a synthetic hand
  model that places them around a grasp;
- ``gripper_pose``: the 6-D gripper pose and opening from the keypoints (the paper's figure);
- ``demo_format``: the input format (a folder per human demonstration), read and validated;
- ``contact``: hand-object and object-target distances of point clouds (open3d), contact start
  and end, the grasping and manipulation phases;
- ``grasp``: candidate grasps around the hand's, scored against the object's points.
"""
