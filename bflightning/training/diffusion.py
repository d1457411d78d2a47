"""``DiffusionModule``: the MPD-style baseline (DDPM epsilon-prediction) on any task space.

Motion Planning Diffusion (Carvalho et al.) as the paper compares against it, on the same
network, data and map conditioning as the flow planners:

- **training**: for expert trajectories ``x0`` in the network's frame (normalised to the
  space's bounds when it has any and ``normalize``: the arm's joint limits map to [-1, 1], as
  MPD does; the planar space has none), a step ``k ~ U{0..T-1}`` and ``eps ~ N(0, I)``,
  ``x_k = sqrt(abar_k) x0 + sqrt(1 - abar_k) eps`` with the two end waypoints in-painted; the
  network, fed ``t = (k + 1) / T``, regresses ``eps`` on the interior waypoints; the map is
  dropped with probability ``p_drop`` (CFG);
- **sampling** (validation and the exported planner): the DDIM planner object of
  :mod:`bflightning.planners` with the space's cost guidance (collision + smoothness in 2D;
  joint limits + smoothness on the arm, which has no differentiable collision cost) unless
  ``cost_guidance`` is False (the "MPD prior").

The noise schedule is :func:`bflightning.planners.diffusion.alphas_cumprod`.
"""

from __future__ import annotations

import torch

from bflightning.planners import DiffusionSettings, GuidanceSettings
from bflightning.planners.diffusion import alphas_cumprod, state_maps
from bflightning.planners.settings import SCHEDULES
from bflightning.spaces import TaskSpace, inpaint
from bflightning.training.base import PlannerModule

__all__ = ["DiffusionModule"]


