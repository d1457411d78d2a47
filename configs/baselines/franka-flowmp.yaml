# FlowMP-style baseline for the Panda (issue 6, docs/results.md §5): plain flow matching from a
# standard-Gaussian prior (x0 = eps, start and goal in-painted as the end waypoints), NO OT, and NO
# canonicalization: the network sees raw joint angles, the world start and goal and the top-down
# map of the fixed robot-base frame (space canonicalize: false), like the paper's world-frame FlowMP.
# Everything else (network, data, CFG, EMA, 2000 steps) as configs/franka-small.yaml.
#   bf fit --config configs/baselines/franka-flowmp.yaml
# Exported planner: runs/baselines/franka-flowmp/csv/version_*/franka-planner.pt
# (bflightning.evaluation.franka.evaluate_planner plans it in the world frame from its settings).
seed_everything: false
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 2000
  val_check_interval: 1000
  check_val_every_n_epoch: null
  log_every_n_steps: 25
  enable_checkpointing: false  # last.ckpt comes from LastCheckpoint below
  default_root_dir: runs/baselines/franka-flowmp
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
  class_path: bflightning.training.FlowMatchingModule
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
    sigma: 0.3
    ot: none
    prior: gaussian
    p_drop: 0.1
    ema_decay: 0.995
    lr: 0.001
    warmup_steps: 100
    val_candidates: 16
    val_steps: 10
    val_omega: 1.0
data:
  path: data/franka-small
  tasks_per_batch: 8
  trajectories_per_task: 8
  batches_per_epoch: 500
  val_train_tasks: 6
  val_unseen_tasks: 36
