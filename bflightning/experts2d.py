"""Expert trajectories for PointMass2D: OMPL RRT-Connect, shortcutting, B-spline smoothing.

One expert trajectory of a task ``(start, goal)``, given an integer ``seed``:

1. **RRT-Connect** (OMPL 2.0, ``ompl.geometric.RRTConnect``) in the workspace box, with the FCL
   checker (:class:`bflightning.collision2d.FCLChecker2D`, margin = the point mass's radius) as
   the state-validity callable and a motion validator that checks each straight motion with one
   FCL query of the swept disc (a capsule, :meth:`FCLChecker2D.segment_free`).
   Determinism: OMPL draws every random number from RNG instances seeded by its global seed
   generator, so ``ompl.util.RNG.setSeed(seed)`` is called right before a fresh ``SimpleSetup``
   is built, and the planner stops after a fixed number of state and motion checks
   (``max_checks``) instead of a wall-clock limit; the result is then a pure function of
   ``(scene, start, goal, seed)`` (checked byte-for-byte by the reproducibility test).
2. **Shortcutting** (NumPy, seeded from ``seed``): the path is subdivided into pieces of at most
   ``subdivide``, random vertex pairs are joined when the straight segment keeps
   ``shortcut_clearance`` of extra clearance (a capsule query of an FCL checker of margin
   ``margin + shortcut_clearance``), then a greedy pass joins each vertex to the farthest one it
   sees.
3. **Smoothing**: a cubic smoothing B-spline (``scipy.interpolate.splprep``) through the
   shortcut polyline densified every ``0.02``, with smoothing ``s = M * delta^2`` for each
   ``delta`` in ``smoothing`` in turn (the first one whose result passes step 5 wins), the end
   points weighted 100x.
4. **Resampling** to ``N`` waypoints equally spaced in arc length; waypoint 0 is set to ``start``
   and waypoint ``N - 1`` to ``goal`` exactly, and the result is rounded to float32.
5. **Dense re-check** of the float32 trajectory with the margin checker
   (:func:`trajectory_free`): each segment as a swept disc, then ``dense_checks_per_segment``
   points inside each segment (:func:`bfref.metrics.dense_points`, the points the benchmark's
   metric checks); a trajectory that fails for every ``delta`` is dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bfref.metrics import dense_points

__all__ = [
    "ExpertConfig",
    "import_ompl",
    "rrt_connect",
    "shortcut",
    "smooth_resample",
    "trajectory_free",
    "expert_trajectory",
    "homotopy_signatures",
    "count_homotopy_classes",
]


@dataclass(frozen=True)
class ExpertConfig:
    """Parameters of the expert pipeline (see the module docstring for each step).

    Fields
    ------
    max_checks : int >= 1, RRT-Connect gives up after this many state and motion checks
    subdivide : float > 0, longest piece before shortcutting, world units
    shortcut_iterations : int >= 0, random shortcut attempts
    shortcut_clearance : float >= 0, extra clearance a shortcut segment must keep
    smoothing : tuple of float >= 0, smoothing deviations ``delta`` tried in order
    dense_checks_per_segment : int >= 0, interior point checks per segment in the final re-check
        (default 5, the benchmark metric's density), after a swept-disc check of each segment
    """

    max_checks: int = 20000
    subdivide: float = 0.1
    shortcut_iterations: int = 60
    shortcut_clearance: float = 0.02
    smoothing: tuple = (0.02, 0.01, 0.005)
    dense_checks_per_segment: int = 5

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
        if int(self.dense_checks_per_segment) < 0:
            raise ValueError("expert.dense_checks_per_segment must be >= 0")


def import_ompl():
    """``(ompl.base, ompl.geometric, ompl.util)``, or a one-line ValueError when OMPL is missing."""
    try:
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


def _motion_validator(ob, si, checker, calls):
    """An OMPL motion validator backed by :meth:`FCLChecker2D.segment_free` (one swept-disc
    query per motion instead of one point query per resolution step); counts into ``calls``."""

    class FCLMotionValidator(ob.MotionValidator):
        def checkMotion(self, s1, s2) -> bool:  # noqa: N802 (OMPL's name)
            calls[0] += 1
            return checker.segment_free((s1[0], s1[1]), (s2[0], s2[1]))

    return FCLMotionValidator(si)


def rrt_connect(checker, start, goal, seed: int, config: ExpertConfig = ExpertConfig()):
    """One RRT-Connect solution path, a pure function of its arguments.

    Parameters
    ----------
    checker : FCLChecker2D of the scene (margin = point-mass radius)
    start, goal : (2,) float arrays, world frame, free
    seed : int in [1, 2**31 - 1], OMPL's seed
    config : ExpertConfig

    Returns
    -------
    path : (P, 2) float64 array, world frame, ``path[0] == start``, ``path[-1] == goal``, or
        ``None`` when no exact solution was found within ``max_checks``
    """
    from bflightning.scenes2d import check_task

    ob, og, ou = import_ompl()
    check_task(checker, start, goal)
    seed = int(seed)
    if not 1 <= seed < 2**31:
        raise ValueError(f"seed must be in [1, 2**31 - 1], got {seed}")
    ou.RNG.setSeed(seed)
    cx, cy, hw, hh, ang = checker.scene.workspace
    if ang != 0.0:
        raise ValueError("rrt_connect needs an axis-aligned workspace")
    space = ob.RealVectorStateSpace(2)
    bounds = ob.RealVectorBounds(2)
    bounds.setLow(0, cx - hw)
    bounds.setHigh(0, cx + hw)
    bounds.setLow(1, cy - hh)
    bounds.setHigh(1, cy + hh)
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    calls = [0]
    free = checker.is_free
    budget = int(config.max_checks)

    def valid(state) -> bool:
        calls[0] += 1
        return free(state[0], state[1])

    ss.setStateValidityChecker(valid)
    si = ss.getSpaceInformation()
    mv = _motion_validator(ob, si, checker, calls)
    si.setMotionValidator(mv)
    ss.setPlanner(og.RRTConnect(si))
    s, g = space.allocState(), space.allocState()
    s[0], s[1] = float(start[0]), float(start[1])
    g[0], g[1] = float(goal[0]), float(goal[1])
    ss.setStartAndGoalStates(s, g)
    status = ss.solve(ob.PlannerTerminationCondition(lambda: calls[0] >= budget))
    if not ss.haveExactSolutionPath() or "Exact" not in str(status):
        return None
    path = ss.getSolutionPath()
    pts = np.array(
        [[path.getState(i)[0], path.getState(i)[1]] for i in range(path.getStateCount())]
    )
    pts[0], pts[-1] = start, goal
    return pts


def _segment_points(a, b, step: float) -> np.ndarray:
    n = max(int(np.ceil(np.linalg.norm(b - a) / step)), 1)
    s = (np.arange(n + 1) / n)[:, None]
    return (1.0 - s) * a + s * b


def _subdivide(path: np.ndarray, step: float) -> np.ndarray:
    pieces = [_segment_points(a, b, step)[:-1] for a, b in zip(path[:-1], path[1:], strict=True)]
    return np.concatenate(pieces + [path[-1:]], axis=0)


def shortcut(
    path, segment_checker, rng: np.random.Generator, config: ExpertConfig = ExpertConfig()
):
    """Shorten a free polyline by joining vertices whose straight segment is free.

    Parameters
    ----------
    path : (P, 2) float array, world frame
    segment_checker : FCLChecker2D used for the joining segments (usually with an inflated margin)
    rng : np.random.Generator, picks the random vertex pairs
    config : ExpertConfig (``subdivide``, ``shortcut_iterations``)

    Returns
    -------
    (P', 2) float array, same end points
    """
    pts = _subdivide(np.asarray(path, dtype=np.float64), config.subdivide)
    return shortcut_vertices(pts, segment_checker.segment_free, rng, config.shortcut_iterations)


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


def _arclength_resample(points: np.ndarray, n: int) -> np.ndarray:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, points[:, i]) for i in range(points.shape[1])], axis=-1)


def smooth_resample(polyline, n: int, delta: float, *, spacing: float = 0.02):
    """Cubic smoothing B-spline through a densified polyline, resampled to ``n`` waypoints.

    Parameters
    ----------
    polyline : (P, 2) float array, world frame
    n : int >= 2, waypoints
    delta : float >= 0, typical allowed deviation; ``s = M * delta^2`` for ``M`` fitted points
    spacing : float > 0, densification step of the polyline before fitting

    Returns
    -------
    (n, 2) float64 array, equally spaced in arc length, ends exactly at the polyline's ends
    """
    poly = np.asarray(polyline, dtype=np.float64)
    dense = _subdivide(poly, spacing)
    if len(dense) < 4:
        dense = _subdivide(poly, np.linalg.norm(poly[-1] - poly[0]) / 4.0)
    return fit_resample(dense, poly[0], poly[-1], n, delta)


def fit_resample(dense, first, last, n: int, delta: float) -> np.ndarray:
    """Cubic smoothing B-spline through densified points ``(M, d)`` (M >= 4), ends weighted 100x,
    resampled to ``n`` points equally spaced in arc length, ends set exactly to ``first``/``last``.
    ``delta`` is the typical allowed deviation: smoothing ``s = M * delta^2``."""
    from scipy.interpolate import splev, splprep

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


def expert_trajectory(
    checker, shortcut_checker, start, goal, seed: int, n: int, config: ExpertConfig = ExpertConfig()
):
    """One expert trajectory (RRT-Connect, shortcut, smooth, resample, dense re-check).

    Parameters
    ----------
    checker : FCLChecker2D with the benchmark margin (validity and the final re-check)
    shortcut_checker : FCLChecker2D with margin ``margin + shortcut_clearance``
    start, goal : (2,) float arrays, world frame, float32-representable
    seed : int in [1, 2**31 - 1]
    n : int >= 2, waypoints N

    Returns
    -------
    traj : (n, 2) float32 array, world frame, ``traj[0] == start``, ``traj[-1] == goal``; or
        ``None`` when smoothing could not give a trajectory that passes the dense re-check
    planned : bool, whether RRT-Connect found a path at all
    """
    path = rrt_connect(checker, start, goal, seed, config)
    if path is None:
        return None, False
    rng = np.random.default_rng([int(seed), 7])
    poly = shortcut(path, shortcut_checker, rng, config)
    for delta in config.smoothing:
        x = smooth_resample(poly, n, delta).astype(np.float32)
        if trajectory_free(checker, x, config.dense_checks_per_segment):
            return x, True
    return None, True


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
    back = _segment_points(np.asarray(goal, float), np.asarray(start, float), 0.01)[1:]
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
