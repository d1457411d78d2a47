# Screen of issue 33 item 1 (docs/training.md, "The smooth output in 2D"): the 2D long run's
# recipe (configs/pointmass2d-long.yaml, its control) with the arm's smooth output: the smooth
# bridge prior (prior_correlation smooth, prior_length 0.2, the arm's length; the probe's table
# shows longer lengths leave the same power beyond the modes) and output_modes 24 (the network's
# velocity projected on the first 24 sine modes along the waypoints). Every other key is the
# long run's. M = 24 stands in for the issue's M = 8: projected on 8 modes, only 81-85% of the
# small tier's experts stay valid (benchmarks/modes_probe2d.py), on 24 modes 99%.
# The screen runs it at 1,200 training CPU s (constant learning rate, two seeds):
#   bash benchmarks/smooth2d_screen.sh data/pointmass2d-small runs/screen2d m24      # seed 0
#   SEED=1 bash benchmarks/smooth2d_screen.sh data/pointmass2d-small runs/screen2d m24
# plain:
#   bf fit --config configs/experiments/pointmass2d-smooth-m24.yaml \
#     --data.path data/pointmass2d-small
seed_everything: false
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 50000
  max_time: "00:06:00:00"
  val_check_interval: 2500
  check_val_every_n_epoch: null
  num_sanity_val_steps: 0
  log_every_n_steps: 25
  gradient_clip_val: 1.0
  default_root_dir: runs/smooth-m24
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      name: csv
  callbacks:
  - class_path: lightning.pytorch.callbacks.ModelCheckpoint
    init_args:
      save_top_k: 1
      monitor: val/valid_rate
      mode: max
  - class_path: lightning.pytorch.callbacks.LearningRateMonitor
    init_args:
      logging_interval: step
  - class_path: bflightning.training.LastCheckpoint
    init_args:
      every_n_steps: 250
  - class_path: bflightning.training.ExportPlanner
model:
  class_path: bflightning.training.FlowMatchingModule
  init_args:
    space:
      class_path: bflightning.training.PlanarSpace
      init_args:
        canonicalize: true
        map_mode: both
        reflect: true
        map_channels: [occupancy, sdf, sdf_dx, sdf_dy]
    base_width: 16
    map_width: 8
    cond_dim: 64
    activation: silu
    sigma: 0.5
    prior: bridge
    prior_correlation: smooth
    prior_length: 0.2
    output_modes: 24
    ot: context
    p_drop: 0.1
    pin_endpoints: false
    ema_decay: 0.995
    lr: 0.002
    warmup_steps: 200
    lr_schedule: cosine
    min_lr_ratio: 0.05
    val_candidates: 40
    val_steps: 5
    val_omega: 1.0
data:
  path: data/pointmass2d-small
  tasks_per_batch: 16
  trajectories_per_task: 8
  batches_per_epoch: 1000
  val_train_tasks: 8
  val_unseen_tasks: 8
