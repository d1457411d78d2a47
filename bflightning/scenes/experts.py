"""The expert pipeline, written once for every robot: OMPL RRT-Connect, shortcutting, B-spline
smoothing, resampling to ``N`` waypoints and a dense re-check.

One expert trajectory of a task ``(start, goal)`` in a robot's :class:`ExpertSpace`, given an
integer ``seed``:

1. **RRT-Connect** (OMPL 2.0, ``ompl.geometric.RRTConnect``) in the space's box
   (:meth:`ExpertSpace.bounds`), with the space's state-validity callable and a motion validator
   that checks each straight motion (:meth:`ExpertSpace.state_valid`,
   :meth:`ExpertSpace.motion_valid`). Determinism: OMPL draws every random number from RNG
   instances seeded by its global seed generator, so ``ompl.util.RNG.setSeed(seed)`` is called
   right before a fresh ``SimpleSetup`` is built, and the planner stops after ``max_checks``
   state and motion checks instead of a wall-clock limit; the path is then a pure function of
   ``(space, start, goal, seed)``.
2. **Shortcutting** (NumPy, seeded from ``default_rng([seed, 7])``): the path is subdivided into
   pieces of at most ``subdivide`` (in the space's :meth:`~ExpertSpace.distance`), random vertex
   pairs are joined when the straight move is free with the space's shortcut check (a checker
   of margin ``margin + shortcut_clearance``), then a greedy pass joins each vertex to the
   farthest one it sees (:func:`shortcut_vertices`).
3. **Smoothing**: a cubic smoothing B-spline (``scipy.interpolate.splprep``) through the
   shortcut polyline densified every :attr:`ExpertSpace.spacing`, with ``s = M * delta^2`` for
   each ``delta`` in ``smoothing`` in turn (the first one whose result passes step 5 wins), the
   end points weighted 100x.
4. **Resampling** to ``N`` waypoints equally spaced in arc length; waypoint 0 is set to ``start``
   and waypoint ``N - 1`` to ``goal`` exactly, and the result is rounded to float32 (tasks are
   float32-representable, so the ends stay exact).
5. **Dense re-check** of the float32 trajectory (:meth:`ExpertSpace.trajectory_free`); a
   trajectory that fails for every ``delta`` is dropped.

The robots differ only in their :class:`ExpertSpace`: :class:`bflightning.scenes.planar.experts.
PlanarExpertSpace` (FCL swept-disc checks) and :class:`bflightning.scenes.franka.experts.
JointExpertSpace` (joint limits, batched FK + FCL).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np
from scipy.interpolate import splev, splprep

__all__ = [
    "ExpertConfig",
    "ExpertSpace",
    "CheckerSpace",
    "import_ompl",
    "rrt_connect",
    "euclidean",
    "max_norm",
    "segment_points",
    "subdivide",
    "shortcut_vertices",
    "shortcut",
    "fit_resample",
    "smooth_resample",
    "expert_trajectory",
    "TaskExperts",
    "task_experts",
    "scene_experts",
]


@dataclass(frozen=True)
class ExpertConfig:
    """Parameters of the expert pipeline every robot has (a robot's config subclasses this).

    Fields
    ------
    max_checks : int >= 1, RRT-Connect gives up after this many state and motion checks
    subdivide : float > 0, longest piece before shortcutting, in the space's distance
    shortcut_iterations : int >= 0, random shortcut attempts
    shortcut_clearance : float >= 0, extra clearance (metres / world units) a shortcut keeps
    smoothing : tuple of float >= 0, smoothing deviations ``delta`` tried in order
    """

    max_checks: int = 20000
    subdivide: float = 0.1
    shortcut_iterations: int = 60
    shortcut_clearance: float = 0.02
    smoothing: tuple = (0.02, 0.01, 0.005)

    def __post_init__(self):
        if int(self.max_checks) < 1:
            raise ValueError(f"expert.max_checks must be >= 1, got {self.max_checks}")
        if not self.subdivide > 0:
            raise ValueError(f"expert.subdivide must be > 0, got {self.subdivide}")
        if int(self.shortcut_iterations) < 0 or self.shortcut_clearance < 0:
            raise ValueError(
                "expert.shortcut_iterations and expert.shortcut_clearance must be >= 0"
            )
        if len(self.smoothing) == 0 or any(d < 0 for d in self.smoothing):
            raise ValueError(
                f"expert.smoothing must be a non-empty list of values >= 0, got {self.smoothing}"
            )


class ExpertSpace(Protocol):
    """What the pipeline needs from a robot: its box, validity checks and metric.

    ``state_valid`` and ``motion_valid`` take OMPL states (indexable by dimension); the others
    take ``(d,)`` / ``(N, d)`` float arrays. Each ``*_valid`` call counts as one check against
    ``max_checks``.
    """

    dim: int  #: state dimension d
    spacing: float  #: densification step before the spline fit

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lo, hi)``, each ``(d,)``: the planning box."""

    def check_task(self, start, goal) -> None:
        """Raise a one-line ``ValueError`` when ``(start, goal)`` is not a feasible task."""

    def state_valid(self, state) -> bool:
        """Whether one OMPL state is valid."""

    def motion_valid(self, s1, s2) -> bool:
        """Whether the straight motion between two OMPL states is valid."""

    def distance(self, a, b) -> float:
        """The metric of subdivision and densification."""

    def shortcut_free(self, a, b) -> bool:
        """Whether a shortcut ``a -> b`` keeps the extra clearance."""

    def trajectory_free(self, trajectory) -> bool:
        """The dense re-check of a ``(N, d)`` trajectory."""


class CheckerSpace:
    """Common state of the robots' expert spaces: the checker with the benchmark margin (validity
    and the final re-check), the checker with margin ``margin + shortcut_clearance`` for
    shortcuts (None when only RRT-Connect is run) and the config (``config_class()`` when None).
    """

    config_class = ExpertConfig

    def __init__(self, checker, shortcut_checker=None, config=None):
        self.checker = checker
        self.shortcut_checker = shortcut_checker
        self.config = self.config_class() if config is None else config


def import_ompl():
    """``(ompl.base, ompl.geometric, ompl.util)``, or a one-line ValueError when OMPL is missing.

    OMPL is imported here, not at module level: it is an optional heavy dependency that only
    generation needs (loading a dataset does not).
    """
    try:  # OMPL: an optional heavy dependency, only for generation
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou
    except ImportError:
        raise ValueError(
            "OMPL is not installed: pip install 'ompl>=2.0,<2.1' "
            "(needed to generate expert trajectories)"
        ) from None
    ou.setLogLevel(ou.LOG_NONE)  # setSeed before each plan logs a (harmless) error otherwise
    return ob, og, ou


def _motion_validator(ob, si, space: ExpertSpace, calls):
    """An OMPL motion validator calling :meth:`ExpertSpace.motion_valid`; counts into ``calls``."""

    class SpaceMotionValidator(ob.MotionValidator):
        def checkMotion(self, s1, s2) -> bool:  # noqa: N802 (OMPL's name)
            calls[0] += 1
            return space.motion_valid(s1, s2)

    return SpaceMotionValidator(si)


def rrt_connect(space: ExpertSpace, start, goal, seed: int, max_checks: int = 20000):
    """One RRT-Connect solution path, a pure function of its arguments.

    Parameters
    ----------
    space : ExpertSpace of the scene
    start, goal : (d,) float arrays, valid
    seed : int in [1, 2**31 - 1], OMPL's seed
    max_checks : int >= 1, state plus motion checks before giving up

    Returns
    -------
    path : (P, d) float64 array, ``path[0] == start``, ``path[-1] == goal``, or ``None`` when no
        exact solution was found within ``max_checks``
    """
    ob, og, ou = import_ompl()
    space.check_task(start, goal)
    seed = int(seed)
    if not 1 <= seed < 2**31:
        raise ValueError(f"seed must be in [1, 2**31 - 1], got {seed}")
    ou.RNG.setSeed(seed)
    lo, hi = space.bounds()
    d = int(space.dim)
    state_space = ob.RealVectorStateSpace(d)
    box = ob.RealVectorBounds(d)
    for i in range(d):
        box.setLow(i, float(lo[i]))
        box.setHigh(i, float(hi[i]))
    state_space.setBounds(box)
    ss = og.SimpleSetup(state_space)
    calls = [0]
    state_valid = space.state_valid
    budget = int(max_checks)

    def valid(state) -> bool:
        calls[0] += 1
        return state_valid(state)

    ss.setStateValidityChecker(valid)
    si = ss.getSpaceInformation()
    si.setMotionValidator(_motion_validator(ob, si, space, calls))
    ss.setPlanner(og.RRTConnect(si))
    s, g = state_space.allocState(), state_space.allocState()
    for i in range(d):
        s[i], g[i] = float(start[i]), float(goal[i])
    ss.setStartAndGoalStates(s, g)
    status = ss.solve(ob.PlannerTerminationCondition(lambda: calls[0] >= budget))
    if not ss.haveExactSolutionPath() or "Exact" not in str(status):
        return None
    path = ss.getSolutionPath()
    pts = np.array([[path.getState(k)[i] for i in range(d)] for k in range(path.getStateCount())])
    pts[0], pts[-1] = start, goal
    return pts


def euclidean(a, b) -> float:
    """``||b - a||_2``, the planar metric."""
    return float(np.linalg.norm(np.asarray(b) - np.asarray(a)))


def max_norm(a, b) -> float:
    """``max_i |b_i - a_i|``, the joint-space metric."""
    return float(np.max(np.abs(np.asarray(b) - np.asarray(a))))


def segment_points(a, b, step: float, distance=euclidean) -> np.ndarray:
    """``(1 - s) a + s b`` for ``s = 0, 1/n, ..., 1``, ``n = ceil(distance(a, b) / step)``.

    Parameters
    ----------
    a, b : (d,) float arrays
    step : float > 0, the longest piece in ``distance``
    distance : callable ``(a, b) -> float``, default :func:`euclidean`

    Returns
    -------
    (n + 1, d) float64 array, ends included
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    n = max(int(np.ceil(distance(a, b) / step)), 1)
    s = (np.arange(n + 1) / n)[:, None]
    return (1.0 - s) * a + s * b


def subdivide(path, step: float, distance=euclidean) -> np.ndarray:
    """A polyline ``(P, d)`` with every segment cut into pieces of at most ``step``."""
    path = np.asarray(path, dtype=np.float64)
    pieces = [
        segment_points(a, b, step, distance)[:-1] for a, b in zip(path[:-1], path[1:], strict=True)
    ]
    return np.concatenate(pieces + [path[-1:]], axis=0)


def shortcut_vertices(points, free, rng: np.random.Generator, iterations: int) -> np.ndarray:
    """Random shortcutting, then a greedy farthest-free-vertex pass, in any dimension.

    Parameters
    ----------
    points : (P, d) float array, a valid polyline (already subdivided)
    free : callable ``(a, b) -> bool``, whether the straight move between two vertices is valid
    rng : np.random.Generator, picks the random vertex pairs
    iterations : int, random shortcut attempts

    Returns
    -------
    (P', d) float array, a subset of the vertices with the same end points
    """
    pts = list(points)
    for _ in range(int(iterations)):
        if len(pts) <= 2:
            break
        i, j = sorted(rng.choice(len(pts), size=2, replace=False).tolist())
        if j - i >= 2 and free(pts[i], pts[j]):
            pts = pts[: i + 1] + pts[j:]
    out, i = [pts[0]], 0
    while i < len(pts) - 1:
        j = len(pts) - 1
        while j > i + 1 and not free(pts[i], pts[j]):
            j -= 1
        out.append(pts[j])
        i = j
    return np.array(out)


def shortcut(space: ExpertSpace, path, rng: np.random.Generator, config: ExpertConfig):
    """Shorten a valid polyline: :func:`subdivide` by ``config.subdivide``, then
    :func:`shortcut_vertices` with :meth:`ExpertSpace.shortcut_free`.

    Returns
    -------
    (P', d) float array, same end points
    """
    pts = subdivide(path, config.subdivide, space.distance)
    return shortcut_vertices(pts, space.shortcut_free, rng, config.shortcut_iterations)


def _arclength_resample(points: np.ndarray, n: int) -> np.ndarray:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, points[:, i]) for i in range(points.shape[1])], axis=-1)


def fit_resample(dense, first, last, n: int, delta: float) -> np.ndarray:
    """Cubic smoothing B-spline through densified points ``(M, d)`` (M >= 4), ends weighted 100x,
    resampled to ``n`` points equally spaced in arc length, ends set exactly to ``first``/``last``.
    ``delta`` is the typical allowed deviation: smoothing ``s = M * delta^2``."""
    M = len(dense)
    seg = np.linalg.norm(np.diff(dense, axis=0), axis=1)
    u = np.concatenate([[0.0], np.cumsum(seg)])
    u /= u[-1]
    w = np.ones(M)
    w[0] = w[-1] = 100.0
    tck, _ = splprep(list(dense.T), u=u, w=w, k=3, s=M * float(delta) ** 2)
    fine = np.stack(splev(np.linspace(0.0, 1.0, 16 * n), tck), axis=-1)
    fine[0], fine[-1] = first, last
    out = _arclength_resample(fine, n)
    out[0], out[-1] = first, last
    return out


def smooth_resample(polyline, n: int, delta: float, *, spacing: float, distance=euclidean):
    """Cubic smoothing B-spline through a densified polyline, resampled to ``n`` waypoints.

    Parameters
    ----------
    polyline : (P, d) float array
    n : int >= 2, waypoints
    delta : float >= 0, typical allowed deviation; ``s = M * delta^2`` for ``M`` fitted points
    spacing : float > 0, densification step (in ``distance``) of the polyline before fitting
    distance : callable ``(a, b) -> float``, default :func:`euclidean`

    Returns
    -------
    (n, d) float64 array, equally spaced in arc length, ends exactly at the polyline's ends (the
    constant trajectory when every vertex equals the first)
    """
    poly = np.asarray(polyline, dtype=np.float64)
    span = max(distance(poly[0], p) for p in poly)
    if span == 0.0:  # start == goal: the constant trajectory
        return np.repeat(poly[:1], int(n), axis=0)
    dense = subdivide(poly, spacing, distance)
    if len(dense) < 4:  # too short for a cubic spline: cut it into 4 pieces instead
        dense = subdivide(poly, span / 4.0, distance)
    return fit_resample(dense, poly[0], poly[-1], n, delta)


def expert_trajectory(space: ExpertSpace, start, goal, seed: int, n: int, config: ExpertConfig):
    """One expert trajectory (RRT-Connect, shortcut, smooth, resample, dense re-check).

    Parameters
    ----------
    space : ExpertSpace of the scene (validity with the benchmark margin, shortcuts with
        ``margin + shortcut_clearance``)
    start, goal : (d,) float arrays, float32-representable, valid
    seed : int in [1, 2**31 - 1]
    n : int >= 2, waypoints N
    config : ExpertConfig (or a robot's subclass)

    Returns
    -------
    traj : (n, d) float32 array, ``traj[0] == start``, ``traj[-1] == goal``; or ``None`` when
        smoothing could not give a trajectory that passes the dense re-check
    planned : bool, whether RRT-Connect found a path at all
    """
    path = rrt_connect(space, start, goal, seed, config.max_checks)
    if path is None:
        return None, False
    rng = np.random.default_rng([int(seed), 7])
    poly = shortcut(space, path, rng, config)
    for delta in config.smoothing:
        x = smooth_resample(poly, n, delta, spacing=space.spacing, distance=space.distance)
        x = x.astype(np.float32)
        if space.trajectory_free(x):
            return x, True
    return None, True


class TaskExperts(NamedTuple):
    """One task slot's result (:func:`task_experts`).

    Fields
    ------
    start, goal : (d,) float64 arrays, float32-representable
    info : what the robot's ``draw`` attached to the task (or None)
    trajectories : (K, N, d) float32 array, ``[k, 0] == start``, ``[k, -1] == goal``
    failed_tasks : int, draws dropped before this one (unusable, no path, too few experts)
    failed_trajectories : int, expert tries that failed the dense re-check
    """

    start: np.ndarray
    goal: np.ndarray
    info: object
    trajectories: np.ndarray
    failed_tasks: int
    failed_trajectories: int


def task_experts(space: ExpertSpace, cfg: dict, config: ExpertConfig, draw, seed_of):
    """Draw a task and its ``K`` experts, redrawing the task until every expert exists.

    Attempt ``a = 0, 1, ...`` (at most ``cfg["max_task_attempts"]``) draws a task with
    ``draw(a)``; expert ``k`` gets up to ``cfg["expert_attempts"]`` tries ``r`` of
    :func:`expert_trajectory` with seed ``seed_of(a, k, r)``. The attempt is dropped when
    RRT-Connect finds no path (the task is infeasible) or an expert fails all its tries.

    Parameters
    ----------
    space : ExpertSpace of the scene
    cfg : dict, a dataset config with ``experts_per_task``, ``expert_attempts``,
        ``max_task_attempts`` and ``waypoints``
    config : ExpertConfig of the pipeline
    draw : callable(a) -> ``(start, goal, info)``, or None for an unusable draw
    seed_of : callable(a, k, r) -> int in [1, 2**31 - 1]

    Returns
    -------
    TaskExperts, or None when every attempt failed
    """
    failed_tasks = failed_traj = 0
    K = cfg["experts_per_task"]
    for a in range(cfg["max_task_attempts"]):
        task = draw(a)
        if task is None:
            failed_tasks += 1
            continue
        start, goal, info = task
        kept = []
        for k in range(K):
            for r in range(cfg["expert_attempts"]):
                x, planned = expert_trajectory(
                    space, start, goal, seed_of(a, k, r), cfg["waypoints"], config
                )
                if x is not None or not planned:
                    break
                failed_traj += 1
            if x is None:
                break
            kept.append(x)
        if len(kept) == K:
            return TaskExperts(start, goal, info, np.stack(kept), failed_tasks, failed_traj)
        failed_tasks += 1
    return None


def scene_experts(space, cfg, config, slots, draw, seed_of, failure, progress=None):
    """:func:`task_experts` for every task slot of a scene, in order.

    Parameters
    ----------
    space, cfg, config : as for :func:`task_experts`
    slots : list of the scene's task slots (any hashable key, e.g. ``j`` or ``(pair, j)``)
    draw : callable(slot, a) -> ``(start, goal, info)`` or None
    seed_of : callable(slot, a, k, r) -> int in [1, 2**31 - 1]
    failure : callable(slot) -> str, the one-line error when a slot fails every attempt
    progress : callable(1) or None, called after each slot

    Returns
    -------
    tasks : list of TaskExperts, one per slot
    failed_tasks, failed_trajectories : int, totals over the slots
    """
    tasks = []
    for slot in slots:
        got = task_experts(
            space,
            cfg,
            config,
            lambda a, slot=slot: draw(slot, a),
            lambda a, k, r, slot=slot: seed_of(slot, a, k, r),
        )
        if got is None:
            raise ValueError(failure(slot))
        tasks.append(got)
        if progress is not None:
            progress(1)
    failed_tasks = sum(t.failed_tasks for t in tasks)
    return tasks, failed_tasks, sum(t.failed_trajectories for t in tasks)
