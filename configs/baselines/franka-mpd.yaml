# MPD-style baseline for the Panda (issue 6, docs/results.md §5): DDPM epsilon-prediction on
# the same FrankaNet (T = 100, cosine schedule), DDIM sampling with the start and goal in-painted,
# CFG on the map, and cost guidance on the sphere model's collision hinge + smoothness, joint
# limits as a hard projection (since 47949a7; the small-tier table of docs/results.md was measured
# before, with limits + smoothness only); cost_guidance: false is the MPD prior. World frame like
# the paper's MPD: no canonicalization, world maps (space canonicalize: false).
# Everything else (network, data, EMA, 2000 steps) as configs/franka-small.yaml.
#   bf fit --config configs/baselines/franka-mpd.yaml
# Exported planner: runs/baselines/franka-mpd/csv/version_*/franka-planner.pt
seed_everything: false
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 2000
  val_check_interval: 1000
  check_val_every_n_epoch: null
  log_every_n_steps: 25
  enable_checkpointing: false  # last.ckpt comes from LastCheckpoint below
  default_root_dir: runs/baselines/franka-mpd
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
  class_path: bflightning.training.DiffusionModule
  init_args:
    space:
      class_path: bflightning.training.JointSpace
      init_args:
        map_heights: [0.05, 0.15, 0.3, 0.5]
        map_size: 1.6
        map_resolution: 32
        condition_on_limits: false
        canonicalize: false
        margin: 0.0
    base_width: 16
    multipliers: [1, 2, 4]
    map_width: 8
    cond_dim: 64
    diffusion_steps: 100
    beta_schedule: cosine
    cost_guidance: true
    cost_weight: 10.0
    smooth_weight: 0.05
    guide_steps: 2
    guide_lr: 0.01
    max_step: 0.05
    clearance: 0.02
    clip_x0: true
    normalize: true
    p_drop: 0.1
    ema_decay: 0.995
    lr: 0.001
    warmup_steps: 100
    val_candidates: 16
    val_steps: 15
    val_omega: 1.0
data:
  path: data/franka-small
  tasks_per_batch: 8
  trajectories_per_task: 8
  batches_per_epoch: 500
  val_train_tasks: 6
  val_unseen_tasks: 36
