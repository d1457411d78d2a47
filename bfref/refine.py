"""Refinement: trajectory optimisation from any candidates (Sec. 8 of docs/method.md).

A planner proposes ``K`` candidate trajectories of one task; the scene's exact geometry is known
at planning time, so a short optimisation turns near-valid candidates into valid ones. The
objective of one candidate ``x`` ``(N, 2)``, world frame, is Eq. (15):

    J(x) = 1/(c+1) sum_p 1/2 max(0, margin + clearance - sd(p))^2
           + smooth_weight/2 sum_{i=1}^{N-2} ||x_{i-1} - 2 x_i + x_{i+1}||^2

over the checked points ``p`` of :func:`bfref.metrics.dense_points` with ``c =
segment_points`` points strictly inside each segment. The end waypoints are fixed (they are never
written, so they stay bit-identical). Each iteration takes the preconditioned gradient step of
Eq. (16),

    dx = -M^{-1} grad J(x),   M = smooth_weight A + damping I,

on the interior waypoints, where ``A`` is the (N-2) x (N-2) pentadiagonal matrix of the
smoothness term (solved banded by ``scipy.linalg.solveh_banded``, one factorisation for every
candidate and both coordinates), then shrinks the step so that no waypoint moves by more than
``max_step`` (a trust region). ``M^{-1}`` spreads an obstacle's push over the neighbouring
waypoints, so a candidate that cuts through an obstacle slides around it instead of splitting.
A candidate stops as soon as it is valid in the sense of :func:`bfref.metrics.evaluate` (no
checked point with ``sd < margin`` at ``checks_per_segment``): it is then returned unchanged. One
whose deepest penetration stops decreasing is given up (``patience``, ``min_progress``).
Cost, constraints and step commute with rigid motions, so refinement is SE(2)-equivariant.

>>> import numpy as np
>>> from bfref.scene import Scene2D
>>> scene = Scene2D([[0.0, 0.0, 0.2]], np.zeros((0, 5)))
>>> s = np.linspace(0.0, 1.0, 32)[:, None]
>>> x = (1 - s) * np.array([-0.8, 0.01]) + s * np.array([0.8, 0.01])   # through the circle
>>> out = refine(x[None], scene)
>>> bool(out.valid[0]), bool((out.trajectories[0, [0, -1]] == x[[0, -1]]).all())
(True, True)
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.linalg import solveh_banded

from bfref import metrics
from bfref._validate import as_float_array, check_int, check_number
from bfref.scene import Scene2D

__all__ = ["RefineResult", "RefineCost", "refine", "refine_cost", "smoothness_metric",
           "DEFAULT_ITERATIONS", "DEFAULT_CLEARANCE", "DEFAULT_SEGMENT_POINTS",
           "DEFAULT_SMOOTH_WEIGHT", "DEFAULT_DAMPING", "DEFAULT_MAX_STEP", "DEFAULT_PATIENCE",
           "DEFAULT_MIN_PROGRESS", "DEFAULT_PENALTY", "PENALTIES"]

#: Largest number of iterations (steps) per candidate.
DEFAULT_ITERATIONS = 30
#: Extra distance the collision hinge asks for beyond ``margin`` (world units).
DEFAULT_CLEARANCE = 0.05
#: Points strictly inside each segment where the collision cost is evaluated (the segment's
#: midpoint; one of the validity check's points when ``checks_per_segment`` is odd).
DEFAULT_SEGMENT_POINTS = 1
#: Weight of the squared finite-difference acceleration term (world units^-2 per waypoint).
DEFAULT_SMOOTH_WEIGHT = 1.0
#: Diagonal of the step's metric ``M`` (the collision term's curvature scale).
DEFAULT_DAMPING = 0.01
#: Trust region: largest move of one waypoint in one iteration (world units).
DEFAULT_MAX_STEP = 0.03
#: A candidate whose deepest penetration has not fallen by ``DEFAULT_MIN_PROGRESS`` (world units)
#: for more than this many consecutive checks stops (it is in a local minimum).
DEFAULT_PATIENCE = 5
DEFAULT_MIN_PROGRESS = 0.003
#: The collision term: the hinge of the scene's distance (its nearest obstacle, ``"nearest"``,
#: Eq. (15)) or the ``"sum"`` of every obstacle's and the wall's hinge (Eq. (15b): at the seam
#: of overlapping obstacles their pushes add instead of the nearest one winning). Measured on the
#: tiny fixture (docs/method.md Sec. 8): the sum gains on train, not on unseen, and costs ~30%
#: more time, so the default stays the nearest.
DEFAULT_PENALTY = "nearest"
PENALTIES = ("nearest", "sum")


class RefineResult(NamedTuple):
    """Refined candidates of one task.

    Fields
    ------
    trajectories : (K, N, 2) float array, world frame; end waypoints those of the input
    valid : (K,) bool array, validity of :func:`bfref.metrics.evaluate` at ``margin``
    iterations : (K,) int array, steps taken by each candidate (0 for one valid on input)
    cost : (K,) float array, the objective Eq. (15) at the returned trajectories
    """

    trajectories: np.ndarray
    valid: np.ndarray
    iterations: np.ndarray
    cost: np.ndarray


class RefineCost(NamedTuple):
    """The objective Eq. (15) and its gradient.

    Fields
    ------
    cost : (K,) float array
    gradient : (K, N, 2) float array, world frame, d cost / d waypoint (end waypoints included)
    """

    cost: np.ndarray
    gradient: np.ndarray


def _check_options(iterations, margin, clearance, segment_points, checks_per_segment,
                   smooth_weight, damping, max_step, patience=None, min_progress=0.0):
    """Raise ValueError naming the first bad option (shared with the torch twin)."""
    for name, v in (("iterations", iterations), ("segment_points", segment_points),
                    ("checks_per_segment", checks_per_segment)):
        check_int(v, name, minimum=0)
    if patience is not None:
        check_int(patience, "patience (or None)", minimum=0)
    check_number(margin, "margin")
    for name, v in (("clearance", clearance), ("smooth_weight", smooth_weight),
                    ("damping", damping), ("min_progress", min_progress)):
        check_number(v, name, minimum=0)
    check_number(max_step, "max_step", minimum=0, strict=True)
    if damping == 0 and smooth_weight == 0:
        raise ValueError("smooth_weight and damping cannot both be 0 (a singular step metric)")


def _check(trajectories, *options):
    x = as_float_array(trajectories, "trajectories", last_dim=2)
    if x.ndim != 3 or x.shape[1] < 2:
        raise ValueError(f"trajectories must have shape (K, N, 2) with N >= 2, got {x.shape}")
    _check_options(*options)
    return x


def smoothness_metric(n: int, smooth_weight: float = DEFAULT_SMOOTH_WEIGHT,
                      damping: float = DEFAULT_DAMPING):
    """The step's metric ``M = smooth_weight A + damping I`` of Eq. (16), banded.

    ``A = D^T D`` with ``D`` the ``(N-2) x (N-2)`` second-difference operator on the interior
    waypoints (the end waypoints are fixed): diagonal ``5, 6, ..., 6, 5``, first off-diagonal
    ``-4``, second ``1``.

    Parameters
    ----------
    n : int >= 3, waypoints N
    smooth_weight, damping : floats >= 0, not both 0

    Returns
    -------
    (3, N-2) float array, upper banded form of ``scipy.linalg.solveh_banded`` (row 2 the
    diagonal)

    Examples
    --------
    >>> smoothness_metric(5, 1.0, 0.0)
    array([[ 0.,  0.,  1.],
           [ 0., -4., -4.],
           [ 5.,  6.,  5.]])
    """
    m = int(n) - 2
    if m < 1:
        raise ValueError(f"n must be >= 3 for a trajectory with interior waypoints, got {n}")
    D = np.zeros((m, m))
    i = np.arange(m)
    D[i, i] = -2.0
    D[i[1:], i[1:] - 1] = 1.0
    D[i[:-1], i[:-1] + 1] = 1.0
    A = float(smooth_weight) * (D.T @ D) + float(damping) * np.eye(m)
    bands = np.zeros((3, m))
    for k in range(3):  # bands[2 - k, j] = A[j - k, j]
        bands[2 - k, k:] = np.diagonal(A, k)
    return bands


def check_penalty(penalty):
    """Raise ValueError unless ``penalty`` is one of :data:`PENALTIES` (shared with the twin)."""
    if penalty not in PENALTIES:
        raise ValueError(f"penalty must be one of {', '.join(PENALTIES)}, got {penalty!r}")


def _penalty_terms(scene: Scene2D, points, eps, penalty, gradient=True):
    """Distance ``sd (K, P)``, collision term ``pen (K, P)`` and push ``force (K, P, 2)`` (None
    unless ``gradient``) of each point ``(K, P, 2)``: with ``r_t = max(eps - sd_t, 0)``,
    ``pen = 1/2 sum_t r_t^2`` and ``force = sum_t r_t grad sd_t`` over the terms of
    :meth:`Scene2D.term_distances_and_gradients` (``"sum"``), or over the scene's distance
    alone (``"nearest"``)."""
    if penalty == "sum":
        terms = scene.term_distances_and_gradients(points)
        r = np.maximum(eps - terms.distance, 0.0)
        force = (r[..., None] * terms.gradient).sum(axis=-2) if gradient else None
        return terms.distance.min(axis=-1), (0.5 * r * r).sum(axis=-1), force
    sdg = scene.signed_distance_and_gradient(points)
    r = np.maximum(eps - sdg.distance, 0.0)
    return sdg.distance, 0.5 * r * r, r[..., None] * sdg.gradient if gradient else None


def _cost_terms(x, pen, force, c, smooth_weight):
    """Cost ``(K,)`` and gradient ``(K, N, 2)`` from the collision terms ``pen (K, P)`` and the
    pushes ``force (K, P, 2)`` at the dense points (:func:`_penalty_terms`)."""
    K, N, _ = x.shape
    w = 1.0 / (c + 1)
    gp = -w * force  # d cost / d point, (K, P, 2)
    s = (np.arange(c + 1, dtype=np.float64) / (c + 1))[:, None]  # (c+1, 1)
    seg = gp[:, :-1].reshape(K, N - 1, c + 1, 2)
    grad = np.zeros_like(x)
    grad[:, :-1] += ((1.0 - s) * seg).sum(axis=2)
    grad[:, 1:] += (s * seg).sum(axis=2)
    grad[:, -1] += gp[:, -1]
    acc = x[:, :-2] - 2.0 * x[:, 1:-1] + x[:, 2:]  # (K, N-2, 2), at waypoints 1..N-2
    cost = w * pen.sum(axis=1) + 0.5 * smooth_weight * (acc * acc).sum(axis=(1, 2))
    ga = smooth_weight * acc
    grad[:, :-2] += ga
    grad[:, 1:-1] -= 2.0 * ga
    grad[:, 2:] += ga
    return cost, grad


def refine_cost(trajectories, scene: Scene2D, *, margin: float = metrics.DEFAULT_MARGIN,
                clearance: float = DEFAULT_CLEARANCE,
                segment_points: int = DEFAULT_SEGMENT_POINTS,
                smooth_weight: float = DEFAULT_SMOOTH_WEIGHT,
                penalty: str = DEFAULT_PENALTY) -> RefineCost:
    """The refinement objective Eq. (15) of each candidate and its exact gradient.

    Parameters
    ----------
    trajectories : (K, N, 2) float array, world frame
    scene : Scene2D
    margin : float, default 0.01 (the point mass's radius)
    clearance : float >= 0, default 0.05; the hinge is active below ``margin + clearance``
    segment_points : int >= 0, default 1, cost points strictly inside each segment
    smooth_weight : float >= 0, default 1.0

    Returns
    -------
    RefineCost
        ``cost (K,)``, ``gradient (K, N, 2)`` world frame

    Examples
    --------
    >>> scene = Scene2D(np.zeros((0, 3)), np.zeros((0, 5)))
    >>> x = np.array([[[0.0, 0.0], [0.5, 0.5], [0.0, 0.0]]])      # acceleration (-1, -1)
    >>> refine_cost(x, scene, smooth_weight=2.0).cost
    array([2.])
    """
    x = _check(trajectories, 0, margin, clearance, segment_points, 0, smooth_weight, 1.0, 1.0)
    check_penalty(penalty)
    c = int(segment_points)
    _, pen, force = _penalty_terms(scene, metrics.dense_points(x, c),
                                   float(margin) + float(clearance), penalty)
    cost, grad = _cost_terms(x, pen, force, c, float(smooth_weight))
    return RefineCost(cost, grad)


def refine(trajectories, scene: Scene2D, *, iterations: int = DEFAULT_ITERATIONS,
           margin: float = metrics.DEFAULT_MARGIN, clearance: float = DEFAULT_CLEARANCE,
           segment_points: int = DEFAULT_SEGMENT_POINTS,
           checks_per_segment: int = metrics.DEFAULT_CHECKS_PER_SEGMENT,
           smooth_weight: float = DEFAULT_SMOOTH_WEIGHT, damping: float = DEFAULT_DAMPING,
           max_step: float = DEFAULT_MAX_STEP, patience: int | None = DEFAULT_PATIENCE,
           min_progress: float = DEFAULT_MIN_PROGRESS,
           penalty: str = DEFAULT_PENALTY) -> RefineResult:
    """Refine candidates by preconditioned gradient steps on Eq. (15), Eq. (16).

    Each iteration first checks every still-active candidate (validity of
    :func:`bfref.metrics.evaluate`: no point of ``dense_points(x, checks_per_segment)`` with
    ``signed_distance < margin``); a valid one stops and is returned as it is. So does one that
    has stalled: its depth ``max_p (margin - min(sd(p), margin + clearance))`` over the cost
    points has not fallen by ``min_progress`` below its best for more than ``patience``
    consecutive checks (a candidate caught in a local minimum, typically in the seam of two
    overlapping obstacles, which more steps would not repair). The others take the step
    ``dx = -M^{-1} grad J`` on their interior waypoints, scaled down so that no waypoint moves
    by more than ``max_step``. After
    ``iterations`` steps a candidate is checked once more and returned, valid or not.

    Parameters
    ----------
    trajectories : (K, N, 2) float array, world frame, N >= 3 (any candidates: a flow's, an
        RRT path resampled to N waypoints, ...)
    scene : Scene2D, world frame
    iterations : int >= 0, default 30, most steps per candidate
    margin : float, default 0.01, the validity margin (the point mass's radius)
    clearance : float >= 0, default 0.05, extra distance the hinge asks for
    segment_points : int >= 0, default 1, cost points strictly inside each segment
    checks_per_segment : int >= 0, default 5, validity points strictly inside each segment
    smooth_weight : float >= 0, default 1.0, weight of the acceleration term
    damping : float >= 0, default 0.01, diagonal of the metric ``M``
    max_step : float > 0, default 0.03, trust region radius per waypoint and iteration
    patience : int >= 0 or None, default 5; None never gives up before ``iterations``
    min_progress : float >= 0, default 0.003, decrease of the depth that counts as progress

    Returns
    -------
    RefineResult
        ``trajectories (K, N, 2)`` world frame, ``valid (K,)``, ``iterations (K,)``,
        ``cost (K,)``
    """
    x = _check(trajectories, iterations, margin, clearance, segment_points, checks_per_segment,
               smooth_weight, damping, max_step, patience, min_progress).copy()
    check_penalty(penalty)
    K, N, _ = x.shape
    if N < 3:
        raise ValueError(f"trajectories need N >= 3 waypoints to refine, got N = {N}")
    c, cv = int(segment_points), int(checks_per_segment)
    eps = float(margin) + float(clearance)
    bands = smoothness_metric(N, smooth_weight, damping)
    valid = np.zeros(K, dtype=bool)
    used = np.zeros(K, dtype=np.int64)
    best = np.full(K, np.inf)  # smallest depth seen
    since = np.zeros(K, dtype=np.int64)  # checks since the last progress
    active = np.arange(K)
    for it in range(int(iterations) + 1):
        if active.size == 0:
            break
        xa = x[active]
        sd, pen, force = _penalty_terms(scene, metrics.dense_points(xa, c), eps, penalty)
        sd_check = sd if cv == c else scene.signed_distance(metrics.dense_points(xa, cv))
        ok = (sd_check >= margin).all(axis=1)
        valid[active[ok]] = True
        if it == int(iterations):
            break
        done = ok.copy()
        if patience is not None:
            depth = (float(margin) - np.minimum(sd, eps)).max(axis=1)
            better = depth < best[active] - float(min_progress)
            best[active] = np.where(better, depth, best[active])
            since[active] = np.where(better, 0, since[active] + 1)
            done |= since[active] > int(patience)
        keep = ~done
        active, xa = active[keep], xa[keep]
        pen, force = pen[keep], force[keep]
        if active.size == 0:
            break
        _, grad = _cost_terms(xa, pen, force, c, float(smooth_weight))
        Ka = active.size
        rhs = grad[:, 1:-1].transpose(1, 0, 2).reshape(N - 2, 2 * Ka)
        step = -solveh_banded(bands, rhs).reshape(N - 2, Ka, 2).transpose(1, 0, 2)
        longest = np.sqrt((step * step).sum(axis=-1)).max(axis=1)  # (Ka,)
        scale = np.minimum(1.0, float(max_step) / np.maximum(longest, np.finfo(float).tiny))
        x[active, 1:-1] = xa[:, 1:-1] + scale[:, None, None] * step
        used[active] += 1
    cost = refine_cost(x, scene, margin=margin, clearance=clearance, segment_points=c,
                       smooth_weight=smooth_weight, penalty=penalty).cost
    return RefineResult(x, valid, used, cost)
