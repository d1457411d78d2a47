# BridgeFlow on PointMass2D, small tier: reflow of the shipped default planner (issue 11, the
# 2-step lever; docs/training.md, "Reflow"). The student starts from the teacher's weights
# (init_from) and regresses the straight path from each prior sample to the teacher's own 5-step
# plan of it (teacher; the teacher plans with its shipped settings: omega 2, time grid 0.65), so
# the guidance is distilled into the map-conditioned branch (p_drop 0, planned at omega 1: one
# network pass per step) and the paths straighten for 2 steps. Otherwise the long run's recipe.
# The shipped fixtures/checkpoints/pointmass2d-reflow.pt added teacher_keep: clear and a cosine
# learning rate (its manifest has the command). Run from the repository root (the paths):
#   bf fit --config configs/pointmass2d-reflow.yaml --data.path data/pointmass2d-small   # plain
#   OMP_NUM_THREADS=1 python benchmarks/learning_curve.py --config configs/pointmass2d-reflow.yaml \
#     --out runs/reflow --clock cpu --interval 300 --cpu-budget 1500 --tasks 32 --seed 0 [--resume]
seed_everything: false
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 20000
  max_time: "00:06:00:00"
  val_check_interval: 2500
  check_val_every_n_epoch: null
  num_sanity_val_steps: 0
  log_every_n_steps: 25
  gradient_clip_val: 1.0
  default_root_dir: runs/reflow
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
      every_n_steps: 250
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
        map_channels: [occupancy, sdf, sdf_dx, sdf_dy]
    base_width: 16
    map_width: 8
    cond_dim: 64
    activation: silu
    sigma: 0.5
    prior: bridge
    prior_correlation: walk
    ot: context
    p_drop: 0.0
    pin_endpoints: false
    ema_decay: 0.995
    lr: 0.0005
    warmup_steps: 50
    lr_schedule: constant
    min_lr_ratio: 0.05
    val_candidates: 40
    val_steps: 5
    val_omega: 1.0
    init_from: fixtures/checkpoints/pointmass2d-long.pt
    teacher: fixtures/checkpoints/pointmass2d-long.pt
    teacher_steps: 5
data:
  path: data/pointmass2d-small
  tasks_per_batch: 32
  trajectories_per_task: 8
  batches_per_epoch: 1000
  val_train_tasks: 8
  val_unseen_tasks: 8
