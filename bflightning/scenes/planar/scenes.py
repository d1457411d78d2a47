"""Seeded generator of dense planar scenes and of their tasks (PointMass2D Dense).

Scene ``i`` of a family is a pure function of ``(family seed, i)``: its obstacles are drawn from
``np.random.default_rng([seed, family, i])`` (``family`` 0 = train, 1 = unseen). Obstacles are
circles and oriented boxes with radius / half sizes in ``size_range``, centred uniformly in the
workspace [-1, 1]^2, added one by one until the occupied fraction of the workspace (measured on a
fixed grid of ``occupancy_grid``^2 cell centres, margin 0) reaches ``occupancy``.

Tasks of a scene come from ``np.random.default_rng([seed, family, i, 1, attempt])``: a start and
a goal drawn uniformly in the workspace, rounded to float32 (so stored float32 trajectories end
exactly on them), both free with ``margin`` according to the FCL checker, at least
``min_distance`` apart.

The bundled scenes (:func:`bundled_scenes`, package data in ``bundled/``) are the demo scene of the
README, shipped with the package so that the equivariance checks need no repository checkout.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bfref.scene import Scene2D

__all__ = [
    "FAMILIES",
    "BUNDLED_SCENES",
    "bundled_scenes",
    "generate_scene",
    "occupied_fraction",
    "sample_task",
    "check_task",
]

#: folder of the scene JSON files shipped with the package (written by
#: ``fixtures/make_demo_scene.py``, identical to ``fixtures/scenes/``)
BUNDLED_SCENES = Path(__file__).resolve().parent / "bundled"

#: split name -> family code mixed into the seed
FAMILIES = {"train": 0, "unseen": 1}


def _grid(resolution: int) -> np.ndarray:
    c = (np.arange(resolution) + 0.5) / resolution * 2.0 - 1.0
    X, Y = np.meshgrid(c, c, indexing="xy")
    return np.stack([X.ravel(), Y.ravel()], axis=-1)


def occupied_fraction(scene: Scene2D, resolution: int = 128) -> float:
    """Fraction of the [-1, 1]^2 workspace inside an obstacle (grid of cell centres, margin 0)."""
    sd = scene.signed_distance(_grid(resolution))
    return float(np.mean(sd < 0.0))


def bundled_scenes() -> list[Scene2D]:
    """The scenes shipped with the package (:data:`BUNDLED_SCENES`, ``*.json`` in name order),
    world frame.

    Examples
    --------
    >>> [len(s.circles) for s in bundled_scenes()]
    [7]
    """
    return [Scene2D.load(p) for p in sorted(BUNDLED_SCENES.glob("*.json"))]


def generate_scene(
    seed: int,
    family: str,
    index: int,
    *,
    occupancy: float = 0.3,
    size_range=(0.05, 0.15),
    box_fraction: float = 0.5,
    occupancy_grid: int = 128,
    max_obstacles: int = 400,
) -> Scene2D:
    """Scene ``index`` of family ``(seed, family)``.

    Parameters
    ----------
    seed : int >= 0, the family seed
    family : "train" or "unseen"
    index : int >= 0
    occupancy : float in [0, 0.9], target occupied fraction of the workspace (default 0.3)
    size_range : (lo, hi), 0 < lo <= hi, circle radius / box half sizes (default 0.05-0.15)
    box_fraction : float in [0, 1], probability that an obstacle is a box (default 0.5)
    occupancy_grid : int >= 8, grid resolution of the occupancy estimate (default 128)
    max_obstacles : int >= 1, stop adding obstacles after this many (default 400)

    Returns
    -------
    Scene2D, world frame, workspace [-1, 1]^2
    """
    if family not in FAMILIES:
        raise ValueError(f"family must be one of {sorted(FAMILIES)}, got {family!r}")
    if int(seed) != seed or seed < 0 or int(index) != index or index < 0:
        raise ValueError(f"seed and index must be integers >= 0, got {seed!r}, {index!r}")
    if not 0.0 <= occupancy <= 0.9:
        raise ValueError(f"occupancy must be in [0, 0.9], got {occupancy}")
    lo, hi = (float(v) for v in size_range)
    if not 0.0 < lo <= hi:
        raise ValueError(f"size_range must be (lo, hi) with 0 < lo <= hi, got {size_range}")
    if not 0.0 <= box_fraction <= 1.0:
        raise ValueError(f"box_fraction must be in [0, 1], got {box_fraction}")
    rng = np.random.default_rng([int(seed), FAMILIES[family], int(index)])
    grid = _grid(int(occupancy_grid))
    occ = np.zeros(len(grid), dtype=bool)
    circles, boxes = [], []
    empty3, empty5 = np.zeros((0, 3)), np.zeros((0, 5))
    while occ.mean() < occupancy and len(circles) + len(boxes) < max_obstacles:
        centre = rng.uniform(-1.0, 1.0, size=2)
        if rng.random() < box_fraction:
            half = rng.uniform(lo, hi, size=2)
            angle = rng.uniform(0.0, np.pi)
            row = [centre[0], centre[1], half[0], half[1], angle]
            boxes.append(row)
            occ |= Scene2D(empty3, [row]).signed_distance(grid) < 0.0
        else:
            row = [centre[0], centre[1], rng.uniform(lo, hi)]
            circles.append(row)
            occ |= Scene2D([row], empty5).signed_distance(grid) < 0.0
    return Scene2D(np.array(circles).reshape(-1, 3), np.array(boxes).reshape(-1, 5))


def check_task(checker, start, goal, *, min_distance: float = 0.0) -> None:
    """Raise a one-line ``ValueError`` when ``(start, goal)`` is not a feasible task.

    Parameters
    ----------
    checker : :class:`bflightning.planar.collision2d.FCLChecker2D` of the scene (its margin is used)
    start, goal : (2,) float arrays, world frame
    min_distance : float >= 0, the least allowed ``||goal - start||``
    """
    start, goal = np.asarray(start, dtype=np.float64), np.asarray(goal, dtype=np.float64)
    for name, p in (("start", start), ("goal", goal)):
        if p.shape != (2,) or not np.all(np.isfinite(p)):
            raise ValueError(f"{name} must be a finite point (2,), got {p.tolist()}")
        if checker.occupied(p):
            raise ValueError(
                f"{name} {tuple(p.tolist())} is inside an obstacle or closer than the "
                f"margin {checker.margin:g} to one (or to the workspace wall)"
            )
    d = float(np.linalg.norm(goal - start))
    if d == 0.0:
        raise ValueError(f"start equals goal {tuple(start.tolist())}")
    if d < min_distance:
        raise ValueError(
            f"||goal - start|| = {d:.3g} is below the minimum task distance {min_distance:g}"
        )


def sample_task(
    checker, rng: np.random.Generator, *, min_distance: float = 1.0, max_draws: int = 10000
):
    """Draw a free start and goal at least ``min_distance`` apart, rounded to float32 values.

    Parameters
    ----------
    checker : FCLChecker2D of the scene
    rng : np.random.Generator
    min_distance : float >= 0, default 1.0
    max_draws : int, give up (one-line ValueError) after this many candidate points

    Returns
    -------
    start, goal : (2,) float64 arrays, world frame, exactly representable in float32
    """
    free_points = []
    draws = 0
    while draws < max_draws:
        p = rng.uniform(-1.0, 1.0, size=2).astype(np.float32).astype(np.float64)
        draws += 1
        if checker.occupied(p):
            continue
        for q in free_points:
            if np.linalg.norm(p - q) >= min_distance:
                return q, p
        free_points.append(p)
    if not free_points:
        raise ValueError(
            f"the scene has no free space: none of {max_draws} sampled points is free "
            f"with margin {checker.margin:g}"
        )
    raise ValueError(f"no pair of free points at least {min_distance:g} apart in {max_draws} draws")