class DiffusionModule(PlannerModule):
    """DDPM training of the space's network (see the module docstring).

    Parameters
    ----------
    space, n_waypoints, base_width, multipliers, map_width, cond_dim, p_drop, lr, weight_decay,
    warmup_steps, lr_schedule, min_lr_ratio, ema_decay, val_candidates, val_omega, val_seed,
    seed, activation : as :class:`~bflightning.training.base.PlannerModule`
    diffusion_steps : int, T, default 100
    beta_schedule : "cosine" (default) or "linear"
    normalize : bool, diffuse the state scaled by the space's bounds to [-1, 1] (the arm's joint
        limits; the planar space has no bounds and ignores it), default True
    clip_x0 : bool, clip each predicted clean trajectory to the space's bounds (2D: the map
        window; the arm: the joint limits), MPD's ``clip_denoised``, default True
    cost_guidance : bool, default True; False is the MPD prior
    cost_weight : float, weight of the space's cost (2D: collision hinge, the arm: joint-limit
        hinge), default 1.0
    smooth_weight : float, weight of the smoothness cost, default 0.05
    guide_steps : int, gradient steps after each DDIM update, default 2
    guide_lr : float, gradient scale, default 0.01
    max_step : float, clip of each waypoint's guidance step (state units), default 0.02
    clearance : float >= 0, distance the cost hinge keeps (state units), default 0.02
    val_steps : int, DDIM steps of the validation planner and the export, default 15
    """

    def __init__(self, space: TaskSpace | None = None, n_waypoints: int = 64,
                 base_width: int = 32, multipliers: tuple[int, ...] = (1, 2, 4),
                 map_width: int = 32, cond_dim: int = 128, diffusion_steps: int = 100,
                 beta_schedule: str = "cosine", normalize: bool = True, clip_x0: bool = True,
                 cost_guidance: bool = True, cost_weight: float = 1.0, smooth_weight: float = 0.05,
                 guide_steps: int = 2, guide_lr: float = 0.01, max_step: float = 0.02,
                 clearance: float = 0.02, p_drop: float = 0.1, lr: float = 1e-3,
                 weight_decay: float = 0.0, warmup_steps: int = 200, lr_schedule: str = "cosine",
                 min_lr_ratio: float = 0.1, ema_decay: float = 0.999, val_candidates: int = 40,
                 val_steps: int = 15, val_omega: float | None = 1.0, val_seed: int = 0,
                 seed: int = 0, activation: str = "mish"):
        super().__init__(space, n_waypoints, base_width, multipliers, map_width, cond_dim,
                         p_drop, lr, weight_decay, warmup_steps, lr_schedule, min_lr_ratio,
                         ema_decay, val_candidates, val_omega, val_seed, seed,
                         activation=activation)
        if beta_schedule not in SCHEDULES:
            raise ValueError(f"beta_schedule must be one of {SCHEDULES}, got {beta_schedule!r}")
        if not 1 <= int(val_steps) <= int(diffusion_steps):
            raise ValueError(f"val_steps must lie in [1, diffusion_steps={diffusion_steps}], "
                             f"got {val_steps}")
        if not max_step > 0 or not clearance >= 0:
            raise ValueError(f"max_step must be > 0 and clearance >= 0, got {max_step}, "
                             f"{clearance}")
        self.save_hyperparameters(ignore=["space"])
        self._finish_init()
        self.register_buffer("abar", alphas_cumprod(diffusion_steps, beta_schedule).float(),
                             persistent=False)

    # -- settings -----------------------------------------------------------------------------
    def guidance_settings(self) -> GuidanceSettings | None:
        """The space's cost guidance, or None without it (the MPD prior)."""
        h = self.hparams
        if not h.cost_guidance:
            return None
        return GuidanceSettings(weight=h.cost_weight, smooth_weight=h.smooth_weight,
                                guide_steps=h.guide_steps, lr=h.guide_lr, max_step=h.max_step,
                                clearance=h.clearance)

    def state_scale(self):
        """``(center, half_range)`` of the diffused state, or None (no normalisation)."""
        return self.space.state_scale() if self.hparams.normalize else None

    def planner_settings(self) -> DiffusionSettings:
        """The DDIM planner's settings (saved with the exported weights)."""
        h = self.hparams
        scale = self.state_scale()
        return DiffusionSettings(
            diffusion_steps=int(h.diffusion_steps), beta_schedule=str(h.beta_schedule),
            steps=int(h.val_steps), omega=None if h.val_omega is None else float(h.val_omega),
            guidance=self.guidance_settings(), clip_x0=bool(h.clip_x0),
            state_scale=None if scale is None else tuple(scale),
            skip_last_step=self.space.skip_last_step)

    # -- training -----------------------------------------------------------------------------
    def diffusion_batch(self, batch, generator: torch.Generator | None = None) -> dict:
        """One DDPM training batch: network inputs and the noise target (network frame).

        Returns
        -------
        dict with ``xk`` (B, M, N, d) float32 diffusion state (endpoints in-painted), ``t``
        (B, M) in (0, 1], ``eps`` (B, M, N, d), ``framed`` (float32; its ``start``/``goal``
        those of the network frame), ``maps`` (B, C, H, W), ``null_mask`` (B,) bool
        """
        h = self.hparams
        x1_world = batch["x1_world"]
        B, M, N, d = x1_world.shape
        dev = x1_world.device
        framed = self.space.frame(x1_world, batch["start"], batch["goal"], batch.get("scenes"))
        framed, maps = self.space.augment(framed, batch["maps"].float(), generator)
        to_z, _ = state_maps(self.state_scale())
        x0, s_z, g_z = (to_z(v).float() for v in (framed.x1, framed.start, framed.goal))
        T = int(h.diffusion_steps)
        k = torch.randint(0, T, (B, M), generator=generator, device=dev)
        a = self.abar.to(dev)[k][..., None, None]
        eps = torch.randn(B, M, N, d, generator=generator, device=dev)
        xk = inpaint(torch.sqrt(a) * x0 + torch.sqrt(1 - a) * eps, s_z, g_z)
        null_mask = torch.rand(B, generator=generator, device=dev) < float(h.p_drop)
        return {"xk": xk, "t": (k + 1).float() / T, "eps": eps,
                "framed": framed.float(), "maps": maps,
                "null_mask": null_mask}

    def loss(self, batch, generator=None) -> dict:
        db = self.diffusion_batch(batch, generator)
        e = self.space.field(self.net, db["xk"], db["t"], db["framed"], db["maps"],
                             db["null_mask"])
        # interior waypoints only: the ends are in-painted
        return {"loss": torch.mean((e - db["eps"])[:, :, 1:-1] ** 2)}
