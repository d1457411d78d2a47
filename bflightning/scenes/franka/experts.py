"""The Panda's expert space: joint limits and batched FK + FCL as state and motion validity.

The shared pipeline (:mod:`bflightning.scenes.experts`: RRT-Connect, shortcut, spline,
resample, re-check) runs in :class:`JointExpertSpace`:

- the planning box is the box of the joint limits (7 dimensions, radians);
- a state is valid when it is within the limits and collision-free
  (:meth:`FrankaCollisionChecker.is_valid`); a straight motion is valid when its configurations
  at most ``resolution`` radians apart (max-norm, :func:`motion_points`) are, in one batched
  FK + FCL call, and so is its end;
- shortcuts are checked the same way with the checker of margin ``margin + shortcut_clearance``;
  distances are the max-norm; the spline is fitted to the polyline densified every ``spacing``
  radians;
- the dense re-check (:func:`trajectory_free`): every waypoint and every segment, at most
  ``dense_resolution`` radians apart, within the joint limits and collision-free.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bflightning.franka.ik import check_task
from bflightning.scenes import experts

__all__ = [
    "JointExpertConfig",
    "JointExpertSpace",
    "motion_points",
    "motion_free",
    "rrt_connect",
    "trajectory_free",
    "expert_trajectory",
]


@dataclass(frozen=True)
class JointExpertConfig(experts.ExpertConfig):
    """:class:`bflightning.scenes.experts.ExpertConfig` with the arm's defaults (``subdivide``
    and ``smoothing`` in radians, ``shortcut_clearance`` in metres) plus

    Fields
    ------
    resolution : float > 0, radians (max-norm) between checked configurations of a motion
    spacing : float > 0, densification step (radians) of the polyline before fitting
    dense_resolution : float > 0, radians between configurations of the final re-check
    """

    subdivide: float = 0.3
    shortcut_iterations: int = 40
    shortcut_clearance: float = 0.01
    smoothing: tuple = (0.05, 0.02, 0.01)
    resolution: float = 0.05
    spacing: float = 0.05
    dense_resolution: float = 0.02

    def __post_init__(self):
        super().__post_init__()
        for name in ("resolution", "spacing", "dense_resolution"):
            if not getattr(self, name) > 0:
                raise ValueError(f"expert.{name} must be > 0, got {getattr(self, name)}")


def motion_points(a, b, resolution: float, *, ends: bool = False) -> np.ndarray:
    """Configurations on the straight motion ``a -> b`` at most ``resolution`` apart (max-norm).

    Parameters
    ----------
    a, b : (7,) float arrays, radians
    resolution : float > 0
    ends : bool, default False; include ``a`` and ``b`` themselves

    Returns
    -------
    (M, 7) float array, ``(1 - s) a + s b`` for ``s`` in (0, 1) (or [0, 1] with ``ends``)
    """
    pts = experts.segment_points(a, b, resolution, experts.max_norm)
    return pts if ends else pts[1:-1]


def motion_free(checker, a, b, resolution: float) -> bool:
    """Whether the interior of the straight motion ``a -> b`` is valid (limits, collisions):
    one batched check of :func:`motion_points`. The ends are not checked."""
    pts = motion_points(a, b, resolution)
    if len(pts) == 0:
        return True
    return bool(checker.robot.within_limits(pts).all()) and not bool(
        checker.in_collision(pts).any()
    )


def trajectory_free(checker, trajectory, resolution: float = 0.02) -> bool:
    """Dense re-check of one joint-space trajectory: every waypoint and every segment's
    configurations at most ``resolution`` radians apart are within the joint limits and
    collision-free (``checker``'s margin), in one batched call.

    Parameters
    ----------
    checker : FrankaCollisionChecker
    trajectory : (N, 7) float array, radians (checked as float64)
    resolution : float > 0, default 0.02

    Returns
    -------
    bool
    """
    x = np.asarray(trajectory, dtype=np.float64)
    pts = np.concatenate(
        [x] + [motion_points(a, b, resolution) for a, b in zip(x[:-1], x[1:], strict=True)]
    )
    return bool(checker.robot.within_limits(pts).all()) and not bool(
        checker.in_collision(pts).any()
    )


class JointExpertSpace(experts.CheckerSpace):
    """The :class:`bflightning.scenes.experts.ExpertSpace` of an arm (the checker's robot) in a
    tabletop scene.

    Parameters
    ----------
    checker : FrankaCollisionChecker with the benchmark margin
    shortcut_checker : FrankaCollisionChecker with margin ``margin + shortcut_clearance``, or
        None when only RRT-Connect is run
    config : JointExpertConfig or None (the defaults)
    """

    config_class = JointExpertConfig
    distance = staticmethod(experts.max_norm)

    @property
    def dim(self) -> int:
        """The robot's dof."""
        return int(self.checker.robot.dof)

    @property
    def spacing(self) -> float:
        return float(self.config.spacing)

    def bounds(self):
        return self.checker.robot.limits

    def check_task(self, start, goal) -> None:
        check_task(self.checker.robot, self.checker, start, goal)

    def state_valid(self, state) -> bool:
        return self.checker.is_valid(np.array([state[i] for i in range(self.dim)]))

    def motion_valid(self, s1, s2) -> bool:
        a = np.array([s1[i] for i in range(self.dim)])
        b = np.array([s2[i] for i in range(self.dim)])
        return motion_free(
            self.checker, a, b, float(self.config.resolution)
        ) and self.checker.is_valid(b)

    def shortcut_free(self, a, b) -> bool:
        return motion_free(self.shortcut_checker, a, b, float(self.config.resolution))

    def trajectory_free(self, trajectory) -> bool:
        return trajectory_free(self.checker, trajectory, self.config.dense_resolution)


def rrt_connect(checker, q_start, q_goal, seed: int, config: JointExpertConfig | None = None):
    """One RRT-Connect path in joint space (:func:`bflightning.scenes.experts.rrt_connect`).

    Parameters
    ----------
    checker : FrankaCollisionChecker of the scene (its margin is the benchmark's)
    q_start, q_goal : (7,) float arrays, radians, valid
    seed : int in [1, 2**31 - 1], OMPL's seed
    config : JointExpertConfig or None (the defaults)

    Returns
    -------
    path : (P, 7) float64 array with ``path[0] == q_start`` and ``path[-1] == q_goal``, or None
        when no exact solution was found within ``max_checks``
    """
    space = JointExpertSpace(checker, None, config)
    return experts.rrt_connect(space, q_start, q_goal, seed, space.config.max_checks)


def expert_trajectory(checker, shortcut_checker, q_start, q_goal, seed: int, n: int, config=None):
    """One joint-space expert trajectory (:func:`bflightning.scenes.experts.expert_trajectory`).

    Parameters
    ----------
    checker : FrankaCollisionChecker with the benchmark margin
    shortcut_checker : FrankaCollisionChecker with margin ``margin + shortcut_clearance``
    q_start, q_goal : (7,) float arrays, radians, float32-representable, valid
    seed : int in [1, 2**31 - 1]
    n : int >= 2, waypoints N
    config : JointExpertConfig or None (the defaults)

    Returns
    -------
    traj : (n, 7) float32 array with ``traj[0] == q_start`` and ``traj[-1] == q_goal``, or None
        when no smoothing gave a trajectory that passes the dense re-check
    planned : bool, whether RRT-Connect found a path at all
    """
    space = JointExpertSpace(checker, shortcut_checker, config)
    return experts.expert_trajectory(space, q_start, q_goal, seed, n, space.config)
