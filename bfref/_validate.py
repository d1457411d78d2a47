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
        raise ValueError(
            f"{name} must have at least {min_ndim} dimension(s), got shape {arr.shape}")
    if last_dim is not None and (arr.ndim == 0 or arr.shape[-1] != last_dim):
        raise ValueError(
            f"{name} must have a last dimension of size {last_dim}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def check_number(x, name: str, *, minimum: float | None = None, strict: bool = False) -> float:
    """A finite real number, optionally ``>= minimum`` (``> minimum`` when ``strict``).

    ``None``, strings, booleans, NaN and inf are refused with a ``ValueError`` naming ``name``.
    """
    bound = "" if minimum is None else f" {'>' if strict else '>='} {minimum:g}"
    if isinstance(x, (bool, np.bool_, str, bytes)) or np.ndim(x) != 0:
        raise ValueError(f"{name} must be a finite number{bound}, got {x!r}")
    try:
        value = float(x)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite number{bound}, got {x!r}") from None
    if not np.isfinite(value) or (
        minimum is not None and (value <= minimum if strict else value < minimum)
    ):
        raise ValueError(f"{name} must be a finite number{bound}, got {value:g}")
    return value


def check_int(n, name: str, *, minimum: int | None = None) -> int:
    """An integer (an ``int``, a NumPy integer or an integral float), optionally ``>= minimum``.

    ``None``, strings, booleans, fractional or non-finite numbers are refused with a
    ``ValueError`` naming ``name``.
    """
    bound = "" if minimum is None else f" >= {minimum}"
    ok = not isinstance(n, (bool, np.bool_, str, bytes)) and np.ndim(n) == 0
    if ok:
        try:
            ok = bool(np.isfinite(float(n))) and int(n) == n
        except (TypeError, ValueError, OverflowError):
            ok = False
    if not ok or (minimum is not None and int(n) < minimum):
        raise ValueError(f"{name} must be an integer{bound}, got {n!r}")
    return int(n)


def check_sigma(sigma) -> float:
    return check_number(sigma, "sigma", minimum=0)


def check_n(n) -> int:
    return check_int(n, "n (number of waypoints)", minimum=2)


def check_steps(steps) -> int:
    return check_int(steps, "steps", minimum=1)


def check_time_power(time_power) -> float:
    """``time_power`` as a float, or a one-line ValueError unless it is finite and > 0."""
    if isinstance(time_power, bool) or not isinstance(time_power, (int, float, np.floating)):
        raise ValueError(f"time_power must be a number, got {time_power!r}")
    time_power = float(time_power)
    if not np.isfinite(time_power) or time_power <= 0.0:
        raise ValueError(f"time_power must be finite and > 0, got {time_power}")
    return time_power


def check_same_shape(a: np.ndarray, b: np.ndarray, name_a: str, name_b: str) -> None:
    if a.shape != b.shape:
        raise ValueError(
            f"{name_a} and {name_b} must have the same shape, got {a.shape} and {b.shape}")
