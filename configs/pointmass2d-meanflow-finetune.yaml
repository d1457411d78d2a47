# The average-velocity objective (issue 23) fine-tuned from the shipped planner
# fixtures/checkpoints/pointmass2d-long.pt (the cheaper route): the same network plus the
# step-length embedding, zero at the start, so step 0 plans exactly as the file does
# (init_from keeps the new embedding's zero initialisation). Constant, lower learning rate as
# configs/pointmass2d-reflow.yaml; map dropout and CFG stay (val_omega 1.0).
#   bf fit --config configs/pointmass2d-meanflow-finetune.yaml --data.path data/pointmass2d-small
#   OMP_NUM_THREADS=1 python benchmarks/learning_curve.py \
#     --config configs/pointmass2d-meanflow-finetune.yaml --out runs/meanflow-finetune \
#     --clock cpu --interval 600 --cpu-budget 7500 --tasks 32 --seed 0 [--resume]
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
  default_root_dir: runs/meanflow-finetune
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
    p_drop: 0.1
    pin_endpoints: false
    ema_decay: 0.995
    lr: 0.0005
    warmup_steps: 50
    lr_schedule: constant
    min_lr_ratio: 0.05
    val_candidates: 40
    val_steps: 2
    val_omega: 1.0
    objective: meanflow
    mean_fraction: 0.25
    init_from: fixtures/checkpoints/pointmass2d-long.pt
data:
  path: data/pointmass2d-small
  tasks_per_batch: 16
  trajectories_per_task: 8
  batches_per_epoch: 1000
  val_train_tasks: 8
  val_unseen_tasks: 8
