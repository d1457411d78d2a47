"""The task-space base: what every robot's task space gives the planners (and the trainer).

A task is a start and a goal in the robot's state space, plus a scene. A :class:`TaskSpace` says
what the planner network sees of it:

- ``d``, the state dimension (2 for the planar point mass, 7 for the Panda);
- the frame choice ``canonicalize``: the task's canonical frame (BridgeFlow; equivariant by
  construction) or one fixed world frame (FlowMP, MPD, the ablation);
- the maps of a task batch in the network's frame, and the network call with classifier-free
  guidance (:meth:`TaskSpace.condition`, batched by :func:`bflightning.twins.cfg.guided_batch`);
- trajectories and velocities between the world and the network's frame, the task's start and
  goal in the network's frame, endpoint in-painting;
- the data range a diffusion planner clips to and the cost its guidance descends;

and what the trainer asks of the robot (the Lightning modules and the DataModule of
:mod:`bflightning.training` are written once against it): how a dataset is read and split, the
maps of dataset tasks, how expert trajectories enter the network's frame (:meth:`TaskSpace.frame`,
a :class:`Framed` batch), the exact symmetry used as augmentation, which network is built and
how it is called in training, the collision loss, and how validation plans are scored and refined.

Each robot's space is ONE class in its own module (:mod:`.planar`, :mod:`.joint`), a frozen
dataclass registered by its ``kind`` in :data:`SPACES`. Why one class and not a planner class
wrapped by a trainer class: both sides read the same settings (the frame, the map) and must
agree on them, and a robot is then added in one place. Its fields are of two kinds:

- the planner's (fields without metadata): what a planner file stores, :meth:`TaskSpace.to_dict`
  (read back by :func:`space_from_dict`), unchanged by training so planner files stay the same
  bytes;
- the trainer's (:func:`training_field`, ``metadata={"training": True}``): network shape and
  augmentation switches, validation settings; a Lightning checkpoint stores them with the rest
  (:meth:`TaskSpace.config`, read back by :func:`space_from_config`), a planner file never.

The one trainer step that needs a room above this one, building the planner object, is
:func:`bflightning.planners.make_planner` of :attr:`TaskSpace.planner_space` (the training
module calls it). Every trajectory is ``(B, K, N, d)`` and every start/goal ``(B, d)``; frame
conversions run in float64.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import torch

from bflightning.twins._validate import replace_fields

__all__ = ["TaskSpace", "TaskBatch", "Framed", "SPLITS", "inpaint", "segment_points",
           "smoothness_cost", "register_space", "space_from_dict", "space_from_config",
           "training_field", "planner_fields", "SPACES"]

#: validation splits: held-out tasks of the training distribution, and tasks it never saw (unseen
#: scenes in 2D, starts outside region A on the arm; Franka files store the latter as "eval")
SPLITS = ("train", "unseen")


class TaskBatch(NamedTuple):
    """A batch of B tasks as the network sees them (made by :meth:`TaskSpace.task`).

    Fields
    ------
    start, goal : (B, d) float64 tensors, world frame
    start_net, goal_net : (B, d) float64 tensors, the network's frame
    maps : (B, C, H, W) tensor (maps in the network's frame) or None
    scenes : list of B scenes or None (needed by cost guidance)
    frame : space-specific data of the frame (PlanarSpace: ``(frame_start, frame_goal,
        distance, ends)``; JointSpace: ``(q_start, limits_net)``)
    """

    start: torch.Tensor
    goal: torch.Tensor
    start_net: torch.Tensor
    goal_net: torch.Tensor
    maps: torch.Tensor | None
    scenes: list | None
    frame: tuple


class Framed(NamedTuple):
    """A training batch in the network's frame (float64; made by :meth:`TaskSpace.frame`).

    x1 : (B, M, N, d) expert trajectories; start, goal : (B, d) the task's ends;
    cond : the space's extra task input: (B,) reference-segment length (planar) or (B, 2) q1
    limit interval (joint);
    boxes : (B, nb, 9) packed scene boxes in the network's frame, or None (the arm's, when its
    network reads the scene at every waypoint or its collision hinge is trained:
    :func:`bflightning.franka.features.packed_canonical_boxes`)
    """

    x1: torch.Tensor
    start: torch.Tensor
    goal: torch.Tensor
    cond: torch.Tensor
    boxes: torch.Tensor | None = None

    def float(self) -> Framed:
        """Every tensor as float32 (None stays None)."""
        return Framed(*(None if v is None else v.float() for v in self))


def training_field(default):
    """A dataclass field of the trainer's settings: kept out of :meth:`TaskSpace.to_dict` (the
    planner file), stored in :meth:`TaskSpace.config` (the Lightning checkpoint)."""
    return dataclasses.field(default=default, metadata={"training": True})


def planner_fields(cls) -> tuple[str, ...]:
    """Names of the planner's fields of a space class (or instance), in declaration order."""
    return tuple(f.name for f in dataclasses.fields(cls) if not f.metadata.get("training"))


