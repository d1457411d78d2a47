"""The straight (rectified) flow path between prior and data, Eqs. (2)-(3) of docs/method.md."""

from __future__ import annotations

import numpy as np

from bfref._validate import as_float_array, check_same_shape

__all__ = ["interpolate", "target_velocity"]


def _expand_t(t, x0: np.ndarray) -> np.ndarray:
    t = as_float_array(t, "t")
    if np.any((t < 0) | (t > 1)):
        raise ValueError("t must lie in [0, 1]")
    if t.ndim == 0:
        return t
    if t.shape != x0.shape[: t.ndim] or t.ndim > x0.ndim - 2:
        raise ValueError(
            f"t of shape {t.shape} must be a scalar or the leading batch shape of x0 {x0.shape}"
        )
    return t.reshape(t.shape + (1,) * (x0.ndim - t.ndim))


def interpolate(x0, x1, t):
    """Point on the straight path ``xt = (1 - t) x0 + t x1``, Eq. (2).

    Written in this form so that ``t = 1`` returns ``x1`` bit for bit (and ``t = 0`` returns
    ``x0``).

    Parameters
    ----------
    x0, x1 : (..., N, d) float arrays, same frame
    t : float in [0, 1], or (B,) / leading-batch-shaped array, expanded over the waypoint and
        state axes

    Returns
    -------
    xt : (..., N, d) float array

    Examples
    --------
    >>> interpolate(np.zeros((2, 1)), np.ones((2, 1)), 0.25)
    array([[0.25],
           [0.25]])
    """
    x0 = as_float_array(x0, "x0", min_ndim=2)
    x1 = as_float_array(x1, "x1", min_ndim=2)
    check_same_shape(x0, x1, "x0", "x1")
    t = _expand_t(t, x0)
    return (1.0 - t) * x0 + t * x1


def target_velocity(x0, x1):
    """Regression target of the straight path ``ut = x1 - x0``, Eq. (3) (independent of t).

    Parameters
    ----------
    x0, x1 : (..., N, d) float arrays, same frame

    Returns
    -------
    ut : (..., N, d) float array
    """
    x0 = as_float_array(x0, "x0", min_ndim=2)
    x1 = as_float_array(x1, "x1", min_ndim=2)
    check_same_shape(x0, x1, "x0", "x1")
    return x1 - x0
