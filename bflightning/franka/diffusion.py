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
- **sampling** (:func:`ddim_joint`): deterministic DDIM (eta = 0) on ``steps`` of the ``T``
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

The noise schedule and the DDIM sub-sequence are :func:`bflightning.diffusion.alphas_cumprod`
and :func:`bflightning.diffusion.ddim_timesteps` (the 2D baseline's).

Training: ``bf fit --config configs/baselines/franka-mpd.yaml``. The exported
``franka-planner.pt`` holds ``planner["method"] == "diffusion"`` and is planned by
:func:`bflightning.franka.module.plan_with_settings` (so ``evaluate_planner`` evaluates it).
"""

from __future__ import annotations

import inspect

import numpy as np
import torch

from bflightning.diffusion import alphas_cumprod, ddim_timesteps
from bflightning.franka.module import (
    FrankaModule,
    guided_field,
    network_frame_to,
    network_inputs,
)
from bflightning.nets import FrankaNet

__all__ = [
    "FrankaDiffusionModule",
    "ddim_joint",
    "inpaint_joint_endpoints",
    "joint_limit_cost",
    "smoothness_cost",
    "guide_joint",
    "joint_abar",
    "SCHEDULES",
]

SCHEDULES = ("cosine", "linear")


def inpaint_joint_endpoints(x, start, goal):
    """``x`` with waypoint 0 set to ``start`` and waypoint N-1 to ``goal`` (a new tensor).

    x : (B, K, N, 7) tensor; start, goal : (B, 7) tensors (same frame as ``x``).
    """
    out = x.clone()
    out[..., 0, :] = start.to(x)[:, None, :]
    out[..., -1, :] = goal.to(x)[:, None, :]
    return out


def joint_limit_cost(q_world, lower, upper, *, clearance: float = 0.0):
    """Hinge joint-limit cost ``sum_ij relu(q_ij - upper_j + c)^2 + relu(lower_j + c - q_ij)^2``.

    q_world : (..., N, 7) tensor, world frame (radians); lower, upper : (7,) tensors;
    clearance : float >= 0, radians kept inside the limits (default 0). Returns (...) tensor.
    """
    lo = torch.as_tensor(lower, dtype=q_world.dtype, device=q_world.device)
    hi = torch.as_tensor(upper, dtype=q_world.dtype, device=q_world.device)
    c = float(clearance)
    over = torch.relu(q_world - hi + c) ** 2 + torch.relu(lo + c - q_world) ** 2
    return over.sum(dim=(-1, -2))


def smoothness_cost(x):
    """``sum_i ||x_{i+1} - x_i||^2`` per candidate: ``(..., N, 7) -> (...)`` (any frame)."""
    return (torch.diff(x, dim=-2) ** 2).sum(dim=(-1, -2))


def guide_joint(
    x_world,
    lower,
    upper,
    *,
    limit_weight: float,
    smooth_weight: float,
    guide_steps: int,
    lr: float,
    max_step: float,
    clearance: float = 0.0,
):
    """Cost guidance: ``guide_steps`` clipped gradient steps on the joint-limit and smoothness cost.

    The gradient of ``limit_weight * joint_limit_cost + smooth_weight * smoothness_cost`` is
    scaled by ``lr``; each waypoint's step is clipped to norm ``max_step`` (radians); the end
    waypoints are not moved. No collision term (see the module docstring).

    Parameters
    ----------
    x_world : (B, K, N, 7) float64 tensor, world frame
    lower, upper : (7,) joint limits (radians)

    Returns
    -------
    (B, K, N, 7) float64 tensor, world frame
    """
    # inference_mode(False) + clone: guidance also runs inside Lightning's validation loop
    with torch.inference_mode(False):
        x = x_world.detach().clone()
    for _ in range(int(guide_steps)):
        with torch.inference_mode(False), torch.enable_grad():
            xg = x.clone().requires_grad_(True)
            cost = float(limit_weight) * joint_limit_cost(
                xg, lower, upper, clearance=clearance
            ) + float(smooth_weight) * smoothness_cost(xg)
            (grad,) = torch.autograd.grad(cost.sum(), xg)
            step = float(lr) * grad
            norm = torch.linalg.vector_norm(step, dim=-1, keepdim=True)
            step = step * torch.clamp(float(max_step) / torch.clamp(norm, min=1e-12), max=1.0)
            step[..., 0, :] = 0.0
            step[..., -1, :] = 0.0
            x = x - step
    return x


def joint_abar(settings: dict) -> torch.Tensor:
    """:func:`alphas_cumprod` of a diffusion planner's settings (``diffusion_steps``,
    ``beta_schedule``)."""
    return alphas_cumprod(int(settings["diffusion_steps"]), str(settings["beta_schedule"]))


def ddim_joint(
    net: FrankaNet,
    q_start,
    q_goal,
    eps,
    map_net,
    *,
    steps: int,
    abar,
    omega: float | None = 1.0,
    guidance: dict | None = None,
    canonicalize: bool = False,
    q1_lower: float = -2.9671,
    q1_upper: float = 2.9671,
    x0_clip=None,
    skip_last_step: bool = True,
    state_scale=None,
    frame: str = "world",
):
    """DDIM sampling (eta = 0) of joint-space tasks with endpoint in-painting, CFG and guidance.

    Parameters
    ----------
    net : FrankaNet trained for epsilon-prediction (its dtype is the compute dtype)
    q_start, q_goal : (B, 7) tensors, world frame (radians)
    eps : (B, K, N, 7) tensor, standard normal noise: the initial state ``x_T`` (network frame)
    map_net : (B, C, H, W) tensor, maps in the network's frame (world maps when not
        canonicalizing, :func:`bflightning.franka.datamodule.franka_world_maps`)
    steps : int, DDIM steps (a sub-sequence of the T training steps, :func:`ddim_timesteps`)
    abar : (T,) tensor, :func:`alphas_cumprod` of the training schedule
    omega : float or None, CFG weight on the predicted noise (both branches in one forward)
    guidance : dict of :func:`guide_joint` keywords plus ``lower`` and ``upper`` (the 7 joint
        limits), or None for no cost guidance (the "MPD prior")
    canonicalize : bool, default False (world frame, as the paper's MPD)
    q1_lower, q1_upper : joint-1 limits fed to a network with ``condition_on_limits``
    x0_clip : None or ``(lower, upper)``, two sequences of 7 joint limits (radians): clamp the
        predicted clean trajectory ``x0_hat`` to them (world frame) at every step, MPD's
        ``clip_denoised`` (its data are normalised so that the joint limits are [-1, 1])
    skip_last_step : bool, default True: the sub-sequence is ``ddim_timesteps(T, steps + 1)[1:]``,
        which starts one stride below the last training step ``T - 1`` (diffusers' "leading"
        spacing never evaluates it either). At ``k = T - 1`` the cosine schedule has
        ``abar = 2.4e-7`` (T = 100), so ``x0_hat = (x - sqrt(1 - abar) eps_hat) / sqrt(abar)``
        multiplies the noise-prediction error by about 2000; measured on the trained small-tier
        model, that first update alone put the samples 2.4 rad (max-norm, mean over waypoints)
        from every expert. False: ``ddim_timesteps(T, steps)``, starting at ``T - 1``
    state_scale : None or ``(center, half_range)``, two sequences of 7 floats (radians): the
        diffusion runs on ``z = (q_net - center) / half_range`` (MPD normalises each joint by its
        limits to [-1, 1]); None: on the joint angles themselves
    frame : "world" (default) or "canon", the frame of the result

    Returns
    -------
    x : (B, K, N, 7) float64 tensor in ``frame``; the end waypoints equal the start and goal
    """
    if frame not in ("world", "canon"):
        raise ValueError(f"frame must be 'world' or 'canon', got {frame!r}")
    dtype = next(net.parameters()).dtype
    q_start = torch.as_tensor(q_start).double()
    q_goal = torch.as_tensor(q_goal, device=q_start.device).double()
    if q_start.ndim != 2 or q_start.shape[-1] != 7 or q_goal.shape != q_start.shape:
        raise ValueError(
            f"q_start and q_goal must have shape (B, 7), got {tuple(q_start.shape)} "
            f"and {tuple(q_goal.shape)}"
        )
    B = q_start.shape[0]
    s_n, g_n, limits = network_inputs(q_start, q_goal, q1_lower, q1_upper, canonicalize)
    limits = limits.to(dtype)
    no = torch.zeros(B, dtype=torch.bool, device=q_start.device)
    abar = torch.as_tensor(abar, dtype=torch.float64)
    T = abar.shape[0]
    ks = ddim_timesteps(T, int(steps) + 1)[1:] if skip_last_step else ddim_timesteps(T, steps)
    g_kw = None
    if guidance:
        g_kw = dict(guidance)
        lower, upper = g_kw.pop("lower"), g_kw.pop("upper")
    to_z, to_q = state_maps(state_scale)
    s_z, g_z = to_z(s_n), to_z(g_n)
    x = inpaint_joint_endpoints(torch.as_tensor(eps).double(), s_z, g_z)
    with torch.no_grad():
        emb = net.encode_map(torch.as_tensor(map_net, device=q_start.device).to(dtype))
        s_in, g_in = s_n.to(dtype), g_n.to(dtype)
        for j, k in enumerate(ks):
            t = (k + 1) / T
            e = guided_field(net, x.to(dtype), t, s_in, g_in, emb, no, limits, omega)
            a = abar[k]
            a_prev = abar[ks[j + 1]] if j + 1 < len(ks) else torch.tensor(1.0, dtype=torch.float64)
            x0_hat = (x - torch.sqrt(1 - a) * e) / torch.sqrt(a)
            if x0_clip is not None:
                x0w = network_frame_to(to_q(x0_hat), q_start, canonicalize, "world")
                lo, hi = (torch.as_tensor(v, dtype=x0w.dtype) for v in x0_clip)
                x0w = torch.maximum(torch.minimum(x0w, hi), lo)
                x0_hat = to_z(
                    network_frame_to(x0w, q_start, False, "canon") if canonicalize else x0w
                )
                # keep eps consistent with the clipped x0 (as DDIM with clip_sample does)
                e = (x - torch.sqrt(a) * x0_hat) / torch.sqrt(1 - a)
            x = torch.sqrt(a_prev) * x0_hat + torch.sqrt(1 - a_prev) * e
            x = inpaint_joint_endpoints(x, s_z, g_z)
            if g_kw is not None:
                xw = network_frame_to(to_q(x), q_start, canonicalize, "world")
                xw = guide_joint(xw, lower, upper, **g_kw)
                # back to the network's frame: the world trajectory seen as world-frame output
                x_n = network_frame_to(xw, q_start, False, "canon") if canonicalize else xw
                x = inpaint_joint_endpoints(to_z(x_n), s_z, g_z)
    # the ends exactly (the affine state map is not bit-exact)
    x = inpaint_joint_endpoints(to_q(x), s_n, g_n)
    return network_frame_to(x, q_start, canonicalize, frame)


def state_maps(state_scale):
    """``(to_z, to_q)``: ``z = (q - center) / half_range`` and back (identity for None)."""
    if state_scale is None:
        return (lambda q: q), (lambda z: z)
    center, half = (torch.as_tensor(v, dtype=torch.float64) for v in state_scale)
    if center.shape != (7,) or half.shape != (7,) or not bool((half > 0).all()):
        raise ValueError("state_scale must be (center, half_range), 7 values each, half_range > 0")
    return (lambda q: (q - center.to(q)) / half.to(q)), (lambda z: z * half.to(z) + center.to(z))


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
        from bflightning.franka.robot import load_panda

        lim = load_panda().limits
        self.joint_lower = [float(v) for v in lim.lower]
        self.joint_upper = [float(v) for v in lim.upper]

    # -- settings --------------------------------------------------------------------------------
    def guidance_settings(self) -> dict | None:
        """Keywords of :func:`guide_joint` plus the joint limits, or None without guidance."""
        h = self.hparams
        if not h.cost_guidance:
            return None
        return {
            "limit_weight": float(h.limit_weight),
            "smooth_weight": float(h.smooth_weight),
            "guide_steps": int(h.guide_steps),
            "lr": float(h.guide_lr),
            "max_step": float(h.max_step),
            "clearance": float(h.limit_clearance),
            "lower": list(self.joint_lower),
            "upper": list(self.joint_upper),
        }

    def state_scale(self):
        """``[center, half_range]`` of the joint limits for :func:`ddim_joint`, or None."""
        if not self.hparams.get("normalize", False):
            return None
        lo, hi = np.array(self.joint_lower), np.array(self.joint_upper)
        return [((hi + lo) / 2).tolist(), ((hi - lo) / 2).tolist()]

    def x0_clip(self):
        """``[lower, upper]`` joint limits for :func:`ddim_joint`'s ``x0_clip``, or None."""
        if not self.hparams.get("clip_x0", True):
            return None
        return [list(self.joint_lower), list(self.joint_upper)]

    def planner_settings(self) -> dict:
        """What :func:`ddim_joint` needs besides the weights (stored in ``franka-planner.pt``)."""
        h = self.hparams
        return {
            "method": "diffusion",
            "canonicalize": bool(h.canonicalize),
            "diffusion_steps": int(h.diffusion_steps),
            "beta_schedule": str(h.beta_schedule),
            "guidance": self.guidance_settings(),
            "x0_clip": self.x0_clip(),
            "state_scale": self.state_scale(),
            "steps": int(h.val_steps),
            "omega": None if h.val_omega is None else float(h.val_omega),
            "map_heights": [float(x) for x in h.map_heights],
            "map_size": float(h.map_size),
            "map_resolution": int(h.map_resolution),
        }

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
        from bflightning.franka import joint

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
        xk = inpaint_joint_endpoints(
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

    # -- planning --------------------------------------------------------------------------------
    def plan(self, q_start, q_goal, map_canon, eps, *, steps=None, omega="default", net=None):
        """DDIM plans with the planning weights (EMA when enabled); see :func:`ddim_joint`.

        Same signature as :meth:`FrankaModule.plan` (``map_canon``: the maps in the network's
        frame). Returns (B, K, N, 7) float64 tensor, world frame.
        """
        h = self.hparams
        return ddim_joint(
            self.planner_net if net is None else net,
            q_start,
            q_goal,
            eps,
            map_canon,
            steps=int(h.val_steps) if steps is None else int(steps),
            abar=alphas_cumprod(int(h.diffusion_steps), str(h.beta_schedule)),
            omega=h.val_omega if omega == "default" else omega,
            guidance=self.guidance_settings(),
            canonicalize=self.canonical,
            q1_lower=self.q1_lower,
            q1_upper=self.q1_upper,
            x0_clip=self.x0_clip(),
            state_scale=self.state_scale(),
        )
