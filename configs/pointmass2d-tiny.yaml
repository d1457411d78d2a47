# BridgeFlow on the tiny PointMass2D fixture (fixtures/data/pointmass2d-tiny): the CI smoke config.
#   bf fit --config configs/pointmass2d-tiny.yaml
# A LightningCLI config: every key is an argument of lightning.pytorch.Trainer,
# bflightning.training.FlowMatchingModule (with its task space) or bflightning.training.PlannerDataModule.
seed_everything: false
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 200
  val_check_interval: 100
  check_val_every_n_epoch: null
  log_every_n_steps: 10
  enable_checkpointing: false  # last.ckpt comes from LastCheckpoint below
  default_root_dir: runs/pointmass2d-tiny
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
      class_path: bflightning.training.PlanarSpace
      init_args:
        canonicalize: true
        reflect: true
    sigma: 0.5
    p_drop: 0.1
    ema_decay: 0.99
    lr: 0.001
    warmup_steps: 20
    val_candidates: 8
    val_steps: 5
    val_omega: 1.0
data:
  path: fixtures/data/pointmass2d-tiny
  tasks_per_batch: 8
  trajectories_per_task: 8
  batches_per_epoch: 100
  val_train_tasks: 4
  val_unseen_tasks: 4
