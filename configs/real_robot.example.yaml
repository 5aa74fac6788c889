# A real-robot session file (`vivla robot run configs/real_robot.example.yaml --model DIR`).
# Not part of params.yaml / DVC: a person runs the session at the robot. Every key is
# documented in src/vivla/eval/real/config.py (RealRobotParams).
#
# This example drives the `sim` backend (LIBERO stands in for the robot, its init states
# for the operator placing the objects, check_success() for the operator's verdict) on
# four libero_object tasks, two seen and two unseen (params.yaml split: unseen 4 and 9).
# The expert videos are the UR5e demos in data/demos (`dvc repro demos`), found by
# instruction and embodiment: a different arm from the agent's, as the paper's human
# videos are. On hardware, give
# each task a `video:` file (the recorded human demonstration) and drop `sim:`.
backend: sim
trials_per_task: 10        # paper: 10 trials per task
control_hz: 20             # LIBERO's control rate, the rate the policy was trained at
max_steps: 280             # libero_object's step limit
late_tolerance_s: 0.002
embodiment: Panda
seed: 0
output: data/real_robot/example
safety:
  low: [-1, -1, -1, -1, -1, -1, -1]
  high: [1, 1, 1, 1, 1, 1, 1]
  max_arm_delta: null      # e.g. 0.5 on hardware: at most half the range per step
  max_gripper_delta: null
sim:
  robot: Panda
  sim:
    cameras: [agentview, robot0_eye_in_hand]
    image_size: 128
    control_freq: 20       # keep equal to control_hz
    settle_steps: 10
tasks:
  - name: soup
    instruction: pick up the alphabet soup and place it in the basket
    split: seen
    store: data/demos
    expert_embodiment: UR5e
    sim: {suite: libero_object, task_index: 0, first_init_state: 10}
  - name: cream_cheese
    instruction: pick up the cream cheese and place it in the basket
    split: seen
    store: data/demos
    expert_embodiment: UR5e
    sim: {suite: libero_object, task_index: 1, first_init_state: 10}
  - name: ketchup
    instruction: pick up the ketchup and place it in the basket
    split: unseen
    store: data/demos
    expert_embodiment: UR5e
    sim: {suite: libero_object, task_index: 4, first_init_state: 10}
  - name: orange_juice
    instruction: pick up the orange juice and place it in the basket
    split: unseen
    store: data/demos
    expert_embodiment: UR5e
    sim: {suite: libero_object, task_index: 9, first_init_state: 10}
