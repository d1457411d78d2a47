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
``python -m bflightning.diffusion --config configs/baselines/mpd.yaml``. The exported ``planner.pt`` holds ``planner["method"] == "diffusion"`` and is
read by :func:`bflightning.evaluation.load_method`.
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass

import numpy as np
import torch

from bflightning import canon, cfg
from bflightning.module import BridgeFlowModule, frame_batch, reflect_batch
from bflightning.nets import PlannerNet

__all__ = [
    "SCHEDULES",
    "alphas_cumprod",
    "ddim_timesteps",
    "inpaint_endpoints",
    "clip_to_window",
    "collision_cost",
    "smoothness_cost",
    "guide",
    "ddim_sample",
    "DiffusionPlanner",
    "DiffusionModule",
    "default_planner_settings",
    "is_diffusion_checkpoint",
    "load_diffusion",
    "run_cli",
]

SCHEDULES = ("cosine", "linear")


def alphas_cumprod(T: int, schedule: str = "cosine", *, cosine_s: float = 0.008):
    """Cumulative products ``abar_k`` of a DDPM noise schedule, ``k = 0..T-1``.

    Parameters
    ----------
    T : int >= 1, diffusion steps
    schedule : "cosine" (Nichol & Dhariwal, offset ``cosine_s``, betas clipped to 0.999) or
        "linear" (betas from 1e-4 to 0.02 scaled to T = 1000)

    Returns
    -------
    abar : (T,) float64 tensor, decreasing in (0, 1)
    """
    T = int(T)
    if T < 1:
        raise ValueError(f"diffusion_steps must be >= 1, got {T}")
    if schedule == "cosine":
        s = torch.arange(T + 1, dtype=torch.float64) / T
        f = torch.cos((s + cosine_s) / (1 + cosine_s) * math.pi / 2) ** 2
        betas = torch.clamp(1 - f[1:] / f[:-1], max=0.999)
    elif schedule == "linear":
        scale = 1000.0 / T
        betas = torch.linspace(scale * 1e-4, min(scale * 0.02, 0.999), T, dtype=torch.float64)
    else:
        raise ValueError(f"beta_schedule must be one of {SCHEDULES}, got {schedule!r}")
    return torch.cumprod(1 - betas, dim=0)


def ddim_timesteps(T: int, steps: int) -> list[int]:
    """``steps`` training step indices from ``T - 1`` down to 0, evenly spaced (DDIM's
    sub-sequence).

    Examples
    --------
    >>> ddim_timesteps(100, 5)
    [99, 74, 50, 25, 0]
    """
    steps = int(steps)
    if not 1 <= steps <= int(T):
        raise ValueError(f"DDIM steps must lie in [1, {T}], got {steps}")
    return [int(k) for k in np.round(np.linspace(int(T) - 1, 0, steps)).astype(int)]


def inpaint_endpoints(x_canon, distance, *, ends=None):
    """The trajectories with waypoint 0 set to ``(0, 0)`` and waypoint N-1 to ``(distance, 0)``.

    Parameters
    ----------
    x_canon : (B, K, N, 2) tensor, canonical frame
    distance : (B,) tensor, ``||goal - start||``
    ends : (B, 4) tensor, optional: the start and goal in the network's frame (the world-frame
        variant, :mod:`bflightning.frames`); replaces ``(0, 0), (distance, 0)``

    Returns
    -------
    (B, K, N, 2) tensor (a new tensor)
    """
    B, K, N, _ = x_canon.shape
    if ends is None:
        first = torch.zeros(B, K, 1, 2, dtype=x_canon.dtype, device=x_canon.device)
        last = torch.stack(
            [distance.to(x_canon.dtype), torch.zeros_like(distance, dtype=x_canon.dtype)], -1
        )
        last = last[:, None, None, :].expand(B, K, 1, 2)
    else:
        ends = ends.to(x_canon.dtype)
        first = ends[:, None, None, :2].expand(B, K, 1, 2)
        last = ends[:, None, None, 2:].expand(B, K, 1, 2)
    return torch.cat([first, x_canon[:, :, 1:-1], last], dim=2)


