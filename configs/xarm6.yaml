# Joint-space BridgeFlow for the 6-DoF xArm6 (robot: xarm6) with the arm's recipe: the model
# section of configs/franka-long.yaml unchanged (a smooth bridge prior, the scene read at every
# waypoint, the sphere model's collision hinge, a smooth output, limit-aware) on the xArm6's
# training tier (data/xarm6-medium: 32 scenes, 1,536 training tasks from region A, 96 held-out
# A tasks, 288 tasks from B, C, D):
#   bf franka-generate --config configs/data/xarm6-medium.yaml --workers 2
#   bf fit --config configs/xarm6.yaml
# Smoke test on the tiny tier (configs/data/xarm6-tiny.yaml):
#   bf fit --config configs/xarm6.yaml --data.path data/xarm6-tiny --trainer.fast_dev_run true
# (checkpoints every 250 steps; the exported planner: runs/xarm6/csv/version_*/franka-planner.pt)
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
  default_root_dir: runs/xarm6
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
        robot: xarm6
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
    ema_decay: 0.995
    lr: 0.001
    warmup_steps: 200
    lr_schedule: cosine
    min_lr_ratio: 0.05
    val_candidates: 16
    val_steps: 10
    val_omega: 1.0
data:
  path: data/xarm6-medium
  tasks_per_batch: 8
  trajectories_per_task: 8
  batches_per_epoch: 1000
  val_train_tasks: 16
  val_unseen_tasks: 16
