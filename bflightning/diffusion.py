"""MPD-style diffusion baseline on the same network, data and map conditioning as BridgeFlow.

Motion Planning Diffusion (Carvalho et al.) as the paper compares against it, on
:class:`bflightning.nets.PlannerNet` with classifier-free guidance on the canonical map (the
paper gave every baseline its CFG conditioning, for fairness):

- **training**: DDPM with epsilon-prediction. For canonical expert trajectories ``x0`` (Eq. (10)
  of docs/method.md), a diffusion step ``k ~ U{0..T-1}`` and ``eps ~ N(0, I)``,
  ``x_k = sqrt(abar_k) x0 + sqrt(1 - abar_k) eps`` with the two end waypoints in-painted (set to
  the clean start and goal); the network, fed ``t = (k + 1) / T``, regresses ``eps`` on the
  interior waypoints. The map is dropped (null embedding) with probability ``p_drop``.
- **sampling**: deterministic DDIM (eta = 0) on ``steps`` of the ``T`` training steps, the
  predicted clean trajectory clipped to the map window (MPD's clip to its data range), endpoints
  in-painted after every update, CFG by :func:`bflightning.cfg.guided_velocity` applied to the
  predicted noise, and **cost guidance** after every DDIM update: ``guide_steps`` gradient steps
  on ``collision_weight * collision_cost + smooth_weight * smoothness_cost`` of the world-frame
  trajectory, each waypoint's step clipped to ``max_step`` (gradient clipping).
  ``collision_cost`` is a hinge on :func:`bflightning.scene.signed_distance` of the same
  :class:`bfref.scene.Scene2D` geometry the metrics use; ``mpd-prior`` is the same sampler
  without cost guidance.

Frames: ``canonicalize=True`` (the default) runs everything in the task's canonical frame, so the
sampler is SE(2)-equivariant by construction; ``canonicalize=False`` is the paper's MPD, in one
fixed world frame (:mod:`bflightning.frames`) with the task's endpoints as an input of the network
(``configs/baselines/mpd.yaml``).

Training: ``bf fit --config configs/baselines/mpd.yaml`` (the config names
``model.class_path: bflightning.diffusion.DiffusionModule``), or equivalently
``python -m bflightning.diffusion --config configs/baselines/mpd.yaml``. The sampler is
:class:`bflightning.planners.DiffusionPlanner`; the exported ``planner.pt`` is read by
:func:`bflightning.planners.load`.
"""

from __future__ import annotations

import inspect

import torch

from bflightning.module import BridgeFlowModule, frame_batch, reflect_batch
from bflightning.planners.diffusion import alphas_cumprod
from bflightning.planners.settings import SCHEDULES
from bflightning.tasks import inpaint

__all__ = ["DiffusionModule", "run_cli"]


