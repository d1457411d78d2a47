"""The pre-``training/`` constructors, as thin translations onto the one set of classes.

``BridgeFlowModule(...)`` (2D flow), ``DiffusionModule2D(...)`` (2D MPD), ``FrankaModule(...)``
(arm flow) and ``FrankaDiffusionModule(...)`` (arm MPD) take the flat keyword arguments and the
per-robot defaults the old classes had, and return a
:class:`~bflightning.training.flow.FlowMatchingModule` or
:class:`~bflightning.training.diffusion.DiffusionModule` on a :class:`PlanarSpace` or
:class:`JointSpace`. New code builds those directly; these keep the callers of the old names
(tests, scripts, notebooks) working. ``PlannerDataModule2D`` / ``FrankaDataModule`` likewise.
"""

from __future__ import annotations

from bflightning.training.data import PlannerDataModule
from bflightning.training.diffusion import DiffusionModule
from bflightning.training.flow import FlowMatchingModule
from bflightning.training.spaces import JointSpace, PlanarSpace

__all__ = ["BridgeFlowModule", "DiffusionModule2D", "FrankaModule", "FrankaDiffusionModule",
           "PlannerDataModule2D", "FrankaDataModule"]


def BridgeFlowModule(n_waypoints: int = 64, base_width: int = 32,  # noqa: N802 - the old class
                     multipliers=(1, 2, 4), map_mode: str = "both", map_features: int = 16,
                     map_width: int = 32, cond_dim: int = 128,
                     map_channels=("occupancy", "sdf"), map_size: float = 3.0,
                     map_resolution: int = 64, sigma: float = 0.5, prior: str = "bridge",
                     ot: str = "context", p_drop: float = 0.1, reflect: bool = True,
                     pin_endpoints: bool = False, canonicalize: bool = True, lr: float = 1e-3,
                     weight_decay: float = 0.0, warmup_steps: int = 200,
                     lr_schedule: str = "cosine", min_lr_ratio: float = 0.1,
                     ema_decay: float = 0.999, val_candidates: int = 40, val_steps: int = 5,
                     val_omega: float | None = 1.0, val_seed: int = 0,
                     val_pin_endpoints: bool = True, seed: int = 0) -> FlowMatchingModule:
    """The 2D flow planner (old ``bflightning.module.BridgeFlowModule`` arguments)."""
    space = PlanarSpace(canonicalize=canonicalize, map_channels=tuple(map_channels),
                        map_size=map_size, map_resolution=map_resolution, map_mode=map_mode,
                        map_features=map_features, reflect=reflect)
    return FlowMatchingModule(space, n_waypoints, base_width, multipliers, map_width, cond_dim,
                              sigma, prior, ot, p_drop, pin_endpoints, lr, weight_decay,
                              warmup_steps, lr_schedule, min_lr_ratio, ema_decay, val_candidates,
                              val_steps, val_omega, val_pin_endpoints, val_seed, seed)


def DiffusionModule2D(n_waypoints: int = 64, base_width: int = 32,  # noqa: N802
                      multipliers=(1, 2, 4), map_mode: str = "both", map_features: int = 16,
                      map_width: int = 32, cond_dim: int = 128,
                      map_channels=("occupancy", "sdf"), map_size: float = 3.0,
                      map_resolution: int = 64, p_drop: float = 0.1, reflect: bool = True,
                      diffusion_steps: int = 100, beta_schedule: str = "cosine",
                      cost_guidance: bool = True, collision_weight: float = 1.0,
                      smooth_weight: float = 0.05, guide_steps: int = 2, guide_lr: float = 0.01,
                      max_step: float = 0.02, lr: float = 1e-3, weight_decay: float = 0.0,
                      warmup_steps: int = 200, lr_schedule: str = "cosine",
                      min_lr_ratio: float = 0.1, ema_decay: float = 0.999,
                      val_candidates: int = 40, val_steps: int = 15,
                      val_omega: float | None = 1.0, val_seed: int = 0,
                      canonicalize: bool = True, seed: int = 0) -> DiffusionModule:
    """The 2D MPD baseline (old ``bflightning.diffusion.DiffusionModule`` arguments)."""
    space = PlanarSpace(canonicalize=canonicalize, map_channels=tuple(map_channels),
                        map_size=map_size, map_resolution=map_resolution, map_mode=map_mode,
                        map_features=map_features, reflect=reflect)
    return DiffusionModule(space, n_waypoints, base_width, multipliers, map_width, cond_dim,
                           diffusion_steps, beta_schedule, True, True, cost_guidance,
                           collision_weight, smooth_weight, guide_steps, guide_lr, max_step, 0.02,
                           p_drop, lr, weight_decay, warmup_steps, lr_schedule, min_lr_ratio,
                           ema_decay, val_candidates, val_steps, val_omega, val_seed, seed)


