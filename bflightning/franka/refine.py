"""Joint-space refinement of Panda candidates: the algorithm of
:func:`bflightning.twins.refine.descend`
(Sec. 8 of docs/method.md) with the sphere model's collision cost and the joint limits.

The objective of a candidate ``q (N, 7)``, radians, world frame (the base's yaw is q1), is

    J(q) = 1/(c+1) sum_p sum_{s,b} max(0, clearance - sd_sb(p))
           + smooth_weight/2 sum_i ||q_{i-1} - 2 q_i + q_{i+1}||^2

over the configurations ``p`` at the waypoints and ``c`` points inside each joint-space segment,
``sd_sb`` the signed distance of sphere ``s`` of :class:`bflightning.franka.spheres.SphereCollision`
to primitive ``b`` of the scene (a World's box, cylinder or sphere, or a tabletop's box;
metres). The step is the 2D one (the same metric ``M``, the trust
region ``max_step`` in radians per waypoint), followed by the hard projection onto the joint
limits (:func:`bflightning.franka.kinematics.project_to_limits`); the end waypoints stay fixed. A
candidate stops when no sphere penetrates a box at ``checks_per_segment`` points per segment
(sphere-free implies FCL-free: the sphere model is conservative), or when its collision cost has
stalled. The benchmark's validity stays FCL's (:func:`bflightning.franka.metrics.evaluate`).
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from bflightning.franka.kinematics import project_to_limits
from bflightning.franka.spheres import SceneBoxes, SphereCollision, scene_boxes
from bflightning.twins.refine import Evaluation, collision_gradient, dense_points, descend

__all__ = ["JointRefineResult", "JointCost", "refine_joint", "DEFAULT_JOINT_CLEARANCE",
           "DEFAULT_JOINT_MAX_STEP"]

#: Distance (metres) the hinge asks every sphere to keep from every box.
DEFAULT_JOINT_CLEARANCE = 0.02
#: Trust region: largest move of one waypoint in one iteration (radians, Euclidean over 7 joints).
DEFAULT_JOINT_MAX_STEP = 0.05


class JointRefineResult(NamedTuple):
    """Refined Panda candidates: ``trajectories (B, K, N, 7)`` radians, ``sphere_free (B, K)``
    (no sphere penetrates a box at the check points), ``iterations (B, K)``, ``cost (B, K)``."""

    trajectories: torch.Tensor
    sphere_free: torch.Tensor
    iterations: torch.Tensor
    cost: torch.Tensor


class JointCost:
    """The joint-space cost hook of :func:`bflightning.twins.refine.descend` (module docstring).

    Parameters
    ----------
    collision : SphereCollision (its dtype and device are the candidates')
    boxes : SceneBoxes of the B tasks (``boxes (B, nb, 7)``, :func:`scene_boxes` of a list:
        a World's boxes, cylinders and spheres, or a tabletop's boxes)
    clearance : float >= 0, metres; segment_points, checks_per_segment : ints >= 0
    """

    def __init__(self, collision: SphereCollision, boxes: SceneBoxes, *, clearance: float,
                 segment_points: int, checks_per_segment: int):
        self.collision, self.boxes = collision, boxes
        self.clearance = float(clearance)
        self.c, self.cv = int(segment_points), int(checks_per_segment)
        lo, hi = collision.kinematics.lower, collision.kinematics.upper
        self.lower, self.upper = lo, hi

    def _rows(self, rows) -> SceneBoxes:
        return SceneBoxes(*(None if t is None else t[rows] for t in self.boxes))

    def start(self):
        return None

    def select(self, state, keep):
        return state

    def project(self, q):
        return project_to_limits(q, self.lower, self.upper)

    def evaluate(self, state, xa, rows, it, last):
        boxes = self._rows(rows)
        pts = dense_points(xa, self.c)  # (A, P, 7)
        if last:
            pen, grad = self.collision.collision_cost(pts, boxes, margin=self.clearance), None
        else:
            pen, grad = self.collision.cost_and_grad(pts, boxes, margin=self.clearance)
        check = pts if self.cv == self.c else dense_points(xa, self.cv)
        free = (self.collision.collision_cost(check, boxes, margin=0.0) == 0).all(dim=1)
        cost = (1.0 / (self.c + 1)) * pen.sum(dim=1)
        return state, Evaluation(free, cost, cost, () if grad is None else (grad,))

    def gradient(self, xa, aux):
        (grad,) = aux
        return collision_gradient(xa, -grad, self.c)


def refine_joint(
    q_world,
    scenes,
    *,
    iterations: int = 30,
    clearance: float = DEFAULT_JOINT_CLEARANCE,
    segment_points: int = 1,
    checks_per_segment: int = 5,
    smooth_weight: float = 1.0,
    damping: float = 0.01,
    max_step: float = DEFAULT_JOINT_MAX_STEP,
    patience: int | None = 5,
    min_progress: float = 1e-3,
    collision: SphereCollision | None = None,
    robot=None,
) -> JointRefineResult:
    """Refine Panda candidates in joint space (module docstring), batched over tasks.

    Parameters
    ----------
    q_world : (B, K, N, 7) tensor, radians, N >= 3 (a planner's candidates)
    scenes : list of B World or TabletopScene (:mod:`bflightning.franka.world`,
        :mod:`bflightning.franka.scene`)
    iterations : int >= 0; clearance : metres; max_step : radians per waypoint and iteration
    segment_points, checks_per_segment, smooth_weight, damping, patience : as in
        :func:`bflightning.twins.refine.refine`
    min_progress : float >= 0, decrease of the collision cost that counts as progress
    collision : SphereCollision or None (the robot's cached sphere model in ``q_world``'s dtype)
    robot : Arm or None (the Panda), the robot of ``collision`` when it is None

    Returns
    -------
    JointRefineResult; end waypoints bit-identical to the input, every interior waypoint within
    the joint limits
    """
    q = torch.as_tensor(q_world)
    collision = collision or SphereCollision(robot=robot, dtype=q.dtype, device=q.device)
    dof = collision.dof
    if q.ndim != 4 or q.shape[-1] != dof or q.shape[2] < 3:
        raise ValueError(f"q_world must have shape (B, K, N, {dof}) with N >= 3, "
                         f"got {tuple(q.shape)}")
    scenes = list(scenes)
    B, K, N, d = q.shape
    if len(scenes) != B:
        raise ValueError(f"scenes must hold one scene per task: {B}, got {len(scenes)}")
    if not (clearance >= 0 and max_step > 0):
        raise ValueError(f"clearance must be >= 0 and max_step > 0, got {clearance}, {max_step}")
    hook = JointCost(collision, scene_boxes(scenes, dtype=q.dtype, device=q.device),
                     clearance=clearance, segment_points=segment_points,
                     checks_per_segment=checks_per_segment)
    rows = torch.arange(B, device=q.device).repeat_interleave(K)
    with torch.no_grad():
        out = descend(q.reshape(B * K, N, d), rows, hook, iterations=iterations,
                      smooth_weight=smooth_weight, damping=damping, max_step=max_step,
                      patience=patience, min_progress=min_progress)
    return JointRefineResult(out.trajectories.reshape(B, K, N, d), out.valid.reshape(B, K),
                             out.iterations.reshape(B, K), out.cost.reshape(B, K))
