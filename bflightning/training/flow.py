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
5. ``t ~ U(0, 1)`` (or another ``time_sampling``, :func:`sample_flow_time`), ``x_t = (1 - t) x0
   + t x1``, regress the field onto ``x1 - x0`` (Eqs. (2)-(3)) with the map replaced by the null
   embedding with probability ``p_drop`` (CFG).

Objective levers (each default is the paper's objective, bit for bit):

- ``prediction="x1"``: the network's output is the clean-trajectory estimate ``x1_hat`` (network
  frame); the loss is the MSE of its implied velocity ``(x1_hat - x_t) / max(1 - t, x1_t_min)``
  (:func:`bflightning.twins.flow.velocity_from_x1`) against ``u_t = x1 - x0``, so the loss is on the
  same scale as the velocity loss; the exported planner integrates that implied velocity;
- ``time_sampling``: the law of ``t`` (:func:`sample_flow_time`);
- ``collision_weight > 0``: adds ``collision_weight`` x the task space's collision hinge
  (:meth:`~bflightning.spaces.TaskSpace.collision_loss`) of the predicted clean
  trajectory (``x_t + (1 - t) v``, or ``x1_hat`` itself), averaged over the trajectories whose
  map is not dropped by CFG. ``train/flow_loss`` and ``train/collision_loss`` are logged.

Average velocity (``objective="meanflow"``, beyond the paper; docs/method.md, Sec. 5.2): the
network also takes the step length ``h`` (``interval_cond``) and learns the average velocity
``u(x_t, t, h)`` over the step from ``t`` to ``t + h`` (Eq. (17)), so that the planner's
``S`` big steps (``average_euler``, Eq. (20)) follow the flow without the Euler error. For a
fraction ``mean_fraction`` of the pairs a second time ``t' ~ U(0, 1)`` is drawn and the step is
``[min(t, t'), max(t, t')]`` (the rest keep ``h = 0``: plain flow matching); ``x_t`` is the
path's point at the step's start, and the target is the identity of Eq. (19),
``u_tgt = v + h sg(d/dt u)``, with ``v = x1 - x0`` the conditional velocity and ``d/dt u`` the
derivative along the path with the step's end fixed, one ``torch.func.jvp`` of the network in
the direction ``(v, 1, -1)`` of ``(x_t, t, h)`` (Eq. (18)); its primal output is the prediction
the loss trains. ``mean_omega = w`` folds classifier-free guidance into the target (MeanFlow's
guided target): for the pairs that keep their map ``v`` is replaced by
``w v + (1 - w) sg(u(x_t, t, 0 | null map))``, so the conditional branch alone plans the guided
flow (sample with ``val_omega: null``, one network pass per step). Bridge prior, context OT,
canonicalization, the augmentation and map dropout are those of the default objective.

Reflow (``teacher``, beyond the paper): the targets are a trained flow planner's own plans,
each paired with the prior sample it started from (rectified flow's reflow, with the teacher's
guidance weight and time grid inside its plans). Straight paths between those pairs are what a
2-step sampler integrates without error, and a teacher guided at ``omega > 1`` is distilled into
the map-conditioned branch, which then plans at ``omega = 1`` with one network pass per step.
Start the student from the teacher's weights (``init_from``) and set ``p_drop: 0`` (the null
branch would learn the guided plans too). ``teacher_refine`` passes the teacher's plans through
the space's refinement (docs/method.md, Sec. 8) before they become targets, and
``teacher_keep`` can drop the pairs whose plan still collides, so the student learns plans
better than its teacher's raw ones.

Every formula is a call into the torch twins of :mod:`bfref`; nothing is re-derived here.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

from bflightning import planners
from bflightning.planners import FlowSettings
from bflightning.planners.flow import prior_from_noise
from bflightning.planners.settings import CORRELATIONS, PREDICTIONS, PRIORS
from bflightning.spaces import TaskSpace, inpaint
from bflightning.training.base import VAL_KEYS, PlannerModule
from bflightning.twins import coupling, flow, sampler

__all__ = ["FlowMatchingModule", "OT_MODES", "TEACHER_KEEPS", "TIME_SAMPLINGS",
           "SAMPLER_TIMES", "OBJECTIVES", "sample_flow_time", "sample_mean_interval"]

