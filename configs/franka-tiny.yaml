# Joint-space BridgeFlow for the Panda on the tiny fixture (fixtures/data/franka-tiny): CI smoke config.
#   bf fit --config configs/franka-tiny.yaml
# A LightningCLI config: the model and its task space are class_path/init_args.
seed_everything: false
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 100
  val_check_interval: 50
  check_val_every_n_epoch: null
  log_every_n_steps: 10
  enable_checkpointing: false  # last.ckpt comes from LastCheckpoint below
  default_root_dir: runs/franka-tiny
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      name: csv
  callbacks:
  - class_path: bflightning.training.LastCheckpoint
    init_args:
      every_n_steps: 50
  - class_path: bflightning.training.ExportPlanner
model:
  class_path: bflightning.training.FlowMatchingModule
  init_args:
    space:
      class_path: bflightning.training.JointSpace
      init_args:
        map_resolution: 32
        condition_on_limits: false
        canonicalize: true
    base_width: 16
    multipliers: [1, 2, 4]
    map_width: 8
    cond_dim: 64
    sigma: 0.3
    p_drop: 0.1
    ema_decay: 0.99
    lr: 0.001
    warmup_steps: 10
    val_candidates: 4
    val_steps: 5
    val_omega: 1.0
data:
  path: fixtures/data/franka-tiny
  tasks_per_batch: 3
  trajectories_per_task: 4
  batches_per_epoch: 50
  val_train_tasks: 1
  val_unseen_tasks: 3
