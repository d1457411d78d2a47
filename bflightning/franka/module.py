"""``FrankaModule``: Lightning training of the joint-space planner field (Algorithm 1).

Per training batch of ``B`` tasks x ``M`` expert trajectories
(:mod:`bflightning.franka.datamodule`):

1. canonicalize the experts by the q1 shift (:func:`bflightning.franka.joint.canonicalize`):
   the canonical start has ``q1 = 0``;
2. one bridge-prior sample per expert from the canonical start to the canonical goal (Eq. (1),
   :func:`bflightning.prior.bridge_from_noise`, ``d = 7``);
3. pair priors and experts by the Hungarian assignment inside each task's group (context-aware
   OT, :func:`bflightning.coupling.context_ot_permutation`);
4. ``t ~ U(0, 1)``, ``x_t`` and ``u_t`` from :mod:`bflightning.flow`, regress the field onto
   ``u_t`` with the map replaced by the null embedding with probability ``p_drop`` (CFG).

Planning is the planner object of :meth:`FrankaModule.planner` (:mod:`bflightning.planners`
on the :class:`~bflightning.tasks.JointSpace`). Validation plans held-out tasks with
``val_candidates`` candidates and
logs the joint-space metrics of :mod:`bflightning.franka.metrics` (joint-limit violations are
invalid) per split: ``val/train/*`` (held-out tasks starting in A) and ``val/eval/*`` (tasks
starting in B, C, D: zero-shot transfer).
"""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import torch
from lightning.pytorch import LightningModule

from bflightning import coupling, flow, planners
from bflightning.franka import joint
from bflightning.module import ema_update
from bflightning.nets import DOF, FrankaNet
from bflightning.planners.flow import prior_from_noise
from bflightning.planners.settings import PRIORS
from bflightning.tasks import JointSpace
from bflightning.tasks import joint_inputs as network_inputs

__all__ = ["FrankaModule", "fit_cli", "PRIORS"]


def _q1_limits() -> tuple[float, float]:
    lower, upper = JointSpace().lower, JointSpace().upper
    return float(lower[0]), float(upper[0])


def check_prior(prior_name: str) -> str:
    """``prior_name`` if it is one of :data:`PRIORS`, else a one-line ValueError."""
    if prior_name not in PRIORS:
        raise ValueError(f"prior must be one of {PRIORS}, got {prior_name!r}")
    return prior_name


