"""``PlannerModule``: what every training method shares, written once for every task space.

- the network, built by the task space (:mod:`bflightning.spaces`) from one shared
  shape (``n_waypoints``, ``base_width``, ``multipliers``, ``map_width``, ``cond_dim``), with an
  EMA copy used for validation and export;
- AdamW with a linear warm-up and a cosine (or constant) schedule (:func:`lr_factor`);
- the training noise: one ``torch.Generator`` per rank seeded from ``seed``, its state saved in
  every checkpoint, so a resumed run draws exactly the numbers an uninterrupted one would; the
  initial weights come from ``seed`` too (a forked RNG, no global seeding);
- validation: every task planned with ``val_candidates`` candidates from noise seeded by
  ``val_seed`` and the task's index (the same noise at every validation and on any number of
  ranks), scored by the space, and logged per split (``val/train/*``, ``val/unseen/*``) and
  overall (``val/*``); sums and counts are reduced across ranks before the means are logged
  (``sync_dist=True``).

Subclasses (:class:`~bflightning.training.flow.FlowMatchingModule`,
:class:`~bflightning.training.diffusion.DiffusionModule`) supply the loss
(:meth:`PlannerModule.loss`), the validation planner (:meth:`PlannerModule.plan`) and the planner
settings saved with the exported weights (:meth:`PlannerModule.planner_settings`).
"""

from __future__ import annotations

import copy
import math

import torch
from lightning.pytorch import LightningModule

from bflightning import planners
from bflightning.nets.blocks import ACTIVATIONS, DEFAULT_ACTIVATION
from bflightning.spaces import PlanarSpace, TaskSpace, space_from_config

__all__ = ["PlannerModule", "ema_update", "lr_factor", "LR_SCHEDULES", "VAL_KEYS"]

LR_SCHEDULES = ("cosine", "constant")
VAL_KEYS = ("valid_rate", "success", "collision_intensity")


def ema_update(net_ema, net, ema_decay: float, step: int) -> None:
    """One EMA step of ``net_ema`` towards ``net`` with the warm-up decay
    ``min(ema_decay, (1 + step) / (10 + step))``; buffers are copied."""
    decay = min(float(ema_decay), (1.0 + step) / (10.0 + step))
    with torch.no_grad():
        ema_p = list(net_ema.parameters())
        torch._foreach_lerp_(ema_p, [p.detach() for p in net.parameters()], 1.0 - decay)
        for be, b in zip(net_ema.buffers(), net.buffers(), strict=True):
            be.copy_(b)


def lr_factor(step: int, *, warmup_steps: int, total_steps: int, schedule: str = "cosine",
              min_lr_ratio: float = 0.1) -> float:
    """Learning-rate multiplier at optimiser step ``step``: linear warm-up over ``warmup_steps``,
    then ``schedule`` ("cosine" from 1 to ``min_lr_ratio`` at ``total_steps``, or "constant").

    Examples
    --------
    >>> lr_factor(0, warmup_steps=10, total_steps=100)
    0.1
    >>> lr_factor(100, warmup_steps=10, total_steps=100, min_lr_ratio=0.05)
    0.05
    """
    warm = max(int(warmup_steps), 0)
    if step < warm:
        return (step + 1) / warm
    if schedule == "constant":
        return 1.0
    frac = min(1.0, (step - warm) / max(int(total_steps) - warm, 1))
    return min_lr_ratio + (1 - min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * frac))


