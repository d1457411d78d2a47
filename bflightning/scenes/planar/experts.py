"""PointMass2D's expert space: the FCL checker as state validity, swept discs as motions.

The shared pipeline (:mod:`bflightning.scenes.experts`: RRT-Connect, shortcut, spline,
resample, re-check) runs in :class:`PlanarExpertSpace`:

- the planning box is the scene's (axis-aligned) workspace;
- a state is valid when the FCL checker (:class:`bflightning.planar.collision2d.FCLChecker2D`,
margin =
  the point mass's radius) finds the point free; a straight motion is valid when one FCL query
  of the swept disc (a capsule, :meth:`FCLChecker2D.segment_free`) is free;
- shortcuts must keep ``shortcut_clearance`` of extra clearance (a capsule query of a checker of
  margin ``margin + shortcut_clearance``); distances are Euclidean, the spline is fitted to the
  polyline densified every ``0.02``;
- the dense re-check (:func:`trajectory_free`) checks each segment as a swept disc, then
  ``dense_checks_per_segment`` points inside each segment (:func:`bfref.metrics.dense_points`,
  the points the benchmark's metric checks).

Homotopy classes of a task's experts (:func:`count_homotopy_classes`) are reported by
``bf generate``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bflightning.scenes import experts
from bflightning.scenes.planar.scenes import check_task
from bfref.metrics import dense_points

__all__ = [
    "PlanarExpertConfig",
    "PlanarExpertSpace",
    "rrt_connect",
    "trajectory_free",
    "expert_trajectory",
    "homotopy_signatures",
    "count_homotopy_classes",
]


@dataclass(frozen=True)
class PlanarExpertConfig(experts.ExpertConfig):
    """:class:`bflightning.scenes.experts.ExpertConfig` (defaults for the point mass) plus

    Fields
    ------
    dense_checks_per_segment : int >= 0, interior point checks per segment in the final re-check
        (default 5, the benchmark metric's density), after a swept-disc check of each segment
    """

    dense_checks_per_segment: int = 5

    def __post_init__(self):
        super().__post_init__()
        if int(self.dense_checks_per_segment) < 0:
            raise ValueError("expert.dense_checks_per_segment must be >= 0")


def trajectory_free(checker, trajectory, checks_per_segment: int = 5) -> bool:
    """Dense re-check of one trajectory with the FCL checker: every segment as a swept disc
    (continuous, :meth:`FCLChecker2D.segment_free`), then the points of
    ``bfref.metrics.dense_points(trajectory, checks_per_segment)`` one by one, the very points
    the benchmark's metric checks at the same density.

    Parameters
    ----------
    checker : FCLChecker2D (margin = the point mass's radius)
    trajectory : (N, 2) float array, world frame (checked as float64)
    checks_per_segment : int >= 0, default 5 (the metric's default)

    Returns
    -------
    bool
    """
    x = np.asarray(trajectory, dtype=np.float64)
    seg_free = checker.segment_free
    if not all(seg_free(a, b) for a, b in zip(x[:-1].tolist(), x[1:].tolist(), strict=True)):
        return False
    return checker.segment_free_points(dense_points(x[None], int(checks_per_segment))[0])


class PlanarExpertSpace(experts.CheckerSpace):
    """The :class:`bflightning.scenes.experts.ExpertSpace` of a planar scene (world frame).

    Parameters
    ----------
    checker : FCLChecker2D with the benchmark margin (validity and the final re-check)
    shortcut_checker : FCLChecker2D with margin ``margin + shortcut_clearance``, or None when
        only RRT-Connect is run
    config : PlanarExpertConfig or None (the defaults)
    """

    config_class = PlanarExpertConfig
    dim = 2
    spacing = 0.02
    distance = staticmethod(experts.euclidean)

    def bounds(self):
        cx, cy, hw, hh, ang = self.checker.scene.workspace
        if ang != 0.0:
            raise ValueError("rrt_connect needs an axis-aligned workspace")
        return np.array([cx - hw, cy - hh]), np.array([cx + hw, cy + hh])

    def check_task(self, start, goal) -> None:
        check_task(self.checker, start, goal)

    def state_valid(self, state) -> bool:
        return self.checker.is_free(state[0], state[1])

    def motion_valid(self, s1, s2) -> bool:
        return self.checker.segment_free((s1[0], s1[1]), (s2[0], s2[1]))

    def shortcut_free(self, a, b) -> bool:
        return self.shortcut_checker.segment_free(a, b)

    def trajectory_free(self, trajectory) -> bool:
        return trajectory_free(self.checker, trajectory, self.config.dense_checks_per_segment)


def rrt_connect(checker, start, goal, seed: int, config: PlanarExpertConfig | None = None):
    """One RRT-Connect path of a planar task (:func:`bflightning.scenes.experts.rrt_connect`).

    Parameters
    ----------
    checker : FCLChecker2D of the scene (margin = point-mass radius)
    start, goal : (2,) float arrays, world frame, free
    seed : int in [1, 2**31 - 1], OMPL's seed
    config : PlanarExpertConfig or None (the defaults)

    Returns
    -------
    path : (P, 2) float64 array, world frame, ``path[0] == start``, ``path[-1] == goal``, or
        ``None`` when no exact solution was found within ``max_checks``
    """
    space = PlanarExpertSpace(checker, None, config)
    return experts.rrt_connect(space, start, goal, seed, space.config.max_checks)


def expert_trajectory(checker, shortcut_checker, start, goal, seed: int, n: int, config=None):
    """One planar expert trajectory (:func:`bflightning.scenes.experts.expert_trajectory`).

    Parameters
    ----------
    checker : FCLChecker2D with the benchmark margin (validity and the final re-check)
    shortcut_checker : FCLChecker2D with margin ``margin + shortcut_clearance``
    start, goal : (2,) float arrays, world frame, float32-representable
    seed : int in [1, 2**31 - 1]
    n : int >= 2, waypoints N
    config : PlanarExpertConfig or None (the defaults)

    Returns
    -------
    traj : (n, 2) float32 array, world frame, or None (no trajectory passed the re-check)
    planned : bool, whether RRT-Connect found a path at all
    """
    space = PlanarExpertSpace(checker, shortcut_checker, config)
    return experts.expert_trajectory(space, start, goal, seed, n, space.config)


def homotopy_signatures(trajectories, start, goal, centres) -> np.ndarray:
    """Winding numbers of each trajectory, closed by the straight segment goal -> start, around
    each obstacle centre.

    Two collision-free trajectories of a task get the same signature exactly when they wind the
    same way around every obstacle (homology classes of the plane punctured at the obstacle
    centres; overlapping obstacles form one hole and cannot be told apart, which is right since
    no free path passes between them).

    Parameters
    ----------
    trajectories : (K, N, 2) float array, world frame, from ``start`` to ``goal``
    start, goal : (2,) float arrays
    centres : (m, 2) float array, obstacle centres (inside their obstacles)

    Returns
    -------
    (K, m) int64 array
    """
    x = np.asarray(trajectories, dtype=np.float64)
    K = x.shape[0]
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    back = experts.segment_points(np.asarray(goal, float), np.asarray(start, float), 0.01)[1:]
    loops = np.concatenate([x, np.broadcast_to(back, (K,) + back.shape)], axis=1)  # (K, L, 2)
    rel = loops[:, None, :, :] - c[None, :, None, :]  # (K, m, L, 2)
    ang = np.arctan2(rel[..., 1], rel[..., 0])
    d = np.diff(ang, axis=-1)
    d = (d + np.pi) % (2 * np.pi) - np.pi
    return np.rint(d.sum(axis=-1) / (2 * np.pi)).astype(np.int64)


def count_homotopy_classes(trajectories, start, goal, centres) -> int:
    """Number of distinct :func:`homotopy_signatures` among a task's ``K`` trajectories."""
    sig = homotopy_signatures(trajectories, start, goal, centres)
    return len({tuple(r) for r in sig.tolist()})
