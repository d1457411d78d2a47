# Joint-space BridgeFlow for the Panda on the small tier (data/franka-small, regenerate with
#   bf franka-generate --config configs/data/franka-small.yaml), trainable on 2 CPU cores:
#   bf fit --config configs/franka-small.yaml
#   bf fit --config configs/franka-small.yaml --model.init_args.space.init_args.condition_on_limits false   (no limit input)
# Limit-aware (condition_on_limits: true), as the shipped fixtures/checkpoints/franka-small.pt that this
# config made (its file: condition_on_limits true, 2,000 steps, the network and sampler settings below).
# Everything the run writes goes under trainer.default_root_dir (the logger's save_dir follows it).
# Training tasks start in region A only; validation plans held-out A tasks (val/train/*) and
# tasks starting in B, C, D (val/eval/*, zero-shot transfer). Measurements: docs/franka.md.
seed_everything: false
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 2000
  val_check_interval: 1000
  check_val_every_n_epoch: null
  log_every_n_steps: 25
  enable_checkpointing: false  # last.ckpt comes from LastCheckpoint below
  default_root_dir: runs/franka
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      name: csv
  callbacks:
  - class_path: bflightning.training.LastCheckpoint
    init_args:
      every_n_steps: 100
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
    base_width: 16
    multipliers: [1, 2, 4]
    map_width: 8
    cond_dim: 64
    sigma: 0.3
    ot: context
    p_drop: 0.1
    ema_decay: 0.995
    lr: 0.001
    warmup_steps: 100
    val_candidates: 16
    val_steps: 10
    val_omega: 1.0
data:
  path: data/franka-small
  tasks_per_batch: 8
  trajectories_per_task: 8
  batches_per_epoch: 500
  val_train_tasks: 6
  val_unseen_tasks: 36
