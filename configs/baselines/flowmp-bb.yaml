# FlowMP + BB prior: Brownian-bridge prior, no OT.
# PointMass2D small tier, the same network, data, map conditioning and CFG as
# configs/pointmass2d.yaml (only the model keys below differ).
#   bf fit --config configs/baselines/flowmp-bb.yaml
# The exported planner is written to runs/baselines/flowmp-bb/csv/version_*/planner.pt;
#   bf evaluate --checkpoint flowmp-bb=<that file> --data data/pointmass2d-small --split train,unseen,se2
# Frames: PlannerNet sees canonical inputs only (BridgeFlowModule(canonicalize=False) raises), so
# this baseline runs in the task's canonical frame and is SE(2)-equivariant by construction,
# unlike the paper's FlowMP (world frame). See docs/results.md.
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
  default_root_dir: runs/baselines/flowmp-bb
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/baselines/flowmp-bb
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
  ot: none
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