def clip_to_window(x, distance, size: float):
    """Clamp points to the map window of the network frame: ``[d/2 - size/2, d/2 + size/2] x
    [-size/2, size/2]`` (the window of :func:`bflightning.scene.canonical_map`, centred on the
    reference segment's midpoint ``(d/2, 0)``).

    Parameters
    ----------
    x : (B, K, N, 2) tensor, network frame
    distance : (B,) tensor, length of the frame's reference segment
    size : float, window side

    Returns
    -------
    (B, K, N, 2) tensor
    """
    h = 0.5 * float(size)
    c = (0.5 * distance.to(x.dtype))[:, None, None]
    return torch.stack([torch.clamp(x[..., 0], c - h, c + h), torch.clamp(x[..., 1], -h, h)], dim=-1)


def collision_cost(x_world, scenes, *, margin: float = 0.01, clearance: float = 0.02):
    """Hinge collision cost ``sum_i relu(margin + clearance - sd(x_i))`` per candidate.

    Parameters
    ----------
    x_world : (B, K, N, 2) tensor, world frame (differentiable)
    scenes : list of B Scene2D
    margin : float, the point mass's radius (default 0.01)
    clearance : float >= 0, extra distance the hinge keeps (default 0.02)

    Returns
    -------
    (B, K) tensor
    """
    from bflightning.scene import signed_distance

    if len(scenes) != x_world.shape[0]:
        raise ValueError(f"{len(scenes)} scenes for a batch of {x_world.shape[0]} tasks")
    costs = [
        torch.relu(float(margin) + float(clearance) - signed_distance(sc, x_world[b])).sum(-1)
        for b, sc in enumerate(scenes)
    ]
    return torch.stack(costs)


def smoothness_cost(x):
    """``sum_i ||x_{i+1} - x_i||^2`` per candidate: ``(..., N, 2) -> (...)`` (any frame)."""
    return (torch.diff(x, dim=-2) ** 2).sum(dim=(-1, -2))


def guide(
    x_canon,
    start,
    goal,
    scenes,
    *,
    collision_weight: float,
    smooth_weight: float,
    guide_steps: int,
    lr: float,
    max_step: float,
    margin: float = 0.01,
    clearance: float = 0.02,
):
    """Cost guidance: ``guide_steps`` clipped gradient steps on the world-frame cost.

    The gradient of ``collision_weight * collision_cost + smooth_weight * smoothness_cost`` with
    respect to the canonical waypoints (a rotation away from the world gradient, same norms) is
    scaled by ``lr``; each waypoint's step is clipped to norm ``max_step``; end waypoints are not
    moved.

    Parameters
    ----------
    x_canon : (B, K, N, 2) float64 tensor, in the frame of the segment ``(start, goal)``
    start, goal : (B, 2) float64 tensors, world frame: the segment whose frame ``x_canon`` is
        in (the task itself for the canonical frame, the fixed reference segment of
        :mod:`bflightning.frames` for the world frame)
    scenes : list of B Scene2D

    Returns
    -------
    (B, K, N, 2) float64 tensor, canonical frame
    """
    # inference_mode(False) + clone: guidance also runs inside Lightning's validation loop
    with torch.inference_mode(False):
        x, start, goal = x_canon.detach().clone(), start.detach().clone(), goal.detach().clone()
    for _ in range(int(guide_steps)):
        with torch.inference_mode(False), torch.enable_grad():
            xg = x.clone().requires_grad_(True)
            xw = canon.decanonicalize(xg, start, goal)
            cost = float(collision_weight) * collision_cost(
                xw, scenes, margin=margin, clearance=clearance
            ) + float(smooth_weight) * smoothness_cost(xw)
            (grad,) = torch.autograd.grad(cost.sum(), xg)
            step = float(lr) * grad
            norm = torch.linalg.vector_norm(step, dim=-1, keepdim=True)
            step = step * torch.clamp(float(max_step) / torch.clamp(norm, min=1e-12), max=1.0)
            step[..., 0, :] = 0.0
            step[..., -1, :] = 0.0
            x = x - step
    return x


