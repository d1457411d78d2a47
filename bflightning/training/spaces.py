"""Task spaces of the trainer: the only place where the planar point mass and the arm differ.

A task space answers, for one robot, every question the training loop, the DataModule and
validation ask: how a dataset is read and split, which map a task has, how expert trajectories
enter the network's frame (``canonicalize``), which network is built and how it is called, how a
batch is planned and scored. :class:`~bflightning.training.flow.FlowMatchingModule`,
:class:`~bflightning.training.diffusion.DiffusionModule` and
:class:`~bflightning.training.data.PlannerDataModule` are written once against this interface.

- :class:`PlanarSpace`: the 2D point mass, state ``d = 2``, SE(2) canonical frame (Eq. (10) of
  docs/method.md), :class:`bflightning.network.PlannerNet`, occupancy/SDF maps;
- :class:`JointSpace`: the 7-DoF Panda in joint space, ``d = 7``, the q1-shift canonical frame,
  :class:`bflightning.franka.network.FrankaNet`, height-sliced top-down maps.

``canonicalize`` is the one name of the frame choice: True trains and plans in the task's
canonical frame (equivariant planner), False in one fixed world frame with the task's start and
goal as network inputs (the FlowMP/MPD baselines). The DataModule reads it from the model's
space (``bf fit`` links the two once), so data, model and config cannot disagree.

Each training space holds the planners' task space (:mod:`bflightning.spaces`,
``planner_space``), which does the frames and the maps; it adds what only training needs (the
network's robot-specific shape, augmentation, dataset reading and the validation scores) and
builds the planner object (:meth:`TaskSpace.planner`) that validation and export use. The
settings of a space are plain values (stored in every checkpoint as
``{"class_path": ..., "init_args": {...}}``, see :meth:`TaskSpace.config`).
"""

from __future__ import annotations

import functools
import json
from typing import NamedTuple

import numpy as np
import torch

from bflightning import spaces
from bflightning.franka.collision import FrankaCollisionChecker
from bflightning.franka.features import packed_canonical_boxes, unpack_boxes
from bflightning.franka.metrics import evaluate as evaluate_joint
from bflightning.franka.refine import refine_joint
from bflightning.franka.scene import TabletopScene
from bflightning.nets import MAP_MODES, FrankaNet, PlannerNet
from bflightning.nets.blocks import DEFAULT_ACTIVATION
from bflightning.planners import make_planner
from bflightning.scenes.franka.data import load_dataset as load_joint_dataset
from bflightning.scenes.planar.data import load_dataset as load_planar_dataset
from bflightning.twins import frames
from bflightning.twins.refine import refine
from bflightning.twins.scene import MAP_CHANNEL_NAMES, sample_canonical_map
from bfref import metrics

__all__ = ["TaskSpace", "PlanarSpace", "JointSpace", "Framed", "space_from_config", "SPLITS"]

#: validation splits: held-out tasks of the training distribution, and tasks it never saw (unseen
#: scenes in 2D, starts outside region A on the arm; Franka files store the latter as "eval")
SPLITS = ("train", "unseen")