def inpaint(x, start_net, goal_net):
    """``x`` with waypoint 0 set to ``start_net`` and waypoint N-1 to ``goal_net`` (a new tensor).

    Parameters
    ----------
    x : (B, K, N, d) tensor; start_net, goal_net : (B, d) tensors, the frame of ``x``

    Returns
    -------
    (B, K, N, d) tensor, dtype of ``x``
    """
    out = x.clone()
    out[..., 0, :] = start_net.to(x)[:, None, :]
    out[..., -1, :] = goal_net.to(x)[:, None, :]
    return out


def segment_points(x, points: int):
    """The waypoints and ``points`` evenly spaced points inside each segment, in order.

    Mirrors bfref.metrics.dense_points (torch, differentiable); ``points = 0`` returns ``x``
    itself.

    Parameters
    ----------
    x : (..., N, d) tensor, any frame; points : int >= 0

    Returns
    -------
    (..., N + (N - 1) * points, d) tensor
    """
    c = int(points)
    if c < 0:
        raise ValueError(f"segment points must be >= 0, got {points}")
    if c == 0:
        return x
    s = (torch.arange(c + 1, dtype=x.dtype, device=x.device) / (c + 1))[:, None]
    seg = (1.0 - s) * x[..., :-1, None, :] + s * x[..., 1:, None, :]  # (..., N-1, c+1, d)
    seg = seg.reshape(x.shape[:-2] + (-1, x.shape[-1]))
    return torch.cat([seg, x[..., -1:, :]], dim=-2)


def smoothness_cost(x):
    """``sum_i ||x_{i+1} - x_i||^2`` per candidate: ``(..., N, d) -> (...)`` (any frame)."""
    return (torch.diff(x, dim=-2) ** 2).sum(dim=(-1, -2))


