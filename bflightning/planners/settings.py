"""Typed planner settings: every default written once, saved in the planner file.

A planner is a network, a task space (:mod:`bflightning.spaces`) and one of these frozen
dataclasses. ``to_dict`` gives plain types (for ``torch.load(weights_only=True)`` files and
JSON); ``from_dict`` rebuilds them and raises a one-line ``ValueError`` naming an unknown or bad
key. Overrides go through :meth:`replace` (``settings.replace(omega=2.0)``), which validates too.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from bflightning.twins._validate import replace_fields
from bflightning.twins.prior import CORRELATIONS

__all__ = ["MAX_STEPS", "MAX_DIFFUSION_STEPS", "MAX_OMEGA", "MAX_SIGMA", "MAX_GUIDE_STEPS",
           "FlowSettings", "DiffusionSettings", "GuidanceSettings", "FLOW_GUIDANCE", "PRIORS",
           "SCHEDULES", "GUIDE_ON", "PREDICTIONS", "CORRELATIONS"]

#: priors of the flow: BridgeFlow's Brownian bridge, or plain flow matching's Gaussian (FlowMP)
PRIORS = ("bridge", "gaussian")
#: what a flow network outputs: the velocity field, or the clean trajectory x1_hat (the planner
#: integrates the implied velocity, :func:`bflightning.twins.flow.velocity_from_x1`)
PREDICTIONS = ("velocity", "x1")
#: what a flow's cost guidance moves: the clean-trajectory estimate or the state after the step
GUIDE_ON = ("x1", "xt")
#: DDPM noise schedules of :func:`bflightning.planners.diffusion.alphas_cumprod`
SCHEDULES = ("cosine", "linear")


#: the largest values a setting takes, from a file or an option (the CLI's bounds,
#: cli/limits.py, are the same numbers: tests/test_planner_integrity.py checks it): Euler / DDIM
#: steps, the training schedule's diffusion steps, |omega|, sigma, guidance gradient steps
MAX_STEPS, MAX_DIFFUSION_STEPS, MAX_OMEGA, MAX_SIGMA, MAX_GUIDE_STEPS = (
    1000, 100_000, 1000.0, 100.0, 10_000)
_UPPER = {"steps": MAX_STEPS, "diffusion_steps": MAX_DIFFUSION_STEPS, "omega": MAX_OMEGA,
          "sigma": MAX_SIGMA, "guide_steps": MAX_GUIDE_STEPS, "step_omega steps": MAX_STEPS,
          "step_omega omega": MAX_OMEGA}


def _finite(name, v, *, lo=None, lo_open=False, optional=False):
    if v is None and optional:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise ValueError(f"planner setting {name} must be a finite number, got {v!r}")
    v = float(v)
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise ValueError(f"planner setting {name} must be {'>' if lo_open else '>='} {lo}, got {v}")
    hi = _UPPER.get(name)
    if hi is not None and abs(v) > hi:
        raise ValueError(f"planner setting {name} must be at most {hi:g} in size, got {v:g}")
    return v


def _int(name, v, *, lo=1):
    integral = isinstance(v, int) or (isinstance(v, float) and v.is_integer())
    if isinstance(v, bool) or not integral:
        raise ValueError(f"planner setting {name} must be an integer, got {v!r}")
    if int(v) < lo:
        raise ValueError(f"planner setting {name} must be >= {lo}, got {v}")
    hi = _UPPER.get(name)
    if hi is not None and int(v) > hi:
        raise ValueError(f"planner setting {name} must be at most {hi}, got {v:g}")
    return int(v)


def _bool(name, v):
    if not isinstance(v, bool):
        raise ValueError(f"planner setting {name} must be true or false, got {v!r}")
    return v


def _guidance(name, v):
    """``v`` as GuidanceSettings (a dict is read with ``from_dict``) or None."""
    if isinstance(v, dict):
        return GuidanceSettings.from_dict(v)
    if v is not None and not isinstance(v, GuidanceSettings):
        raise ValueError(f"planner setting {name} must be a dict or None, got {v!r}")
    return v


def _step_omega(v) -> tuple:
    """``v`` as a tuple of ``(steps, omega)`` pairs with distinct step counts."""
    if not isinstance(v, (list, tuple)):
        raise ValueError(f"planner setting step_omega must be a list of [steps, omega] pairs, "
                         f"got {v!r}")
    out = []
    for pair in v:
        if not isinstance(pair, (list, tuple)) or len(pair) != 2:
            raise ValueError(f"planner setting step_omega must hold [steps, omega] pairs, "
                             f"got {pair!r}")
        out.append((_int("step_omega steps", pair[0]), _finite("step_omega omega", pair[1])))
    steps = [k for k, _ in out]
    if len(set(steps)) != len(steps):
        raise ValueError(f"planner setting step_omega lists a step count twice: {steps}")
    return tuple(out)


class _Settings:
    """Shared ``to_dict`` / ``from_dict`` / ``replace`` of the settings dataclasses."""

    def to_dict(self) -> dict:
        """Plain types only (nested settings become dicts, tuples become lists)."""
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, _Settings):
                v = v.to_dict()
            elif isinstance(v, tuple):
                v = [list(x) if isinstance(x, tuple) else x for x in v]
            out[f.name] = v
        return out

    @classmethod
    def from_dict(cls, d: dict):
        """Rebuild from :meth:`to_dict`'s output; missing keys take the defaults.

        Raises
        ------
        ValueError
            one line naming an unknown key or a bad value.
        """
        if not isinstance(d, dict):
            raise ValueError(f"{cls.__name__} must be read from a dict, got {type(d).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown {cls.__name__} key(s) {unknown}; known: {sorted(names)}")
        return cls(**d)

    def replace(self, **changes):
        """A copy with ``changes`` (validated; unknown keys raise a one-line ValueError)."""
        return replace_fields(self, changes)


@dataclass(frozen=True)
class FlowSettings(_Settings):
    """Settings of a flow planner (BridgeFlow, FlowMP and their variants).

    Parameters
    ----------
    prior : "bridge" (Eq. (1) of docs/method.md from start to goal, scale ``sigma``) or
        "gaussian" (plain flow matching: ``x0 = eps`` with the end waypoints in-painted)
    sigma : float >= 0, bridge prior scale (state units: world units in 2D, radians on the arm)
    steps : int >= 1, Euler steps, Eq. (7)
    omega : float or None, classifier-free guidance weight, Eq. (6) (None: conditional branch only)
    pin_endpoints : bool, zero the velocity of the first and last waypoint (exact ends)
    encode_map_once : bool, encode each task's map once and reuse the code in both guidance
        branches (default). False encodes the doubled batch, as the 2D sampler of planner files
        version 1 did; the two differ at float32 rounding level, so version-1 files keep it for
        digit-for-digit identical plans.
    cost_guidance : GuidanceSettings or None, default None (off: the plain flow). Cost guidance
        inside the Euler steps, as MPD's acts inside DDIM (:class:`GuidanceSettings`; the task
        space's cost: 2D collision hinge, Panda sphere collision hinge), from the steps at
        ``t >= guide_from`` on; end waypoints fixed exactly. A dict is read as GuidanceSettings.
    guide_from : float in [0, 1), default 0.5: guidance acts in the Euler steps ``k`` (from
        ``t = k / steps`` to ``(k + 1) / steps``) that end after it, ``(k + 1) / steps >
        guide_from`` (0: every step; the last step is always guided)
    guide_on : "x1" (default) or "xt". "x1": the clean-trajectory estimate
        ``x1_hat = x + (1 - t) v`` is guided and the step heads for the guided estimate,
        ``v <- v + (guide(x1_hat) - x1_hat) / (1 - t)`` (at the last step the new state *is* the
        guided estimate). "xt": the state after the Euler step is guided.
    prediction : "velocity" (default: the network outputs the field) or "x1" (it outputs the
        clean-trajectory estimate ``x1_hat``; the planner integrates the implied velocity
        ``(x1_hat - x) / max(1 - t, x1_t_min)``, :func:`bflightning.twins.flow.velocity_from_x1`,
        after CFG mixing, which commutes with it since Eq. (6)'s weights sum to 1; files
        without the key are "velocity")
    x1_t_min : float in (0, 1], floor of ``1 - t`` of the "x1" prediction, default 0.05
    prior_correlation : "independent" (default: Eq. (1)), "walk" or "smooth": the bridge prior's
        noise along the waypoints (:func:`bflightning.twins.prior.bridge_noise_factor`; same mean
        and
        per-waypoint variance). The "gaussian" prior takes only "independent". Files without the
        key load with the default.
    prior_length : float > 0, default 0.1: the "smooth" prior's length scale (fraction of the
        trajectory)
    time_power : float > 0, default 1.0: the Euler grid ``t_k = (k / steps) ** time_power``
        (:func:`bflightning.twins.sampler.euler_times`). 1 is Eq. (7)'s uniform grid; below 1 the
        first
        steps are longer (2 steps at 0.5: ``t = 0, 0.707, 1``). A sampling setting only: the
        network is the same. Files without the key load with 1.
    step_omega : sequence of ``(steps, omega)`` pairs, default ``()``: the guidance weight of a plan
        with that many Euler steps, instead of ``omega`` (the best weight depends on the step
        count: docs/training.md, "Sampling levers"). Plans with an unlisted step count use
        ``omega``. Changing ``omega`` through :meth:`replace` without naming ``step_omega``
        clears it, so an explicit weight (``bf plan --omega``) applies to every step count.
    average_velocity : bool, default False: the network is an average-velocity field
        ``u(x_t, t, h)`` (docs/method.md, Sec. 5.2; its constructor's ``interval_cond``) and the
        planner steps with it, ``x_{k+1} = x_k + h_k u(x_k, t_k, h_k)``
        (:func:`bflightning.twins.sampler.average_euler`, Eq. (20)), on the grid of ``time_power``,
        guided by Eq. (6) with ``omega`` as the instantaneous field is (the combination is
        again an average velocity). Needs ``prediction="velocity"`` and no ``cost_guidance``.
        Written to a file only when True, so the files of every other planner are unchanged;
        files without the key load with False.
    """

    prior: str = "bridge"
    sigma: float = 0.5
    steps: int = 5
    omega: float | None = 1.0
    pin_endpoints: bool = True
    encode_map_once: bool = True
    cost_guidance: GuidanceSettings | None = None
    guide_from: float = 0.5
    guide_on: str = "x1"
    prediction: str = "velocity"
    x1_t_min: float = 0.05
    prior_correlation: str = "independent"
    prior_length: float = 0.1
    time_power: float = 1.0
    step_omega: tuple = ()
    average_velocity: bool = False

    method = "flow"

    def to_dict(self) -> dict:
        out = super().to_dict()
        if not self.average_velocity:  # the files of instantaneous planners stay as they were
            del out["average_velocity"]
        return out

    def omega_at(self, steps: int) -> float | None:
        """The guidance weight of a plan with ``steps`` Euler steps (:attr:`step_omega`, else
        :attr:`omega`)."""
        return dict(self.step_omega).get(int(steps), self.omega)

    def replace(self, **changes):
        if "omega" in changes and "step_omega" not in changes:
            changes = {**changes, "step_omega": ()}
        return super().replace(**changes)

    def __post_init__(self):
        if self.prior not in PRIORS:
            raise ValueError(f"planner setting prior must be one of {PRIORS}, got {self.prior!r}")
        object.__setattr__(self, "sigma", _finite("sigma", self.sigma, lo=0.0))
        object.__setattr__(self, "steps", _int("steps", self.steps))
        object.__setattr__(self, "omega", _finite("omega", self.omega, optional=True))
        _bool("pin_endpoints", self.pin_endpoints)
        _bool("encode_map_once", self.encode_map_once)
        object.__setattr__(self, "cost_guidance", _guidance("cost_guidance", self.cost_guidance))
        guide_from = _finite("guide_from", self.guide_from, lo=0.0)
        if guide_from >= 1.0:
            raise ValueError(f"planner setting guide_from must lie in [0, 1), got {guide_from}")
        object.__setattr__(self, "guide_from", guide_from)
        if self.guide_on not in GUIDE_ON:
            raise ValueError(f"planner setting guide_on must be one of {GUIDE_ON}, "
                             f"got {self.guide_on!r}")
        if self.prediction not in PREDICTIONS:
            raise ValueError(f"planner setting prediction must be one of {PREDICTIONS}, "
                             f"got {self.prediction!r}")
        x1_t_min = _finite("x1_t_min", self.x1_t_min, lo=0.0, lo_open=True)
        if x1_t_min > 1.0:
            raise ValueError(f"planner setting x1_t_min must lie in (0, 1], got {x1_t_min}")
        object.__setattr__(self, "x1_t_min", x1_t_min)
        if self.prior_correlation not in CORRELATIONS:
            raise ValueError(f"planner setting prior_correlation must be one of {CORRELATIONS}, "
                             f"got {self.prior_correlation!r}")
        if self.prior == "gaussian" and self.prior_correlation != "independent":
            raise ValueError("planner setting prior_correlation must be 'independent' with the "
                             f"gaussian prior, got {self.prior_correlation!r}")
        object.__setattr__(self, "prior_length",
                           _finite("prior_length", self.prior_length, lo=0.0, lo_open=True))
        object.__setattr__(self, "time_power",
                           _finite("time_power", self.time_power, lo=0.0, lo_open=True))
        object.__setattr__(self, "step_omega", _step_omega(self.step_omega))
        _bool("average_velocity", self.average_velocity)
        if self.average_velocity and self.prediction != "velocity":
            raise ValueError("planner setting average_velocity needs prediction 'velocity', "
                             f"got {self.prediction!r}")
        if self.average_velocity and self.cost_guidance is not None:
            raise ValueError("planner setting average_velocity does not take cost_guidance "
                             "(cost guidance acts on instantaneous Euler steps)")


@dataclass(frozen=True)
class GuidanceSettings(_Settings):
    """Cost guidance of a diffusion planner (after every DDIM update) or of a flow planner (inside
    its Euler steps, :attr:`FlowSettings.cost_guidance`): ``guide_steps`` gradient steps on
    ``weight * space_cost + smooth_weight * smoothness``, each waypoint's step clipped to norm
    ``max_step``; the space cost is the task space's (2D: collision hinge on the signed distance;
    Panda: the sphere model's collision hinge, joint limits as a hard projection after every
    step; :meth:`bflightning.spaces.TaskSpace.guide`).

    Parameters
    ----------
    weight : float >= 0, weight of the task space's cost
    smooth_weight : float >= 0, weight of ``sum_i ||x_{i+1} - x_i||^2``
    guide_steps : int >= 0; lr : float >= 0, gradient scale
    max_step : float > 0, clip of each waypoint's step (state units)
    clearance : float >= 0, distance the hinge keeps (world units in 2D, metres on the arm)
    segment_points : int >= 0, evenly spaced points inside each segment where the collision hinge
        is evaluated too, besides the waypoints (default 0: waypoints only, as MPD)
    """

    weight: float = 1.0
    smooth_weight: float = 0.05
    guide_steps: int = 2
    lr: float = 0.01
    max_step: float = 0.02
    clearance: float = 0.02
    segment_points: int = 0

    def __post_init__(self):
        for k in ("weight", "smooth_weight", "lr", "clearance"):
            object.__setattr__(self, k, _finite(k, getattr(self, k), lo=0.0))
        max_step = _finite("max_step", self.max_step, lo=0.0, lo_open=True)
        object.__setattr__(self, "max_step", max_step)
        object.__setattr__(self, "guide_steps", _int("guide_steps", self.guide_steps, lo=0))
        object.__setattr__(self, "segment_points",
                           _int("segment_points", self.segment_points, lo=0))


#: the flow's cost guidance of ``--guidance`` (``bf plan``, ``bf evaluate``, ``bf bench``):
#: 10 gradient steps of 0.02 x gradient per guided Euler step, each waypoint's step clipped to 0.03,
#: the hinge also on 2 points inside each segment (the best of the settings measured on the tiny
#: fixture for issue 12; 3 steps: lower valid rate, less time)
FLOW_GUIDANCE = GuidanceSettings(guide_steps=10, lr=0.02, max_step=0.03, segment_points=2)


@dataclass(frozen=True)
class DiffusionSettings(_Settings):
    """Settings of a DDIM planner (MPD with cost guidance, MPD-prior without).

    Parameters
    ----------
    diffusion_steps : int >= 1, T of the training schedule
    beta_schedule : "cosine" or "linear"
    steps : int, DDIM steps (a sub-sequence of the T training steps)
    omega : float or None, guidance weight on the predicted noise
    guidance : GuidanceSettings or None (no cost guidance: MPD-prior)
    clip_x0 : bool, clip each predicted clean trajectory to the data range of the task space
        (2D: the map window; Panda: the joint limits) and recompute the noise from it
    state_scale : None or ``(center, half_range)``, two tuples of d floats: the diffusion runs on
        ``z = (x_net - center) / half_range`` (MPD's normalisation of the joints to [-1, 1])
    skip_last_step : bool, start the DDIM sub-sequence one stride below ``T - 1``
        (``ddim_timesteps(T, steps + 1)[1:]``), where ``abar`` is tiny and amplifies the noise
        error (the Panda MPD's choice)
    """

    diffusion_steps: int = 100
    beta_schedule: str = "cosine"
    steps: int = 15
    omega: float | None = 1.0
    guidance: GuidanceSettings | None = GuidanceSettings()
    clip_x0: bool = True
    state_scale: tuple | None = None
    skip_last_step: bool = False

    method = "diffusion"

    def __post_init__(self):
        object.__setattr__(self, "diffusion_steps", _int("diffusion_steps", self.diffusion_steps))
        if self.beta_schedule not in SCHEDULES:
            raise ValueError(f"planner setting beta_schedule must be one of {SCHEDULES}, "
                             f"got {self.beta_schedule!r}")
        object.__setattr__(self, "steps", _int("steps", self.steps))
        object.__setattr__(self, "omega", _finite("omega", self.omega, optional=True))
        object.__setattr__(self, "guidance", _guidance("guidance", self.guidance))
        _bool("clip_x0", self.clip_x0)
        _bool("skip_last_step", self.skip_last_step)
        if self.state_scale is not None:
            try:
                center, half = (tuple(float(v) for v in part) for part in self.state_scale)
            except (TypeError, ValueError):
                raise ValueError("planner setting state_scale must be [center, half_range] "
                                 f"(two lists of floats), got {self.state_scale!r}") from None
            if len(center) != len(half) or not all(h > 0 for h in half):
                raise ValueError("planner setting state_scale must be two lists of equal length "
                                 "with half_range > 0")
            object.__setattr__(self, "state_scale", (center, half))
        if self.steps > self.diffusion_steps:
            raise ValueError(f"planner setting steps={self.steps} exceeds "
                             f"diffusion_steps={self.diffusion_steps}")