class Framed(NamedTuple):
    """A task batch in the network's frame (float64).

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


class TaskSpace:
    """Base of the training task spaces (see the module docstring). Subclasses set ``d``,
    ``name``, ``planner_file``, ``planner_space`` and implement the methods below."""

    d: int
    name: str
    planner_file: str
    canonicalize: bool
    planner_space: spaces.TaskSpace
    encode_map_once: bool
    skip_last_step: bool

    def config(self) -> dict:
        """``{"class_path", "init_args"}`` of plain values: how a checkpoint rebuilds the space."""
        cls = type(self)
        return {"class_path": f"{cls.__module__}.{cls.__qualname__}", "init_args": self._args()}

    def _args(self) -> dict:  # pragma: no cover - abstract
        raise NotImplementedError

    def __eq__(self, other) -> bool:
        return type(other) is type(self) and other._args() == self._args()

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self._args().items())
        return f"{type(self).__name__}({args})"

    # -- network ------------------------------------------------------------------------------
    def net_kwargs(self, **shape) -> dict:  # pragma: no cover - abstract
        """Keyword arguments of the space's network from the shared shape (``n_waypoints``,
        ``base_width``, ``multipliers``, ``map_width``, ``cond_dim``, ``activation``)."""
        raise NotImplementedError

    def build_net(self, net_kwargs: dict) -> torch.nn.Module:  # pragma: no cover - abstract
        raise NotImplementedError

    def field(self, net, x, t, framed: Framed, maps, null_mask, *,
              interval=None):  # pragma: no cover
        """The network's output ``(B, K, N, d)`` for ``x`` in the network frame; ``interval``:
        the step length of an average-velocity network (None: not passed)."""
        raise NotImplementedError

    def _cond(self, task: spaces.TaskBatch) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    # -- training batches ---------------------------------------------------------------------
    def frame(self, x1_world, start, goal, scenes=None) -> Framed:
        """The experts and the task in the network's frame (the planner space's frame: Eq. (10)
        or the q1 shift when ``canonicalize``, else the fixed world frame). ``scenes``: the
        batch's scene items (:meth:`scene_item`), for a space whose network or loss reads the
        scene's geometry (default: unused)."""
        task = self.planner_space.task(start, goal)
        x1 = self.planner_space.to_net(x1_world.double(), task)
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
        raise ValueError(f"collision_weight > 0 is not available on the {self.name} task space")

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

    def maps(self, data, tasks) -> np.ndarray:  # pragma: no cover - abstract
        """(len(tasks), C, H, W) float32 maps of the tasks in the network's frame."""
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

    # -- the planner --------------------------------------------------------------------------
    def planner(self, net, settings, net_kwargs: dict):
        """The planner object (:mod:`bflightning.planners`) of ``net`` with ``settings``."""
        return make_planner(self.planner_space, net, settings, net_kwargs=net_kwargs)


@functools.lru_cache(maxsize=1024)
def _tabletop_scene(scene_json: str) -> TabletopScene:
    """The arm's scene item (JSON text, :meth:`JointSpace.scene_item`) as a scene, parsed once
    per distinct text (a scene is immutable: its obstacle array is read-only)."""
    return TabletopScene.from_dict(json.loads(scene_json))


def _check_frame(canonicalize) -> bool:
    if not isinstance(canonicalize, bool):
        raise ValueError(f"canonicalize must be true or false, got {canonicalize!r}")
    return canonicalize