def FrankaModule(n_waypoints: int = 64, base_width: int = 32,  # noqa: N802 - the old class
                 multipliers=(1, 2, 4), map_width: int = 16, cond_dim: int = 128,
                 map_heights=(0.05, 0.15, 0.3, 0.5), map_size: float = 1.6,
                 map_resolution: int = 32, condition_on_limits: bool = False,
                 sigma: float = 0.3, ot: str = "context", prior: str = "bridge",
                 canonicalize: bool = True, p_drop: float = 0.1, lr: float = 1e-3,
                 weight_decay: float = 0.0, warmup_steps: int = 100, ema_decay: float = 0.995,
                 val_candidates: int = 16, val_steps: int = 10, val_omega: float | None = 1.0,
                 val_margin: float = 0.0, val_seed: int = 0, lr_schedule: str = "cosine",
                 min_lr_ratio: float = 0.1, seed: int = 0) -> FlowMatchingModule:
    """The arm's flow planner (old ``bflightning.franka.module.FrankaModule`` arguments)."""
    space = JointSpace(canonicalize=canonicalize, map_heights=tuple(map_heights),
                       map_size=map_size, map_resolution=map_resolution,
                       condition_on_limits=condition_on_limits, margin=val_margin)
    return FlowMatchingModule(space, n_waypoints, base_width, multipliers, map_width, cond_dim,
                              sigma, prior, ot, p_drop, False, lr, weight_decay, warmup_steps,
                              lr_schedule, min_lr_ratio, ema_decay, val_candidates, val_steps,
                              val_omega, True, val_seed, seed)


def FrankaDiffusionModule(n_waypoints: int = 64, base_width: int = 32,  # noqa: N802
                          multipliers=(1, 2, 4), map_width: int = 16, cond_dim: int = 128,
                          map_heights=(0.05, 0.15, 0.3, 0.5), map_size: float = 1.6,
                          map_resolution: int = 32, condition_on_limits: bool = False,
                          canonicalize: bool = False, diffusion_steps: int = 100,
                          beta_schedule: str = "cosine", cost_guidance: bool = True,
                          limit_weight: float = 10.0, smooth_weight: float = 0.05,
                          guide_steps: int = 2, guide_lr: float = 0.01, max_step: float = 0.05,
                          limit_clearance: float = 0.02, clip_x0: bool = True,
                          normalize: bool = True, p_drop: float = 0.1, lr: float = 1e-3,
                          weight_decay: float = 0.0, warmup_steps: int = 100,
                          ema_decay: float = 0.995, val_candidates: int = 16,
                          val_steps: int = 15, val_omega: float | None = 1.0,
                          val_margin: float = 0.0, val_seed: int = 0,
                          lr_schedule: str = "cosine", min_lr_ratio: float = 0.1,
                          seed: int = 0) -> DiffusionModule:
    """The arm's MPD baseline (old ``bflightning.franka.diffusion.FrankaDiffusionModule``
    arguments)."""
    space = JointSpace(canonicalize=canonicalize, map_heights=tuple(map_heights),
                       map_size=map_size, map_resolution=map_resolution,
                       condition_on_limits=condition_on_limits, margin=val_margin)
    return DiffusionModule(space, n_waypoints, base_width, multipliers, map_width, cond_dim,
                           diffusion_steps, beta_schedule, normalize, clip_x0, cost_guidance,
                           limit_weight, smooth_weight, guide_steps, guide_lr, max_step,
                           limit_clearance, p_drop, lr, weight_decay, warmup_steps, lr_schedule,
                           min_lr_ratio, ema_decay, val_candidates, val_steps, val_omega,
                           val_seed, seed)


def PlannerDataModule2D(path: str = "fixtures/data/pointmass2d-tiny",  # noqa: N802
                        tasks_per_batch: int = 16, trajectories_per_task: int = 16,
                        batches_per_epoch: int = 500, val_train_tasks: int = 16,
                        val_unseen_tasks: int = 16, map_size: float = 3.0,
                        map_resolution: int = 64, map_channels=("occupancy", "sdf"),
                        seed: int = 0, num_workers: int = 0,
                        canonicalize: bool = True) -> PlannerDataModule:
    """The 2D DataModule (old ``bflightning.datamodule.PlannerDataModule`` arguments)."""
    space = PlanarSpace(canonicalize=canonicalize, map_channels=tuple(map_channels),
                        map_size=map_size, map_resolution=map_resolution)
    return PlannerDataModule(path, tasks_per_batch, trajectories_per_task, batches_per_epoch,
                             val_train_tasks, val_unseen_tasks, seed, num_workers, space)


def FrankaDataModule(path: str = "fixtures/data/franka-tiny",  # noqa: N802 - the old class
                     tasks_per_batch: int = 8, trajectories_per_task: int = 8,
                     batches_per_epoch: int = 200, val_train_tasks: int = 6,
                     val_eval_tasks: int = 12, map_size: float = 1.6, map_resolution: int = 32,
                     map_heights=(0.05, 0.15, 0.3, 0.5), map_frame: str = "canon",
                     seed: int = 0, num_workers: int = 0) -> PlannerDataModule:
    """The arm's DataModule (old ``bflightning.franka.datamodule.FrankaDataModule`` arguments;
    ``map_frame`` "canon"/"world" is the space's ``canonicalize`` True/False)."""
    if map_frame not in ("canon", "world"):
        raise ValueError(f"map_frame must be 'canon' or 'world', got {map_frame!r}")
    space = JointSpace(canonicalize=map_frame == "canon", map_heights=tuple(map_heights),
                       map_size=map_size, map_resolution=map_resolution)
    return PlannerDataModule(path, tasks_per_batch, trajectories_per_task, batches_per_epoch,
                             val_train_tasks, val_eval_tasks, seed, num_workers, space)
