"""Input checks shared by the reference functions.

Every public function validates its arguments here and raises ``ValueError`` with a one-line
message that names the argument and the problem.
"""

from __future__ import annotations

import numpy as np


def as_float_array(x, name: str, *, last_dim: int | None = None, min_ndim: int = 0) -> np.ndarray:
    """Convert ``x`` to a float64 array, checking finiteness and the trailing dimension."""
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array, got {type(x).__name__}") from exc
    if arr.ndim < min_ndim:
        raise ValueError(f"{name} must have at least {min_ndim} dimension(s), got shape {arr.shape}")
    if last_dim is not None and (arr.ndim == 0 or arr.shape[-1] != last_dim):
        raise ValueError(f"{name} must have a last dimension of size {last_dim}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def check_sigma(sigma) -> float:
    sigma = float(sigma)
    if not np.isfinite(sigma) or sigma < 0:
        raise ValueError(f"sigma must be a finite number >= 0, got {sigma}")
    return sigma


def check_n(n) -> int:
    if isinstance(n, bool) or int(n) != n or int(n) < 2:
        raise ValueError(f"n (number of waypoints) must be an integer >= 2, got {n!r}")
    return int(n)


def check_steps(steps) -> int:
    if isinstance(steps, bool) or int(steps) != steps or int(steps) < 1:
        raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
    return int(steps)


def check_same_shape(a: np.ndarray, b: np.ndarray, name_a: str, name_b: str) -> None:
    if a.shape != b.shape:
        raise ValueError(f"{name_a} and {name_b} must have the same shape, got {a.shape} and {b.shape}")
