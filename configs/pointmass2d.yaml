# BridgeFlow on PointMass2D, small tier: Brownian-bridge prior, context-aware OT,
# canonicalization, map CFG.
# PointMass2D small tier: the same network (PlannerNet), data, batch, optimiser, CFG on the map
# and training budget (1000 steps) for every method of docs/results.md; methods differ only in
# the model keys and the space's canonicalize. Every key is an argument of lightning.pytorch.Trainer,
# the model class (with its task space) or bflightning.training.PlannerDataModule (LightningCLI).
#   bf fit --config configs/pointmass2d.yaml
#   bf fit --config configs/pointmass2d.yaml --resume runs/pointmass2d   # resume from the newest last.ckpt
# The exported planner (EMA weights, self-describing): runs/pointmass2d/csv/version_*/planner.pt
#   bf evaluate --checkpoint bridgeflow=<that file> --data data/pointmass2d-small --split train,unseen,se2
#   bf plan --checkpoint <that file> --scene fixtures/scenes/demo.json --start x,y --goal x,y
seed_everything: false
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 1000
  max_time: "00:01:30:00"
  val_check_interval: 500
  check_val_every_n_epoch: null
  num_sanity_val_steps: 0
  log_every_n_steps: 25
  gradient_clip_val: 1.0
  default_root_dir: runs/pointmass2d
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
      every_n_steps: 100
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
    ema_decay: 0.995
    lr: 0.002
    warmup_steps: 100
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
  val_train_tasks: 16
  val_unseen_tasks: 16
