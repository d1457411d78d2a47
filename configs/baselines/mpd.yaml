# MPD-style diffusion baseline: DDPM (epsilon-prediction), DDIM sampling with endpoint in-painting
# and cost guidance (SDF hinge + smoothness, clipped), no canonicalization.
# PointMass2D small tier: the same network (PlannerNet), data, batch, optimiser, CFG on the map
# and training budget (1000 steps) for every method of docs/results.md; methods differ only in
# the model keys and data.canonicalize. Every key is an argument of lightning.pytorch.Trainer,
# the model class or bflightning.datamodule.PlannerDataModule (LightningCLI).
#   bf fit --config configs/baselines/mpd.yaml
#   bf fit --config configs/baselines/mpd.yaml --ckpt_path runs/baselines/mpd/csv/version_0/checkpoints/last.ckpt   # resume
# The exported planner (EMA weights, self-describing): runs/baselines/mpd/csv/version_*/planner.pt
#   bf evaluate --checkpoint mpd=<that file> --data data/pointmass2d-small --split train,unseen,se2
#   bf plan --checkpoint <that file> --scene fixtures/scenes/demo.json --start x,y --goal x,y
seed_everything: false
trainer:
  accelerator: cpu
  devices: 1
  max_steps: 1000          # the CPU budget of every method in docs/results.md (same for all)
  max_time: "00:01:30:00"  # a guard only; planner.pt is still exported when it stops a run
  val_check_interval: 500
  check_val_every_n_epoch: null
  num_sanity_val_steps: 0
  log_every_n_steps: 25
  gradient_clip_val: 1.0
  default_root_dir: runs/baselines/mpd
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/baselines/mpd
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
  class_path: bflightning.diffusion.DiffusionModule
  init_args:
    map_mode: both           # the same network and map conditioning as BridgeFlow
    p_drop: 0.1
    reflect: true
    diffusion_steps: 100     # DDPM training steps T; sampling uses DDIM sub-sequences (5/10/15)
    beta_schedule: cosine
    cost_guidance: true      # SDF-hinge collision + smoothness guidance during sampling
    collision_weight: 1.0
    smooth_weight: 0.05
    guide_steps: 2
    guide_lr: 0.01
    max_step: 0.02           # gradient clipping: longest guidance step of a waypoint (world units)
    ema_decay: 0.995
    lr: 0.002
    warmup_steps: 100
    lr_schedule: cosine
    min_lr_ratio: 0.05
    val_candidates: 40
    val_steps: 15
    val_omega: 1.0
data:
  path: data/pointmass2d-small   # bf generate --config configs/data/pointmass2d-small.yaml --out data/pointmass2d-small
  canonicalize: false            # the network's frame (linked into the model): one fixed world frame, the task's start and goal as network inputs (not equivariant)
  tasks_per_batch: 16
  trajectories_per_task: 8
  batches_per_epoch: 1000
  val_train_tasks: 16
  val_unseen_tasks: 16
