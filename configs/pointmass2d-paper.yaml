# BridgeFlow on PointMass2D at paper scale, data-parallel (DDP) across GPUs and nodes.
#   bf fit --config configs/pointmass2d-paper.yaml --trainer.devices 8 --trainer.num_nodes 2
# Each DDP rank draws its own task batches (PlannerDataModule seeds its sampler by rank; bf fit switches
# Lightning's distributed sampler off). On a CPU machine it also runs (gloo):
#   bf fit --config configs/pointmass2d-paper.yaml --trainer.accelerator cpu --trainer.devices 2
seed_everything: false
trainer:
  accelerator: auto
  strategy: ddp
  devices: auto
  num_nodes: 1
  use_distributed_sampler: false
  precision: 32-true
  max_steps: 100000
  val_check_interval: 2000
  check_val_every_n_epoch: null
  num_sanity_val_steps: 0
  log_every_n_steps: 50
  gradient_clip_val: 1.0
  default_root_dir: runs/pointmass2d-paper
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      name: csv
  callbacks:
  - class_path: lightning.pytorch.callbacks.ModelCheckpoint
    init_args:
      save_top_k: 3
      monitor: val/valid_rate
      mode: max
  - class_path: lightning.pytorch.callbacks.LearningRateMonitor
    init_args:
      logging_interval: step
  - class_path: bflightning.training.LastCheckpoint
    init_args:
      every_n_steps: 1000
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
    sigma: 0.5
    prior: bridge
    ot: context
    p_drop: 0.1
    pin_endpoints: false
    ema_decay: 0.999
    lr: 0.001
    warmup_steps: 1000
    lr_schedule: cosine
    min_lr_ratio: 0.05
    val_candidates: 40
    val_steps: 5
    val_omega: 1.0
data:
  path: data/pointmass2d-paper
  tasks_per_batch: 32
  trajectories_per_task: 16
  batches_per_epoch: 5000
  val_train_tasks: 64
  val_unseen_tasks: 64
  num_workers: 2
