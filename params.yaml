# vivla parameters: TINY scale (the default; 2-core CPU, no GPU, no internet).
# Every knob of every stage lives here, one section per stage; src/vivla/config.py
# validates it (an unknown key, a wrong type or an out-of-range value is an error).
# The paper scale is params.paper.yaml (same keys); see README "Scales".
scale: tiny
seed: 0
metrics_dir: metrics

sim:                          # LIBERO environments (demos and evaluation)
  cameras: [agentview, robot0_eye_in_hand]
  image_size: 128             # square render resolution (px)
  render_backend: egl         # MUJOCO_GL: egl or osmesa
  control_freq: 20            # Hz, LIBERO's default
  settle_steps: 10            # no-op steps after reset (community protocol)
  hard_reset: false           # rebuild the model at each reset (2.3 s vs 0.25 s); same init states

demos:                        # stage `demos`: scripted privileged demonstrator
  suites: [libero_object]
  tasks: null                 # task indices per suite; null = all 10
  robot: Panda                # Panda or UR5e
  episodes_per_task: 4        # successful episodes kept per task
  max_attempts_per_task: 12
  max_steps: 400              # step limit of one attempt (after settling)
  post_success_steps: 30      # keep recording after success (release, retreat)
  workers: 2                  # worker processes, one simulator each
  seed: 0
  noise:                      # seeded variation between demos of a task
    approach_offset_m: 0.01
    grasp_offset_m: 0.004
    speed_scale: 0.15
    action_noise: 0.0
  output: data/demos
  contact_sheet: reports/demos_contact_sheet.png

tracking:                     # MLflow (MLFLOW_TRACKING_URI overrides tracking_uri)
  experiment: vivla
  tracking_uri: sqlite:///mlruns.db
  artifact_dir: mlartifacts
  enabled: true