class DiffusionModule(BridgeFlowModule):
    """DDPM training (epsilon-prediction) of :class:`PlannerNet` on canonical expert trajectories.

    Reuses :class:`~bflightning.module.BridgeFlowModule` for the network, the EMA, the optimiser
    and schedule, validation and the exported ``planner.pt``; replaces the loss, the planner and
    the planner settings.

    Parameters
    ----------
    n_waypoints, base_width, multipliers, map_mode, map_features, map_width, cond_dim,
    map_channels, map_size, map_resolution, p_drop, reflect, lr, weight_decay, warmup_steps,
    lr_schedule, min_lr_ratio, ema_decay, val_candidates, val_omega, val_seed :
        as :class:`~bflightning.module.BridgeFlowModule`
    diffusion_steps : int, T, default 100
    beta_schedule : "cosine" (default) or "linear"
    val_steps : int, DDIM steps of the validation planner, default 15
    cost_guidance : bool, default True (``mpd``); False is ``mpd-prior``
    collision_weight, smooth_weight : float, cost weights (1.0, 0.05)
    guide_steps : int, gradient steps after each DDIM update (default 2)
    guide_lr : float, gradient scale (default 0.01)
    max_step : float, clip of each waypoint's guidance step, world units (default 0.02)
    canonicalize : bool, default True; False trains and samples in the fixed world frame of
        :mod:`bflightning.frames`, like the paper's MPD (see
        :class:`~bflightning.module.BridgeFlowModule`)
    """

    def __init__(
        self,
        n_waypoints: int = 64,
        base_width: int = 32,
        multipliers: tuple[int, ...] = (1, 2, 4),
        map_mode: str = "both",
        map_features: int = 16,
        map_width: int = 32,
        cond_dim: int = 128,
        map_channels: tuple[str, ...] = ("occupancy", "sdf"),
        map_size: float = 3.0,
        map_resolution: int = 64,
        p_drop: float = 0.1,
        reflect: bool = True,
        diffusion_steps: int = 100,
        beta_schedule: str = "cosine",
        cost_guidance: bool = True,
        collision_weight: float = 1.0,
        smooth_weight: float = 0.05,
        guide_steps: int = 2,
        guide_lr: float = 0.01,
        max_step: float = 0.02,
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        warmup_steps: int = 200,
        lr_schedule: str = "cosine",
        min_lr_ratio: float = 0.1,
        ema_decay: float = 0.999,
        val_candidates: int = 40,
        val_steps: int = 15,
        val_omega: float | None = 1.0,
        val_seed: int = 0,
        canonicalize: bool = True,
    ):
        super().__init__(
            n_waypoints=n_waypoints,
            base_width=base_width,
            multipliers=multipliers,
            map_mode=map_mode,
            map_features=map_features,
            map_width=map_width,
            cond_dim=cond_dim,
            map_channels=map_channels,
            map_size=map_size,
            map_resolution=map_resolution,
            sigma=0.0,
            prior="gaussian",
            ot="none",
            p_drop=p_drop,
            reflect=reflect,
            pin_endpoints=False,
            lr=lr,
            weight_decay=weight_decay,
            warmup_steps=warmup_steps,
            lr_schedule=lr_schedule,
            min_lr_ratio=min_lr_ratio,
            ema_decay=ema_decay,
            val_candidates=val_candidates,
            val_steps=val_steps,
            val_omega=val_omega,
            val_seed=val_seed,
            canonicalize=canonicalize,
        )
        if beta_schedule not in SCHEDULES:
            raise ValueError(f"beta_schedule must be one of {SCHEDULES}, got {beta_schedule!r}")
        if int(val_steps) > int(diffusion_steps):
            raise ValueError(f"val_steps={val_steps} exceeds diffusion_steps={diffusion_steps}")
        # the checkpoint must rebuild this class: keep its own arguments only (save_hyperparameters
        # also collected the parent's flow-only ones: sigma, prior, ot, pin_endpoints, canonicalize)
        self.save_hyperparameters()
        own = set(inspect.signature(DiffusionModule.__init__).parameters) - {"self"}
        for hp in (self._hparams, self._hparams_initial):
            for key in [k for k in hp if k not in own]:
                del hp[key]
        self.register_buffer(
            "abar", alphas_cumprod(diffusion_steps, beta_schedule).float(), persistent=False
        )

    # -- training ----------------------------------------------------------------------------------
    def diffusion_batch(self, batch, generator: torch.Generator | None = None):
        """One DDPM training batch: network inputs and the noise target.

        Returns
        -------
        dict with ``xk`` (B, M, N, 2) float32 canonical (endpoints in-painted), ``t`` (B, M) in
        (0, 1], ``eps`` (B, M, N, 2), ``goal_distance`` (B,), ``map_canon`` (B, C, H, W),
        ``null_mask`` (B,) bool
        """
        h = self.hparams
        x1_world, start, goal = batch["x1_world"], batch["start"], batch["goal"]
        B, M, N, _ = x1_world.shape
        dev = x1_world.device
        x0, distance, ends = frame_batch(x1_world, start, goal, bool(h.canonicalize))
        maps = batch["map_canon"].float()
        if h.reflect:  # the problem's exact mirror symmetry, as in BridgeFlowModule
            flip = torch.rand(B, generator=generator, device=dev) < 0.5
            x0, maps, ends = reflect_batch(flip, x0, maps, ends)
        x0 = x0.float()
        T = int(h.diffusion_steps)
        k = torch.randint(0, T, (B, M), generator=generator, device=dev)
        a = self.abar.to(dev)[k][..., None, None]
        eps = torch.randn(B, M, N, 2, generator=generator, device=dev)
        ends32 = ends.float()
        xk = inpaint(torch.sqrt(a) * x0 + torch.sqrt(1 - a) * eps, ends32[:, :2], ends32[:, 2:])
        null_mask = torch.rand(B, generator=generator, device=dev) < float(h.p_drop)
        return {
            "xk": xk,
            "t": (k + 1).float() / T,
            "eps": eps,
            "goal_distance": distance.float(),
            "map_canon": maps,
            "null_mask": null_mask,
            "endpoints": ends.float(),
        }

    def training_step(self, batch, batch_idx):
        db = self.diffusion_batch(batch)
        e = self.net.field(db["xk"], db["t"], db["goal_distance"], db["map_canon"], db["null_mask"],
                           db["endpoints"])
        loss = torch.mean((e - db["eps"])[:, :, 1:-1] ** 2)  # interior waypoints (ends in-painted)
        self.log("train/loss", loss, prog_bar=True, batch_size=db["xk"].shape[0])
        return loss


def run_cli(args) -> None:
    """Train a :class:`DiffusionModule` with LightningCLI ``fit``: the same as ``bf fit`` on a
    config whose ``model.class_path`` names this class (configs/baselines/mpd.yaml).

    ``args`` are LightningCLI arguments, e.g. ``["--config", "configs/baselines/mpd.yaml"]``;
    the map settings and the frame of the data are linked into the model as in ``bf fit``.
    """
    import sys

    from lightning.pytorch.cli import LightningCLI

    from bflightning.datamodule import PlannerDataModule

    class DiffusionCLI(LightningCLI):
        def add_arguments_to_parser(self, parser):
            for key in ("map_channels", "map_size", "map_resolution", "canonicalize"):
                parser.link_arguments(f"data.{key}", f"model.init_args.{key}")

    argv, sys.argv = sys.argv, sys.argv[:1]
    try:
        DiffusionCLI(
            DiffusionModule,
            PlannerDataModule,
            subclass_mode_model=True,
            args=["fit", *args],
            save_config_kwargs={"overwrite": True},
        )
    finally:
        sys.argv = argv


if __name__ == "__main__":  # python -m bflightning.diffusion --config configs/baselines/mpd.yaml
    import sys

    run_cli(sys.argv[1:])
