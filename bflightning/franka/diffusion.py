"""MPD-style diffusion baseline for the Panda: DDPM epsilon-prediction on :class:`FrankaNet`.

Motion Planning Diffusion (Carvalho et al.) as the paper's Table II compares against it, on the
same network, data, map and CFG conditioning as the joint-space BridgeFlow
(:mod:`bflightning.franka.module`):

- **state**: like MPD, the diffusion runs on the joint angles normalised by the joint limits,
  ``z = (q - center) / half_range`` (every joint in [-1, 1]; ``normalize: false`` diffuses the
  radians). Without it the data have large offsets (joint 4 near -2.2 rad, joint 6 near 1.9 rad)
  that pure noise lacks; the first small-tier run trained that way sampled trajectories 1.3-1.5 rad
  from every expert (docs/results.md, section 5).
- **training**: for expert trajectories ``x0`` (the state ``z``), a diffusion step
  ``k ~ U{0..T-1}`` and ``eps ~ N(0, I)``, ``x_k = sqrt(abar_k) x0 + sqrt(1 - abar_k) eps`` with
  the two end waypoints in-painted (set to the clean start and goal); the network, fed
  ``t = (k + 1) / T``, regresses ``eps`` on the interior waypoints. The map is replaced by the null
  embedding with probability ``p_drop`` (CFG).
- **sampling** (:class:`bflightning.planners.DiffusionPlanner` on the
  :class:`~bflightning.tasks.JointSpace`): deterministic DDIM (eta = 0) on ``steps`` of the ``T``
  training steps (starting one stride below ``T - 1``, where ``abar = 2.4e-7``: see
  ``skip_last_step``), endpoints in-painted after every update, CFG by
  :func:`bflightning.cfg.guided_velocity` on the predicted noise, and **cost guidance** after
  every DDIM update (after clamping the predicted clean trajectory to the joint limits,
  MPD's ``clip_denoised``): ``guide_steps`` gradient steps on
  ``limit_weight * joint_limit_cost + smooth_weight * smoothness_cost``, each waypoint's step
  clipped to ``max_step`` radians. The cost has **no collision term**: a differentiable collision
  cost of the arm (torch FK plus a link-sphere to box distance) is not implemented, so the
  guidance only pushes waypoints back inside the joint limits and smooths; obstacle avoidance
  comes from the learned prior alone. ``cost_guidance: false`` is the unguided "MPD prior".

Frames: like the paper's MPD, the default is the **world frame** (``canonicalize=False``): raw
joint angles, the world start and goal, the map of the robot-base frame and the fixed joint-1
interval; the planner is therefore not q1-shift equivariant. ``canonicalize=True`` runs the same
diffusion in the q1-shifted canonical frame.

The noise schedule and the DDIM sampler are the 2D baseline's
(:mod:`bflightning.planners.diffusion`).

Training: ``bf fit --config configs/baselines/franka-mpd.yaml``. The exported
``franka-planner.pt`` is read by :func:`bflightning.planners.load` like every planner file.
"""

from __future__ import annotations

import inspect

import numpy as np
import torch

from bflightning.franka import joint
from bflightning.franka.module import FrankaModule, network_inputs
from bflightning.planners.diffusion import alphas_cumprod, state_maps
from bflightning.planners.settings import SCHEDULES
from bflightning.tasks import JointSpace, inpaint

__all__ = ["FrankaDiffusionModule"]


