"""Assertion helpers for projects that embed bfref as a test oracle.

>>> import numpy as np
>>> from bfref import fields, sampler, scene
>>> sc = scene.Scene2D([[0.3, 0.1, 0.2]], np.zeros((0, 5)))
>>> eps = np.random.default_rng(0).standard_normal((4, 16, 2))
>>> f = fields.random_mlp_field(np.random.default_rng(1))
>>> def plan_fn(sc, start, goal):
...     return sampler.plan(f, start, goal, eps, sigma=0.3, steps=3, omega=1.5, scene=sc)
>>> worst = assert_se2_equivariant(plan_fn, sc, [-0.8, -0.6], [0.7, 0.5], transforms=3)
>>> worst < 1e-9
True
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from bfref._validate import check_int, check_number
from bfref.se2 import SE2

__all__ = ["to_numpy", "assert_se2_equivariant", "assert_matches_reference", "random_se2"]


def to_numpy(x):
    """Array-like (NumPy, torch tensor, NamedTuple of those, scalars) to NumPy, recursively."""
    if hasattr(x, "_fields"):
        return type(x)(*(to_numpy(v) for v in x))
    if hasattr(x, "detach"):  # a torch tensor, without importing torch
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def random_se2(rng: np.random.Generator, *, max_translation: float = 10.0) -> SE2:
    """A random rigid motion: angle uniform in [-pi, pi), translation uniform in a square of
    half-side ``max_translation`` (finite, >= 0)."""
    max_translation = check_number(max_translation, "max_translation", minimum=0)
    return SE2.from_angle(rng.uniform(-np.pi, np.pi),
                          rng.uniform(-max_translation, max_translation, size=2))


def assert_se2_equivariant(plan_fn: Callable, scene, start, goal, *, transforms: int = 20,
                           rng: np.random.Generator | None = None, max_translation: float = 10.0,
                           atol: float = 1e-9, rtol: float = 0.0) -> float:
    """Assert ``plan_fn(T scene, T start, T goal) == T plan_fn(scene, start, goal)``.

    ``plan_fn(scene, start, goal)`` must return world-frame points ``(..., 2)`` and use the same
    noise on every call (fix it inside ``plan_fn``). Raises ``AssertionError`` naming the worst
    transform and error.

    Parameters
    ----------
    plan_fn : callable ``(scene, start, goal) -> (..., 2)`` array-like
    scene : bfref.scene.Scene2D
    start, goal : (2,) float arrays, world frame
    transforms : int >= 1, number of random transforms (default 20)
    rng : numpy.random.Generator, optional; default ``np.random.default_rng(0)``
    max_translation : float, default 10
    atol, rtol : float, tolerances (default 1e-9, 0)

    Returns
    -------
    float, the largest absolute error seen
    """
    transforms = check_int(transforms, "transforms", minimum=1)
    atol = check_number(atol, "atol", minimum=0)
    rtol = check_number(rtol, "rtol", minimum=0)
    rng = np.random.default_rng(0) if rng is None else rng
    start = np.asarray(start, dtype=np.float64)
    goal = np.asarray(goal, dtype=np.float64)
    base = to_numpy(plan_fn(scene, start, goal)).astype(np.float64)
    worst, worst_T = 0.0, None
    for _ in range(transforms):
        T = random_se2(rng, max_translation=max_translation)
        moved = to_numpy(plan_fn(scene.transformed(T.theta, T.translation), T.apply(start),
                                 T.apply(goal))).astype(np.float64)
        expected = T.apply(base)
        err = np.abs(moved - expected)
        excess = err - (atol + rtol * np.abs(expected))
        if not np.all(np.isfinite(moved)):
            raise AssertionError(f"plan under {T} returned NaN or inf")
        if err.max() > worst:
            worst, worst_T = float(err.max()), T
        if np.any(excess > 0):
            raise AssertionError(
                f"not SE(2)-equivariant: max |plan(T task) - T plan(task)| = {err.max():.3g} > "
                f"atol={atol:g} (rtol={rtol:g}) under theta={T.theta:.6f}, "
                f"translation={T.translation}")
    del worst_T
    return worst


def assert_matches_reference(fn: Callable, ref_fn: Callable, *args, rtol: float = 1e-12,
                             atol: float = 1e-12, **kwargs) -> None:
    """Assert ``fn(*args, **kwargs)`` matches ``ref_fn(*args, **kwargs)`` (a bfref function).

    Outputs may be arrays, torch tensors or NamedTuples of them (compared field by field).
    Arguments are passed unchanged to both: convert them yourself if ``fn`` needs tensors, or
    pass ``fn`` as a wrapper. ``rtol`` and ``atol`` must be finite and >= 0.
    """
    rtol = check_number(rtol, "rtol", minimum=0)
    atol = check_number(atol, "atol", minimum=0)
    got = to_numpy(fn(*args, **kwargs))
    want = to_numpy(ref_fn(*args, **kwargs))
    if hasattr(want, "_fields"):
        for name, g, w in zip(want._fields, got, want, strict=True):
            np.testing.assert_allclose(np.asarray(g, dtype=np.float64),
                                       np.asarray(w, dtype=np.float64),
                                       rtol=rtol, atol=atol, err_msg=f"field {name!r} differs")
        return
    np.testing.assert_allclose(np.asarray(got, dtype=np.float64),
                               np.asarray(want, dtype=np.float64), rtol=rtol, atol=atol,
                               err_msg=f"{getattr(fn, '__name__', fn)} differs from reference")
