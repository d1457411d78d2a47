# BridgeFlow on PointMass2D, small tier: about 15 minutes on 2 CPU cores.
#   bf fit --config configs/pointmass2d.yaml
#   bf fit --config configs/pointmass2d.yaml --trainer.max_steps 500          # shorter
#   bf fit --config configs/pointmass2d.yaml --ckpt_path runs/pointmass2d/csv/version_0/checkpoints/last.ckpt
# A LightningCLI config: every key is an argument of lightning.pytorch.Trainer,
# bflightning.module.BridgeFlowModule or bflightning.datamodule.PlannerDataModule.
# The exported planner (EMA weights, self-describing) is written to <log dir>/planner.pt at the end;
# use it with: bf plan --checkpoint <log dir>/planner.pt --scene ... --start x,y --goal x,y
seed_everything: false
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 2000
  max_time: "00:00:20:00"      # hard stop; planner.pt is still exported
  val_check_interval: 250
  check_val_every_n_epoch: null
  num_sanity_val_steps: 0
  log_every_n_steps: 25
  gradient_clip_val: 1.0
  default_root_dir: runs/pointmass2d
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/pointmass2d
      name: csv
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        save_last: true
        save_top_k: 1
        monitor: val/valid_rate
        mode: max
    - class_path: lightning.pytorch.callbacks.LearningRateMonitor
      init_args:
        logging_interval: step
model:
  map_mode: both           # per-waypoint map features + global embedding
  sigma: 0.5
  prior: bridge
  ot: context
  p_drop: 0.1
  reflect: true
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
  path: data/pointmass2d-small   # bf generate --config configs/data/pointmass2d-small.yaml --out data/pointmass2d-small
  tasks_per_batch: 16
  trajectories_per_task: 8
  batches_per_epoch: 1000
  val_train_tasks: 16
  val_unseen_tasks: 16