class PlannerModule(LightningModule):
    """Base of the training methods (see the module docstring).

    Parameters
    ----------
    space : TaskSpace (or its :meth:`~TaskSpace.config` dict), the robot and the frame; default
        :class:`PlanarSpace`
    n_waypoints, base_width, multipliers, map_width, cond_dim : the network's shape (64, 32,
        (1, 2, 4), 32, 128)
    p_drop : float in [0, 1], probability of replacing a task's map by the null embedding (CFG)
    lr, weight_decay : AdamW (1e-3, 0.0)
    warmup_steps, lr_schedule, min_lr_ratio : :func:`lr_factor` (200, "cosine", 0.1)
    ema_decay : float in [0, 1), EMA of the weights for validation and export (0: off), 0.999
    val_candidates : int, K per validation task (40); val_omega : CFG weight (1.0 or None)
    val_seed : int, seeds the validation noise; seed : int, seeds the initial weights and the
        training noise (rank ``r`` draws from ``seed + 1_000_003 r``)
    activation : str, the network's nonlinearity, a key of
        :data:`bflightning.nets.blocks.ACTIVATIONS`, default ``"mish"`` (every shipped planner)
    init_from : str or None, a planner file (``.pt`` or ``.ckpt``, :func:`planners.load`) whose
        weights start the network and its EMA copy instead of the ``seed``'s random ones (a
        fine-tune); its network's shape must be this module's (one-line ValueError otherwise). A
        resumed run takes its weights from the checkpoint, as always. An average-velocity network
        (``interval_cond``) may start from an instantaneous one's file: its step-length
        embedding keeps its zero initialisation, so the start plans as the file does. Default
        None
    """

    def __init__(self, space: TaskSpace | None = None, n_waypoints: int = 64,
                 base_width: int = 32, multipliers: tuple[int, ...] = (1, 2, 4),
                 map_width: int = 32, cond_dim: int = 128, p_drop: float = 0.1, lr: float = 1e-3,
                 weight_decay: float = 0.0, warmup_steps: int = 200, lr_schedule: str = "cosine",
                 min_lr_ratio: float = 0.1, ema_decay: float = 0.999, val_candidates: int = 40,
                 val_omega: float | None = 1.0, val_seed: int = 0, seed: int = 0,
                 activation: str = DEFAULT_ACTIVATION, init_from: str | None = None):
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {tuple(ACTIVATIONS)}, got {activation!r}")
        if lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule must be one of {LR_SCHEDULES}, got {lr_schedule!r}")
        if not 0.0 <= p_drop <= 1.0:
            raise ValueError(f"p_drop must lie in [0, 1], got {p_drop}")
        if not 0.0 <= ema_decay < 1.0:
            raise ValueError(f"ema_decay must lie in [0, 1), got {ema_decay}")
        if not 0.0 <= min_lr_ratio <= 1.0:
            raise ValueError(f"min_lr_ratio must lie in [0, 1], got {min_lr_ratio}")
        self.space = PlanarSpace() if space is None else space_from_config(space)

    def _finish_init(self) -> None:
        """Called by a subclass once its own hyper-parameters are saved: builds the network."""
        h = self.hparams
        h["space"] = self.space.config()  # plain values: the checkpoint rebuilds the space
        with torch.random.fork_rng(devices=[]):  # the initial weights from ``seed`` alone
            torch.manual_seed(int(h.seed))
            self.net = self.space.build_net(self.net_kwargs())
        if h.get("init_from"):
            self._load_init_weights(str(h.init_from))
        self.net_ema = copy.deepcopy(self.net).requires_grad_(False) if h.ema_decay > 0 else None
        self._generator: torch.Generator | None = None
        self._generator_state: torch.Tensor | None = None
        self._val_rows: list[dict] = []

    def _load_init_weights(self, path: str) -> None:
        """The ``init_from`` planner's weights into ``self.net`` (see the class docstring)."""
        src = planners.load(path)
        mine = planners.spec(self._planner(self.net))
        theirs = planners.spec(src)
        # an average-velocity network may start from an instantaneous one: its step-length
        # embedding (zero at initialisation) is the only difference and keeps its initial weights
        grows = bool(mine["net"].get("interval_cond")) and not theirs["net"].get("interval_cond")
        if grows:
            mine = {**mine, "net": {k: v for k, v in mine["net"].items() if k != "interval_cond"}}
        for key, what in (("net", "network shape"), ("space", "task space")):
            if mine[key] != theirs[key]:
                raise ValueError(f"init_from {path}: its {what} {theirs[key]} differs from "
                                 f"this model's {mine[key]}")
        with torch.no_grad():
            missing, unexpected = self.net.load_state_dict(
                {k: v.to(torch.float32) for k, v in src.net.state_dict().items()}, strict=not grows)
        if any(not k.startswith("interval_embed.") for k in missing) or unexpected:
            raise ValueError(f"init_from {path}: weights missing {missing}, "
                             f"unexpected {unexpected}")

    # -- the network --------------------------------------------------------------------------
    def net_kwargs(self) -> dict:
        """Keyword arguments of the space's network (stored in every planner file)."""
        h = self.hparams
        return self.space.net_kwargs(n_waypoints=h.n_waypoints, base_width=h.base_width,
                                     multipliers=h.multipliers, map_width=h.map_width,
                                     cond_dim=h.cond_dim,
                                     activation=h.get("activation", DEFAULT_ACTIVATION))

    @property
    def planner_net(self) -> torch.nn.Module:
        """The weights used for planning: the EMA copy when enabled."""
        return self.net_ema if self.net_ema is not None else self.net

    @property
    def canonicalize(self) -> bool:
        return self.space.canonicalize

    # -- the training noise -------------------------------------------------------------------
    @property
    def generator(self) -> torch.Generator:
        """This rank's training generator (on the module's device)."""
        dev = self.device
        if self._generator is None or self._generator.device != dev:
            g = torch.Generator(device=dev)
            if self._generator_state is not None:
                g.set_state(self._generator_state)
            else:
                rank = int(getattr(self.trainer, "global_rank", 0)) if self._trainer else 0
                g.manual_seed(int(self.hparams.seed) + 1_000_003 * rank)
            self._generator, self._generator_state = g, None
        return self._generator

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        # a Lightning checkpoint planners.load reads without this class (the weights are the
        # state_dict's net_ema./net. entries)
        checkpoint["planner"] = planners.spec(self.planner())
        gen = self._generator
        state = gen.get_state() if gen is not None else self._generator_state
        if state is not None:
            key = f"rank{int(self.global_rank)}"
            if self.trainer is not None and self.trainer.world_size > 1:
                states = self.all_gather(state.to(self.device))  # (world, n) uint8
                # clone: a row of the gathered tensor is a view at an offset into one storage,
                # and torch.Generator.set_state does not honour a view's offset (rank 1's state
                # came back "Invalid mt19937 state" on resume)
                checkpoint["training_generator"] = {f"rank{r}": s.cpu().clone()
                                                    for r, s in enumerate(states)}
            else:
                checkpoint["training_generator"] = {key: state.cpu()}

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        states = checkpoint.get("training_generator") or {}
        rank = int(getattr(self.trainer, "global_rank", 0)) if self._trainer else 0
        state = states.get(f"rank{rank}")
        if state is not None:
            # clone: checkpoints written before the clone above hold each rank's state as a view
            # into the gathered tensor (see on_save_checkpoint); a standalone copy restores it
            self._generator, self._generator_state = None, state.to(torch.uint8).cpu().clone()

    # -- training -----------------------------------------------------------------------------
    def loss(self, batch, generator: torch.Generator | None = None) -> dict:
        """``{"loss": tensor, **floats to log}`` of one training batch (subclasses)."""
        raise NotImplementedError

    def training_step(self, batch, batch_idx):
        out = self.loss(batch, self.generator)
        B = batch["start"].shape[0]
        self.log("train/loss", out["loss"], prog_bar=True, batch_size=B)
        for k, v in out.items():
            if k != "loss":
                self.log(f"train/{k}", v, batch_size=B)
        return out["loss"]

    def optimizer_step(self, *args, **kwargs):
        # the EMA follows every optimiser step inside the step itself, so that a checkpoint
        # written by a callback after the batch holds the EMA of the same step
        super().optimizer_step(*args, **kwargs)
        if self.net_ema is not None:
            ema_update(self.net_ema, self.net, self.hparams.ema_decay, self.global_step)

    def configure_optimizers(self):
        h = self.hparams
        opt = torch.optim.AdamW(self.net.parameters(), lr=float(h.lr),
                                weight_decay=float(h.weight_decay))
        trainer = self._trainer
        total = trainer.max_steps if trainer is not None and trainer.max_steps > 0 else 10_000
        kw = dict(warmup_steps=int(h.warmup_steps), total_steps=int(total),
                  schedule=str(h.lr_schedule), min_lr_ratio=float(h.min_lr_ratio))
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda step: lr_factor(step, **kw))
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}

    # -- planning and validation --------------------------------------------------------------
    def planner_settings(self):
        """The planner's settings (:mod:`bflightning.planners.settings`; subclasses)."""
        raise NotImplementedError

    def planner(self, net=None) -> planners.Planner:
        """The planner object of the planning weights (EMA when enabled) and the validation
        settings: what validation plans with and the export writes."""
        return self._planner(self.planner_net if net is None else net)

    def _planner(self, net) -> planners.Planner:
        # the planner's space: the trainer's settings at their defaults, as the file reads back
        return planners.make_planner(self.space.planner_space, net, self.planner_settings(),
                                     net_kwargs=self.net_kwargs())

    def plan(self, batch, eps, *, net=None, steps=None, **settings):
        """World-frame plans ``(B, K, N, d)`` float64 of a validation-layout batch, by the
        planner object (``settings`` override its settings, e.g. ``omega=2.0``)."""
        planner = self.planner(net)
        if settings:
            planner = planner.with_settings(**settings)
        return planner.plan(batch["start"], batch["goal"], self.space.plan_scenes(batch["scenes"]),
                            eps, steps, maps=batch["maps"])

    def validation_noise(self, batch, K: int | None = None) -> torch.Tensor:
        """(B, K, N, d) standard normal noise, one generator per task seeded by ``val_seed`` and
        the task's index in the validation set (``batch["index"]``)."""
        h = self.hparams
        K = int(h.val_candidates) if K is None else int(K)
        eps = []
        for i in batch["index"].tolist():
            g = torch.Generator().manual_seed(int(h.val_seed) * 100_003 + int(i))
            eps.append(torch.randn(K, int(h.n_waypoints), self.space.d, generator=g))
        return torch.stack(eps).to(self.device)

    def validation_step(self, batch, batch_idx):
        eps = self.validation_noise(batch)
        with torch.no_grad():
            x = self.plan(batch, eps).double().cpu().numpy()
        s, g = batch["start"].double().cpu().numpy(), batch["goal"].double().cpu().numpy()
        for b in range(x.shape[0]):
            row = self.space.evaluate(x[b], batch["scenes"][b], s[b], g[b])
            row.update(self.extra_validation(batch, eps, b) or {})
            row["split"] = batch["split"][b]
            self._val_rows.append(row)

    def extra_validation(self, batch, eps, b: int) -> dict | None:
        """More per-task validation numbers (a subclass hook; none by default)."""
        return None

    def validation_keys(self) -> tuple[str, ...]:
        """The names of the per-task validation numbers (the same on every rank)."""
        return VAL_KEYS

    def on_validation_epoch_end(self):
        rows, self._val_rows = self._val_rows, []
        keys = self.validation_keys()
        groups = {"": rows, **{f"{s}/": [r for r in rows if r["split"] == s] for s in
                               ("train", "unseen")}}
        # sums and counts over every rank, then the means (identical on every rank)
        sums = torch.tensor([[sum(float(r[k]) for r in sel) for k in keys] + [len(sel)]
                             for sel in groups.values()], dtype=torch.float64, device=self.device)
        if self._trainer is not None and self.trainer.world_size > 1:
            sums = self.trainer.strategy.reduce(sums, reduce_op="sum")
        for (prefix, _), row in zip(groups.items(), sums.cpu().numpy(), strict=True):
            if row[-1] == 0:
                continue
            for k, total in zip(keys, row[:-1], strict=True):
                self.log(f"val/{prefix}{k}", float(total / row[-1]), sync_dist=True,
                         prog_bar=(prefix == "" and k == "valid_rate"), batch_size=int(row[-1]))
