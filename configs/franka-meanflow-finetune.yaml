# The average-velocity objective (issue 23) on the arm: fine-tuned from the shipped
# fixtures/checkpoints/franka-long.pt (the file of 32d2ebe) with the recipe of
# configs/franka-long.yaml (the same code as the 2D fine-tune, configs/pointmass2d-meanflow-finetune.yaml):
# the step-length embedding starts at zero, so step 0 plans exactly as the file does; constant,
# lower learning rate; map dropout and CFG stay (val_omega 1.0). On the learning-curve instrument
# at 1, 2 and 10 Euler steps (docs/franka.md, "The average velocity on the arm"):
#   bf fit --config configs/franka-meanflow-finetune.yaml
#   OMP_NUM_THREADS=1 python benchmarks/learning_curve.py --config configs/franka-meanflow-finetune.yaml \
#     --out runs/franka-meanflow-finetune --clock cpu --interval 600 --cpu-budget 1800 --tasks 16 \
#     --candidates 16 --steps 1 2 10 [--resume]
# (data/franka-medium: bf franka-generate --config configs/data/franka-medium.yaml --workers 2)
seed_everything: false
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 20000
  val_check_interval: 2500
  check_val_every_n_epoch: null
  num_sanity_val_steps: 0
  log_every_n_steps: 25
  gradient_clip_val: 1.0
  enable_checkpointing: false  # last.ckpt comes from LastCheckpoint below
  default_root_dir: runs/franka-meanflow-finetune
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
    collision_weight: 0.0  # meanflow trains without the hinge (no clean-trajectory prediction of one step)
    collision_clearance: 0.02
    output_modes: 6
    ema_decay: 0.995
    lr: 0.0005
    warmup_steps: 50
    lr_schedule: constant
    min_lr_ratio: 0.05
    val_candidates: 16
    val_steps: 10
    val_omega: 1.0
    objective: meanflow
    mean_fraction: 0.25
    init_from: fixtures/checkpoints/franka-long.pt
data:
  path: data/franka-medium
  tasks_per_batch: 8
  trajectories_per_task: 8
  batches_per_epoch: 1000
  val_train_tasks: 16
  val_unseen_tasks: 16
