# The Panda on MotionBenchMaker-like worlds (issue 31, item 5): the arm's recipe of
# configs/franka.yaml (smooth prior, output_modes 6, per-waypoint sphere features, the sphere
# hinge) on the medium worlds tier (data/franka-worlds-medium: 1,000 worlds of five families,
# 100 held out, 40,000 experts; bf franka-generate --config configs/data/franka-worlds-medium.yaml).
#   bf fit --config configs/franka-worlds-finetune.yaml   # plain
# The learning-curve instrument's unseen split is the held-out worlds (their tasks are "eval"):
#   OMP_NUM_THREADS=1 python benchmarks/learning_curve.py --config configs/franka-worlds-finetune.yaml \
#     --out runs/franka-worlds-finetune --clock cpu --interval 1200 --cpu-budget 10800 --tasks 16 \
#     --candidates 16 --steps 2 10 [--resume]
# This one starts from the shipped tabletop planner's weights (init_from; same network and
# map settings): configs/franka-worlds.yaml is the same from scratch. Screen both at equal
# training CPU (1,200 s) on the instrument before the long run.
seed_everything: false
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 30000
  val_check_interval: 2500
  check_val_every_n_epoch: null
  num_sanity_val_steps: 0
  log_every_n_steps: 25
  gradient_clip_val: 1.0
  enable_checkpointing: false  # last.ckpt comes from LastCheckpoint below
  default_root_dir: runs/franka-worlds-finetune
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      name: csv
  callbacks:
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
      class_path: bflightning.training.JointSpace
      init_args:
        map_heights: [0.05, 0.15, 0.3, 0.5]
        map_size: 1.6
        map_resolution: 32
        condition_on_limits: true
        margin: 0.0
        canonicalize: true
        waypoint_features: true
    base_width: 16
    multipliers: [1, 2, 4]
    map_width: 8
    cond_dim: 64
    sigma: 0.3
    prior: bridge
    prior_correlation: smooth
    prior_length: 0.2
    ot: context
    p_drop: 0.1
    collision_weight: 0.05
    collision_clearance: 0.02
    output_modes: 6
    init_from: fixtures/checkpoints/franka-long.pt
    ema_decay: 0.995
    lr: 0.001
    warmup_steps: 200
    lr_schedule: cosine
    min_lr_ratio: 0.05
    val_candidates: 16
    val_steps: 10
    val_omega: 1.0
data:
  path: data/franka-worlds-medium
  tasks_per_batch: 8
  trajectories_per_task: 8
  batches_per_epoch: 1000
  val_train_tasks: 16
  val_unseen_tasks: 16