OT_MODES = ("context", "global", "none")
#: which teacher pairs reflow trains on (``FlowMatchingModule(teacher_keep=)``)
TEACHER_KEEPS = ("all", "clear", "valid")
#: laws of the flow time ``t`` in training (:func:`sample_flow_time`)
TIME_SAMPLINGS = ("uniform", "logit_normal", "sampler")
#: what the network learns: the instantaneous velocity (flow matching, the paper's) or the
#: average velocity over a step (docs/method.md, Sec. 5.2)
OBJECTIVES = ("flow", "meanflow")
#: the times at which the 2- and 5-step Euler samplers evaluate the field (0 by both)
SAMPLER_TIMES = (0.0, 0.5, 0.0, 0.2, 0.4, 0.6, 0.8)


def sample_flow_time(B: int, M: int, mode: str = "uniform", *, mu: float = 0.0, s: float = 1.0,
                     mix: float = 0.5, jitter: float = 0.02,
                     generator: torch.Generator | None = None, device=None) -> torch.Tensor:
    """Flow times of one training batch, ``(B, M)`` float32 in [0, 1].

    Parameters
    ----------
    B, M : int, tasks and trajectories per task
    mode : "uniform" (default): ``t ~ U(0, 1)``, one ``torch.rand(B, M)`` draw (today's numbers);
        "logit_normal": ``t = sigmoid(mu + s z)``, ``z ~ N(0, 1)`` (one ``torch.randn(B, M)``);
        "sampler": a mixture: with probability ``mix`` one of the 7 field evaluations of the
        2- and 5-step Euler samplers, :data:`SAMPLER_TIMES` (equally likely, so ``t = 0`` has
        weight 2/7) plus ``U(0, jitter)``, else ``U(0, 1)``. Draws, in order: ``rand(B, M)``
        (the uniform branch), ``rand(B, M)`` (the branch choice), ``randint(0, 7, (B, M))``,
        ``rand(B, M)`` (the jitter).
    mu, s : float, location and scale (s > 0) of "logit_normal", default 0 and 1
    mix : float in [0, 1], weight of the sampler points in "sampler", default 0.5
    jitter : float in [0, 0.2], width of the jitter after each sampler point, default 0.02
    generator : torch.Generator or None; device : the tensor's device

    Returns
    -------
    t : (B, M) float32 tensor
    """
    if mode == "uniform":
        return torch.rand(B, M, generator=generator, device=device)
    if mode == "logit_normal":
        z = torch.randn(B, M, generator=generator, device=device)
        return torch.sigmoid(float(mu) + float(s) * z)
    if mode == "sampler":
        u = torch.rand(B, M, generator=generator, device=device)
        pick = torch.rand(B, M, generator=generator, device=device) < float(mix)
        idx = torch.randint(0, len(SAMPLER_TIMES), (B, M), generator=generator, device=device)
        jit = float(jitter) * torch.rand(B, M, generator=generator, device=device)
        points = torch.tensor(SAMPLER_TIMES, dtype=u.dtype, device=u.device)[idx] + jit
        return torch.where(pick, points, u)
    raise ValueError(f"time_sampling must be one of {TIME_SAMPLINGS}, got {mode!r}")


def sample_mean_interval(t, fraction: float = 0.25, *,
                         generator: torch.Generator | None = None):
    """The steps of the average-velocity objective: for a random ``fraction`` of the pairs the
    step between ``t`` and a second time ``t' ~ U(0, 1)``, ``[min(t, t'), max(t, t')]``; for the
    others ``[t, t]`` (``h = 0``: plain flow matching).

    Draws, in order: ``rand(t.shape)`` (``t'``), ``rand(t.shape)`` (the choice).

    Parameters
    ----------
    t : (B, M) tensor in [0, 1], the flow times of the batch
    fraction : float in [0, 1], default 0.25
    generator : torch.Generator or None

    Returns
    -------
    t_start, h : (B, M) tensors, the step's start and length (``t_start + h <= 1``)
    """
    if not 0.0 <= float(fraction) <= 1.0:
        raise ValueError(f"mean_fraction must lie in [0, 1], got {fraction}")
    t2 = torch.rand(t.shape, generator=generator, device=t.device, dtype=t.dtype)
    pick = torch.rand(t.shape, generator=generator, device=t.device) < float(fraction)
    lo = torch.where(pick, torch.minimum(t, t2), t)
    hi = torch.where(pick, torch.maximum(t, t2), t)
    return lo, hi - lo


def _mean(sq: torch.Tensor, keep: torch.Tensor | None) -> torch.Tensor:
    """The mean of ``(B, M, N, d)`` squared errors: over everything (``keep`` None), or over
    the pairs ``keep`` (B, M) marks (0 when none is kept)."""
    if keep is None:
        return torch.mean(sq)
    return (sq.mean((-2, -1)) * keep).sum() / keep.sum().clamp_min(1.0)


