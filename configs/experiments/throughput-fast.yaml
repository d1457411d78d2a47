# Throughput experiment (docs/training.md, benchmarks/train_throughput.py): the narrow network of
# throughput-narrow.yaml (0.46 M parameters), bfloat16 autocast (trainer.precision bf16-mixed: convs
# and matmuls in bf16 with float32 weights, canonicalization stays float64), and 8 tasks x 16
# trajectories per batch (the same 128 samples per step, half the map encodings).
# Recipe quality not yet measured on the learning curve.
#   bf fit --config configs/experiments/throughput-fast.yaml
seed_everything: false
trainer:
  accelerator: cpu
  devices: 1
  precision: bf16-mixed
  max_steps: 1000
  max_time: "00:01:30:00"
  val_check_interval: 500
  check_val_every_n_epoch: null
  num_sanity_val_steps: 0
  log_every_n_steps: 25
  gradient_clip_val: 1.0
  default_root_dir: runs/throughput-fast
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
    base_width: 16
    cond_dim: 64
    map_width: 16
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
  tasks_per_batch: 8
  trajectories_per_task: 16
  batches_per_epoch: 1000
  val_train_tasks: 16
  val_unseen_tasks: 16