class PlanarSpace(TaskSpace):
    """The 2D point mass (``d = 2``).

    Parameters
    ----------
    canonicalize : bool, default True: the task's SE(2) canonical frame; False: the fixed world
        frame of :mod:`bflightning.twins.frames` with the endpoints as network inputs
    map_channels : channels of the map from :data:`bflightning.twins.scene.MAP_CHANNEL_NAMES`
        ("occupancy", "sdf", and the signed distance's canonical gradient "sdf_dx", "sdf_dy"),
        default ("occupancy", "sdf")
    map_size, map_resolution : map window side and cells per side (3.0, 64)
    map_mode, map_features : map conditioning of :class:`PlannerNet` ("both", 16)
    reflect : bool, mirror half of the training tasks across the frame's x-axis (map rows
        flipped, y negated, and so the "sdf_dy" channel), an exact symmetry of the planar
        problem; default True
    waypoint_patch, patch_spacing : the raw map read on a ``p x p`` patch around each waypoint
        (:class:`PlannerNet`; default 0, off) and its spacing (default None: one map cell)
    """

    d, name, planner_file = 2, "planar", "planner.pt"
    #: planner defaults the shipped 2D planners were measured with (bflightning.planners.settings)
    encode_map_once, skip_last_step = False, False
    CHANNELS = MAP_CHANNEL_NAMES

    def __init__(self, canonicalize: bool = True,
                 map_channels: tuple[str, ...] = ("occupancy", "sdf"), map_size: float = 3.0,
                 map_resolution: int = 64, map_mode: str = "both", map_features: int = 16,
                 reflect: bool = True, waypoint_patch: int = 0,
                 patch_spacing: float | None = None):
        self.canonicalize = _check_frame(canonicalize)
        bad = [c for c in map_channels if c not in self.CHANNELS]
        if bad or not map_channels:
            raise ValueError(f"map_channels must be a non-empty subset of {self.CHANNELS}, "
                             f"got {list(map_channels)}")
        if map_mode not in MAP_MODES:
            raise ValueError(f"map_mode must be one of {MAP_MODES}, got {map_mode!r}")
        self.map_channels = tuple(str(c) for c in map_channels)
        self.map_size, self.map_resolution = float(map_size), int(map_resolution)
        self.map_mode, self.map_features = str(map_mode), int(map_features)
        self.reflect = bool(reflect)
        self.waypoint_patch = int(waypoint_patch)
        self.patch_spacing = None if patch_spacing is None else float(patch_spacing)
        self.planner_space = spaces.PlanarSpace(canonicalize=self.canonicalize,
                                               map_channels=self.map_channels,
                                               map_size=self.map_size,
                                               map_resolution=self.map_resolution)

    def _args(self) -> dict:
        return {"canonicalize": self.canonicalize, "map_channels": list(self.map_channels),
                "map_size": self.map_size, "map_resolution": self.map_resolution,
                "map_mode": self.map_mode, "map_features": self.map_features,
                "reflect": self.reflect, "waypoint_patch": self.waypoint_patch,
                "patch_spacing": self.patch_spacing}

    def net_kwargs(self, *, n_waypoints, base_width, multipliers, map_width, cond_dim,
                   activation: str = DEFAULT_ACTIVATION) -> dict:
        return {"n_waypoints": int(n_waypoints), "base_width": int(base_width),
                "multipliers": [int(m) for m in multipliers],
                "map_channels": len(self.map_channels), "map_resolution": self.map_resolution,
                "map_size": self.map_size, "map_mode": self.map_mode,
                "map_features": self.map_features, "map_width": int(map_width),
                "cond_dim": int(cond_dim), "endpoint_cond": not self.canonicalize,
                "activation": str(activation), "waypoint_patch": self.waypoint_patch,
                "patch_spacing": self.patch_spacing}

    def build_net(self, net_kwargs):
        return PlannerNet(**net_kwargs)

    def field(self, net, x, t, framed, maps, null_mask, *, interval=None):
        ends = torch.cat([framed.start, framed.goal], -1).to(x.dtype)
        h = {} if interval is None else {"interval": interval}
        return net.field(x, t, framed.cond.to(x.dtype), maps, null_mask, ends, **h)

    def _cond(self, task):
        return task.frame[2]  # the reference segment's length (the goal distance when canonical)

    def augment(self, framed, maps, generator=None):
        if not self.reflect:
            return framed, maps
        B = framed.x1.shape[0]
        flip = torch.rand(B, generator=generator, device=framed.x1.device) < 0.5
        sign = torch.where(flip, -1.0, 1.0).to(framed.x1.dtype)
        x1 = torch.stack([framed.x1[..., 0], framed.x1[..., 1] * sign[:, None, None]], -1)
        s = torch.stack([framed.start[:, 0], framed.start[:, 1] * sign], -1)
        g = torch.stack([framed.goal[:, 0], framed.goal[:, 1] * sign], -1)
        flipped = maps.flip(-2)
        if "sdf_dy" in self.map_channels:  # the mirror negates the gradient's y-component
            dy = torch.tensor([c == "sdf_dy" for c in self.map_channels], device=maps.device)
            flipped = torch.where(dy[:, None, None], -flipped, flipped)
        maps = torch.where(flip[:, None, None, None], flipped, maps)
        return Framed(x1, s, g, framed.cond), maps

    def check_collision_loss(self):
        if "sdf" not in self.map_channels:
            raise ValueError("collision_weight > 0 needs the 'sdf' map channel, got "
                             f"map_channels {list(self.map_channels)}")

    def collision_loss(self, x_net, framed, maps, *, clearance=0.02):
        """Mean squared hinge ``relu(margin + clearance - sd(x_i))^2`` over the ``N`` waypoints
        of each trajectory, ``sd`` read bilinearly from the map's signed-distance channel.

        Parameters
        ----------
        x_net : (B, M, N, 2) tensor, network frame (differentiable)
        framed : Framed of the batch (``cond``: the window's reference length); maps : (B, C, H,
            W) maps of the batch in the network frame (after augmentation), canonical layout
        clearance : float >= 0, world units kept beyond the point mass's radius
            (``planner_space.margin``, 0.01)

        Returns
        -------
        (B, M) tensor, world units squared. The map's signed distance is exact at the cell
        centres (world units; the frame is an isometry) and clamped to the border value outside
        the ``map_size`` window.
        """
        self.check_collision_loss()
        sdf = maps[:, self.map_channels.index("sdf")][:, None]  # (B, 1, H, W)
        sd = sample_canonical_map(sdf, x_net, framed.cond, size=self.map_size)[:, 0]  # (B, M, N)
        threshold = float(self.planner_space.margin) + float(clearance)
        return (torch.relu(threshold - sd.to(x_net.dtype)) ** 2).mean(-1)

    def load_dataset(self, path):
        return load_planar_dataset(path)

    def task_split(self, data):
        return np.asarray(data.scene_split)[np.asarray(data.scene_index)].astype(str)

    def maps(self, data, tasks):
        tasks = np.asarray(tasks, dtype=np.int64)
        scenes = [data.scenes[int(s)] for s in np.asarray(data.scene_index)[tasks]]
        start = torch.from_numpy(np.asarray(data.starts[tasks], dtype=np.float64))
        goal = torch.from_numpy(np.asarray(data.goals[tasks], dtype=np.float64))
        fs, fg = frames.reference_segment(start, goal, self.canonicalize)
        return self.planner_space.maps(scenes, fs, fg).float().cpu().numpy()

    def scene_item(self, data, task):
        return data.scenes[int(data.scene_index[int(task)])]

    def plan_scenes(self, scene_items):
        return list(scene_items)  # the collision cost of diffusion guidance needs them

    def evaluate(self, x_world, scene_item, start, goal):
        m = metrics.evaluate(x_world, scene_item, start=start, goal=goal)
        return {"valid_rate": m.valid_rate, "success": float(m.success),
                "collision_intensity": m.collision_intensity}

    def refine_plans(self, x_world, scene_items, iterations):
        """:func:`bflightning.twins.refine.refine` in float64 (its defaults); ``valid`` is the exact
        check of :func:`bfref.metrics.evaluate` (margin, segment checks)."""
        r = refine(x_world.double(), list(scene_items), iterations=int(iterations))
        return r.trajectories.to(x_world.dtype), r.valid


