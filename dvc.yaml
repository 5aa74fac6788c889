# The pipeline DAG. Each stage is `vivla <stage>` (src/vivla/stages.py); params
# come from params.yaml, and so do the output paths (${...}: DVC templating, so a
# path is written once). A stage depends on every package folder its code imports
# and the stage runner (cli.py, stages.py, tracking.py); tests/test_dvc_pipeline.py
# derives the imports and checks them. Metrics files are small and committed (cache: false);
# every other output is cached and none persists, so DVC's run-cache can restore every
# stage (an uncached output that is not a metric or plot turns it off for its stage), which
# experiments and flows/ablations.py rely on.
stages:
  demos:
    cmd: vivla demos
    deps:
      - src/vivla/__init__.py
      - src/vivla/atomic.py
      - src/vivla/cluster.py
      - src/vivla/cli.py
      - src/vivla/config.py
      - src/vivla/stages.py
      - src/vivla/tracking.py
      - src/vivla/data
      - src/vivla/sim
    params:
      - sim
      - demos
    outs:
      - ${demos.output}
      - ${demos.success_table}
    plots:
      - ${demos.contact_sheet}
    metrics:
      - ${metrics_dir}/demos.json:
          cache: false
  human_demos:
    cmd: vivla human_demos
    deps:
      - src/vivla/__init__.py
      - src/vivla/atomic.py
      - src/vivla/cluster.py
      - src/vivla/cli.py
      - src/vivla/config.py
      - src/vivla/stages.py
      - src/vivla/tracking.py
      - src/vivla/data
      - src/vivla/human2robot
      - src/vivla/sim
    params:
      - sim
      - human2robot.synthetic
    outs:
      - ${human2robot.synthetic.output}
    metrics:
      - ${metrics_dir}/human_demos.json:
          cache: false
  human2robot:
    cmd: vivla human2robot
    deps:
      - src/vivla/__init__.py
      - src/vivla/atomic.py
      - src/vivla/cluster.py
      - src/vivla/cli.py
      - src/vivla/config.py
      - src/vivla/stages.py
      - src/vivla/tracking.py
      - src/vivla/data
      - src/vivla/human2robot
      - src/vivla/sim
      - ${human2robot.demos}
    params:
      - sim
      - human2robot
    outs:   # the two stores, not their folder: their .partial siblings survive an interruption
      - ${human2robot.output}/human
      - ${human2robot.output}/robot
      - ${human2robot.report}
    plots:
      - ${human2robot.grid}
    metrics:
      - ${metrics_dir}/human2robot.json:
          cache: false
  pairs:
    cmd: vivla pairs
    deps:
      - src/vivla/__init__.py
      - src/vivla/atomic.py
      - src/vivla/cli.py
      - src/vivla/config.py
      - src/vivla/stages.py
      - src/vivla/tracking.py
      - src/vivla/data
      - src/vivla/sim
      - ${demos.output}
      - ${human2robot.output}/human
      - ${human2robot.output}/robot
    params:
      - split
      - pairs
    outs:
      - ${pairs.output}
      - ${pairs.report}
    plots:
      - ${pairs.histogram}
    metrics:
      - ${metrics_dir}/pairs.json:
          cache: false
  lat_train:
    cmd: vivla lat_train
    deps:
      - src/vivla/__init__.py
      - src/vivla/atomic.py
      - src/vivla/cli.py
      - src/vivla/config.py
      - src/vivla/stages.py
      - src/vivla/tracking.py
      - src/vivla/data
      - src/vivla/latent
      - src/vivla/models
      - src/vivla/sim
      - src/vivla/training
      - ${demos.output}
      - ${lat.pairs}
    params:   # all of lat but label_variant (lat_label's choice: no retraining)
      - lat.pairs
      - lat.image_key
      - lat.horizon
      - lat.stride
      - lat.model
      - lat.variants
      - lat.steps
      - lat.batch_size
      - lat.lr
      - lat.discriminator_lr
      - lat.weight_decay
      - lat.restart_dead_codes_every
      - lat.vq_warmup_steps
      - lat.vq_ramp_steps
      - lat.a3c_start_step
      - lat.a3c_ramp_steps
      - lat.checkpoint_every
      - lat.log_every
      - lat.eval_pairs
      - lat.seed
      - lat.output
      - lat.labels
      - lat.report_dir
    outs:
      - ${lat.output}
    metrics:
      - ${metrics_dir}/lat_train.json:
          cache: false
  lat_eval:
    cmd: vivla lat_eval
    deps:
      - src/vivla/__init__.py
      - src/vivla/atomic.py
      - src/vivla/cli.py
      - src/vivla/config.py
      - src/vivla/stages.py
      - src/vivla/tracking.py
      - src/vivla/data
      - src/vivla/latent
      - src/vivla/models
      - src/vivla/sim
      - ${lat.output}
      - ${demos.output}
      - ${lat.pairs}
    params:   # all of lat but label_variant (lat_label's choice: no retraining)
      - lat.pairs
      - lat.image_key
      - lat.horizon
      - lat.stride
      - lat.model
      - lat.variants
      - lat.steps
      - lat.batch_size
      - lat.lr
      - lat.discriminator_lr
      - lat.weight_decay
      - lat.restart_dead_codes_every
      - lat.vq_warmup_steps
      - lat.vq_ramp_steps
      - lat.a3c_start_step
      - lat.a3c_ramp_steps
      - lat.checkpoint_every
      - lat.log_every
      - lat.eval_pairs
      - lat.seed
      - lat.output
      - lat.labels
      - lat.report_dir
    plots:
      - ${lat.report_dir}/reconstructions.png
      - ${lat.report_dir}/transfer.png
      - ${lat.report_dir}/latent_space.png
    metrics:
      - ${metrics_dir}/lat.json:
          cache: false
  lat_label:
    cmd: vivla lat_label
    deps:
      - src/vivla/__init__.py
      - src/vivla/atomic.py
      - src/vivla/cli.py
      - src/vivla/config.py
      - src/vivla/stages.py
      - src/vivla/tracking.py
      - src/vivla/data
      - src/vivla/latent
      - src/vivla/models
      - src/vivla/sim
      - ${lat.output}
      - ${demos.output}
      - ${lat.pairs}
    params:
      - lat
    outs:
      - ${lat.labels}
    metrics:
      - ${metrics_dir}/lat_label.json:
          cache: false
  pretrain:
    cmd: ${policy.launcher} pretrain   # params.yaml policy.launcher (torchrun at the paper scale)
    deps:
      - src/vivla/__init__.py
      - src/vivla/atomic.py
      - src/vivla/cli.py
      - src/vivla/config.py
      - src/vivla/stages.py
      - src/vivla/tracking.py
      - src/vivla/data
      - src/vivla/latent
      - src/vivla/models
      - src/vivla/policy
      - src/vivla/sim
      - src/vivla/training
      - ${demos.output}
      - ${policy.pairs}
      - ${policy.labels}
    params:
      - policy.pairs
      - policy.labels
      - policy.image_key
      - policy.fps
      - policy.holdout_init_states
      - policy.random_shift_px
      - policy.state_key
      - policy.wrist_image_key
      - policy.model
      - policy.mix
      - policy.pretrain
      - policy.seed
    outs:
      - ${policy.pretrain.output}
    metrics:
      - ${metrics_dir}/pretrain.json:
          cache: false
  posttrain:
    cmd: ${policy.launcher} posttrain
    deps:
      - src/vivla/__init__.py
      - src/vivla/atomic.py
      - src/vivla/cli.py
      - src/vivla/config.py
      - src/vivla/stages.py
      - src/vivla/tracking.py
      - src/vivla/data
      - src/vivla/latent
      - src/vivla/models
      - src/vivla/policy
      - src/vivla/sim
      - src/vivla/training
      - ${policy.pretrain.output}
      - ${demos.output}
      - ${policy.pairs}
      - ${policy.labels}
    params:
      - policy.holdout_init_states
      - policy.random_shift_px
      - policy.state_key
      - policy.wrist_image_key
      - policy.mix
      - policy.posttrain
      - policy.seed
    outs:
      - ${policy.posttrain.output}
    metrics:
      - ${metrics_dir}/posttrain.json:
          cache: false
  policy_eval:
    cmd: vivla policy_eval
    deps:
      - src/vivla/__init__.py
      - src/vivla/atomic.py
      - src/vivla/cli.py
      - src/vivla/config.py
      - src/vivla/stages.py
      - src/vivla/tracking.py
      - src/vivla/data
      - src/vivla/latent
      - src/vivla/models
      - src/vivla/policy
      - src/vivla/sim
      - src/vivla/training
      - ${policy.pretrain.output}
      - ${policy.posttrain.output}
      - ${demos.output}
      - ${policy.pairs}
      - ${policy.labels}
    params:
      - policy.eval
      - policy.holdout_init_states
      - policy.state_key
      - policy.wrist_image_key
      - policy.posttrain.robot
    metrics:
      - ${metrics_dir}/policy.json:
          cache: false
  eval_libero:
    cmd: vivla eval_libero
    deps:
      - src/vivla/__init__.py
      - src/vivla/atomic.py
      - src/vivla/cluster.py
      - src/vivla/cli.py
      - src/vivla/config.py
      - src/vivla/stages.py
      - src/vivla/tracking.py
      - src/vivla/data
      - src/vivla/eval
      - src/vivla/models
      - src/vivla/policy
      - src/vivla/sim
      - ${eval.policy.model}
      - ${demos.output}
      - ${eval.pairs}
    params:
      - sim
      - split
      - eval
    outs:
      # The records and videos of this evaluation; the stage resumes from (and keeps every
      # trial in) ${eval.output}.records beside them, so DVC may delete and restore these.
      - ${eval.output}
      - ${eval.report_dir}/videos
      - ${eval.report_dir}/table.md
      - ${eval.report_dir}/conditions.png
    plots:
      - ${eval.report_dir}/success.png:
          cache: false
    metrics:
      - ${metrics_dir}/eval_libero.json:
          cache: false
