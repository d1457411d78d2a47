"""Joint-space expert trajectories of the Panda: OMPL RRT-Connect, shortcutting, B-spline
smoothing, resampling to ``N`` waypoints and a dense re-check.

The joint-space twin of :mod:`bflightning.experts2d` (same steps, same determinism contract):

1. **RRT-Connect** (OMPL 2.0) in the box of the joint limits, with
   :meth:`FrankaCollisionChecker.is_valid` as the state-validity callable and a motion validator
   that checks the straight joint-space motion at configurations at most ``resolution`` radians
   apart (max-norm), in one batched FK + FCL call. ``ompl.util.RNG.setSeed(seed)`` is called right
   before a fresh ``SimpleSetup`` is built and the planner stops after ``max_checks`` state and
   motion checks (never a wall-clock limit), so the path is a pure function of its arguments.
2. **Shortcutting** (NumPy, seeded from ``seed``): random vertex pairs are joined when the straight
   motion is free with the checker of margin ``margin + shortcut_clearance``, then a greedy pass.
3. **Smoothing**: a cubic smoothing B-spline (``scipy.interpolate.splprep``, 7 dimensions) through
   the shortcut polyline densified every ``spacing`` radians, ``s = M * delta^2`` for each
   ``delta`` in ``smoothing`` in turn, end points weighted 100x.
4. **Resampling** to ``N`` waypoints equally spaced in joint-space arc length; the ends are set to
   ``q_start``/``q_goal`` exactly and the result is rounded to float32 (tasks are
   float32-representable, so the ends stay exact).
5. **Dense re-check** (:func:`trajectory_free`): every waypoint and every segment, at most
   ``dense_resolution`` radians apart, within the joint limits and collision-free (margin
   checker); a trajectory that fails for every ``delta`` is dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bflightning.experts2d import fit_resample, import_ompl, shortcut_vertices

__all__ = [
    "JointExpertConfig",
    "motion_points",
    "motion_free",
    "rrt_connect",
    "shortcut",
    "smooth_resample",
    "trajectory_free",
    "expert_trajectory",
]


@dataclass(frozen=True)
class JointExpertConfig:
    """Parameters of the joint-space expert pipeline (see the module docstring).

    Fields
    ------
    max_checks : int >= 1, RRT-Connect gives up after this many state and motion checks
    resolution : float > 0, radians (max-norm) between checked configurations of a motion
    subdivide : float > 0, longest piece (radians, max-norm) before shortcutting
    shortcut_iterations : int >= 0
    shortcut_clearance : float >= 0, metres of extra clearance a shortcut must keep
    smoothing : tuple of float >= 0, smoothing deviations ``delta`` (radians) tried in order
    spacing : float > 0, densification step (radians) of the polyline before fitting
    dense_resolution : float > 0, radians between configurations of the final re-check
    """

    max_checks: int = 20000
    resolution: float = 0.05
    subdivide: float = 0.3
    shortcut_iterations: int = 40
    shortcut_clearance: float = 0.01
    smoothing: tuple = (0.05, 0.02, 0.01)
    spacing: float = 0.05
    dense_resolution: float = 0.02

    def __post_init__(self):
        if int(self.max_checks) < 1:
            raise ValueError(f"expert.max_checks must be >= 1, got {self.max_checks}")
        for name in ("resolution", "subdivide", "spacing", "dense_resolution"):
            if not getattr(self, name) > 0:
                raise ValueError(f"expert.{name} must be > 0, got {getattr(self, name)}")
        if int(self.shortcut_iterations) < 0 or self.shortcut_clearance < 0:
            raise ValueError(
                "expert.shortcut_iterations and expert.shortcut_clearance must be >= 0"
            )
        if len(self.smoothing) == 0 or any(d < 0 for d in self.smoothing):
            raise ValueError(
                f"expert.smoothing must be a non-empty list of values >= 0, got {self.smoothing}"
            )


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
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    n = max(int(np.ceil(np.max(np.abs(b - a)) / resolution)), 1)
    s = np.arange(n + 1) / n
    if not ends:
        s = s[1:-1]
    s = s[:, None]
    return (1.0 - s) * a + s * b


def motion_free(checker, a, b, resolution: float) -> bool:
    """Whether the interior of the straight motion ``a -> b`` is valid (limits, collisions):
    one batched check of :func:`motion_points`. The ends are not checked."""
    pts = motion_points(a, b, resolution)
    if len(pts) == 0:
        return True
    return bool(checker.robot.within_limits(pts).all()) and not bool(
        checker.in_collision(pts).any()
    )


def _motion_validator(ob, si, checker, resolution, calls):
    class FCLMotionValidator(ob.MotionValidator):
        def checkMotion(self, s1, s2) -> bool:  # noqa: N802 (OMPL's name)
            calls[0] += 1
            a = np.array([s1[i] for i in range(7)])
            b = np.array([s2[i] for i in range(7)])
            return motion_free(checker, a, b, resolution) and checker.is_valid(b)

    return FCLMotionValidator(si)


def rrt_connect(
    checker, q_start, q_goal, seed: int, config: JointExpertConfig = JointExpertConfig()
):
    """One RRT-Connect path in joint space, a pure function of its arguments.

    Parameters
    ----------
    checker : FrankaCollisionChecker of the scene (its margin is the benchmark's)
    q_start, q_goal : (7,) float arrays, radians, valid
    seed : int in [1, 2**31 - 1], OMPL's seed
    config : JointExpertConfig

    Returns
    -------
    path : (P, 7) float64 array with ``path[0] == q_start`` and ``path[-1] == q_goal``, or None
        when no exact solution was found within ``max_checks``
    """
    from bflightning.franka.scene import check_task

    ob, og, ou = import_ompl()
    check_task(checker.robot, checker, q_start, q_goal)
    seed = int(seed)
    if not 1 <= seed < 2**31:
        raise ValueError(f"seed must be in [1, 2**31 - 1], got {seed}")
    ou.RNG.setSeed(seed)
    lo, hi = checker.robot.limits
    space = ob.RealVectorStateSpace(7)
    bounds = ob.RealVectorBounds(7)
    for i in range(7):
        bounds.setLow(i, float(lo[i]))
        bounds.setHigh(i, float(hi[i]))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    calls = [0]
    budget = int(config.max_checks)

    def valid(state) -> bool:
        calls[0] += 1
        return checker.is_valid(np.array([state[i] for i in range(7)]))

    ss.setStateValidityChecker(valid)
    si = ss.getSpaceInformation()
    mv = _motion_validator(ob, si, checker, float(config.resolution), calls)
    si.setMotionValidator(mv)
    ss.setPlanner(og.RRTConnect(si))
    s, g = space.allocState(), space.allocState()
    for i in range(7):
        s[i], g[i] = float(q_start[i]), float(q_goal[i])
    ss.setStartAndGoalStates(s, g)
    status = ss.solve(ob.PlannerTerminationCondition(lambda: calls[0] >= budget))
    if not ss.haveExactSolutionPath() or "Exact" not in str(status):
        return None
    path = ss.getSolutionPath()
    pts = np.array([[path.getState(k)[i] for i in range(7)] for k in range(path.getStateCount())])
    pts[0], pts[-1] = q_start, q_goal
    return pts


def _subdivide(path: np.ndarray, step: float) -> np.ndarray:
    pieces = [
        motion_points(a, b, step, ends=True)[:-1] for a, b in zip(path[:-1], path[1:], strict=False)
    ]
    return np.concatenate(pieces + [path[-1:]], axis=0)


def shortcut(
    path, segment_checker, rng: np.random.Generator, config: JointExpertConfig = JointExpertConfig()
):
    """Shorten a valid joint-space polyline by joining vertices whose straight motion is valid.

    Parameters
    ----------
    path : (P, 7) float array, radians
    segment_checker : FrankaCollisionChecker for the joining motions (usually a larger margin)
    rng : np.random.Generator, picks the random vertex pairs
    config : JointExpertConfig (``subdivide``, ``shortcut_iterations``, ``resolution``)

    Returns
    -------
    (P', 7) float array, same end points
    """
    pts = _subdivide(np.asarray(path, dtype=np.float64), config.subdivide)
    res = float(config.resolution)

    def free(a, b):
        return motion_free(segment_checker, a, b, res)

    return shortcut_vertices(pts, free, rng, config.shortcut_iterations)


def smooth_resample(polyline, n: int, delta: float, *, spacing: float = 0.05):
    """Cubic smoothing B-spline through a densified joint-space polyline, resampled to ``n``
    waypoints equally spaced in joint-space arc length.

    Parameters
    ----------
    polyline : (P, 7) float array, radians
    n : int >= 2
    delta : float >= 0, typical allowed deviation (radians); ``s = M * delta^2``
    spacing : float > 0, densification step (radians, max-norm)

    Returns
    -------
    (n, 7) float64 array, ends exactly at the polyline's ends
    """
    poly = np.asarray(polyline, dtype=np.float64)
    span = float(np.max(np.abs(poly - poly[0])))
    if span == 0.0:  # start == goal: the constant trajectory
        return np.repeat(poly[:1], int(n), axis=0)
    dense = _subdivide(poly, spacing)
    if len(dense) < 4:
        dense = _subdivide(poly, span / 4.0)
    return fit_resample(dense, poly[0], poly[-1], n, delta)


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
        [x] + [motion_points(a, b, resolution) for a, b in zip(x[:-1], x[1:], strict=False)]
    )
    return bool(checker.robot.within_limits(pts).all()) and not bool(
        checker.in_collision(pts).any()
    )


def expert_trajectory(
    checker,
    shortcut_checker,
    q_start,
    q_goal,
    seed: int,
    n: int,
    config: JointExpertConfig = JointExpertConfig(),
):
    """One joint-space expert trajectory (RRT-Connect, shortcut, smooth, resample, re-check).

    Parameters
    ----------
    checker : FrankaCollisionChecker with the benchmark margin
    shortcut_checker : FrankaCollisionChecker with margin ``margin + shortcut_clearance``
    q_start, q_goal : (7,) float arrays, radians, float32-representable, valid
    seed : int in [1, 2**31 - 1]
    n : int >= 2, waypoints N

    Returns
    -------
    traj : (n, 7) float32 array with ``traj[0] == q_start`` and ``traj[-1] == q_goal``, or None
        when no smoothing gave a trajectory that passes the dense re-check
    planned : bool, whether RRT-Connect found a path at all
    """
    path = rrt_connect(checker, q_start, q_goal, seed, config)
    if path is None:
        return None, False
    rng = np.random.default_rng([int(seed), 7])
    poly = shortcut(path, shortcut_checker, rng, config)
    for delta in config.smoothing:
        x = smooth_resample(poly, n, delta, spacing=config.spacing).astype(np.float32)
        if trajectory_free(checker, x, config.dense_resolution):
            return x, True
    return None, True