class JointSpace(TaskSpace):
    """The 7-DoF Panda in joint space (``d = 7``).

    Parameters
    ----------
    canonicalize : bool, default True: the q1-shift canonical frame (canonical start has
        ``q1 = 0``); False: raw joint angles, the world map of the robot-base frame and the
        fixed joint-1 interval (not q1-shift equivariant)
    map_heights : height slices of the top-down map (metres), default (0.05, 0.15, 0.3, 0.5)
    map_size, map_resolution : map window side (m) and cells per side (1.6, 32)
    condition_on_limits : bool, condition the network on the joint-1 interval in its frame,
        default False
    margin : float >= 0, clearance of the validation collision checker (metres), default 0
    waypoint_features : bool, the network reads the scene at every waypoint (the collision
        features of :mod:`bflightning.franka.features`), default False
    """

    d, name, planner_file = 7, "joint", "franka-planner.pt"
    #: planner defaults the shipped arm planners were measured with (bflightning.planners.settings)
    encode_map_once, skip_last_step = True, True

    def __init__(self, canonicalize: bool = True,
                 map_heights: tuple[float, ...] = (0.05, 0.15, 0.3, 0.5), map_size: float = 1.6,
                 map_resolution: int = 32, condition_on_limits: bool = False,
                 margin: float = 0.0, waypoint_features: bool = False):
        self.canonicalize = _check_frame(canonicalize)
        if not map_heights:
            raise ValueError("map_heights must name at least one slice")
        if not margin >= 0:
            raise ValueError(f"margin must be >= 0, got {margin}")
        self.map_heights = tuple(float(h) for h in map_heights)
        self.map_size, self.map_resolution = float(map_size), int(map_resolution)
        self.condition_on_limits, self.margin = bool(condition_on_limits), float(margin)
        if not isinstance(waypoint_features, bool):
            raise ValueError(f"waypoint_features must be true or false, got {waypoint_features!r}")
        self.waypoint_features = waypoint_features
        self.planner_space = spaces.JointSpace(canonicalize=self.canonicalize,
                                              map_heights=self.map_heights,
                                              map_size=self.map_size,
                                              map_resolution=self.map_resolution)
        self.lower, self.upper = list(self.planner_space.lower), list(self.planner_space.upper)
        self._checkers: dict = {}

    def _args(self) -> dict:
        out = {"canonicalize": self.canonicalize, "map_heights": list(self.map_heights),
               "map_size": self.map_size, "map_resolution": self.map_resolution,
               "condition_on_limits": self.condition_on_limits, "margin": self.margin}
        if self.waypoint_features:  # older checkpoints' configs stay as they were
            out["waypoint_features"] = True
        return out

    def net_kwargs(self, *, n_waypoints, base_width, multipliers, map_width, cond_dim,
                   activation: str = DEFAULT_ACTIVATION) -> dict:
        return {"n_waypoints": int(n_waypoints), "base_width": int(base_width),
                "multipliers": [int(m) for m in multipliers],
                "map_channels": len(self.map_heights), "map_resolution": self.map_resolution,
                "map_width": int(map_width), "cond_dim": int(cond_dim),
                "condition_on_limits": self.condition_on_limits,
                "activation": str(activation),
                **({"waypoint_features": spaces.waypoint_feature_channels()}
                   if self.waypoint_features else {})}

    def build_net(self, net_kwargs):
        return FrankaNet(**net_kwargs)

    def frame(self, x1_world, start, goal, scenes=None) -> Framed:
        """:meth:`TaskSpace.frame` with the scenes' packed boxes in the network's frame
        (``boxes``) when the batch carries ``scenes``."""
        framed = super().frame(x1_world, start, goal)
        if scenes is None:
            return framed
        boxes = packed_canonical_boxes([_tabletop_scene(s) for s in scenes],
                                       torch.as_tensor(start).double(),
                                       canonicalize=self.canonicalize)
        return framed._replace(boxes=boxes)

    def field(self, net, x, t, framed, maps, null_mask, *, interval=None):
        emb = net.encode_map(maps)
        dt = x.dtype
        h = {} if interval is None else {"interval": interval}
        feats = None
        if self.waypoint_features:
            if framed.boxes is None:
                raise ValueError("waypoint_features needs the batch's scenes (PlannerDataModule's "
                                 "batches carry them)")
            feats = spaces.waypoint_features(x, framed.boxes.to(dt))
        return net.field(x, t, framed.start.to(dt), framed.goal.to(dt), emb, null_mask,
                         framed.cond.to(dt), feats, **h)

    def _cond(self, task):
        return task.frame[1]  # the joint-1 interval in the network's frame

    def state_scale(self):
        lo, hi = np.array(self.lower), np.array(self.upper)
        return [((hi + lo) / 2).tolist(), ((hi - lo) / 2).tolist()]

    def check_collision_loss(self):
        """The sphere model's hinge is available on every joint batch (it carries scenes)."""

    def collision_loss(self, x_net, framed, maps, *, clearance=0.02):
        """Mean over the ``N`` waypoints of the sphere model's hinge
        ``sum_{s, b} relu(clearance - sd_{s, b}(q_i))`` (metres;
        :meth:`bflightning.franka.spheres.SphereCollision.collision_cost`), read in the
        network's frame against the batch's boxes in that frame (the distances are those of the
        world frame: the q1 shift turns the arm and the scene together).

        Parameters
        ----------
        x_net : (B, M, N, 7) tensor, network frame (differentiable)
        framed : Framed with ``boxes`` (the batch's scenes); maps : unused
        clearance : float >= 0, metres

        Returns
        -------
        (B, M) tensor, metres
        """
        if framed.boxes is None:
            raise ValueError("the joint collision hinge needs the batch's scenes")
        boxes = unpack_boxes(framed.boxes.to(x_net.dtype))
        cost = spaces.sphere_collision(x_net.dtype).collision_cost(x_net, boxes,
                                                                  margin=float(clearance))
        return cost.mean(-1)

    def load_dataset(self, path):
        return load_joint_dataset(path)

    def task_split(self, data):
        split = np.asarray(data.split).astype(str)
        return np.where(split == "eval", "unseen", split)  # Franka files store "eval"

    def maps(self, data, tasks):
        tasks = np.asarray(tasks, dtype=np.int64)
        scenes = [data.scenes[int(s)] for s in np.asarray(data.scene_index)[tasks]]
        return self.planner_space.maps(scenes, data.starts[tasks]).float().cpu().numpy()

    def plan_scenes(self, scene_items):
        """The scenes when the network reads them at every waypoint, else None (plan from the
        maps, as the shipped planners were validated)."""
        if not self.waypoint_features:
            return None
        return [_tabletop_scene(s) for s in scene_items]

    def scene_item(self, data, task):
        # a frozen dataclass cannot cross Lightning's batch transfer: its JSON does
        return json.dumps(data.scenes[int(data.scene_index[int(task)])].to_dict(), sort_keys=True)

    def _checker(self, scene_json: str):
        if scene_json not in self._checkers:
            scene = _tabletop_scene(scene_json)
            self._checkers[scene_json] = FrankaCollisionChecker(scene, margin=self.margin)
        return self._checkers[scene_json]

    def evaluate(self, x_world, scene_item, start, goal):
        m = evaluate_joint(x_world, self._checker(scene_item), start=start, goal=goal)
        return {"valid_rate": m.valid_rate, "success": float(m.success),
                "collision_intensity": m.collision_intensity}

    def refine_plans(self, x_world, scene_items, iterations):
        """:func:`bflightning.franka.refine.refine_joint` (its defaults); ``valid`` is its
        sphere model's check (``sphere_free``), not the FCL checker of :meth:`evaluate`."""
        scenes = [_tabletop_scene(s) for s in scene_items]
        r = refine_joint(x_world, scenes, iterations=int(iterations))
        return r.trajectories.to(x_world.dtype), r.sphere_free


SPACES = {"PlanarSpace": PlanarSpace, "JointSpace": JointSpace}


def space_from_config(cfg) -> TaskSpace:
    """A space from :meth:`TaskSpace.config` output (or a space, returned as is).

    Only the classes of this module are accepted: a checkpoint never names code to run.
    """
    if isinstance(cfg, TaskSpace):
        return cfg
    if not isinstance(cfg, dict) or "class_path" not in cfg:
        raise ValueError(f"space must be a task space or its config dict, got {type(cfg).__name__}")
    name = str(cfg["class_path"]).rsplit(".", 1)[-1]
    if name not in SPACES:
        raise ValueError(f"unknown task space {cfg['class_path']!r}: expected one of "
                         f"{sorted(SPACES)}")
    return SPACES[name](**dict(cfg.get("init_args") or {}))