def ddim_sample(
    net: PlannerNet,
    start,
    goal,
    eps,
    scenes,
    *,
    steps: int,
    abar,
    omega=None,
    guidance: dict | None = None,
    map_channels=("occupancy", "sdf"),
    map_size: float = 3.0,
    map_resolution: int = 64,
    return_path: bool = False,
    canonicalize: bool = True,
    clip_denoised: bool = True,
):
    """DDIM sampling (eta = 0) of a task batch with endpoint in-painting, CFG and cost guidance.

    Parameters
    ----------
    net : PlannerNet trained for epsilon-prediction (its dtype is the compute dtype)
    start, goal : (B, 2) tensors, world frame
    eps : (B, K, N, 2) tensor, standard normal noise: the initial state ``x_T``, canonical frame
    scenes : list of B Scene2D (maps, and the cost of guidance)
    steps : int, DDIM steps (a sub-sequence of the T training steps)
    abar : (T,) tensor, :func:`alphas_cumprod` of the training schedule
    omega : float or None, CFG weight on the predicted noise (both branches in one forward)
    guidance : dict of :func:`guide` keywords (``collision_weight``, ``smooth_weight``,
        ``guide_steps``, ``lr``, ``max_step``), or None for no cost guidance (``mpd-prior``)
    map_channels, map_size, map_resolution : the canonical map the network was trained on
    return_path : bool, also return every intermediate state
    canonicalize : bool, default True; False samples in the fixed world frame of
        :mod:`bflightning.frames` (a network built with ``endpoint_cond=True``), like the paper's
        MPD
    clip_denoised : bool, default True: clip each predicted clean trajectory ``x0_hat`` to the
        map window (:func:`clip_to_window`) and recompute the noise from it, as MPD clips to its
        normalised data range. Without it the first DDIM step, at ``abar[T-1]`` (2.4e-7 for the
        cosine schedule with T = 100), multiplies the network's noise error by
        ``sqrt((1 - abar) / abar)``, about 2000, in ``x0_hat``.

    Returns
    -------
    x_world : (B, K, N, 2) float64 tensor, world frame (or ``(steps + 1, B, K, N, 2)`` with
        ``return_path``)
    """
    from bflightning import frames, sampler
    from bflightning.scene import canonical_map

    dtype = next(net.parameters()).dtype
    start, goal = torch.as_tensor(start).double(), torch.as_tensor(goal).double()
    B = start.shape[0]
    fs, fg = frames.reference_segment(start, goal, canonicalize)
    distance = canon.goal_canon(fs, fg)[:, 0]  # (B,) float64
    ends = None if canonicalize else frames.endpoints_in_frame(start, goal, fs, fg)
    ch = tuple(map_channels)
    maps = sampler.canonical_maps(
        list(scenes),
        fs,
        fg,
        map_fn=lambda sc, a, b: canonical_map(
            sc, a, b, size=map_size, resolution=map_resolution, channels=ch
        ),
    ).to(dtype)
    code = net.encode_map(maps)
    d_in = distance.to(dtype)
    extra = () if ends is None else (ends.to(dtype),)  # world frame: endpoints, a 6th argument
    if omega is not None:
        code = type(code)(*(None if c is None else torch.cat([c, c]) for c in code))
        d_in = torch.cat([d_in, d_in])
        extra = tuple(torch.cat([e, e]) for e in extra)
        null = torch.cat([torch.zeros(B, dtype=torch.bool), torch.ones(B, dtype=torch.bool)])
    else:
        null = torch.zeros(B, dtype=torch.bool)
    abar = torch.as_tensor(abar, dtype=torch.float64)
    T = abar.shape[0]
    ks = ddim_timesteps(T, steps)
    x = inpaint_endpoints(torch.as_tensor(eps).double(), distance, ends=ends)
    path = [x]
    with torch.no_grad():
        for j, k in enumerate(ks):
            t = (k + 1) / T
            xin = x.to(dtype)
            if omega is None:
                e = net.field(xin, t, d_in, code, null, *extra).double()
            else:
                e2 = net.field(torch.cat([xin, xin]), t, d_in, code, null, *extra).double()
                e = cfg.guided_velocity(e2[:B], e2[B:], float(omega))
            a = abar[k]
            a_prev = abar[ks[j + 1]] if j + 1 < len(ks) else torch.tensor(1.0, dtype=torch.float64)
            x0_hat = (x - torch.sqrt(1 - a) * e) / torch.sqrt(a)
            if clip_denoised:  # MPD's clip of the predicted clean sample to the data's range
                x0_hat = clip_to_window(x0_hat, distance, map_size)
                e = (x - torch.sqrt(a) * x0_hat) / torch.sqrt(1 - a)
            x = torch.sqrt(a_prev) * x0_hat + torch.sqrt(1 - a_prev) * e
            x = inpaint_endpoints(x, distance, ends=ends)
            if guidance:
                x = inpaint_endpoints(guide(x, fs, fg, list(scenes), **guidance), distance, ends=ends)
            path.append(x)
    if return_path:
        P = torch.stack(path)
        return canon.decanonicalize(P.movedim(0, 1), fs, fg).movedim(1, 0)
    return canon.decanonicalize(x, fs, fg)


