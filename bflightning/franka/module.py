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

Planning (:func:`plan_joint`) is Canonicalize-Infer-Decanonicalize with the same twins
(bridge prior, :func:`bflightning.cfg.guided_velocity`, :func:`bflightning.sampler.euler`), in
float64 outside the field. Validation plans held-out tasks with ``val_candidates`` candidates and
logs the joint-space metrics of :mod:`bflightning.franka.metrics` (joint-limit violations are
invalid) per split: ``val/train/*`` (held-out tasks starting in A) and ``val/eval/*`` (tasks
starting in B, C, D: zero-shot transfer).
"""

from __future__ import annotations

import copy
import math
import time
from pathlib import Path

import numpy as np
import torch
from lightning.pytorch import LightningModule

from bflightning import cfg, coupling, flow, prior, sampler
from bflightning.franka import joint
from bflightning.module import ema_update
from bflightning.nets import DOF, FrankaNet

__all__ = [
    "FrankaModule",
    "plan_joint",
    "plan_with_settings",
    "prior_from_noise",
    "network_inputs",
    "save_franka_planner",
    "load_franka_planner",
    "evaluate_planner",
    "fit_cli",
    "PRIORS",
]

#: priors of the flow: BridgeFlow's bridge, or plain flow matching's standard Gaussian (FlowMP)
PRIORS = ("bridge", "gaussian")

#: joint-1 limits of the Panda URDF (radians), ``bflightning.franka.robot.load_panda().limits``
Q1_LOWER, Q1_UPPER = -2.9671, 2.9671


def _q1_limits() -> tuple[float, float]:
    from bflightning.franka.robot import load_panda

    lim = load_panda().limits
    return float(lim.lower[0]), float(lim.upper[0])


def guided_field(net, xin, t, s_in, g_in, emb, no, limits, omega):
    """One :class:`FrankaNet` call on a task batch, both classifier-free guidance branches in one
    batched forward when ``omega`` is given (Eq. (6)): ``(B, K, N, 7)`` float64.

    Parameters
    ----------
    xin : (B, K, N, 7) tensor in the network's dtype; t : float
    s_in, g_in : (B, 7) start and goal as the network sees them; emb : the encoded maps (B, ...)
    no : (B,) bool null mask of the conditional branch; limits : the joint-1 limit inputs (B, 2)
    omega : float or None
    """
    if omega is None:
        return net.field(xin, t, s_in, g_in, emb, no, limits).double()
    B = xin.shape[0]
    v2 = net.field(torch.cat([xin, xin]), t, torch.cat([s_in, s_in]), torch.cat([g_in, g_in]),
                   torch.cat([emb, emb]), torch.cat([no, ~no]),
                   torch.cat([limits, limits])).double()
    return cfg.guided_velocity(v2[:B], v2[B:], float(omega))


def plan_joint(
    net: FrankaNet,
    q_start,
    q_goal,
    eps,
    map_canon,
    *,
    sigma: float,
    steps: int,
    omega: float | None = 1.0,
    pin_endpoints: bool = True,
    q1_lower: float = Q1_LOWER,
    q1_upper: float = Q1_UPPER,
    frame: str = "world",
    prior: str = "bridge",
    canonicalize: bool = True,
):
    """Plan a batch of joint-space tasks: canonicalize, Euler-integrate the field, decanonicalize.

    Parameters
    ----------
    net : FrankaNet; its dtype is the dtype fed to the field
    q_start, q_goal : (B, 7) tensors, world frame (radians)
    eps : (B, K, N, 7) tensor, standard normal noise, canonical frame
    map_canon : (B, C, H, W) tensor, the maps in the network's frame: canonical maps
        (:func:`bflightning.franka.scene.canonical_map`), or with ``canonicalize=False`` the world
        maps (:func:`bflightning.franka.datamodule.franka_world_maps`, rotation 0)
    sigma : float >= 0, bridge prior scale; steps : int >= 1, Euler steps
    omega : float or None, CFG weight (None: conditional branch only)
    pin_endpoints : bool, zero the velocity of the first and last waypoint (exact ends)
    q1_lower, q1_upper : joint-1 limits (radians) fed as the canonical interval to a network with
        ``condition_on_limits`` (the robot's by default; a check of the full symmetry shifts them)
    frame : "world" (default) or "canon"
    prior : "bridge" (default; Eq. (1) from start to goal, ``sigma``) or "gaussian" (plain flow
        matching, FlowMP-style: ``x0 = eps`` with the start and goal in-painted as the first and
        last waypoint, :func:`prior_from_noise`)
    canonicalize : bool, default True. False: the world-frame planner (FlowMP/MPD-style
        baselines): no q1 shift, the network sees the world start and goal, the world map and the
        robot's fixed joint-1 interval, so it is not q1-shift equivariant

    Returns
    -------
    x : (B, K, N, 7) float64 tensor in ``frame``
    """
    if frame not in ("world", "canon"):
        raise ValueError(f"frame must be 'world' or 'canon', got {frame!r}")
    check_prior(prior)
    dtype = next(net.parameters()).dtype
    q_start = torch.as_tensor(q_start).double()
    q_goal = torch.as_tensor(q_goal, device=q_start.device).double()
    if q_start.ndim != 2 or q_start.shape[-1] != DOF or q_goal.shape != q_start.shape:
        raise ValueError(
            f"q_start and q_goal must have shape (B, 7), got {tuple(q_start.shape)} "
            f"and {tuple(q_goal.shape)}"
        )
    B = q_start.shape[0]
    s_c, g_c, limits = network_inputs(q_start, q_goal, q1_lower, q1_upper, canonicalize)
    limits = limits.to(dtype)
    x0 = prior_from_noise(prior, s_c, g_c, eps.double(), float(sigma))
    no = torch.zeros(B, dtype=torch.bool, device=q_start.device)
    with torch.no_grad():
        emb = net.encode_map(torch.as_tensor(map_canon, device=q_start.device).to(dtype))
        s_in, g_in = s_c.to(dtype), g_c.to(dtype)

        def field(x, t):
            v = guided_field(net, x.to(dtype), t, s_in, g_in, emb, no, limits, omega)
            if pin_endpoints:
                v = v.clone()
                v[..., 0, :] = 0.0
                v[..., -1, :] = 0.0
            return v

        x = sampler.euler(field, x0, int(steps))
    return network_frame_to(x, q_start, canonicalize, frame)


def check_prior(prior_name: str) -> str:
    """``prior_name`` if it is one of :data:`PRIORS`, else a one-line ValueError."""
    if prior_name not in PRIORS:
        raise ValueError(f"prior must be one of {PRIORS}, got {prior_name!r}")
    return prior_name


def network_inputs(q_start, q_goal, q1_lower, q1_upper, canonicalize: bool = True):
    """Start, goal and joint-1 interval in the network's frame.

    Parameters
    ----------
    q_start, q_goal : (B, 7) tensors, world frame (radians)
    q1_lower, q1_upper : float, the robot's joint-1 limits
    canonicalize : bool; True: the q1-shifted canonical frame (start q1 = 0, interval
        ``(lower - q1_start, upper - q1_start)``); False: the world frame, the start and goal as
        they are and the fixed interval ``(lower, upper)``

    Returns
    -------
    start_net, goal_net : (B, 7) tensors; limits_net : (B, 2) tensor (dtype of ``q_start``)
    """
    if canonicalize:
        s_n = joint.canonicalize(q_start, q_start)  # q1 exactly 0
        g_n = joint.goal_canon(q_start, q_goal)
        lo, hi = joint.q1_limits_canon(q_start, q1_lower, q1_upper)
    else:
        s_n, g_n = q_start.clone(), q_goal.to(q_start).clone()
        lo = torch.full_like(q_start[:, 0], float(q1_lower))
        hi = torch.full_like(q_start[:, 0], float(q1_upper))
    return s_n, g_n, torch.stack([lo, hi], -1)


def network_frame_to(x, q_start, canonicalize: bool, frame: str):
    """Trajectories ``x`` (B, K, N, 7) of the network's frame in ``frame`` ("world"/"canon")."""
    if canonicalize:
        return x if frame == "canon" else joint.decanonicalize(x, q_start)
    return joint.canonicalize(x, q_start) if frame == "canon" else x


def prior_from_noise(prior_name: str, start, goal, eps, sigma: float):
    """Prior sample of the flow from standard-normal noise, in the network's frame.

    Parameters
    ----------
    prior_name : "bridge" (:func:`bflightning.prior.bridge_from_noise`, Eq. (1)) or "gaussian"
        (plain flow matching: ``x0 = eps`` with waypoint 0 set to ``start`` and waypoint N-1 to
        ``goal``, the in-painting of :func:`bflightning.sampler.plan` with ``prior="gaussian"``)
    start, goal : (B, 7) tensors; eps : (B, K, N, 7) tensor; sigma : float, bridge scale

    Returns
    -------
    x0 : (B, K, N, 7) tensor (dtype of ``eps``)
    """
    check_prior(prior_name)
    s, g = start.to(eps)[:, None, :], goal.to(eps)[:, None, :]
    if prior_name == "bridge":
        return prior.bridge_from_noise(s, g, eps, float(sigma))
    x0 = eps.clone()
    x0[..., 0, :] = s
    x0[..., -1, :] = g
    return x0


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

    def planner_settings(self) -> dict:
        """What a planner needs besides the weights."""
        h = self.hparams
        return {
            "method": "flow",
            "prior": str(h.get("prior", "bridge")),
            "canonicalize": bool(h.get("canonicalize", True)),
            "sigma": float(h.sigma),
            "steps": int(h.val_steps),
            "omega": None if h.val_omega is None else float(h.val_omega),
            "map_heights": [float(x) for x in h.map_heights],
            "map_size": float(h.map_size),
            "map_resolution": int(h.map_resolution),
        }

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

    # -- planning and validation -----------------------------------------------------------------
    def plan(self, q_start, q_goal, map_canon, eps, *, steps=None, omega="default", net=None):
        """Plan with the planning weights (EMA when enabled); see :func:`plan_joint`
        (``map_canon``: the maps in the network's frame, world maps when not canonicalizing).

        Returns (B, K, N, 7) float64 tensor, world frame.
        """
        h = self.hparams
        return plan_joint(
            self.planner_net if net is None else net,
            q_start,
            q_goal,
            eps,
            map_canon,
            sigma=float(h.sigma),
            steps=int(h.val_steps) if steps is None else int(steps),
            omega=h.val_omega if omega == "default" else omega,
            pin_endpoints=True,
            q1_lower=self.q1_lower,
            q1_upper=self.q1_upper,
            prior=h.get("prior", "bridge"),
            canonicalize=self.canonical,
        )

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
        x = self.plan(start, goal, self.batch_map(batch), eps).cpu().numpy()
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
        save_franka_planner(
            self, root / "franka-planner.pt", info={"global_step": int(self.global_step)}
        )


def save_franka_planner(module: FrankaModule, path, *, info: dict | None = None) -> Path:
    """Write the planning weights (EMA when enabled), the network shape and the planner settings.

    The file holds tensors, numbers, strings, lists and dicts only
    (``torch.load(weights_only=True)`` reads it).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    kw = module.net_kwargs()
    kw["multipliers"] = list(kw["multipliers"])
    state = {
        k: v.detach().cpu().float().clone() for k, v in module.planner_net.state_dict().items()
    }
    torch.save(
        {
            "format": "bridgeflow-franka-planner/1",
            "net_kwargs": kw,
            "planner": module.planner_settings(),
            "q1_limits": [module.q1_lower, module.q1_upper],
            "state_dict": state,
            "info": dict(info or {}),
        },
        path,
    )
    return path


def load_franka_planner(path):
    """Read a file of :func:`save_franka_planner`.

    Returns ``(FrankaNet in eval mode, planner settings dict)``.
    """
    path = Path(path)
    if not path.exists():
        raise ValueError(f"checkpoint not found: {path}")
    ck = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(ck, dict) or ck.get("format") != "bridgeflow-franka-planner/1":
        raise ValueError(f"{path} is not a Franka planner checkpoint")
    kw = dict(ck["net_kwargs"])
    kw["multipliers"] = tuple(kw["multipliers"])
    net = FrankaNet(**kw)
    net.load_state_dict(ck["state_dict"])
    settings = {"method": "flow", "prior": "bridge", "canonicalize": True}
    settings.update(ck["planner"])  # files written before the baselines lack the three keys
    settings["q1_lower"], settings["q1_upper"] = (float(v) for v in ck["q1_limits"])
    return net.eval(), settings


def plan_with_settings(
    net: FrankaNet, settings: dict, q_start, q_goal, eps, map_net, *, steps=None
):
    """Plan with a loaded planner (:func:`load_franka_planner`): the flow planner
    (:func:`plan_joint`) or, for ``settings["method"] == "diffusion"``, DDIM
    (:func:`bflightning.franka.diffusion.ddim_joint`).

    Parameters
    ----------
    net, settings : as returned by :func:`load_franka_planner`
    q_start, q_goal : (B, 7) tensors, world frame; eps : (B, K, N, 7) standard normal noise
    map_net : (B, C, H, W) tensor, maps in the network's frame (canonical, or world when
        ``settings["canonicalize"]`` is False)
    steps : int or None, Euler / DDIM steps (None: the stored ``settings["steps"]``)

    Returns
    -------
    x : (B, K, N, 7) float64 tensor, world frame
    """
    st = settings
    steps = int(st["steps"]) if steps is None else int(steps)
    method = st.get("method", "flow")
    if method == "diffusion":
        from bflightning.franka.diffusion import ddim_joint, joint_abar

        return ddim_joint(
            net,
            q_start,
            q_goal,
            eps,
            map_net,
            steps=steps,
            abar=joint_abar(st),
            omega=st["omega"],
            guidance=st.get("guidance"),
            x0_clip=st.get("x0_clip"),
            state_scale=st.get("state_scale"),
            canonicalize=bool(st.get("canonicalize", False)),
            q1_lower=st["q1_lower"],
            q1_upper=st["q1_upper"],
        )
    if method != "flow":
        raise ValueError(f"unknown planner method {method!r}: expected 'flow' or 'diffusion'")
    return plan_joint(
        net,
        q_start,
        q_goal,
        eps,
        map_net,
        sigma=st["sigma"],
        steps=steps,
        omega=st["omega"],
        q1_lower=st["q1_lower"],
        q1_upper=st["q1_upper"],
        prior=st.get("prior", "bridge"),
        canonicalize=bool(st.get("canonicalize", True)),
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


def evaluate_planner(
    checkpoint,
    data,
    *,
    tasks_per_pair: int = 2,
    candidates: int = 16,
    seed: int = 0,
    margin: float = 0.0,
    pairs=None,
    steps: int | None = None,
    task_indices=None,
) -> list[dict]:
    """Plan and score dataset tasks with a saved planner, per task (joint-space metrics).

    Parameters
    ----------
    checkpoint : path of a :func:`save_franka_planner` file
    data : path of a Franka dataset (:func:`bflightning.scenes.franka.data.load_dataset`)
    tasks_per_pair : int, the first tasks of each region pair (in dataset order)
    candidates : int, K; seed : int, seeds the noise (``torch.Generator``)
    margin : float, clearance of the collision checker (metres), default 0
    pairs : list of str like "AB", default every pair of the dataset
    steps : int or None, Euler (flow) or DDIM (diffusion) steps; None: the planner's stored steps
    task_indices : sequence of int or None, dataset task indices to plan (in this order) instead
        of ``tasks_per_pair`` / ``pairs``

    Returns
    -------
    list of dict (``pair``, ``split``, ``task_id``, ``index``, ``valid_rate``, ``success``,
    ``collision_intensity``, ``time_s``: wall time of planning the K candidates), one per task.
    Flow planners, diffusion planners and world-frame baselines are planned as stored in their
    settings (:func:`plan_with_settings`).
    """
    from bflightning.franka.collision import FrankaCollisionChecker
    from bflightning.franka.datamodule import franka_canonical_maps, franka_world_maps
    from bflightning.franka.metrics import evaluate
    from bflightning.scenes.franka.data import load_dataset

    net, st = load_franka_planner(checkpoint)
    d = load_dataset(data)
    pair = np.char.add(d.start_region.astype(str), d.goal_region.astype(str))
    if task_indices is not None:
        idx = np.asarray(task_indices, dtype=int).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= len(pair)):
            raise ValueError(f"task_indices must lie in [0, {len(pair)}), got {idx.tolist()}")
    else:
        want = sorted(set(pair.tolist())) if pairs is None else list(pairs)
        idx = np.concatenate(
            [np.flatnonzero(pair == p)[: int(tasks_per_pair)] for p in want]
        ).astype(int)
    map_fn = franka_canonical_maps if st.get("canonicalize", True) else franka_world_maps
    maps = map_fn(
        d.scenes,
        d.scene_index[idx],
        d.starts[idx],
        size=st["map_size"],
        resolution=st["map_resolution"],
        heights=st["map_heights"],
    )
    checkers = {}
    g = torch.Generator().manual_seed(int(seed))
    rows = []
    for j, i in enumerate(idx):
        eps = torch.randn(
            1, int(candidates), net.n_waypoints, DOF, generator=g, dtype=torch.float64
        )
        t0 = time.perf_counter()
        x = plan_with_settings(
            net,
            st,
            torch.from_numpy(d.starts[i][None]),
            torch.from_numpy(d.goals[i][None]),
            eps,
            torch.from_numpy(maps[j][None]),
            steps=steps,
        )[0].numpy()
        elapsed = time.perf_counter() - t0
        s = int(d.scene_index[i])
        if s not in checkers:
            checkers[s] = FrankaCollisionChecker(d.scenes[s], margin=float(margin))
        m = evaluate(x, checkers[s], start=d.starts[i], goal=d.goals[i])
        rows.append(
            {
                "pair": str(pair[i]),
                "split": str(d.split[i]),
                "task_id": int(d.task_id[i]),
                "index": int(i),
                "valid_rate": m.valid_rate,
                "success": float(m.success),
                "collision_intensity": m.collision_intensity,
                "time_s": float(elapsed),
            }
        )
    return rows


def planner_from_lightning_checkpoint(ckpt, out, *, info: dict | None = None) -> Path:
    """Export a Lightning checkpoint of :class:`FrankaModule` (e.g. ``last.ckpt``) as a planner
    file of :func:`save_franka_planner` (the EMA weights when enabled)."""
    ckpt = Path(ckpt)
    if not ckpt.exists():
        raise ValueError(f"checkpoint not found: {ckpt}")
    raw = torch.load(ckpt, map_location="cpu", weights_only=True)
    hp = {k: v for k, v in raw["hyper_parameters"].items() if not k.startswith("_")}
    if "diffusion_steps" in hp:
        from bflightning.franka.diffusion import FrankaDiffusionModule as cls
    else:
        cls = FrankaModule
    module = cls(**hp)
    module.load_state_dict(raw["state_dict"])
    meta = {"global_step": int(raw.get("global_step", -1)), "source": ckpt.name}
    meta.update(info or {})
    return save_franka_planner(module, out, info=meta)
