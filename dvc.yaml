stages:
  pretrain:                  # geometry pretraining of the CPU aggregator; its checkpoint is kept in git, so a
    cmd: scripts/stage.sh python stages/pretrain.py   # fresh `dvc repro` skips this stage (`dvc repro -f pretrain` reruns it)
    deps:
      - stages/pretrain.py
      - vggtdp/pretraining
      - vggtdp/encoders/vggt.py
      - vggtdp/envs/cameras.py
      - vggtdp/envs/metaworld_env.py
      - vggtdp/data/zarr_io.py
    params:
      - pretrain
    outs:
      - models/pretrained/cpu-small-geometry.safetensors:
          cache: false
      - plots/pretrain_depth.png:
          cache: false
    metrics:
      - metrics/pretrain.json:
          cache: false

  demos:
    foreach: ${tasks}
    do:
      cmd: scripts/stage.sh python stages/demos.py --task ${key}
      deps:
        - stages/demos.py
        - vggtdp/envs
        - vggtdp/data/demos.py
        - vggtdp/data/demo_store.py
        - vggtdp/data/zarr_io.py
      params:
        - env
        - point_cloud
        - demos
        - tasks.${key}
      outs:
        - data/demos/${key}.zarr
      metrics:
        - metrics/demos/${key}.json:
            cache: false

  tokens:
    foreach: ${tasks}
    do:
      cmd: scripts/stage.sh python stages/tokens.py --task ${key}
      deps:
        - stages/tokens.py
        - vggtdp/encoders
        - vggtdp/data/token_store.py
        - vggtdp/data/zarr_io.py
        - data/demos/${key}.zarr
        - models/pretrained/cpu-small-geometry.safetensors   # the default encoder.checkpoint
      params:
        - encoder
      outs:
        - data/tokens/${key}.zarr
      metrics:
        - metrics/tokens/${key}.json:
            cache: false

  probe:
    foreach: ${tasks}
    do:
      cmd: scripts/stage.sh python stages/probe.py --task ${key}
      deps:
        - stages/probe.py
        - vggtdp/evaluation/diagnostics.py
        - vggtdp/envs
        - vggtdp/encoders
        - models/pretrained/cpu-small-geometry.safetensors   # the default encoder.checkpoint
      params:
        - diagnose
        - env
        - point_cloud
        - encoder
        - methods.vggt_dp       # the projector-shaped probe has the projector's size
      outs:
        - data/probe/${key}.npz
      metrics:
        - metrics/probe/${key}.json:
            cache: false

  train:
    matrix:
      method: ${methods}
      task: ${tasks}
    cmd: scripts/stage.sh python stages/train.py --method ${item.method} --task ${item.task}
    deps:
      - stages/train.py
      - vggtdp/policies
      - vggtdp/training
      - vggtdp/data/sequence.py
      - data/demos/${item.task}.zarr
      - data/tokens/${item.task}.zarr
    params:
      - policy
      - train
      - methods.${item.method}
      - tasks.${item.task}     # its train_steps
      - eval.every_epochs      # when EMA snapshots are saved for evaluation
      - eval.snapshots
    outs:
      - models/${item.method}/${item.task}:
          persist: true      # keeps checkpoint.pt across reruns: a killed stage resumes from it
    metrics:
      - metrics/train/${item.method}/${item.task}.json:
          cache: false

  eval:
    matrix:
      method: ${methods}
      task: ${tasks}
    cmd: scripts/stage.sh python stages/eval.py --method ${item.method} --task ${item.task}
    deps:
      - stages/eval.py
      - vggtdp/evaluation
      - vggtdp/envs
      - models/${item.method}/${item.task}
      - data/demos/${item.task}.zarr                       # its demo seeds, replayed, and the open loop
      - data/tokens/${item.task}.zarr
      - data/probe/${item.task}.npz                        # first frames its condition is probed on
      - models/pretrained/cpu-small-geometry.safetensors   # the default encoder.checkpoint
    params:
      - eval
      - env
      - encoder
      - train.seeds
      - diagnose
      - policy.horizon
      - policy.n_obs_steps
      - policy.n_action_steps
    metrics:
      - metrics/eval/${item.method}/${item.task}.json:
          cache: false

  viewpoint:
    cmd: scripts/stage.sh python stages/viewpoint.py
    deps:
      - stages/viewpoint.py
      - vggtdp/evaluation
      - vggtdp/envs
      - metrics/eval/${viewpoint.method}/${viewpoint.task}.json
      - models/${viewpoint.method}/${viewpoint.task}
      - models/pretrained/cpu-small-geometry.safetensors   # the default encoder.checkpoint
    params:
      - viewpoint
      - eval
      - env
      - encoder
      - train.seeds
    metrics:
      - metrics/viewpoint.json:
          cache: false
    plots:
      - plots/viewpoint.json:
          cache: false
          x: degrees
          y: success

  bench:
    cmd: scripts/stage.sh python stages/bench.py
    deps:
      - stages/bench.py
      - vggtdp/benchmarks
      - vggtdp/encoders
      - models/pretrained/cpu-small-geometry.safetensors   # the default encoder.checkpoint
    params:
      - bench
      - encoder
      - env.cameras
    outs:
      - bench/latency.png:
          cache: false
      - bench/latency.json:
          cache: false
    metrics:
      - bench/summary.json:
          cache: false
    plots:
      - bench/latency_plot.json:
          cache: false
          x: batch_size
          y: latency_ms
      - bench/ftr_speedup.json:
          cache: false
          x: batch_size
          y: speedup

  report:
    cmd: scripts/stage.sh python stages/report.py
    deps:
      - stages/report.py
      - vggtdp/report
      - vggtdp/pretraining/run.py   # rotation_summary for the encoder table
      - metrics/eval
      - metrics/probe
      - metrics/train             # training steps of each snapshot, for the learning curves
      - metrics/viewpoint.json
      - metrics/pretrain.json
      - bench/latency.png
    params:
      - tasks
      - methods
      - encoder.arch
      - encoder.checkpoint
    outs:
      - report:
          cache: false
    plots:
      - plots/learning_curves.json:   # success against training step, every method and task
          cache: false
          x: step
          y: success