@dataclass
class DiffusionPlanner:
    """A trained diffusion planner (``mpd`` with cost guidance, ``mpd-prior`` without).

    Fields
    ------
    net : PlannerNet (epsilon-prediction), eval mode
    settings : dict, the checkpoint's planner settings (``diffusion_steps``, ``beta_schedule``,
        ``omega``, ``guidance``, map settings)
    name : str
    """

    net: torch.nn.Module
    settings: dict
    name: str = "mpd"
    default_steps: tuple = (5, 10, 15)

    @property
    def n_waypoints(self) -> int:
        return int(self.net.n_waypoints)

    def plan(self, start, goal, scenes, eps, steps: int, *, omega="default", guidance="default"):
        """Candidates ``(B, K, N, 2)`` float64, world frame, of a task batch (see
        :func:`ddim_sample`)."""
        s = self.settings
        abar = alphas_cumprod(int(s["diffusion_steps"]), str(s.get("beta_schedule", "cosine")))
        return ddim_sample(
            self.net,
            start,
            goal,
            eps,
            list(scenes),
            steps=int(steps),
            abar=abar,
            omega=s.get("omega") if omega == "default" else omega,
            guidance=s.get("guidance") if guidance == "default" else guidance,
            map_channels=tuple(s.get("map_channels", ("occupancy", "sdf"))),
            map_size=float(s.get("map_size", 3.0)),
            map_resolution=int(s.get("map_resolution", 64)),
            canonicalize=bool(s.get("canonicalize", True)),
            clip_denoised=bool(s.get("clip_denoised", True)),
        )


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

    # -- settings --------------------------------------------------------------------------------
    def guidance_settings(self) -> dict | None:
        """Keywords of :func:`guide`, or None without cost guidance."""
        h = self.hparams
        if not h.cost_guidance:
            return None
        return {
            "collision_weight": float(h.collision_weight),
            "smooth_weight": float(h.smooth_weight),
            "guide_steps": int(h.guide_steps),
            "lr": float(h.guide_lr),
            "max_step": float(h.max_step),
        }

    def planner_settings(self) -> dict:
        """What :class:`DiffusionPlanner` needs besides the weights (stored in ``planner.pt``)."""
        h = self.hparams
        return {
            "method": "diffusion",
            "diffusion_steps": int(h.diffusion_steps),
            "beta_schedule": str(h.beta_schedule),
            "guidance": self.guidance_settings(),
            "guidance_weight": float(h.collision_weight) if h.cost_guidance else 0.0,
            "map_channels": [str(c) for c in h.map_channels],
            "map_size": float(h.map_size),
            "map_resolution": int(h.map_resolution),
            "steps": int(h.val_steps),
            "omega": None if h.val_omega is None else float(h.val_omega),
            "canonicalize": bool(h.canonicalize),
            "clip_denoised": True,
        }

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
        xk = inpaint_endpoints(torch.sqrt(a) * x0 + torch.sqrt(1 - a) * eps, distance.float(),
                               ends=ends.float())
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

    # -- planning ----------------------------------------------------------------------------------
    def plan(
        self,
        start,
        goal,
        scenes,
        eps,
        *,
        steps=None,
        omega="default",
        net: PlannerNet | None = None,
        pin_endpoints: bool | None = None,
    ):
        """DDIM plans of a task batch (used by validation); see :func:`ddim_sample`.

        Same signature as :meth:`BridgeFlowModule.plan`; ``pin_endpoints`` is accepted and has no
        effect: the diffusion sampler always in-paints the end waypoints."""
        h = self.hparams
        net = self.planner_net if net is None else net
        return ddim_sample(
            net,
            start,
            goal,
            eps,
            list(scenes),
            steps=int(h.val_steps) if steps is None else int(steps),
            abar=alphas_cumprod(int(h.diffusion_steps), str(h.beta_schedule)),
            omega=h.val_omega if omega == "default" else omega,
            guidance=self.guidance_settings(),
            map_channels=tuple(h.map_channels),
            map_size=float(h.map_size),
            map_resolution=int(h.map_resolution),
            canonicalize=bool(h.canonicalize),
        )


