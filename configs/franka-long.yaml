# Joint-space BridgeFlow for the Panda on the medium tier (data/franka-medium: 32 scenes, 1,536
# training tasks from region A, 96 held-out A tasks, 288 tasks from B, C, D; regenerate with
#   bf franka-generate --config configs/data/franka-medium.yaml --workers 2):
# the arm's long run, with the recipe of docs/franka.md ("The arm's recipe"):
# - a smooth bridge prior (prior_correlation smooth, length 0.2 of the trajectory): the prior's
#   noise has no waypoint-to-waypoint jitter, so neither have the flow's targets nor its plans
#   (independent noise per waypoint left the old planner's plans ~85x rougher than the experts');
# - the scene read at every waypoint (waypoint_features: per-link sphere distances to the
#   obstacles and the table, the end effector, a soft potential's joint-space gradient, all in
#   the canonical frame) besides the global map embedding;
# - the sphere model's collision hinge on the predicted clean trajectory (collision_weight 0.05);
# - a smooth output (output_modes 6): the network's velocity is a sum of the first 6 sine modes
#   along the waypoints, so plans have no waypoint-to-waypoint jitter of the network's own
#   (docs/franka.md, "A smooth output"; the first long run, without it, is its control);
# - limit-aware (condition_on_limits), as every shipped arm planner.
# Cosine schedule over 30,000 steps (about 3 CPU hours at ~0.35 CPU s per step on one thread);
# resumable, meant to be resumed across sessions:
#   bf fit --config configs/franka-long.yaml   # plain (data/franka-medium)
#   OMP_NUM_THREADS=1 python benchmarks/learning_curve.py --config configs/franka-long.yaml \
#     --out runs/franka-long --clock cpu --interval 900 --tasks 16 --candidates 16 --steps 2 10 \
#     [--resume]
# (checkpoints every 250 steps; the exported planner: runs/franka-long/csv/version_*/franka-planner.pt)
seed_everything: false
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 30000
  val_check_interval: 2500
  check_val_every_n_epoch: null
  num_sanity_val_steps: 0
  log_every_n_steps: 25
  gradient_clip_val: 1.0
  enable_checkpointing: false  # last.ckpt comes from LastCheckpoint below
  default_root_dir: runs/franka-long
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      name: csv
  callbacks:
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
      class_path: bflightning.training.JointSpace
      init_args:
        map_heights: [0.05, 0.15, 0.3, 0.5]
        map_size: 1.6
        map_resolution: 32
        condition_on_limits: true
        margin: 0.0
        canonicalize: true
        waypoint_features: true
    base_width: 16
    multipliers: [1, 2, 4]
    map_width: 8
    cond_dim: 64
    sigma: 0.3
    prior: bridge
    prior_correlation: smooth
    prior_length: 0.2
    ot: context
    p_drop: 0.1
    collision_weight: 0.05
    collision_clearance: 0.02
    output_modes: 6
    ema_decay: 0.995
    lr: 0.001
    warmup_steps: 200
    lr_schedule: cosine
    min_lr_ratio: 0.05
    val_candidates: 16
    val_steps: 10
    val_omega: 1.0
data:
  path: data/franka-medium
  tasks_per_batch: 8
  trajectories_per_task: 8
  batches_per_epoch: 1000
  val_train_tasks: 16
  val_unseen_tasks: 16
