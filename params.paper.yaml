# vivla parameters: PAPER scale (GPUs, pretrained weights; see README "Scales").
# Every knob of every stage lives here, one section per stage; src/vivla/config.py
# validates it (an unknown key, a wrong type or an out-of-range value is an error).
# The paper scale is params.paper.yaml (same keys); see README "Scales".
scale: paper
seed: 0
metrics_dir: metrics

sim:                          # LIBERO environments (demos and evaluation)
  cameras: [agentview, robot0_eye_in_hand]
  image_size: 256             # OpenVLA-style regenerated LIBERO renders
  render_backend: egl         # MUJOCO_GL: egl or osmesa
  control_freq: 20            # Hz, LIBERO's default
  settle_steps: 10            # no-op steps after reset (community protocol)
  hard_reset: false           # rebuild the model at each reset (2.3 s vs 0.25 s); same init states

demos:                        # stage `demos`: scripted privileged demonstrator
  suites: [libero_spatial, libero_object, libero_goal, libero_10]
  tasks: null                 # task indices per suite; null = all 10
  robot: Panda                # Panda or UR5e
  episodes_per_task: 50       # as many as LIBERO's official demos per task
  max_attempts_per_task: 100
  max_steps: 600              # libero_10 tasks are long-horizon
  post_success_steps: 30      # keep recording after success (release, retreat)
  workers: 16                 # one simulator per core
  seed: 0
  noise:                      # seeded variation between demos of a task
    approach_offset_m: 0.01
    grasp_offset_m: 0.004
    speed_scale: 0.15
    action_noise: 0.0
  output: data/demos
  contact_sheet: reports/demos_contact_sheet.png

tracking:                     # MLflow (MLFLOW_TRACKING_URI overrides tracking_uri)
  experiment: vivla-paper
  tracking_uri: sqlite:///mlruns.db
  artifact_dir: mlartifacts
  enabled: true