class TaskSpace:
    """Base of the task spaces (see the module docstring). Subclasses are frozen dataclasses with
    a ``canonicalize`` field, the map settings of their robot and their trainer's settings
    (:func:`training_field`); they set ``kind``, ``d``, ``planner_file`` (the name the export
    writes) and the planner defaults their shipped planners were measured with
    (``encode_map_once``, ``skip_last_step``)."""

    kind: str = ""
    d: int = 0
    canonicalize: bool = True
    #: the robot's :class:`bflightning.robots.Arm` (a joint-space arm), None for a space that
    #: has no arm (the planar point mass): what evaluation, bench and the CLI ask instead of
    #: switching on ``kind``
    arm = None
    #: whether cost guidance needs the tasks' scenes (planar: its cost is the scene's SDF; an
    #: arm without scenes is guided by its limits and smoothness only)
    guidance_needs_scenes: bool = False
    #: how messages name the robot ("a 2D (PointMass2D)", "an arm (Panda)")
    robot_title: str = ""
    planner_file: str = "planner.pt"
    encode_map_once: bool = True
    skip_last_step: bool = False

    # -- frames ------------------------------------------------------------------------------
    def task(self, start, goal, scenes=None, maps=None) -> TaskBatch:  # pragma: no cover
        raise NotImplementedError

    def to_world(self, x_net, task: TaskBatch):  # pragma: no cover
        """Trajectories ``(B, K, N, d)`` (or any ``(B, *M, d)``) from the network's frame."""
        raise NotImplementedError

    def to_net(self, x_world, task: TaskBatch):  # pragma: no cover
        """Trajectories ``(B, *M, d)`` to the network's frame."""
        raise NotImplementedError

    def inpaint(self, x_net, task: TaskBatch):
        """``x_net`` with the task's start and goal (network frame) as its end waypoints."""
        return inpaint(x_net, task.start_net, task.goal_net)

    # -- the network ---------------------------------------------------------------------------
    def condition(self, net, task: TaskBatch, omega, *, encode_map_once: bool = True):
        """The network's field of the task batch, ``field(x_net, t, interval=None) -> v``
        (float64 in and out, ``(B, K, N, d)``), guided by Eq. (6) with weight ``omega`` (None:
        conditional only), both branches in one batched call. ``net`` runs in its own dtype.
        ``interval`` (a float) is the step length of an average-velocity network
        (``interval_cond``; docs/method.md, Sec. 5.2), None for an instantaneous field."""
        raise NotImplementedError

    # -- diffusion ------------------------------------------------------------------------------
    def clip_x0(self, x_net, task: TaskBatch):  # pragma: no cover
        """A predicted clean trajectory clipped to the data range (network frame)."""
        raise NotImplementedError

    def guide(self, x_net, task: TaskBatch, guidance, guide_fn: Callable):  # pragma: no cover
        """Cost guidance of a diffusion planner: ``guide_fn(x, cost, ...)`` on this space's
        cost (see :class:`bflightning.planners.settings.GuidanceSettings`)."""
        raise NotImplementedError

    # -- (de)serialisation ----------------------------------------------------------------------
    def to_dict(self) -> dict:
        """The planner's fields as plain types, with ``"kind"`` (read back by
        :func:`space_from_dict`): what a planner file stores (no trainer setting)."""
        out = {"kind": self.kind}
        for name in planner_fields(self):
            v = getattr(self, name)
            out[name] = list(v) if isinstance(v, tuple) else v
        return out

    def replace(self, **changes):
        """A copy with ``changes`` (unknown keys: one-line ValueError)."""
        return replace_fields(self, changes)

    @property
    def planner_space(self) -> TaskSpace:
        """This space with the trainer's settings at their defaults: the space of the planner
        object that validation plans with and the export writes (equal to what loading the
        planner file gives back)."""
        return type(self)(**{name: getattr(self, name) for name in planner_fields(self)})

    def config(self) -> dict:
        """``{"class_path", "init_args"}`` of plain values: how a Lightning checkpoint rebuilds
        the space (:func:`space_from_config`)."""
        cls = type(self)
        return {"class_path": f"{cls.__module__}.{cls.__qualname__}", "init_args": self._args()}

    def _args(self) -> dict:  # pragma: no cover - abstract
        """The ``init_args`` of :meth:`config` (the keys older checkpoints hold, newer ones only
        when set)."""
        raise NotImplementedError

    # == the trainer's side ======================================================================
    # -- network ------------------------------------------------------------------------------
    def net_kwargs(self, **shape) -> dict:  # pragma: no cover - abstract
        """Keyword arguments of the space's network from the shared shape (``n_waypoints``,
        ``base_width``, ``multipliers``, ``map_width``, ``cond_dim``, ``activation``)."""
        raise NotImplementedError

    def build_net(self, net_kwargs: dict) -> torch.nn.Module:  # pragma: no cover - abstract
        raise NotImplementedError

    def field(self, net, x, t, framed: Framed, maps, null_mask, *,
              interval=None):  # pragma: no cover
        """The network's output ``(B, K, N, d)`` for ``x`` in the network frame during training;
        ``interval``: the step length of an average-velocity network (None: not passed)."""
        raise NotImplementedError

    def _cond(self, task: TaskBatch) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    # -- training batches ---------------------------------------------------------------------
    def frame(self, x1_world, start, goal, scenes=None) -> Framed:
        """The experts and the task in the network's frame (Eq. (10) or the q1 shift when
        ``canonicalize``, else the fixed world frame).

        Parameters
        ----------
        x1_world : (B, M, N, d) tensor, world frame; start, goal : (B, d) tensors, world frame
        scenes : the batch's scene items (:meth:`scene_item`), for a space whose network or loss
            reads the scene's geometry (default: unused)

        Returns
        -------
        Framed, float64
        """
        task = self.task(start, goal)
        x1 = self.to_net(x1_world.double(), task)
        return Framed(x1, task.start_net, task.goal_net, self._cond(task))

    def augment(self, framed: Framed, maps, generator=None) -> tuple[Framed, torch.Tensor]:
        """An exact symmetry of the problem applied at random as augmentation (default none:
        draws no random numbers)."""
        return framed, maps

    def state_scale(self):
        """``(center, half_range)`` of the state's bounds (diffusion normalises to [-1, 1]), or
        None for a space without bounds."""
        return None

    # -- the collision loss of training --------------------------------------------------------
    def check_collision_loss(self) -> None:
        """Raise a one-line ValueError unless :meth:`collision_loss` works on this space's
        training batches (default: it does not)."""
        raise ValueError(f"collision_weight > 0 is not available on the {self.kind} task space")

    def collision_loss(self, x_net, framed: Framed, maps, *, clearance: float = 0.02):
        """Differentiable collision hinge of trajectories in the network frame, ``(B, M)``
        (the FlowMatchingModule's ``collision_weight`` term; subclasses)."""
        self.check_collision_loss()

    # -- datasets -----------------------------------------------------------------------------
    def load_dataset(self, path):  # pragma: no cover - abstract
        raise NotImplementedError

    def task_split(self, data) -> np.ndarray:  # pragma: no cover - abstract
        """(T,) str array of :data:`SPLITS`, one per task."""
        raise NotImplementedError

    def dataset_maps(self, data, tasks) -> np.ndarray:  # pragma: no cover - abstract
        """(len(tasks), C, H, W) float32 maps of dataset tasks in the network's frame (the
        planner's ``maps`` of their scenes)."""
        raise NotImplementedError

    def scene_item(self, data, task: int):  # pragma: no cover - abstract
        """What a validation batch carries for a task's scene (it must survive Lightning's batch
        transfer)."""
        raise NotImplementedError

    def plan_scenes(self, scene_items):
        """The scenes the planner gets for a validation batch (None: plan from the maps)."""
        return None

    def evaluate(self, x_world, scene_item, start, goal) -> dict:  # pragma: no cover
        """``valid_rate``, ``success``, ``collision_intensity`` of one task's ``(K, N, d)``
        candidates (world frame, NumPy)."""
        raise NotImplementedError

    def refine_plans(self, x_world, scene_items, iterations: int):  # pragma: no cover
        """The space's refinement of a batch of plans (docs/method.md, Sec. 8).

        Parameters
        ----------
        x_world : (B, K, N, d) tensor, world frame; scene_items : list of B scene items
            (:meth:`scene_item`); iterations : int >= 0, most steps per plan

        Returns
        -------
        (trajectories (B, K, N, d) tensor, world frame, in ``x_world``'s dtype;
        valid (B, K) bool tensor: the refinement's own check of each returned plan)
        """
        raise NotImplementedError