class FrankaModule(LightningModule):
    """Flow-matching training of :class:`~bflightning.nets.FrankaNet`, canonical frame.

    Parameters
    ----------
    n_waypoints : int, N, default 64 (must match the data)
    base_width, multipliers, map_width, cond_dim : network shape, see FrankaNet
        (defaults 32, (1, 2, 4), 16, 128)
    map_heights : height slices of the canonical map (metres), default (0.05, 0.15, 0.3, 0.5);
        map_size (1.6 m) and map_resolution (32) likewise; all must match the DataModule's
    condition_on_limits : bool, condition on the canonical joint-1 limit interval, default False
    sigma : float >= 0, bridge prior scale (radians), default 0.3
    ot : "context" (default) or "none"
    prior : "bridge" (default) or "gaussian": plain flow matching from ``x0 = eps`` with the start
        and goal in-painted as the end waypoints (the FlowMP-style baseline,
        configs/baselines/franka-flowmp.yaml)
    canonicalize : bool, default True (the q1 shift). False: the world frame (FlowMP/MPD-style
        baselines): raw joint angles, the world start and goal, the world map of the robot-base
        frame (rotation 0; the DataModule needs ``map_frame: world``) and the fixed joint-1
        interval; not q1-shift equivariant
    p_drop : float in [0, 1], CFG dropout of the map, default 0.1
    lr, weight_decay, warmup_steps : AdamW with linear warm-up then cosine to ``0.1 lr`` at
        ``max_steps`` (1e-3, 0.0, 100)
    ema_decay : float in [0, 1), EMA of the weights for validation and export (0 = off), 0.995
    val_candidates : int, K per validation task, default 16
    val_steps : int, Euler steps of the validation planner, default 10
    val_omega : float or None, CFG weight of the validation planner, default 1.0
    val_margin : float >= 0, clearance of the validation collision checker (metres), default 0.0
    val_seed : int, seed of the validation noise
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
        sigma: float = 0.3,
        ot: str = "context",
        prior: str = "bridge",
        canonicalize: bool = True,
        p_drop: float = 0.1,
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        warmup_steps: int = 100,
        ema_decay: float = 0.995,
        val_candidates: int = 16,
        val_steps: int = 10,
        val_omega: float | None = 1.0,
        val_margin: float = 0.0,
        val_seed: int = 0,
    ):
        super().__init__()
        if ot not in ("context", "none"):
            raise ValueError(f"ot must be 'context' or 'none', got {ot!r}")
        check_prior(prior)
        if not isinstance(canonicalize, bool):
            raise ValueError(f"canonicalize must be true or false, got {canonicalize!r}")
        if not 0.0 <= p_drop <= 1.0:
            raise ValueError(f"p_drop must lie in [0, 1], got {p_drop}")
        if not 0.0 <= ema_decay < 1.0:
            raise ValueError(f"ema_decay must lie in [0, 1), got {ema_decay}")
        if not (math.isfinite(sigma) and sigma >= 0):
            raise ValueError(f"sigma must be a finite number >= 0, got {sigma}")
        if not val_margin >= 0:
            raise ValueError(f"val_margin must be >= 0, got {val_margin}")
        self.save_hyperparameters()
        self.q1_lower, self.q1_upper = _q1_limits()
        self.net = FrankaNet(**self.net_kwargs())
        self.net_ema = copy.deepcopy(self.net).requires_grad_(False) if ema_decay > 0 else None
        self._val_rows: list[dict] = []
        self._checkers: dict = {}

    def net_kwargs(self) -> dict:
        """Keyword arguments of :class:`FrankaNet` (stored in every checkpoint)."""
        h = self.hparams
        return {
            "n_waypoints": int(h.n_waypoints),
            "base_width": int(h.base_width),
            "multipliers": tuple(int(m) for m in h.multipliers),
            "map_channels": len(h.map_heights),
            "map_resolution": int(h.map_resolution),
            "map_width": int(h.map_width),
            "cond_dim": int(h.cond_dim),
            "condition_on_limits": bool(h.condition_on_limits),
        }

    def planner(self) -> planners.Planner:
        """The planner of the planning weights (EMA when enabled) and the validation settings."""
        return planners.planner_from_hparams(self.hparams, self.planner_net)

    def on_save_checkpoint(self, checkpoint) -> None:
        checkpoint["planner"] = planners.spec(self.planner())

    @property
    def planner_net(self) -> FrankaNet:
        return self.net_ema if self.net_ema is not None else self.net

    @property
    def canonical(self) -> bool:
        """Whether the network works in the canonical (q1-shifted) frame."""
        return bool(self.hparams.get("canonicalize", True))

    def batch_map(self, batch) -> torch.Tensor:
        """The batch's maps in the network's frame: ``map_canon``, or ``map_world`` when not
        canonicalizing (a one-line ValueError when the DataModule made the other kind)."""
        key = "map_canon" if self.canonical else "map_world"
        if key not in batch:
            want = "canon" if self.canonical else "world"
            raise ValueError(
                f"canonicalize={self.canonical} needs {key} in the batch: set the DataModule's "
                f"map_frame to {want!r}"
            )
        return batch[key]

    # -- training --------------------------------------------------------------------------------
    def flow_batch(self, batch, generator: torch.Generator | None = None) -> dict:
        """Algorithm 1 on one batch: network inputs and the regression target (canonical frame).

        Returns
        -------
        dict with ``xt`` (B, M, N, 7) float32, ``t`` (B, M), ``ut`` (B, M, N, 7), ``start_canon``,
        ``goal_canon`` (B, 7), ``limits_canon`` (B, 2), ``map_canon`` (B, C, H, W), ``null_mask``
        (B,) bool, and the floats ``ot_cost_before``, ``ot_cost_after``. The ``*_canon`` entries
        are in the network's frame: the world frame when ``canonicalize`` is False.
        """
        h = self.hparams
        x1_world, start, goal = (
            batch["x1_world"].double(),
            batch["start"].double(),
            batch["goal"].double(),
        )
        B, M, N, d = x1_world.shape
        dev = x1_world.device
        x1 = (joint.canonicalize(x1_world, start) if self.canonical else x1_world).float()
        s_c, g_c, limits = network_inputs(start, goal, self.q1_lower, self.q1_upper, self.canonical)
        s_c, g_c = s_c.float(), g_c.float()
        eps = torch.randn(B, M, N, d, generator=generator, device=dev)
        x0 = prior_from_noise(h.get("prior", "bridge"), s_c, g_c, eps, float(h.sigma))
        a, b = x0.reshape(B * M, N, d), x1.reshape(B * M, N, d)
        cost_before = coupling.transport_cost(a, b)
        if h.ot == "context":
            b = b[
                coupling.context_ot_permutation(
                    a, b, torch.arange(B, device=dev).repeat_interleave(M)
                )
            ]
        cost_after = coupling.transport_cost(a, b)
        x1 = b.reshape(B, M, N, d)
        t = torch.rand(B, M, generator=generator, device=dev)
        return {
            "xt": flow.interpolate(x0, x1, t),
            "t": t,
            "ut": flow.target_velocity(x0, x1),
            "start_canon": s_c,
            "goal_canon": g_c,
            "limits_canon": limits.float(),
            "map_canon": self.batch_map(batch).float(),
            "null_mask": torch.rand(B, generator=generator, device=dev) < float(h.p_drop),
            "ot_cost_before": float(cost_before),
            "ot_cost_after": float(cost_after),
        }

    def training_step(self, batch, batch_idx):
        fb = self.flow_batch(batch)
        emb = self.net.encode_map(fb["map_canon"])
        v = self.net.field(
            fb["xt"],
            fb["t"],
            fb["start_canon"],
            fb["goal_canon"],
            emb,
            fb["null_mask"],
            fb["limits_canon"],
        )
        loss = torch.mean((v - fb["ut"]) ** 2)
        B = fb["xt"].shape[0]
        self.log("train/loss", loss, prog_bar=True, batch_size=B)
        self.log("train/ot_cost_before", fb["ot_cost_before"], batch_size=B)
        self.log("train/ot_cost_after", fb["ot_cost_after"], batch_size=B)
        return loss

    def on_train_batch_end(self, outputs, batch, batch_idx):
        if self.net_ema is not None:
            ema_update(self.net_ema, self.net, self.hparams.ema_decay, self.global_step)

    def configure_optimizers(self):
        h = self.hparams
        opt = torch.optim.AdamW(
            self.net.parameters(), lr=float(h.lr), weight_decay=float(h.weight_decay)
        )
        total = (
            self.trainer.max_steps
            if self.trainer is not None and self.trainer.max_steps > 0
            else 10_000
        )
        warm = max(int(h.warmup_steps), 0)

        def factor(step):
            if step < warm:
                return (step + 1) / warm
            frac = min(1.0, (step - warm) / max(total - warm, 1))
            return 0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * frac))

        sched = torch.optim.lr_scheduler.LambdaLR(opt, factor)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}

    # -- validation ------------------------------------------------------------------------------
    def checker(self, scene_json: str):
        """The validation collision checker of a scene given as its JSON (built once per scene)."""
        import json

        from bflightning.franka.collision import FrankaCollisionChecker
        from bflightning.franka.scene import TabletopScene

        if scene_json not in self._checkers:
            scene = TabletopScene.from_dict(json.loads(scene_json))
            self._checkers[scene_json] = FrankaCollisionChecker(
                scene, margin=float(self.hparams.val_margin)
            )
        return self._checkers[scene_json]

    def validation_step(self, batch, batch_idx):
        from bflightning.franka.metrics import evaluate

        h = self.hparams
        start, goal = batch["start"].double(), batch["goal"].double()
        B = start.shape[0]
        g = torch.Generator(device="cpu").manual_seed(int(h.val_seed) * 100_003 + batch_idx)
        eps = torch.randn(B, int(h.val_candidates), int(h.n_waypoints), DOF, generator=g).to(
            self.device
        )
        x = self.planner().plan(start, goal, None, eps, maps=self.batch_map(batch)).cpu().numpy()
        s, gl = start.cpu().numpy(), goal.cpu().numpy()
        for b in range(B):
            m = evaluate(x[b], self.checker(batch["scene_json"][b]), start=s[b], goal=gl[b])
            self._val_rows.append(
                {
                    "split": batch["split"][b],
                    "valid_rate": m.valid_rate,
                    "success": float(m.success),
                    "collision_intensity": m.collision_intensity,
                }
            )

    def on_validation_epoch_end(self):
        rows, self._val_rows = self._val_rows, []
        if not rows:
            return
        keys = ("valid_rate", "success", "collision_intensity")
        for split in sorted({r["split"] for r in rows}):
            sel = [r for r in rows if r["split"] == split]
            for k in keys:
                self.log(
                    f"val/{split}/{k}", float(np.mean([r[k] for r in sel])), batch_size=len(sel)
                )
        for k in keys:
            self.log(
                f"val/{k}",
                float(np.mean([r[k] for r in rows])),
                prog_bar=k == "valid_rate",
                batch_size=len(rows),
            )

    def on_fit_end(self):
        if self.trainer is None or not self.trainer.is_global_zero:
            return
        root = Path(self.trainer.log_dir or self.trainer.default_root_dir)
        planners.save(
            self.planner(), root / "franka-planner.pt", info={"global_step": int(self.global_step)}
        )


def fit_cli(args=None, *, run: bool = True):
    """``LightningCLI`` in subclass mode, as ``bf fit`` runs it for a config whose ``model:`` has a
    ``class_path`` (e.g. ``fit_cli(["fit", "--config", "configs/franka.yaml"])``)."""
    from lightning.pytorch.cli import LightningCLI

    return LightningCLI(
        subclass_mode_model=True,
        subclass_mode_data=True,
        args=args,
        run=run,
        save_config_kwargs={"overwrite": True},
    )
