# The pipeline DAG. Each stage is `vivla <stage>` (src/vivla/stages.py); params
# come from params.yaml; metrics files are small and committed (cache: false).
stages:
  demos:
    cmd: vivla demos
    deps:
      - src/vivla/data/sources/scripted_demos.py
      - src/vivla/data/store.py
      - src/vivla/data/episode.py
      - src/vivla/data/contact_sheet.py
      - src/vivla/sim
    params:
      - sim
      - demos
    outs:
      - data/demos
      - reports/demos_success.md:
          cache: false
    plots:
      - reports/demos_contact_sheet.png
    metrics:
      - metrics/demos.json:
          cache: false
  pairs:
    cmd: vivla pairs
    deps:
      - src/vivla/data/pairs.py
      - src/vivla/data/pairing.py
      - src/vivla/data/embedding.py
      - src/vivla/data/split.py
      - data/demos
    params:
      - split
      - pairs
    outs:
      - data/pairs
      - reports/pairs_cross_task.md:
          cache: false
    plots:
      - reports/pairs_similarity.png
    metrics:
      - metrics/pairs.json:
          cache: false
  lat_train:
    cmd: vivla lat_train
    deps:
      - src/vivla/latent/train.py
      - src/vivla/latent/data.py
      - src/vivla/models/latent_action
      - src/vivla/training
      - data/demos
      - data/pairs
    params:
      - lat
    outs:
      - models/lat
    metrics:
      - metrics/lat_train.json:
          cache: false
  lat_eval:
    cmd: vivla lat_eval
    deps:
      - src/vivla/latent/evaluate.py
      - src/vivla/latent/data.py
      - models/lat
      - data/demos
      - data/pairs
    params:
      - lat
    plots:
      - reports/lat/reconstructions.png
      - reports/lat/transfer.png
      - reports/lat/latent_space.png
    metrics:
      - metrics/lat.json:
          cache: false
  lat_label:
    cmd: vivla lat_label
    deps:
      - src/vivla/latent/label.py
      - models/lat
      - data/demos
      - data/pairs
    params:
      - lat
    outs:
      - data/lat_labels
    metrics:
      - metrics/lat_label.json:
          cache: false
  pretrain:
    cmd: ${policy.launcher} pretrain   # params.yaml policy.launcher (torchrun at the paper scale)
    deps:
      - src/vivla/models/vivla
      - src/vivla/policy/data.py
      - src/vivla/policy/train.py
      - src/vivla/training
      - data/demos
      - data/pairs
      - data/lat_labels
    params:
      - policy.pairs
      - policy.labels
      - policy.image_key
      - policy.fps
      - policy.holdout_init_states
      - policy.random_shift_px
      - policy.state_key
      - policy.model
      - policy.mix
      - policy.pretrain
      - policy.seed
    outs:
      - models/pretrain
    metrics:
      - metrics/pretrain.json:
          cache: false
  posttrain:
    cmd: ${policy.launcher} posttrain
    deps:
      - src/vivla/models/vivla
      - src/vivla/policy/data.py
      - src/vivla/policy/train.py
      - src/vivla/training
      - models/pretrain
      - data/demos
      - data/pairs
      - data/lat_labels
    params:
      - policy.holdout_init_states
      - policy.random_shift_px
      - policy.state_key
      - policy.mix
      - policy.posttrain
      - policy.seed
    outs:
      - models/posttrain
    metrics:
      - metrics/posttrain.json:
          cache: false
  policy_eval:
    cmd: vivla policy_eval
    deps:
      - src/vivla/policy/evaluate.py
      - src/vivla/policy/data.py
      - src/vivla/policy/train.py
      - src/vivla/models/vivla
      - models/pretrain
      - models/posttrain
      - data/demos
      - data/pairs
      - data/lat_labels
    params:
      - policy.eval
      - policy.holdout_init_states
      - policy.state_key
      - policy.posttrain.robot
    metrics:
      - metrics/policy.json:
          cache: false
  eval_libero:
    cmd: vivla eval_libero
    deps:
      - src/vivla/eval
      - src/vivla/policy
      - src/vivla/models/vivla
      - src/vivla/sim
      - models/posttrain
      - data/demos
      - data/pairs
    params:
      - sim
      - split
      - eval
    outs:
      - data/eval_libero:       # one record per finished trial: kept so a rerun resumes
          persist: true
      - reports/eval_libero/videos:
          persist: true
      - reports/eval_libero/table.md:
          cache: false
    plots:
      - reports/eval_libero/success.png:
          cache: false
    metrics:
      - metrics/eval_libero.json:
          cache: false
