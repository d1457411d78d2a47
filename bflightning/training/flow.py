"""``FlowMatchingModule``: Algorithm 1 of the paper (BridgeFlow and the FlowMP-style baselines)
on any task space.

Per training batch of ``B`` tasks x ``M`` expert trajectories (layout in
:mod:`bflightning.training.data`):

1. the experts in the network's frame (:meth:`TaskSpace.frame`: Eq. (10) in 2D, the q1 shift
   on the arm, or the fixed world frame when ``canonicalize`` is False), float64 then float32;
2. the space's exact symmetry as augmentation (2D: mirror across the frame's x-axis);
3. one prior sample per expert: the Brownian bridge from the task's start to its goal (Eq. (1)),
   or a standard Gaussian with the ends in-painted (``prior="gaussian"``);
4. priors and experts paired by the Hungarian assignment inside each task's group (context-aware
   OT, Eqs. (4)-(5)), over the whole batch (``ot="global"``) or not at all (``ot="none"``);
5. ``t ~ U(0, 1)``, ``x_t = (1 - t) x0 + t x1``, regress the field onto ``x1 - x0`` (Eqs. (2)-(3))
   with the map replaced by the null embedding with probability ``p_drop`` (CFG).

Every formula is a call into the torch twins of :mod:`bfref`; nothing is re-derived here.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from bflightning import coupling, flow
from bflightning.planners import FlowSettings
from bflightning.planners.flow import prior_from_noise
from bflightning.planners.settings import PRIORS
from bflightning.training.base import VAL_KEYS, PlannerModule
from bflightning.training.spaces import TaskSpace

__all__ = ["FlowMatchingModule", "OT_MODES"]

OT_MODES = ("context", "global", "none")


class FlowMatchingModule(PlannerModule):
    """Flow-matching training of the space's network (see the module docstring).

    Parameters
    ----------
    space, n_waypoints, base_width, multipliers, map_width, cond_dim, p_drop, lr, weight_decay,
    warmup_steps, lr_schedule, min_lr_ratio, ema_decay, val_candidates, val_omega, val_seed,
    seed : as :class:`~bflightning.training.base.PlannerModule`
    sigma : float >= 0, bridge prior scale, default 0.5
    prior : "bridge" (default) or "gaussian"
    ot : "context" (default), "global" or "none"
    pin_endpoints : bool, zero the predicted velocity of the end waypoints in training (the loss
        ignores them), default False: the network learns zero end velocities
    val_pin_endpoints : bool, pin the ends when planning (validation and the exported planner's
        default), default True. Validation also plans ``min(8, val_candidates)`` candidates
        unpinned and logs their endpoint error and valid rate (``val/endpoint_error``,
        ``val/unpinned_valid_rate``): whether the network learned the ends.
    val_steps : int, Euler steps of the validation planner, default 5
    """

    def __init__(self, space: TaskSpace | None = None, n_waypoints: int = 64,
                 base_width: int = 32, multipliers: tuple[int, ...] = (1, 2, 4),
                 map_width: int = 32, cond_dim: int = 128, sigma: float = 0.5,
                 prior: str = "bridge", ot: str = "context", p_drop: float = 0.1,
                 pin_endpoints: bool = False, lr: float = 1e-3, weight_decay: float = 0.0,
                 warmup_steps: int = 200, lr_schedule: str = "cosine", min_lr_ratio: float = 0.1,
                 ema_decay: float = 0.999, val_candidates: int = 40, val_steps: int = 5,
                 val_omega: float | None = 1.0, val_pin_endpoints: bool = True,
                 val_seed: int = 0, seed: int = 0):
        super().__init__(space, n_waypoints, base_width, multipliers, map_width, cond_dim,
                         p_drop, lr, weight_decay, warmup_steps, lr_schedule, min_lr_ratio,
                         ema_decay, val_candidates, val_omega, val_seed, seed)
        if prior not in PRIORS:
            raise ValueError(f"prior must be one of {PRIORS}, got {prior!r}")
        if ot not in OT_MODES:
            raise ValueError(f"ot must be one of {OT_MODES}, got {ot!r}")
        if not (math.isfinite(sigma) and sigma >= 0):
            raise ValueError(f"sigma must be a finite number >= 0, got {sigma}")
        self.save_hyperparameters(ignore=["space"])
        self._finish_init()

    def planner_settings(self) -> FlowSettings:
        """The flow planner's settings (saved with the exported weights)."""
        h = self.hparams
        return FlowSettings(prior=str(h.prior), sigma=float(h.sigma), steps=int(h.val_steps),
                            omega=None if h.val_omega is None else float(h.val_omega),
                            pin_endpoints=bool(h.pin_endpoints or h.val_pin_endpoints),
                            encode_map_once=self.space.encode_map_once)

    # -- training -----------------------------------------------------------------------------
    def flow_batch(self, batch, generator: torch.Generator | None = None) -> dict:
        """Algorithm 1 on one batch: the network inputs and the regression target.

        Returns
        -------
        dict with ``xt`` (B, M, N, d) float32 in the network frame, ``t`` (B, M), ``ut``
        (B, M, N, d), ``framed`` (:class:`~bflightning.training.spaces.Framed`, float32, its
        ``x1`` the OT-paired experts), ``maps`` (B, C, H, W), ``null_mask`` (B,) bool, and the
        floats ``group_size``, ``ot_cost_before``, ``ot_cost_after``
        """
        h = self.hparams
        x1_world = batch["x1_world"]
        B, M, N, d = x1_world.shape
        dev = x1_world.device
        framed = self.space.frame(x1_world, batch["start"], batch["goal"])
        framed, maps = self.space.augment(framed, batch["maps"].float(), generator)
        framed = type(framed)(*(v.float() for v in framed))
        eps = torch.randn(B, M, N, d, generator=generator, device=dev)
        x0 = prior_from_noise(h.prior, framed.start, framed.goal, eps, float(h.sigma))
        a, b = x0.reshape(B * M, N, d), framed.x1.reshape(B * M, N, d)
        cost_before = coupling.transport_cost(a, b)
        if h.ot == "context":
            b = b[coupling.context_ot_permutation(a, b, torch.arange(B, device=dev)
                                                  .repeat_interleave(M))]
        elif h.ot == "global":
            b = b[coupling.ot_permutation(a, b)]
        cost_after = coupling.transport_cost(a, b)
        x1 = b.reshape(B, M, N, d)
        t = torch.rand(B, M, generator=generator, device=dev)
        null_mask = torch.rand(B, generator=generator, device=dev) < float(h.p_drop)
        return {"xt": flow.interpolate(x0, x1, t), "t": t, "ut": flow.target_velocity(x0, x1),
                "framed": framed._replace(x1=x1), "maps": maps, "null_mask": null_mask,
                "group_size": float(M) if h.ot == "context" else float(B * M),
                "ot_cost_before": float(cost_before), "ot_cost_after": float(cost_after)}

    def _pinned(self, v):
        if not self.hparams.pin_endpoints:
            return v
        mask = torch.ones(v.shape[-2], 1, dtype=v.dtype, device=v.device)
        mask[0] = 0.0
        mask[-1] = 0.0
        return v * mask

    def loss(self, batch, generator=None) -> dict:
        fb = self.flow_batch(batch, generator)
        v = self._pinned(self.space.field(self.net, fb["xt"], fb["t"], fb["framed"], fb["maps"],
                                          fb["null_mask"]))
        return {"loss": torch.mean((v - fb["ut"]) ** 2), "group_size": fb["group_size"],
                "ot_cost_before": fb["ot_cost_before"], "ot_cost_after": fb["ot_cost_after"]}

    # -- planning and validation --------------------------------------------------------------
    def validation_keys(self):
        return (*VAL_KEYS, "endpoint_error", "unpinned_valid_rate")

    def validation_step(self, batch, batch_idx):
        k_raw = min(8, int(self.hparams.val_candidates))
        with torch.no_grad():
            self._raw = self.plan(batch, self.validation_noise(batch, k_raw),
                                  pin_endpoints=False).double().cpu().numpy()
        super().validation_step(batch, batch_idx)

    def extra_validation(self, batch, eps, b):
        raw = self._raw[b]
        s, g = batch["start"][b].double().cpu().numpy(), batch["goal"][b].double().cpu().numpy()
        end_err = np.maximum(np.linalg.norm(raw[:, 0] - s, axis=-1),
                             np.linalg.norm(raw[:, -1] - g, axis=-1))
        m = self.space.evaluate(raw, batch["scenes"][b], s, g)
        return {"endpoint_error": float(end_err.mean()), "unpinned_valid_rate": m["valid_rate"]}
