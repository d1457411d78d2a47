"""The joint-space task space of any described arm (:mod:`bflightning.robots`: the Panda,
``d = 7``, by default; the xArm6, ``d = 6``): joint angles, the q1-shift canonicalization.

:class:`JointSpace` is the arms' one class, for the planners and the trainer; its ``robot``
field names the robot, whose dof, limits, sphere model, FCL checker and features it uses. The
planner's side calls :mod:`bflightning.twins.joint` (the q1 shift); its cost guidance is the
sphere model's collision hinge (:func:`joint_collision_cost`) plus smoothness, with the joint
limits as a projection. The trainer's side reads the arm datasets
(:mod:`bflightning.scenes.franka.data`), builds :class:`bflightning.nets.FrankaNet` with the
robot's dof, and scores validation plans with the FCL checker
(:func:`bflightning.franka.metrics.evaluate`). The sphere model, the per-waypoint features and
the URDF load only when first needed (each is parsed once, cached).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch

from bflightning.franka import scene as joint_scene
from bflightning.franka.collision import FrankaCollisionChecker
from bflightning.franka.features import WaypointFeatures, packed_canonical_boxes, unpack_boxes
from bflightning.franka.kinematics import project_to_limits
from bflightning.franka.metrics import evaluate as evaluate_joint
from bflightning.franka.refine import refine_joint
from bflightning.franka.scene import TabletopScene, scene_from_dict
from bflightning.franka.spheres import SphereCollision, scene_boxes
from bflightning.franka.world import World
from bflightning.nets import FrankaNet
from bflightning.nets.blocks import DEFAULT_ACTIVATION
from bflightning.robots import DEFAULT_ROBOT, get_robot, load_robot
from bflightning.scenes.franka.worlds_data import load_arm_dataset as load_joint_dataset
from bflightning.spaces.base import (
    Framed,
    TaskBatch,
    TaskSpace,
    _check_bool,
    register_space,
    segment_points,
    smoothness_cost,
    training_field,
)
from bflightning.twins import cfg, joint

__all__ = ["JointSpace", "joint_inputs", "joint_limit_cost", "joint_collision_cost",
           "sphere_collision", "waypoint_features", "waypoint_feature_channels"]


def joint_limit_cost(q_world, lower, upper, *, clearance: float = 0.0):
    """Hinge joint-limit cost ``sum_ij relu(q_ij - upper_j + c)^2 + relu(lower_j + c - q_ij)^2``.

    q_world : (..., N, d) tensor, world frame (radians); lower, upper : (d,) limits;
    clearance : float >= 0, radians kept inside the limits (default 0). Returns (...) tensor.
    """
    lo = torch.as_tensor(lower, dtype=q_world.dtype, device=q_world.device)
    hi = torch.as_tensor(upper, dtype=q_world.dtype, device=q_world.device)
    c = float(clearance)
    over = torch.relu(q_world - hi + c) ** 2 + torch.relu(lo + c - q_world) ** 2
    return over.sum(dim=(-1, -2))


@lru_cache(maxsize=8)
def _sphere_collision(robot: str = DEFAULT_ROBOT):
    # built (the URDF parsed, the spheres read) on first use: only when the arm is guided
    return SphereCollision(robot=load_robot(robot))


@lru_cache(maxsize=16)
def sphere_collision(dtype=torch.float64, robot: str = DEFAULT_ROBOT):
    """One shared :class:`bflightning.franka.spheres.SphereCollision` per dtype and robot."""
    if dtype == torch.float64:
        return _sphere_collision(robot)
    return SphereCollision(robot=load_robot(robot), dtype=dtype)


@lru_cache(maxsize=8)
def _waypoint_features(robot: str = DEFAULT_ROBOT):
    return WaypointFeatures(robot=load_robot(robot))  # see _sphere_collision


def waypoint_features(q_net, boxes, robot: str = DEFAULT_ROBOT):
    """A robot's per-waypoint features ``(B, K, F, N)`` of waypoints ``q_net`` ``(B, K, N, d)``
    against packed boxes ``(B, nb, 9)``, both in the network's frame
    (:class:`bflightning.franka.features.WaypointFeatures`, one shared instance per robot)."""
    return _waypoint_features(robot)(q_net, boxes)


def waypoint_feature_channels(robot: str = DEFAULT_ROBOT) -> int:
    """F, the number of channels of :func:`waypoint_features`."""
    return _waypoint_features(robot).channels


def joint_collision_cost(q_world, boxes, *, clearance: float = 0.0, points: int = 0,
                         robot: str = DEFAULT_ROBOT):
    """A robot's sphere-model hinge collision cost per candidate, summed over the waypoints and
    ``points`` configurations inside each segment (:func:`segment_points`, linear in joint space).

    Parameters
    ----------
    q_world : (B, K, N, d) tensor, world joint angles (radians; differentiable)
    boxes : SceneBoxes of the B tasks' scenes (:func:`bflightning.franka.spheres.scene_boxes`)
    clearance : float >= 0, metres each sphere keeps from the boxes (the hinge's margin)
    points : int >= 0, default 0
    robot : str, a registered robot (default the Panda)

    Returns
    -------
    (B, K) tensor, metres: ``sum_{i,s,b} relu(clearance - sd_{s,b}(q_i))``
    """
    q = segment_points(q_world, points)
    return _sphere_collision(robot).collision_cost(q, boxes, margin=float(clearance)).sum(-1)


def joint_inputs(q_start, q_goal, q1_lower, q1_upper, canonicalize: bool = True):
    """Start, goal and joint-1 interval of Panda tasks in the network's frame.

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


@lru_cache(maxsize=8)
def _robot_limits(robot: str = DEFAULT_ROBOT) -> tuple[tuple, tuple]:
    lim = load_robot(robot).limits  # parses the URDF: once, when a JointSpace first needs it
    return tuple(float(v) for v in lim.lower), tuple(float(v) for v in lim.upper)


@lru_cache(maxsize=1024)
def _tabletop_scene(scene_json: str) -> TabletopScene | World:
    """The arm's scene item (JSON text, :meth:`JointSpace.scene_item`) as a scene: a
    TabletopScene's dict, or a World's (``"format": "bridgeflow-world/1"``;
    :func:`bflightning.franka.scene.scene_from_dict`), parsed once per distinct text (a scene is
    immutable: its arrays are read-only)."""
    return scene_from_dict(json.loads(scene_json))


@lru_cache(maxsize=1024)
def _checker(scene_json: str, margin: float, robot: str = DEFAULT_ROBOT) -> FrankaCollisionChecker:
    """The FCL checker of a scene item at ``margin``, built once per (scene, margin, robot): a
    module cache, as the space itself is a frozen (hashable) dataclass."""
    return FrankaCollisionChecker(_tabletop_scene(scene_json), margin=margin,
                                  robot=load_robot(robot))


@register_space
@dataclass(frozen=True)
class JointSpace(TaskSpace):
    """A serial arm in joint space (any robot description: ``robot``, default the Panda):
    ``d`` = the robot's dof, the q1-shift canonicalization (planner and trainer).

    Parameters
    ----------
    canonicalize : bool, default True: ``q_canon = q - q1_start e1``
        (:func:`bflightning.twins.joint.canonicalize`; canonical start has ``q1 = 0``); False:
        raw joint angles, the world map of the robot-base frame and the fixed joint-1 interval
        (not q1-shift equivariant)
    map_heights : tuple of float, height slices of the top-down map (metres), default
        (0.05, 0.15, 0.3, 0.5)
    map_size : float, side of the map window (metres), default 1.6
    map_resolution : int, cells per side, default 32
    lower, upper : tuples of d joint limits (radians), default the robot URDF's; ``lower[0]``,
        ``upper[0]`` are the joint-1 interval fed to a network with ``condition_on_limits``
    robot : str, a registered robot (:data:`bflightning.robots.ROBOTS`), default ``"panda"``;
        a planner file stores it when it is not the Panda (a file without it reads as the
        Panda, as every file written before robot descriptions)
    condition_on_limits : bool, condition the network on the joint-1 interval in its frame,
        default False (trainer)
    margin : float >= 0, clearance of the validation collision checker (metres), default 0
        (trainer)
    waypoint_features : bool, the network reads the scene at every waypoint (the collision
        features of :mod:`bflightning.franka.features`), default False (trainer)

    The first seven are the planner's (its file stores them, :meth:`to_dict`); the rest only
    shape training, validation and the network.
    """

    canonicalize: bool = True
    map_heights: tuple[float, ...] = joint_scene.DEFAULT_MAP_HEIGHTS
    map_size: float = joint_scene.DEFAULT_MAP_SIZE
    map_resolution: int = 32  # the Panda planners' (the map function's own default is 64)
    lower: tuple[float, ...] | None = None
    upper: tuple[float, ...] | None = None
    robot: str = DEFAULT_ROBOT
    condition_on_limits: bool = training_field(False)
    margin: float = training_field(0.0)
    waypoint_features: bool = training_field(False)

    kind = "joint"
    d = 0  # the robot's dof (set per instance)
    planner_file = "franka-planner.pt"
    #: planner defaults the shipped arm planners were measured with (bflightning.planners.settings)
    encode_map_once, skip_last_step = True, True

    def __post_init__(self):
        _check_bool("canonicalize", self.canonicalize)
        _check_bool("waypoint_features", self.waypoint_features)
        if not self.map_heights:
            raise ValueError("map_heights must name at least one slice")
        if not self.margin >= 0:
            raise ValueError(f"margin must be >= 0, got {self.margin}")
        object.__setattr__(self, "map_heights", tuple(float(h) for h in self.map_heights))
        object.__setattr__(self, "map_size", float(self.map_size))
        object.__setattr__(self, "map_resolution", int(self.map_resolution))
        object.__setattr__(self, "condition_on_limits", bool(self.condition_on_limits))
        object.__setattr__(self, "margin", float(self.margin))
        object.__setattr__(self, "robot", get_robot(str(self.robot)).name)  # one-line ValueError
        object.__setattr__(self, "d", get_robot(self.robot).dof)
        lo, hi = (_robot_limits(self.robot) if self.lower is None or self.upper is None
                  else (None, None))
        lower = tuple(float(v) for v in (lo if self.lower is None else self.lower))
        upper = tuple(float(v) for v in (hi if self.upper is None else self.upper))
        if len(lower) != self.d or len(upper) != self.d or not all(
            a < b for a, b in zip(lower, upper, strict=True)
        ):
            raise ValueError(f"joint limits must be {self.d} pairs with lower < upper, "
                             f"got {lower}, {upper}")
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)

    def maps(self, scenes: Sequence, q_start):
        """Top-down maps in the network's frame: canonical (turned by ``-q1_start``) or, without
        canonicalization, the world map of the robot-base frame (rotation 0).

        Parameters
        ----------
        scenes : list of B World or TabletopScene; q_start : (B, 7) float array (radians)

        Returns
        -------
        (B, C, H, W) float32 tensor of 0/1
        """
        q = np.asarray(torch.as_tensor(q_start, dtype=torch.float64).cpu().numpy())
        if not self.canonicalize:
            q = np.zeros_like(q)
        maps = [joint_scene.canonical_map(sc, q[i], size=self.map_size,
                                          resolution=self.map_resolution, heights=self.map_heights)
                for i, sc in enumerate(scenes)]
        if not maps:
            return torch.zeros(0, len(self.map_heights), self.map_resolution, self.map_resolution)
        return torch.from_numpy(np.stack(maps).astype(np.float32))

    def task(self, start, goal, scenes=None, maps=None) -> TaskBatch:
        """The task batch in the network's frame.

        Parameters
        ----------
        start, goal : (B, 7) tensors, world frame (radians; converted to float64)
        scenes : list of B World or TabletopScene, optional; maps : (B, C, H, W) tensor, optional
        """
        q_start = torch.as_tensor(start).double()
        q_goal = torch.as_tensor(goal, device=q_start.device).double()
        if q_start.ndim != 2 or q_start.shape[-1] != self.d or q_goal.shape != q_start.shape:
            raise ValueError(f"q_start and q_goal must have shape (B, {self.d}), got "
                             f"{tuple(q_start.shape)} and {tuple(q_goal.shape)}")
        s_n, g_n, limits = joint_inputs(q_start, q_goal, self.lower[0], self.upper[0],
                                        self.canonicalize)
        if maps is None and scenes is not None:
            maps = self.maps(scenes, q_start)
        elif maps is not None:
            maps = torch.as_tensor(maps, device=q_start.device)
        return TaskBatch(q_start, q_goal, s_n, g_n, maps, None if scenes is None else list(scenes),
                         (q_start, limits))

    def to_world(self, x_net, task: TaskBatch):
        return joint.decanonicalize(x_net, task.frame[0]) if self.canonicalize else x_net

    def to_net(self, x_world, task: TaskBatch):
        return joint.canonicalize(x_world, task.frame[0]) if self.canonicalize else x_world

    def velocity_to_world(self, v_net, task: TaskBatch):
        """Velocities are unchanged by the q1 shift (a copy)."""
        return joint.velocity_to_world(v_net, task.frame[0])

    def velocity_to_net(self, v_world, task: TaskBatch):
        """Velocities are unchanged by the q1 shift (a copy)."""
        return joint.velocity_to_canon(v_world, task.frame[0])

    def condition(self, net, task: TaskBatch, omega, *, encode_map_once: bool = True):
        if task.maps is None:
            raise ValueError("planning needs the tasks' scenes (or their maps)")
        dtype = next(net.parameters()).dtype
        B = task.start.shape[0]
        m = task.maps.to(dtype)
        limits = task.frame[1].to(dtype)
        s_in, g_in = task.start_net.to(dtype), task.goal_net.to(dtype)
        doubled_inputs = cfg.needs_null_branch(omega)  # omega None or 1: the batch is never doubled
        if doubled_inputs and not encode_map_once:
            emb2 = net.encode_map(torch.cat([m, m]))
            emb = emb2[:B]
        else:
            emb = net.encode_map(m)
            emb2 = torch.cat([emb, emb]) if doubled_inputs else None
        s2, g2, l2 = ((torch.cat([a, a]) for a in (s_in, g_in, limits)) if doubled_inputs
                      else (None, None, None))
        boxes = self.boxes(task, dtype) if getattr(net, "waypoint_features", 0) else None

        def call(xin, t, null, doubled, interval=None):
            h = {} if interval is None else {"interval": interval}
            # per-waypoint features of the current waypoints (doubled batches repeat them)
            f = None if boxes is None else waypoint_features(xin[: B], boxes, self.robot)
            if doubled:
                f2 = None if f is None else torch.cat([f, f])
                return net.field(xin, t, s2, g2, emb2, null, l2, f2, **h).double()
            return net.field(xin, t, s_in, g_in, emb, null, limits, f, **h).double()

        def field(x, t, interval=None):
            return cfg.guided_batch(call, x.to(dtype), t, omega, task.start.device, interval)

        return field

    def boxes(self, task: TaskBatch, dtype=torch.float64):
        """The tasks' scene boxes in the network's frame, packed ``(B, nb, 9)``
        (:func:`bflightning.franka.features.packed_canonical_boxes`): what a network with
        per-waypoint features reads.

        Raises a one-line ValueError when the batch carries no scenes."""
        if task.scenes is None:
            raise ValueError("this planner reads the scene at every waypoint: pass the tasks' "
                             "scenes, not only their maps")
        return packed_canonical_boxes(task.scenes, task.frame[0],
                                      canonicalize=self.canonicalize).to(dtype)

    def clip_x0(self, x_net, task: TaskBatch):
        """Clamp to the joint limits (world frame), back in the network's frame."""
        x_world = self.to_world(x_net, task)
        lo, hi = (torch.as_tensor(v, dtype=x_world.dtype) for v in (self.lower, self.upper))
        return self.to_net(torch.maximum(torch.minimum(x_world, hi), lo), task)

    def guide(self, x_net, task: TaskBatch, guidance, guide_fn: Callable):
        """Guidance on the sphere model's collision hinge (:func:`joint_collision_cost`, world
        joint angles: the trajectory is decanonicalized first) plus smoothness, descended in the
        world frame, with the joint limits as a hard projection after every gradient step
        (:func:`bflightning.franka.kinematics.project_to_limits`). Without the tasks' scenes the
        collision term is left out (limits and smoothness only)."""
        lower, upper = self.lower, self.upper
        boxes = None if task.scenes is None else scene_boxes(list(task.scenes))

        def cost(q):
            c = float(guidance.smooth_weight) * smoothness_cost(q)
            if boxes is not None and float(guidance.weight) > 0.0:
                c = c + float(guidance.weight) * joint_collision_cost(
                    q, boxes, clearance=guidance.clearance, points=guidance.segment_points,
                    robot=self.robot)
            return c

        def project(q):
            return project_to_limits(q, lower, upper)

        x_world = guide_fn(self.to_world(x_net, task), cost, guide_steps=guidance.guide_steps,
                           lr=guidance.lr, max_step=guidance.max_step, project=project)
        return self.to_net(x_world, task)

    # == the trainer's side ======================================================================
    def _args(self) -> dict:
        out = {"canonicalize": self.canonicalize, "map_heights": list(self.map_heights),
               "map_size": self.map_size, "map_resolution": self.map_resolution,
               "condition_on_limits": self.condition_on_limits, "margin": self.margin}
        if self.waypoint_features:  # older checkpoints' configs stay as they were
            out["waypoint_features"] = True
        if (self.lower, self.upper) != _robot_limits(self.robot):
            out.update(lower=list(self.lower), upper=list(self.upper))
        if self.robot != DEFAULT_ROBOT:  # Panda checkpoints' configs stay as they were
            out["robot"] = self.robot
        return out

    def to_dict(self) -> dict:
        """:meth:`TaskSpace.to_dict` without ``robot`` for the Panda: its planner files keep
        their bytes (a file without a robot reads as the Panda)."""
        out = super().to_dict()
        if self.robot == DEFAULT_ROBOT:
            del out["robot"]
        return out

    @property
    def arm(self):
        """The robot's :class:`bflightning.robots.Arm` (URDF read once, cached)."""
        return load_robot(self.robot)

    @property
    def robot_title(self) -> str:
        return f"an arm ({get_robot(self.robot).title})"

    def net_kwargs(self, *, n_waypoints, base_width, multipliers, map_width, cond_dim,
                   activation: str = DEFAULT_ACTIVATION) -> dict:
        return {"n_waypoints": int(n_waypoints), "base_width": int(base_width),
                "multipliers": [int(m) for m in multipliers],
                "map_channels": len(self.map_heights), "map_resolution": self.map_resolution,
                "map_width": int(map_width), "cond_dim": int(cond_dim),
                "condition_on_limits": self.condition_on_limits,
                "activation": str(activation),
                **({"waypoint_features": waypoint_feature_channels(self.robot)}
                   if self.waypoint_features else {})}

    def build_net(self, net_kwargs):
        """The joint field of this robot: ``net_kwargs`` (a planner file's) with the robot's
        ``dof``."""
        return FrankaNet(**{"dof": self.d, **dict(net_kwargs)})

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
            feats = waypoint_features(x, framed.boxes.to(dt), self.robot)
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
        cost = sphere_collision(x_net.dtype, self.robot).collision_cost(
            x_net, boxes, margin=float(clearance))
        return cost.mean(-1)

    def load_dataset(self, path):
        return load_joint_dataset(path)

    def task_split(self, data):
        split = np.asarray(data.split).astype(str)
        return np.where(split == "eval", "unseen", split)  # Franka files store "eval"

    def dataset_maps(self, data, tasks):
        tasks = np.asarray(tasks, dtype=np.int64)
        scenes = [data.scenes[int(s)] for s in np.asarray(data.scene_index)[tasks]]
        return self.maps(scenes, data.starts[tasks]).float().cpu().numpy()

    def plan_scenes(self, scene_items):
        """The scenes when the network reads them at every waypoint, else None (plan from the
        maps, as the shipped planners were validated)."""
        if not self.waypoint_features:
            return None
        return [_tabletop_scene(s) for s in scene_items]

    def scene_item(self, data, task):
        # a frozen dataclass cannot cross Lightning's batch transfer: its JSON does
        return json.dumps(data.scenes[int(data.scene_index[int(task)])].to_dict(), sort_keys=True)

    def _checker(self, scene_json: str) -> FrankaCollisionChecker:
        """The validation FCL checker of a scene item (``margin``; cached per scene)."""
        return _checker(scene_json, self.margin, self.robot)

    def evaluate(self, x_world, scene_item, start, goal):
        m = evaluate_joint(x_world, self._checker(scene_item), start=start, goal=goal)
        return {"valid_rate": m.valid_rate, "success": float(m.success),
                "collision_intensity": m.collision_intensity}

    def refine_plans(self, x_world, scene_items, iterations):
        """:func:`bflightning.franka.refine.refine_joint` (its defaults); ``valid`` is its
        sphere model's check (``sphere_free``), not the FCL checker of :meth:`evaluate`."""
        scenes = [_tabletop_scene(s) for s in scene_items]
        r = refine_joint(x_world, scenes, iterations=int(iterations), robot=self.arm)
        return r.trajectories.to(x_world.dtype), r.sphere_free