class FlowMatchingModule(PlannerModule):
    """Flow-matching training of the space's network (see the module docstring).

    Parameters
    ----------
    space, n_waypoints, base_width, multipliers, map_width, cond_dim, p_drop, lr, weight_decay,
    warmup_steps, lr_schedule, min_lr_ratio, ema_decay, val_candidates, val_omega, val_seed,
    seed, activation : as :class:`~bflightning.training.base.PlannerModule`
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
    prediction : "velocity" (default) or "x1": what the network outputs (module docstring); saved
        in the planner settings
    x1_t_min : float in (0, 1], floor of ``1 - t`` of the "x1" prediction, default 0.05
    time_sampling : "uniform" (default), "logit_normal" or "sampler" (:func:`sample_flow_time`)
    time_mu, time_s : location and scale of "logit_normal" (0.0, 1.0)
    time_mix, time_jitter : sampler-point weight and jitter of "sampler" (0.5, 0.02)
    collision_weight : float >= 0, weight of the collision hinge of the predicted clean
        trajectory, default 0 (off; the arm's space has none and raises)
    collision_clearance : float >= 0, distance the hinge keeps beyond the robot's margin (world
        units in 2D), default 0.02
    prior_correlation : "independent" (default: Eq. (1)), "walk" or "smooth": the bridge prior's
        noise along the waypoints (:func:`bflightning.twins.prior.bridge_noise_factor`), saved in
        the
        exported planner's settings
    prior_length : float > 0, the "smooth" prior's length scale (fraction of the trajectory),
        default 0.1
    init_from : str or None, a planner file whose weights start the network (a fine-tune;
        :class:`~bflightning.training.base.PlannerModule`), default None
    teacher : str or None, a flow planner file: reflow (module docstring). Each training pair is
        a prior sample and the teacher's plan from it (:meth:`teacher_batch`), instead of an
        OT-paired expert; ``ot`` is then unused. The teacher's task space and prior must be this
        module's. Default None (the experts)
    teacher_steps : int >= 1, Euler steps of the teacher's plans, default 5
    teacher_keep : "all" (default), "clear" or "valid": which pairs are trained on (the losses
        are averaged over the kept pairs, ``train/teacher_kept`` logs their fraction).
        "clear": those whose teacher plan keeps every waypoint clear of the obstacles by the
        robot's margin, read from the map's signed distance (the space's collision hinge is
        zero; planar space only, the arm's space has no hinge). "valid": those whose plan
        (after ``teacher_refine``) passes the check of the space's refinement
        (:meth:`~bflightning.spaces.TaskSpace.refine_plans`: the exact check of the
        evaluation in 2D, the sphere model on the arm), read from the batch's scenes
    teacher_refine : int >= 0, with a teacher: refine each teacher plan for at most this many
        iterations (:meth:`~bflightning.spaces.TaskSpace.refine_plans`, world frame,
        the refinement's defaults) before it becomes the target; default 0 (the raw plans)
    distill_steps : int >= 0, with a teacher: adds ``distill_weight`` x the error of the
        network's own ``distill_steps``-step plan of each pair's prior sample against the
        teacher's plan (:meth:`distill_term`; few-step distillation), default 0 (off)
    distill_weight : float >= 0, default 1.0
    val_time_power : float > 0, the Euler grid of validation plans, of the exported planner's
        settings and of ``distill_steps`` (``t_k = (k / steps) ** val_time_power``,
        :class:`~bflightning.planners.FlowSettings`), default 1.0 (uniform)
    objective : "flow" (default: the instantaneous velocity, every other option as documented)
        or "meanflow": the average velocity (module docstring); the network gets
        ``interval_cond`` and the exported planner ``average_velocity``. Needs prediction
        "velocity", no collision term and no ``distill_steps``
    mean_fraction : float in [0, 1], the fraction of pairs with a step ``h > 0``, default 0.25
    mean_omega : float or None, the guidance weight folded into the "meanflow" target (module
        docstring), default None (not folded: Eq. (6) at sampling, both branches)

    output_modes : int >= 0, the network's output velocity projected onto the first
        ``output_modes`` sine modes along the waypoints (``output_modes`` of
        :class:`bflightning.nets.FrankaNet` and :class:`bflightning.nets.PlannerNet`): a smooth
        field by construction. Needs prediction "velocity". Default 0 (off; the key is then
        absent from the network arguments, so the files of older configs are unchanged)
    """

    def __init__(self, space: TaskSpace | None = None, n_waypoints: int = 64,
                 base_width: int = 32, multipliers: tuple[int, ...] = (1, 2, 4),
                 map_width: int = 32, cond_dim: int = 128, sigma: float = 0.5,
                 prior: str = "bridge", ot: str = "context", p_drop: float = 0.1,
                 pin_endpoints: bool = False, lr: float = 1e-3, weight_decay: float = 0.0,
                 warmup_steps: int = 200, lr_schedule: str = "cosine", min_lr_ratio: float = 0.1,
                 ema_decay: float = 0.999, val_candidates: int = 40, val_steps: int = 5,
                 val_omega: float | None = 1.0, val_pin_endpoints: bool = True,
                 val_seed: int = 0, seed: int = 0, prediction: str = "velocity",
                 x1_t_min: float = 0.05, time_sampling: str = "uniform", time_mu: float = 0.0,
                 time_s: float = 1.0, time_mix: float = 0.5, time_jitter: float = 0.02,
                 collision_weight: float = 0.0, collision_clearance: float = 0.02,
                 prior_correlation: str = "independent", prior_length: float = 0.1,
                 activation: str = "mish", init_from: str | None = None,
                 teacher: str | None = None, teacher_steps: int = 5, teacher_keep: str = "all",
                 distill_steps: int = 0, distill_weight: float = 1.0,
                 teacher_refine: int = 0, val_time_power: float = 1.0,
                 objective: str = "flow", mean_fraction: float = 0.25,
                 mean_omega: float | None = None, output_modes: int = 0):
        super().__init__(space, n_waypoints, base_width, multipliers, map_width, cond_dim,
                         p_drop, lr, weight_decay, warmup_steps, lr_schedule, min_lr_ratio,
                         ema_decay, val_candidates, val_omega, val_seed, seed,
                         activation=activation, init_from=init_from)
        if prior not in PRIORS:
            raise ValueError(f"prior must be one of {PRIORS}, got {prior!r}")
        if ot not in OT_MODES:
            raise ValueError(f"ot must be one of {OT_MODES}, got {ot!r}")
        if not (math.isfinite(sigma) and sigma >= 0):
            raise ValueError(f"sigma must be a finite number >= 0, got {sigma}")
        self._check_objective(prediction, x1_t_min, time_sampling, time_mu, time_s, time_mix,
                              time_jitter, collision_weight, collision_clearance)
        if prior_correlation not in CORRELATIONS:
            raise ValueError(f"prior_correlation must be one of {CORRELATIONS}, "
                             f"got {prior_correlation!r}")
        if prior == "gaussian" and prior_correlation != "independent":
            raise ValueError("prior_correlation must be 'independent' with the gaussian prior, "
                             f"got {prior_correlation!r}")
        if not (math.isfinite(prior_length) and prior_length > 0):
            raise ValueError(f"prior_length must be a finite number > 0, got {prior_length}")
        if int(teacher_steps) < 1:
            raise ValueError(f"teacher_steps must be >= 1, got {teacher_steps}")
        if teacher_keep not in TEACHER_KEEPS:
            raise ValueError(f"teacher_keep must be one of {TEACHER_KEEPS}, got {teacher_keep!r}")
        if teacher_keep == "clear":
            self.space.check_collision_loss()
        if int(teacher_refine) < 0:
            raise ValueError(f"teacher_refine must be >= 0, got {teacher_refine}")
        if teacher is None and (int(teacher_refine) > 0 or teacher_keep != "all"):
            raise ValueError("teacher_refine > 0 and teacher_keep other than 'all' need a "
                             "teacher")
        if not (math.isfinite(val_time_power) and val_time_power > 0):
            raise ValueError(f"val_time_power must be a finite number > 0, got {val_time_power}")
        if int(distill_steps) < 0 or not (math.isfinite(distill_weight) and distill_weight >= 0):
            raise ValueError("distill_steps must be >= 0 and distill_weight a finite number >= 0, "
                             f"got {distill_steps}, {distill_weight}")
        if int(distill_steps) > 0 and (teacher is None or prediction != "velocity"):
            raise ValueError("distill_steps > 0 needs a teacher and prediction 'velocity'")
        self._check_mean(objective, mean_fraction, mean_omega, prediction, collision_weight,
                         distill_steps)
        if isinstance(output_modes, bool) or int(output_modes) != output_modes or \
                not 0 <= int(output_modes) <= int(n_waypoints) - 2:
            raise ValueError(f"output_modes must be an integer in [0, {int(n_waypoints) - 2}] "
                             f"(n_waypoints - 2), got {output_modes!r}")
        if int(output_modes) and prediction != "velocity":
            raise ValueError("output_modes > 0 projects a velocity: it needs prediction "
                             f"'velocity', got {prediction!r}")
        self.save_hyperparameters(ignore=["space"])
        self._teacher = None
        if teacher is not None:
            self.teacher_planner()  # a wrong file or a mismatched prior fails here, in one line
        self._finish_init()

    def _check_objective(self, prediction, x1_t_min, time_sampling, time_mu, time_s, time_mix,
                         time_jitter, collision_weight, collision_clearance) -> None:
        """One-line ValueErrors for the objective levers (module docstring)."""
        if prediction not in PREDICTIONS:
            raise ValueError(f"prediction must be one of {PREDICTIONS}, got {prediction!r}")
        if not 0.0 < float(x1_t_min) <= 1.0:
            raise ValueError(f"x1_t_min must lie in (0, 1], got {x1_t_min}")
        if time_sampling not in TIME_SAMPLINGS:
            raise ValueError(f"time_sampling must be one of {TIME_SAMPLINGS}, "
                             f"got {time_sampling!r}")
        if not (math.isfinite(time_mu) and math.isfinite(time_s) and time_s > 0):
            raise ValueError(f"time_mu must be finite and time_s > 0, got {time_mu}, {time_s}")
        if not 0.0 <= float(time_mix) <= 1.0:
            raise ValueError(f"time_mix must lie in [0, 1], got {time_mix}")
        if not 0.0 <= float(time_jitter) <= 0.2:
            raise ValueError(f"time_jitter must lie in [0, 0.2], got {time_jitter}")
        for name, v in (("collision_weight", collision_weight),
                        ("collision_clearance", collision_clearance)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v}")
        if collision_weight > 0:
            self.space.check_collision_loss()

    @staticmethod
    def _check_mean(objective, mean_fraction, mean_omega, prediction, collision_weight,
                    distill_steps) -> None:
        """One-line ValueErrors for the average-velocity options (module docstring)."""
        if objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
        if not (math.isfinite(mean_fraction) and 0.0 <= mean_fraction <= 1.0):
            raise ValueError(f"mean_fraction must lie in [0, 1], got {mean_fraction}")
        if mean_omega is not None and not math.isfinite(mean_omega):
            raise ValueError(f"mean_omega must be a finite number or null, got {mean_omega}")
        if objective == "flow" and mean_omega is not None:
            raise ValueError("mean_omega needs objective 'meanflow'")
        if objective == "meanflow" and (prediction != "velocity" or collision_weight > 0
                                        or int(distill_steps) > 0):
            raise ValueError("objective 'meanflow' needs prediction 'velocity', "
                             "collision_weight 0 and distill_steps 0")

    @property
    def meanflow(self) -> bool:
        """Whether the network learns the average velocity (``objective="meanflow"``)."""
        return self.hparams.get("objective", "flow") == "meanflow"

    def net_kwargs(self) -> dict:
        """The space's network arguments, with ``interval_cond`` for the average velocity and
        ``output_modes`` when set (each key is absent otherwise, so the files of the default
        objective are unchanged)."""
        kw = super().net_kwargs()
        if self.meanflow:
            kw["interval_cond"] = True
        if int(self.hparams.get("output_modes", 0)):
            kw["output_modes"] = int(self.hparams["output_modes"])
        return kw

    def planner_settings(self) -> FlowSettings:
        """The flow planner's settings (saved with the exported weights)."""
        h = self.hparams
        return FlowSettings(prior=str(h.prior), sigma=float(h.sigma), steps=int(h.val_steps),
                            omega=None if h.val_omega is None else float(h.val_omega),
                            pin_endpoints=bool(h.pin_endpoints or h.val_pin_endpoints),
                            encode_map_once=self.space.encode_map_once,
                            prediction=str(h.prediction), x1_t_min=float(h.x1_t_min),
                            prior_correlation=str(h.prior_correlation),
                            prior_length=float(h.prior_length),
                            time_power=float(h.get("val_time_power", 1.0)),
                            average_velocity=self.meanflow)

    # -- the teacher (reflow) -----------------------------------------------------------------
    def teacher_planner(self):
        """The ``teacher`` planner file, loaded once onto the module's device (not a submodule:
        its weights are neither trained nor saved in checkpoints).

        Raises
        ------
        ValueError
            one line, when the file is missing or unreadable, is not a flow planner, or its
            task space or prior (``prior``, ``sigma``, ``prior_correlation``, ``prior_length``)
            differs from this module's: the pairs would then not be the teacher's.
        """
        h = self.hparams
        if self._teacher is None:
            t = planners.load(str(h.teacher))
            if t.method != "flow":
                raise ValueError(f"teacher {h.teacher} is a {t.method} planner; reflow needs a "
                                 "flow planner")
            if t.space.to_dict() != self.space.to_dict():
                raise ValueError(f"teacher {h.teacher}: its task space {t.space.to_dict()} "
                                 f"differs from this model's {self.space.to_dict()}")
            ts = t.settings
            mine = (str(h.prior), float(h.sigma), str(h.prior_correlation), float(h.prior_length))
            theirs = (ts.prior, float(ts.sigma), ts.prior_correlation, float(ts.prior_length))
            if mine != theirs:
                raise ValueError(f"teacher {h.teacher}: its prior (prior, sigma, correlation, "
                                 f"length) {theirs} differs from this model's {mine}")
            self._teacher = t
        if next(self._teacher.net.parameters()).device != self.device:
            self._teacher = dataclasses.replace(self._teacher,
                                                net=self._teacher.net.to(self.device))
        return self._teacher

    def teacher_batch(self, batch, generator: torch.Generator | None = None) -> dict:
        """:meth:`flow_batch` with the teacher's samples as targets (``teacher`` set).

        The batch's experts give only the tasks and their number per task ``M``. Draws, in
        order: the noise ``eps`` (B, M, N, d), the space's augmentation, the flow times, the CFG
        mask. ``x1`` is the teacher's plan from ``eps`` in ``teacher_steps`` steps with its own
        settings (guidance weight, time grid), ``x0`` the prior sample of the same ``eps``; the
        augmentation acts on both together, so each pair stays the teacher's; no OT. With
        ``teacher_refine`` (or ``teacher_keep="valid"``) the plans are refined in the world
        frame against the batch's ``scenes`` first.
        """
        h = self.hparams
        teacher = self.teacher_planner()
        start, goal = batch["start"], batch["goal"]
        B, M, N, d = batch["x1_world"].shape
        eps = torch.randn(B, M, N, d, generator=generator, device=start.device)
        with torch.no_grad():
            x1_world = teacher.plan(start, goal, None, eps, int(h.teacher_steps),
                                    maps=batch["maps"])
        valid = None
        if int(h.get("teacher_refine", 0)) > 0 or h.teacher_keep == "valid":
            if "scenes" not in batch:
                raise ValueError("teacher_refine and teacher_keep 'valid' need the batch's "
                                 "scenes (PlannerDataModule's training batches carry them)")
            with torch.no_grad():
                x1_world, valid = self.space.refine_plans(x1_world, batch["scenes"],
                                                          int(h.get("teacher_refine", 0)))
        framed = self.space.frame(x1_world, start, goal, batch.get("scenes"))
        x0 = prior_from_noise(h.prior, framed.start, framed.goal, eps.double(), float(h.sigma),
                              h.prior_correlation, float(h.prior_length))
        both = framed._replace(x1=torch.cat([framed.x1, x0], 1))
        both, maps = self.space.augment(both, batch["maps"].float(), generator)
        both = both.float()
        x1, x0 = both.x1[:, :M], both.x1[:, M:]
        t = sample_flow_time(B, M, str(h.time_sampling), mu=float(h.time_mu), s=float(h.time_s),
                             mix=float(h.time_mix), jitter=float(h.time_jitter),
                             generator=generator, device=start.device)
        null_mask = torch.rand(B, generator=generator, device=start.device) < float(h.p_drop)
        cost = float(coupling.transport_cost(x0.reshape(B * M, N, d), x1.reshape(B * M, N, d)))
        targets = both._replace(x1=x1)
        keep = None
        if h.teacher_keep == "clear":
            with torch.no_grad():
                keep = (self.space.collision_loss(x1, targets, maps, clearance=0.0) == 0).float()
        elif h.teacher_keep == "valid":
            keep = valid.to(device=x1.device, dtype=x1.dtype)
        return {"xt": flow.interpolate(x0, x1, t), "t": t, "ut": flow.target_velocity(x0, x1),
                "x0": x0, "framed": targets, "maps": maps, "null_mask": null_mask,
                "group_size": 1.0, "ot_cost_before": cost, "ot_cost_after": cost, "keep": keep}

    # -- training -----------------------------------------------------------------------------
    def flow_batch(self, batch, generator: torch.Generator | None = None) -> dict:
        """Algorithm 1 on one batch: the network inputs and the regression target.

        Returns
        -------
        dict with ``xt`` (B, M, N, d) float32 in the network frame, ``t`` (B, M), ``ut``
        (B, M, N, d), ``framed`` (:class:`~bflightning.spaces.Framed`, float32, its
        ``x1`` the OT-paired experts), ``maps`` (B, C, H, W), ``null_mask`` (B,) bool, and the
        floats ``group_size``, ``ot_cost_before``, ``ot_cost_after``
        """
        h = self.hparams
        if h.teacher is not None:
            return self.teacher_batch(batch, generator)
        x1_world = batch["x1_world"]
        B, M, N, d = x1_world.shape
        dev = x1_world.device
        framed = self.space.frame(x1_world, batch["start"], batch["goal"], batch.get("scenes"))
        framed, maps = self.space.augment(framed, batch["maps"].float(), generator)
        framed = framed.float()
        eps = torch.randn(B, M, N, d, generator=generator, device=dev)
        x0 = prior_from_noise(h.prior, framed.start, framed.goal, eps, float(h.sigma),
                              h.prior_correlation, float(h.prior_length))
        a, b = x0.reshape(B * M, N, d), framed.x1.reshape(B * M, N, d)
        cost_before = coupling.transport_cost(a, b)
        if h.ot == "context":
            b = b[coupling.context_ot_permutation(a, b, torch.arange(B, device=dev)
                                                  .repeat_interleave(M))]
        elif h.ot == "global":
            b = b[coupling.ot_permutation(a, b)]
        cost_after = coupling.transport_cost(a, b)
        x1 = b.reshape(B, M, N, d)
        t = sample_flow_time(B, M, str(h.time_sampling), mu=float(h.time_mu), s=float(h.time_s),
                             mix=float(h.time_mix), jitter=float(h.time_jitter),
                             generator=generator, device=dev)
        null_mask = torch.rand(B, generator=generator, device=dev) < float(h.p_drop)
        return {"xt": flow.interpolate(x0, x1, t), "t": t, "ut": flow.target_velocity(x0, x1),
                "x0": x0, "framed": framed._replace(x1=x1), "maps": maps, "null_mask": null_mask,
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
        """``loss = flow_loss + collision_weight * collision_loss + distill_weight *
        distill_loss`` of one batch (module docstring), with the floats to log; with
        ``objective="meanflow"`` the loss of :meth:`mean_loss`."""
        h = self.hparams
        fb = self.flow_batch(batch, generator)
        if self.meanflow:
            return self.mean_loss(fb, generator)
        out = self.space.field(self.net, fb["xt"], fb["t"], fb["framed"], fb["maps"],
                               fb["null_mask"])
        if h.prediction == "x1":
            v = self._pinned(flow.velocity_from_x1(out, fb["xt"], fb["t"], float(h.x1_t_min)))
        else:
            v = self._pinned(out)
        keep = fb.get("keep")
        flow_loss = _mean((v - fb["ut"]) ** 2, keep)
        logs = {"group_size": fb["group_size"], "ot_cost_before": fb["ot_cost_before"],
                "ot_cost_after": fb["ot_cost_after"], "flow_loss": flow_loss.detach()}
        if keep is not None:
            logs["teacher_kept"] = float(keep.mean())
        loss = flow_loss
        if float(h.collision_weight) > 0:
            coll = self.collision_term(out, v, fb)
            logs["collision_loss"] = coll.detach()
            loss = loss + float(h.collision_weight) * coll
        if int(h.distill_steps) > 0:
            dist = self.distill_term(fb)
            logs["distill_loss"] = dist.detach()
            loss = loss + float(h.distill_weight) * dist
        return {"loss": loss, **logs}

    def mean_target(self, fb: dict, t, interval, v) -> tuple[torch.Tensor, torch.Tensor]:
        """The network's average velocity ``u(x_t, t, h)`` (with its graph) and the regression
        target ``v + h sg(d/dt u)`` of Eq. (19) (detached), by one ``torch.func.jvp`` along
        ``(x_t, t, h) -> (v, 1, -1)`` (Eq. (18)).

        Parameters
        ----------
        fb : dict of :meth:`flow_batch` (``framed``, ``maps``, ``null_mask``), its ``xt`` the
            path's point at ``t``
        t, interval : (B, M) tensors, the step's start and length
        v : (B, M, N, d) tensor, the velocity of the identity and of the tangent

        Returns
        -------
        u, u_target : (B, M, N, d) tensors
        """
        framed, maps, null = fb["framed"], fb["maps"], fb["null_mask"]

        def u_of(x, tt, hh):
            return self._pinned(self.space.field(self.net, x, tt, framed, maps, null,
                                                 interval=hh))

        u, dudt = torch.func.jvp(u_of, (fb["xt"], t, interval),
                                 (v, torch.ones_like(t), -torch.ones_like(interval)))
        return u, flow.average_velocity_target(v, dudt, interval).detach()

    def mean_loss(self, fb: dict, generator=None) -> dict:
        """The average-velocity loss of one :meth:`flow_batch` (module docstring).

        Draws, after the batch's: the steps (:func:`sample_mean_interval`). ``fb["xt"]`` is
        recomputed at each step's start; the loss is the mean squared error of ``u`` against
        the target (over the kept pairs with a teacher). Logs ``flow_loss`` (the loss) and
        ``mean_interval`` (the mean ``h``).
        """
        h = self.hparams
        x0, x1 = fb["x0"], fb["framed"].x1
        t, interval = sample_mean_interval(fb["t"], float(h.mean_fraction), generator=generator)
        fb = {**fb, "xt": flow.interpolate(x0, x1, t), "t": t}
        v = fb["ut"]
        if h.get("mean_omega") is not None:  # fold guidance into the target (kept maps only)
            w = float(h.mean_omega)
            all_null = torch.ones_like(fb["null_mask"])
            with torch.no_grad():
                v_null = self._pinned(self.space.field(self.net, fb["xt"], t, fb["framed"],
                                                       fb["maps"], all_null,
                                                       interval=torch.zeros_like(t)))
            keep = (~fb["null_mask"])[:, None, None, None]
            v = torch.where(keep, w * v + (1.0 - w) * v_null, v)
        u, target = self.mean_target(fb, t, interval, v)
        loss = _mean((u - target) ** 2, fb.get("keep"))
        logs = {"group_size": fb["group_size"], "ot_cost_before": fb["ot_cost_before"],
                "ot_cost_after": fb["ot_cost_after"], "flow_loss": loss.detach(),
                "mean_interval": float(interval.mean())}
        if fb.get("keep") is not None:
            logs["teacher_kept"] = float(fb["keep"].mean())
        return {"loss": loss, **logs}

    def distill_term(self, fb: dict) -> torch.Tensor:
        """Mean squared error of the network's own ``distill_steps``-step Euler plan from each
        pair's prior sample against the teacher's plan of it (both in the network frame,
        conditional branch, on the grid of the planner's ``time_power``), differentiated through
        every step."""
        h, framed = self.hparams, fb["framed"]
        x = fb["x0"]
        B, M = x.shape[:2]
        keep = torch.zeros(B, dtype=torch.bool, device=x.device)
        times, dts = sampler.euler_grid(int(h.distill_steps), self.planner_settings().time_power)
        for t, dt in zip(times, dts, strict=True):
            tt = torch.full((B, M), float(t), dtype=x.dtype, device=x.device)
            x = x + dt * self._pinned(self.space.field(self.net, x, tt, framed, fb["maps"], keep))
        return _mean((x - framed.x1) ** 2, fb.get("keep"))

    def collision_term(self, out, v, fb: dict) -> torch.Tensor:
        """Mean collision hinge of the predicted clean trajectories whose map is kept by CFG.

        ``x1_hat = x_t + (1 - t) v`` (velocity prediction, ``v`` end-pinned when
        ``pin_endpoints``) or the network output ``out`` (x1 prediction; ends replaced by the
        task's ends when ``pin_endpoints``), scored by
        :meth:`~bflightning.spaces.TaskSpace.collision_loss` and averaged over the
        ``(B - n_dropped) * M`` kept trajectories (0 when every map is dropped).
        """
        h, framed = self.hparams, fb["framed"]
        if h.prediction == "x1":
            x1_hat = inpaint(out, framed.start, framed.goal) if h.pin_endpoints else out
        else:
            x1_hat = fb["xt"] + (1.0 - fb["t"])[..., None, None] * v
        c = self.space.collision_loss(x1_hat, framed, fb["maps"],
                                      clearance=float(h.collision_clearance))  # (B, M)
        keep = (~fb["null_mask"]).to(c.dtype)[:, None]
        return (c * keep).sum() / (keep.sum() * c.shape[1]).clamp_min(1.0)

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