def _check_bool(name, v):
    if not isinstance(v, bool):
        raise ValueError(f"task space setting {name} must be true or false, got {v!r}")


#: The task-space classes by ``kind`` (filled by :func:`register_space`)
SPACES: dict[str, type] = {}


def register_space(cls):
    """Class decorator: register a :class:`TaskSpace` subclass under its ``kind``."""
    if not cls.kind or cls.kind in SPACES:
        raise ValueError(f"task space kind {cls.kind!r} is empty or registered twice")
    SPACES[cls.kind] = cls
    return cls


def space_from_dict(d: dict) -> TaskSpace:
    """The task space of :meth:`TaskSpace.to_dict` (one-line ValueError for a bad dict)."""
    if not isinstance(d, dict) or d.get("kind") not in SPACES:
        raise ValueError(f"task space must be a dict with kind in {sorted(SPACES)}, got {d!r:.120}")
    cls = SPACES[d["kind"]]
    kw = {k: v for k, v in d.items() if k != "kind"}
    names = set(planner_fields(cls))
    unknown = sorted(set(kw) - names)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} key(s) {unknown}; known: {sorted(names)}")
    try:
        return cls(**kw)
    except TypeError as exc:
        raise ValueError(f"bad {cls.__name__} settings ({exc})") from None


def space_from_config(cfg) -> TaskSpace:
    """A space from :meth:`TaskSpace.config` output (or a space, returned as is).

    The class is found by its name alone among the registered spaces (a checkpoint never names
    code to run), so every path a config or checkpoint has used names it:
    ``bflightning.training.PlanarSpace``, ``bflightning.training.spaces.JointSpace`` (the
    trainer's classes before the fold), ``bflightning.spaces.planar.PlanarSpace``.
    """
    if isinstance(cfg, TaskSpace):
        return cfg
    if not isinstance(cfg, dict) or "class_path" not in cfg:
        raise ValueError(f"space must be a task space or its config dict, got {type(cfg).__name__}")
    by_name = {cls.__name__: cls for cls in SPACES.values()}
    name = str(cfg["class_path"]).rsplit(".", 1)[-1]
    if name not in by_name:
        raise ValueError(f"unknown task space {cfg['class_path']!r}: expected one of "
                         f"{sorted(by_name)}")
    return by_name[name](**dict(cfg.get("init_args") or {}))