class FrankaDiffusionModule(FrankaModule):
    """DDPM training (epsilon-prediction) of :class:`FrankaNet` on expert joint trajectories.

    Reuses :class:`~bflightning.franka.module.FrankaModule` for the network, the EMA, the
    optimiser and schedule, validation (``val/train/*``, ``val/eval/*``) and the exported
    ``franka-planner.pt``; replaces the loss, the planner and the planner settings.

    Parameters
    ----------
    n_waypoints, base_width, multipliers, map_width, cond_dim, map_heights, map_size,
    map_resolution, condition_on_limits, p_drop, lr, weight_decay, warmup_steps, ema_decay,
    val_candidates, val_omega, val_margin, val_seed : as :class:`FrankaModule`
    canonicalize : bool, default False (world frame, as the paper's MPD); the DataModule's
        ``map_frame`` must match ("world" for False)
    diffusion_steps : int, T, default 100
    beta_schedule : "cosine" (default) or "linear"
    val_steps : int, DDIM steps of the validation planner and the export, default 15
    cost_guidance : bool, default True (joint-limit + smoothness guidance, no collision term);
        False is the unguided "MPD prior"
    limit_weight, smooth_weight : float, cost weights (10.0, 0.05)
    guide_steps : int, gradient steps after each DDIM update (default 2)
    guide_lr : float, gradient scale (default 0.01)
    max_step : float, clip of each waypoint's guidance step, radians (default 0.05)
    limit_clearance : float >= 0, radians the joint-limit hinge keeps inside the limits (0.02)
    clip_x0 : bool, clamp the predicted clean trajectory to the joint limits at every DDIM step
        (MPD's ``clip_denoised``), default True
    normalize : bool, diffuse ``z = (q - center) / half_range`` of the joint limits (each joint's
        range is [-1, 1], as MPD normalises), default True; False: the angles in radians
    """

    def __init__(
        self,
        n_waypoints: int = 64,
        base_width: int = 32,
        multipliers: tuple[int, ...] = (1, 2, 4),
        map_width: int = 16,
        cond_dim: int = 128,
        map_heights: tuple[float, ...] = (0.05, 0.15, 0.3, 0.5),
        map_size: float = 1.6,
        map_resolution: int = 32,
        condition_on_limits: bool = False,
        canonicalize: bool = False,
        diffusion_steps: int = 100,
        beta_schedule: str = "cosine",
        cost_guidance: bool = True,
        limit_weight: float = 10.0,
        smooth_weight: float = 0.05,
        guide_steps: int = 2,
        guide_lr: float = 0.01,
        max_step: float = 0.05,
        limit_clearance: float = 0.02,
        clip_x0: bool = True,
        normalize: bool = True,
        p_drop: float = 0.1,
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        warmup_steps: int = 100,
        ema_decay: float = 0.995,
        val_candidates: int = 16,
        val_steps: int = 15,
        val_omega: float | None = 1.0,
        val_margin: float = 0.0,
        val_seed: int = 0,
    ):
        super().__init__(
            n_waypoints=n_waypoints,
            base_width=base_width,
            multipliers=multipliers,
            map_width=map_width,
            cond_dim=cond_dim,
            map_heights=map_heights,
            map_size=map_size,
            map_resolution=map_resolution,
            condition_on_limits=condition_on_limits,
            sigma=0.0,
            ot="none",
            prior="gaussian",
            canonicalize=canonicalize,
            p_drop=p_drop,
            lr=lr,
            weight_decay=weight_decay,
            warmup_steps=warmup_steps,
            ema_decay=ema_decay,
            val_candidates=val_candidates,
            val_steps=val_steps,
            val_omega=val_omega,
            val_margin=val_margin,
            val_seed=val_seed,
        )
        if beta_schedule not in SCHEDULES:
            raise ValueError(f"beta_schedule must be one of {SCHEDULES}, got {beta_schedule!r}")
        if not 1 <= int(val_steps) <= int(diffusion_steps):
            raise ValueError(
                f"val_steps must lie in [1, diffusion_steps={diffusion_steps}], got {val_steps}"
            )
        if not limit_clearance >= 0 or not max_step > 0:
            raise ValueError(
                f"limit_clearance must be >= 0 and max_step > 0, got {limit_clearance}, {max_step}"
            )
        # the checkpoint must rebuild this class: keep its own arguments only (save_hyperparameters
        # in the parent also collected the flow-only sigma, ot, prior)
        self.save_hyperparameters()
        own = set(inspect.signature(FrankaDiffusionModule.__init__).parameters) - {"self"}
        for hp in (self._hparams, self._hparams_initial):
            for key in [k for k in hp if k not in own]:
                del hp[key]
        self.register_buffer(
            "abar", alphas_cumprod(diffusion_steps, beta_schedule).float(), persistent=False
        )
        space = JointSpace()
        self.joint_lower, self.joint_upper = list(space.lower), list(space.upper)

    def state_scale(self):
        """``[center, half_range]`` of the joint limits (the diffusion state), or None."""
        if not self.hparams.get("normalize", False):
            return None
        lo, hi = np.array(self.joint_lower), np.array(self.joint_upper)
        return [((hi + lo) / 2).tolist(), ((hi - lo) / 2).tolist()]

    # -- training --------------------------------------------------------------------------------
    def diffusion_batch(self, batch, generator: torch.Generator | None = None) -> dict:
        """One DDPM training batch: network inputs and the noise target (network frame).

        Returns
        -------
        dict with ``xk`` (B, M, N, 7) float32 diffusion state (``z`` when ``normalize``; endpoints
        in-painted), ``t`` (B, M) in (0, 1],
        ``eps`` (B, M, N, 7), ``start_net``, ``goal_net`` (B, 7), ``limits_net`` (B, 2),
        ``map_net`` (B, C, H, W), ``null_mask`` (B,) bool
        """
        h = self.hparams
        x1_world, start, goal = (
            batch["x1_world"].double(),
            batch["start"].double(),
            batch["goal"].double(),
        )
        B, M, N, d = x1_world.shape
        dev = x1_world.device
        to_z, _ = state_maps(self.state_scale())
        x0 = to_z(joint.canonicalize(x1_world, start) if self.canonical else x1_world).float()
        s_n, g_n, limits = network_inputs(start, goal, self.q1_lower, self.q1_upper, self.canonical)
        s_z, g_z = to_z(s_n), to_z(g_n)
        T = int(h.diffusion_steps)
        k = torch.randint(0, T, (B, M), generator=generator, device=dev)
        a = self.abar.to(dev)[k][..., None, None]
        eps = torch.randn(B, M, N, d, generator=generator, device=dev)
        xk = inpaint(
            torch.sqrt(a) * x0 + torch.sqrt(1 - a) * eps, s_z.float(), g_z.float()
        )
        return {
            "xk": xk,
            "t": (k + 1).float() / T,
            "eps": eps,
            "start_net": s_n.float(),
            "goal_net": g_n.float(),
            "limits_net": limits.float(),
            "map_net": self.batch_map(batch).float(),
            "null_mask": torch.rand(B, generator=generator, device=dev) < float(h.p_drop),
        }

    def training_step(self, batch, batch_idx):
        db = self.diffusion_batch(batch)
        emb = self.net.encode_map(db["map_net"])
        e = self.net.field(
            db["xk"],
            db["t"],
            db["start_net"],
            db["goal_net"],
            emb,
            db["null_mask"],
            db["limits_net"],
        )
        loss = torch.mean((e - db["eps"])[:, :, 1:-1] ** 2)  # interior waypoints (ends in-painted)
        self.log("train/loss", loss, prog_bar=True, batch_size=db["xk"].shape[0])
        return loss
