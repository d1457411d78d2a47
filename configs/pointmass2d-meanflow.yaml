# BridgeFlow with the average-velocity objective (issue 23; docs/method.md, Sec. 5.2), from
# scratch: the recipe of configs/pointmass2d-long.yaml (walk prior, sdf-gradient channels, the
# FlowMP-sized network, context OT, map dropout), the network told each step's length
# (interval_cond) and trained on u = v + h d/dt u for a quarter of the pairs; the exported
# planner steps with the average velocity (average_velocity), validated at 2 steps.
#   bf fit --config configs/pointmass2d-meanflow.yaml --data.path data/pointmass2d-small
#   OMP_NUM_THREADS=1 python benchmarks/learning_curve.py --config configs/pointmass2d-meanflow.yaml \
#     --out runs/meanflow --clock cpu --interval 600 --cpu-budget 7500 --tasks 32 --seed 0 [--resume]
# About 2.3x the CPU per step of the plain objective (one jvp; docs/training.md, "The average
# velocity").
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
  default_root_dir: runs/meanflow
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
    prior_correlation: walk
    ot: context
    p_drop: 0.1
    pin_endpoints: false
    ema_decay: 0.995
    lr: 0.002
    warmup_steps: 200
    lr_schedule: cosine
    min_lr_ratio: 0.05
    val_candidates: 40
    val_steps: 2
    val_omega: 1.0
    objective: meanflow
    mean_fraction: 0.25
data:
  path: data/pointmass2d-small
  tasks_per_batch: 16
  trajectories_per_task: 8
  batches_per_epoch: 1000
  val_train_tasks: 8
  val_unseen_tasks: 8
