"""How a joint-space motion looks to a user: path length, the size of its second difference
(jitter) and how far the gripper travels.

For ``q`` of shape ``(K, N, 7)`` (radians, world frame):

    path_length   = sum_i ||q_{i+1} - q_i||                      (radians)
    second_diff   = mean_{0 < i < N-1} ||q_{i-1} - 2 q_i + q_{i+1}||  (radians per waypoint)
    ee_travel     = sum_i ||p(q_{i+1}) - p(q_i)||                (metres, p = the gripper's FK)

A smooth expert of the small tier has ``second_diff`` near 0.002 rad; the noisy shipped
planner's samples about 0.35 rad (issue 22).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bflightning.franka.robot import load_panda
from bflightning.robots import Arm

__all__ = ["MotionStats", "motion_stats", "second_difference"]


class MotionStats(NamedTuple):
    """Per-candidate ``(K,)`` float arrays: ``path_length`` (rad), ``second_difference``
    (rad per waypoint), ``ee_travel`` (m)."""

    path_length: np.ndarray
    second_difference: np.ndarray
    ee_travel: np.ndarray


def second_difference(q) -> np.ndarray:
    """Mean size of the second difference per interior waypoint, ``(K,)`` (module docstring).

    Parameters
    ----------
    q : (K, N, d) float array, N >= 3
    """
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 3 or q.shape[1] < 3:
        raise ValueError(f"q must have shape (K, N, d) with N >= 3, got {q.shape}")
    acc = q[:, :-2] - 2.0 * q[:, 1:-1] + q[:, 2:]
    return np.linalg.norm(acc, axis=-1).mean(axis=1)


def motion_stats(q, robot: Arm | None = None) -> MotionStats:
    """:class:`MotionStats` of ``K`` candidates ``q (K, N, 7)``, radians, N >= 3."""
    q = np.asarray(q, dtype=np.float64)
    robot = robot or load_panda()
    length = np.linalg.norm(np.diff(q, axis=1), axis=-1).sum(axis=1)
    ee = robot.ee_position(q)  # (K, N, 3)
    travel = np.linalg.norm(np.diff(ee, axis=1), axis=-1).sum(axis=1)
    return MotionStats(length, second_difference(q), travel)
