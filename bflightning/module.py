"""``BridgeFlowModule``: Lightning training of the canonical planner field (Algorithm 1 of the paper).

Per training batch of ``B`` tasks x ``M`` expert trajectories (layout in
:mod:`bflightning.datamodule`):

1. canonicalize the experts in float64 (Eq. (10)), then cast to float32;
2. optionally mirror tasks across the canonical x-axis (map rows flipped, canonical y negated):
   an exact symmetry of the canonical problem, used as data augmentation;
3. draw one prior sample per expert in the canonical frame: the Brownian bridge from
   ``(0, 0)`` to ``(||goal - start||, 0)`` (Eq. (1)), or a standard Gaussian (ablation);
4. pair priors and experts by the Hungarian assignment inside each task's group (context-aware
   OT, Eqs. (4)-(5)), over the whole batch (``ot="global"``) or not at all (``ot="none"``);
5. ``t ~ U(0, 1)``, ``x_t = (1 - t) x0 + t x1``, regress ``v_theta(x_t, t | d, M)`` onto
   ``x1 - x0`` (Eqs. (2)-(3)) with the map replaced by the null embedding with probability
   ``p_drop`` (classifier-free guidance).

Every formula is a call into the torch twins of :mod:`bfref` (``bflightning.prior``, ``.flow``,
``.coupling``, ``.canon``, ``.sampler``); nothing is re-derived here.

Validation plans held-out tasks with ``val_candidates`` candidates and logs the metrics of
:mod:`bfref.metrics` (valid rate, success, collision intensity) and the endpoint error, per split
(``val/train/...`` held-out tasks on training scenes, ``val/unseen/...``) and overall
(``val/valid_rate``, ...).
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import torch
from lightning.pytorch import LightningModule

from bflightning import canon, coupling, flow, frames, planners, prior
from bflightning.nets import MAP_MODES, PlannerNet
from bflightning.planners.settings import PRIORS

__all__ = ["BridgeFlowModule", "OT_MODES", "PRIORS"]

OT_MODES = ("context", "global", "none")


def frame_batch(x1_world, start, goal, canonicalize: bool = True):
    """Expert trajectories in the network's frame (float64), Eq. (10) when ``canonicalize``.

    Parameters
    ----------
    x1_world : (B, M, N, 2) tensor, world frame
    start, goal : (B, 2) tensors, world frame
    canonicalize : bool; False uses the fixed world frame of :mod:`bflightning.frames`

    Returns
    -------
    x1 : (B, M, N, 2) float64 tensor, network frame
    distance : (B,) float64 tensor, length of the frame's reference segment (the goal distance
        in the canonical frame; it places the map window)
    ends : (B, 4) float64 tensor, the task's start and goal in the network frame (exactly
        ``[0, 0, d, 0]`` in the canonical frame)
    """
    start, goal = start.double(), goal.double()
    fs, fg = frames.reference_segment(start, goal, canonicalize)
    x1 = canon.canonicalize(x1_world.double(), fs, fg)
    distance = canon.frame(fs, fg).distance
    if canonicalize:  # the reference segment is the task: its ends are (0, 0) and (d, 0) exactly
        z = torch.zeros_like(distance)
        ends = torch.stack([z, z, distance, z], dim=-1)
    else:
        ends = frames.endpoints_in_frame(start, goal, fs, fg)
    return x1, distance, ends


def reflect_batch(flip, x1, maps, ends):
    """Mirror the tasks where ``flip`` across the frame's x-axis: canonical y negated, map rows
    flipped (an exact symmetry of the problem in either frame, whose reference segment lies on
    the x-axis). Shapes as :func:`frame_batch`; ``maps`` (B, C, H, W)."""
    sign = torch.where(flip, -1.0, 1.0).to(x1.dtype)
    x1 = torch.stack([x1[..., 0], x1[..., 1] * sign[:, None, None]], dim=-1)
    maps = torch.where(flip[:, None, None, None], maps.flip(-2), maps)
    e_sign = torch.stack([torch.ones_like(sign), sign, torch.ones_like(sign), sign], dim=-1)
    return x1, maps, ends * e_sign.to(ends.dtype)


def ema_update(net_ema, net, ema_decay: float, step: int) -> None:
    """One EMA step of ``net_ema`` towards ``net`` with the warm-up decay
    ``min(ema_decay, (1 + step) / (10 + step))``; buffers are copied."""
    decay = min(float(ema_decay), (1.0 + step) / (10.0 + step))
    with torch.no_grad():
        ema_p = list(net_ema.parameters())
        torch._foreach_lerp_(ema_p, [p.detach() for p in net.parameters()], 1.0 - decay)
        for be, b in zip(net_ema.buffers(), net.buffers(), strict=True):
            be.copy_(b)


class BridgeFlowModule(LightningModule):
    """Flow-matching training of :class:`bflightning.nets.PlannerNet` in the canonical frame.

    Parameters
    ----------
    n_waypoints : int, N, default 64 (must match the data)
    base_width, multipliers, map_mode, map_features, map_width, cond_dim : network shape, see
        :class:`~bflightning.nets.PlannerNet` (defaults 32, (1, 2, 4), "both", 16, 32, 128)
    map_channels : list of str, channels of ``map_canon`` (default ["occupancy", "sdf"]; must
        match the DataModule's)
    map_size, map_resolution : canonical map window side and cells per side (3.0, 64)
    sigma : float >= 0, bridge prior scale sigma_prior, default 0.5
    prior : "bridge" (default) or "gaussian" (plain flow matching, ablation)
    ot : "context" (default), "global" or "none"
    p_drop : float in [0, 1], probability of replacing a task's map by the null embedding, 0.1
    reflect : bool, mirror half of the tasks across the canonical x-axis, default True
    pin_endpoints : bool, zero the predicted velocity of the first and last waypoint in training
        (the loss ignores the ends), default False: the network learns zero end velocities
    val_pin_endpoints : bool, pin the ends when planning (validation and the exported planner's
        default), default True. Validation also plans the first ``min(8, val_candidates)``
        candidates unpinned and logs their endpoint error (``val/endpoint_error``) and valid rate
        (``val/unpinned_valid_rate``): the measure of whether the network learned the ends.
    canonicalize : bool, default True. False is the "without canonicalization" ablation and the
        frame of the paper's FlowMP: trajectories, prior, maps and the network live in one fixed
        world frame (:mod:`bflightning.frames`), the network is told the task's start and goal
        (``PlannerNet(endpoint_cond=True)``), and the planner is not SE(2)-equivariant. The
        DataModule must build world-frame maps (``PlannerDataModule(canonicalize=False)``;
        ``bf fit`` links the two).
    lr, weight_decay : AdamW settings (1e-3, 0.0)
    warmup_steps : int, linear warm-up, default 200
    lr_schedule : "cosine" (default, to ``min_lr_ratio * lr`` at ``max_steps``) or "constant"
    min_lr_ratio : float, default 0.1
    ema_decay : float in [0, 1), EMA of the weights used for validation and export (0 = off),
        default 0.999 (ramped as ``min(decay, (1 + step) / (10 + step))``)
    val_candidates : int, K per validation task, default 40
    val_steps : int, Euler steps of the validation planner, default 5
    val_omega : float or None, guidance weight of the validation planner, default 1.0
    val_seed : int, seed of the validation noise (the same noise at every validation)
    """

    def __init__(self, n_waypoints: int = 64, base_width: int = 32,
                 multipliers: tuple[int, ...] = (1, 2, 4), map_mode: str = "both",
                 map_features: int = 16, map_width: int = 32, cond_dim: int = 128,
                 map_channels: tuple[str, ...] = ("occupancy", "sdf"), map_size: float = 3.0,
                 map_resolution: int = 64, sigma: float = 0.5, prior: str = "bridge",
                 ot: str = "context", p_drop: float = 0.1, reflect: bool = True,
                 pin_endpoints: bool = False, canonicalize: bool = True, lr: float = 1e-3,
                 weight_decay: float = 0.0, warmup_steps: int = 200, lr_schedule: str = "cosine",
                 min_lr_ratio: float = 0.1, ema_decay: float = 0.999, val_candidates: int = 40,
                 val_steps: int = 5, val_omega: float | None = 1.0, val_seed: int = 0,
                 val_pin_endpoints: bool = True):
        super().__init__()
        if prior not in PRIORS:
            raise ValueError(f"prior must be one of {PRIORS}, got {prior!r}")
        if ot not in OT_MODES:
            raise ValueError(f"ot must be one of {OT_MODES}, got {ot!r}")
        if map_mode not in MAP_MODES:
            raise ValueError(f"map_mode must be one of {MAP_MODES}, got {map_mode!r}")
        if lr_schedule not in ("cosine", "constant"):
            raise ValueError(f"lr_schedule must be 'cosine' or 'constant', got {lr_schedule!r}")
        if not 0.0 <= p_drop <= 1.0:
            raise ValueError(f"p_drop must lie in [0, 1], got {p_drop}")
        if not 0.0 <= ema_decay < 1.0:
            raise ValueError(f"ema_decay must lie in [0, 1), got {ema_decay}")
        if not (math.isfinite(sigma) and sigma >= 0):
            raise ValueError(f"sigma must be a finite number >= 0, got {sigma}")
        self.save_hyperparameters()
        self.net = PlannerNet(**self.net_kwargs())
        self.net_ema = copy.deepcopy(self.net).requires_grad_(False) if ema_decay > 0 else None
        self._val_rows: list[dict] = []

    # -- the network and its settings ----------------------------------------------------------
    def net_kwargs(self) -> dict:
        """Keyword arguments of :class:`PlannerNet` (stored in every checkpoint)."""
        h = self.hparams
        return {"n_waypoints": int(h.n_waypoints), "base_width": int(h.base_width),
                "multipliers": [int(m) for m in h.multipliers], "map_channels": len(h.map_channels),
                "map_resolution": int(h.map_resolution), "map_size": float(h.map_size),
                "map_mode": str(h.map_mode), "map_features": int(h.map_features),
                "map_width": int(h.map_width), "cond_dim": int(h.cond_dim),
                "endpoint_cond": not bool(h.canonicalize)}

    def planner(self) -> planners.Planner:
        """The planner of the planning weights (EMA when enabled) and the validation settings
        (``val_steps``, ``val_omega``, ``pin_endpoints or val_pin_endpoints``)."""
        return planners.planner_from_hparams(self.hparams, self.planner_net)

    def on_save_checkpoint(self, checkpoint) -> None:
        checkpoint["planner"] = planners.spec(self.planner())

    @property
    def planner_net(self) -> PlannerNet:
        """The weights used for planning: the EMA copy when enabled."""
        return self.net_ema if self.net_ema is not None else self.net

    # -- training ------------------------------------------------------------------------------
    def flow_batch(self, batch, generator: torch.Generator | None = None):
        """Algorithm 1 on one batch: the network inputs and the regression target.

        Returns
        -------
        dict with ``xt`` (B, M, N, 2) float32 in the network frame (canonical unless
        ``canonicalize=False``), ``t`` (B, M), ``ut`` (B, M, N, 2), ``goal_distance`` (B,),
        ``map_canon`` (B, C, H, W), ``null_mask`` (B,) bool, ``endpoints`` (B, 4) (the task's
        start and goal in the network frame, see :func:`frame_batch`), and the floats ``group_size``, ``ot_cost_before``, ``ot_cost_after``
        """
        h = self.hparams
        x1_world, start, goal = batch["x1_world"], batch["start"], batch["goal"]
        B, M, N, _ = x1_world.shape
        dev = x1_world.device
        x1, distance, ends = frame_batch(x1_world, start, goal, bool(h.canonicalize))  # float64
        maps = batch["map_canon"].float()
        if h.reflect:
            flip = torch.rand(B, generator=generator, device=dev) < 0.5
            x1, maps, ends = reflect_batch(flip, x1, maps, ends)
        x1 = x1.float()
        distance32 = distance.float()
        eps = torch.randn(B, M, N, 2, generator=generator, device=dev)
        s_f, g_f = ends[:, :2].float(), ends[:, 2:].float()
        if h.prior == "bridge":
            x0 = prior.bridge_from_noise(s_f[:, None, :], g_f[:, None, :], eps, float(h.sigma))
        else:  # plain flow matching: x0 = eps with the ends in-painted, as the sampler does
            x0 = eps.clone()
            x0[..., 0, :] = s_f[:, None, :]
            x0[..., -1, :] = g_f[:, None, :]
        a, b = x0.reshape(B * M, N, 2), x1.reshape(B * M, N, 2)
        cost_before = coupling.transport_cost(a, b)
        if h.ot == "context":
            perm = coupling.context_ot_permutation(a, b, torch.arange(B, device=dev).repeat_interleave(M))
        elif h.ot == "global":
            perm = coupling.ot_permutation(a, b)
        else:
            perm = None
        if perm is not None:
            b = b[perm]
        cost_after = coupling.transport_cost(a, b)
        x1 = b.reshape(B, M, N, 2)
        t = torch.rand(B, M, generator=generator, device=dev)
        xt = flow.interpolate(x0, x1, t)
        ut = flow.target_velocity(x0, x1)
        null_mask = torch.rand(B, generator=generator, device=dev) < float(h.p_drop)
        return {"xt": xt, "t": t, "ut": ut, "goal_distance": distance32, "map_canon": maps,
                "null_mask": null_mask, "endpoints": ends.float(),
                "group_size": float(M) if h.ot == "context" else float(B * M),
                "ot_cost_before": cost_before, "ot_cost_after": cost_after}

    def _pinned(self, v):
        if not self.hparams.pin_endpoints:
            return v
        mask = torch.ones(v.shape[-2], 1, dtype=v.dtype, device=v.device)
        mask[0] = 0.0
        mask[-1] = 0.0
        return v * mask

    def training_step(self, batch, batch_idx):
        fb = self.flow_batch(batch)
        v = self._pinned(self.net.field(fb["xt"], fb["t"], fb["goal_distance"], fb["map_canon"],
                                        fb["null_mask"], fb["endpoints"]))
        loss = torch.mean((v - fb["ut"]) ** 2)
        B = fb["xt"].shape[0]
        self.log("train/loss", loss, prog_bar=True, batch_size=B)
        self.log("train/group_size", fb["group_size"], batch_size=B)
        self.log("train/ot_cost_before", fb["ot_cost_before"], batch_size=B)
        self.log("train/ot_cost_after", fb["ot_cost_after"], batch_size=B)
        return loss

    def on_train_batch_end(self, outputs, batch, batch_idx):
        if self.net_ema is not None:
            ema_update(self.net_ema, self.net, self.hparams.ema_decay, self.global_step)

    def configure_optimizers(self):
        h = self.hparams
        opt = torch.optim.AdamW(self.net.parameters(), lr=float(h.lr), weight_decay=float(h.weight_decay))
        total = self.trainer.max_steps if self.trainer is not None and self.trainer.max_steps > 0 else 10_000
        warm = max(int(h.warmup_steps), 0)

        def factor(step):
            if step < warm:
                return (step + 1) / warm
            if h.lr_schedule == "constant":
                return 1.0
            frac = min(1.0, (step - warm) / max(total - warm, 1))
            return h.min_lr_ratio + (1 - h.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * frac))

        sched = torch.optim.lr_scheduler.LambdaLR(opt, factor)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}

    # -- validation ------------------------------------------------------------------------------
    def validation_step(self, batch, batch_idx):
        from bfref import metrics

        h = self.hparams
        start, goal = batch["start"].double(), batch["goal"].double()
        B = start.shape[0]
        g = torch.Generator(device="cpu").manual_seed(int(h.val_seed) * 100_003 + batch_idx)
        eps = torch.randn(B, int(h.val_candidates), int(h.n_waypoints), 2, generator=g).to(self.device)
        planner = self.planner()
        x = planner.plan(start, goal, batch["scenes"], eps).cpu().numpy()
        k_raw = min(8, int(h.val_candidates))
        raw = planner.with_settings(pin_endpoints=False) if planner.method == "flow" else planner
        raw = raw.plan(start, goal, batch["scenes"], eps[:, :k_raw]).cpu().numpy()
        s, gl = start.cpu().numpy(), goal.cpu().numpy()
        for b in range(B):
            m = metrics.evaluate(x[b], batch["scenes"][b], start=s[b], goal=gl[b])
            m_raw = metrics.evaluate(raw[b], batch["scenes"][b], start=s[b], goal=gl[b])
            end_err = np.maximum(np.linalg.norm(raw[b, :, 0] - s[b], axis=-1),
                                 np.linalg.norm(raw[b, :, -1] - gl[b], axis=-1))
            self._val_rows.append({"split": batch["split"][b], "valid_rate": m.valid_rate,
                                   "success": float(m.success),
                                   "collision_intensity": m.collision_intensity,
                                   "endpoint_error": float(end_err.mean()),
                                   "unpinned_valid_rate": m_raw.valid_rate})

    def on_validation_epoch_end(self):
        rows, self._val_rows = self._val_rows, []
        if not rows:
            return
        keys = ("valid_rate", "success", "collision_intensity", "endpoint_error", "unpinned_valid_rate")
        for split in sorted({r["split"] for r in rows}):
            sel = [r for r in rows if r["split"] == split]
            for k in keys:
                self.log(f"val/{split}/{k}", float(np.mean([r[k] for r in sel])), batch_size=len(sel))
        for k in keys:
            self.log(f"val/{k}", float(np.mean([r[k] for r in rows])), prog_bar=k == "valid_rate",
                     batch_size=len(rows))

    def on_fit_end(self):
        if self.trainer is None or not self.trainer.is_global_zero:
            return
        root = Path(self.trainer.log_dir or self.trainer.default_root_dir)
        planners.save(self.planner(), root / "planner.pt",
                      info={"global_step": int(self.global_step)})