def default_planner_settings(*, cost_guidance: bool = True, **overrides) -> dict:
    """The planner settings of a :class:`DiffusionModule` built with its defaults (and
    ``overrides``), without building one: what ``bf bench`` uses for random-initialised networks."""
    defaults = {
        k: p.default
        for k, p in inspect.signature(DiffusionModule.__init__).parameters.items()
        if k != "self"
    }
    h = {**defaults, "cost_guidance": cost_guidance, **overrides}
    guidance = (
        {
            "collision_weight": float(h["collision_weight"]),
            "smooth_weight": float(h["smooth_weight"]),
            "guide_steps": int(h["guide_steps"]),
            "lr": float(h["guide_lr"]),
            "max_step": float(h["max_step"]),
        }
        if h["cost_guidance"]
        else None
    )
    return {
        "method": "diffusion",
        "diffusion_steps": int(h["diffusion_steps"]),
        "beta_schedule": str(h["beta_schedule"]),
        "guidance": guidance,
        "guidance_weight": float(h["collision_weight"]) if h["cost_guidance"] else 0.0,
        "map_channels": list(h["map_channels"]),
        "map_size": float(h["map_size"]),
        "map_resolution": int(h["map_resolution"]),
        "steps": int(h["val_steps"]),
        "omega": h["val_omega"],
        "canonicalize": bool(h["canonicalize"]),
        "clip_denoised": True,
    }


def is_diffusion_checkpoint(path) -> bool:
    """Whether ``path`` is a Lightning checkpoint of :class:`DiffusionModule`."""
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    hp = ckpt.get("hyper_parameters") if isinstance(ckpt, dict) else None
    return isinstance(hp, dict) and "diffusion_steps" in hp


def load_diffusion(path, *, name: str | None = None) -> DiffusionPlanner:
    """A :class:`DiffusionPlanner` from a Lightning ``.ckpt`` of :class:`DiffusionModule` (EMA
    weights when present)."""
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    try:
        module = DiffusionModule(**ckpt["hyper_parameters"])
    except TypeError as exc:
        raise ValueError(f"{path} is not a DiffusionModule checkpoint ({exc})") from None
    sd = ckpt["state_dict"]
    prefix = (
        "net_ema."
        if module.net_ema is not None and any(k.startswith("net_ema.") for k in sd)
        else "net."
    )
    module.net.load_state_dict({k[len(prefix) :]: v for k, v in sd.items() if k.startswith(prefix)})
    settings = module.planner_settings()
    default = "mpd" if settings["guidance"] else "mpd-prior"
    return DiffusionPlanner(module.net.eval(), settings, name or default)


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
