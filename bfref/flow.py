"""The straight (rectified) flow path between prior and data, Eqs. (2)-(3) of docs/method.md,
and the training target of the average velocity, Eq. (19)."""

from __future__ import annotations

import numpy as np

from bfref._validate import as_float_array, check_same_shape

__all__ = ["interpolate", "target_velocity", "velocity_from_x1", "average_velocity_target",
           "X1_T_MIN"]

#: default floor of ``1 - t`` in :func:`velocity_from_x1` (the clean-trajectory prediction's
#: implied velocity stays bounded as ``t -> 1``)
X1_T_MIN = 0.05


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


def velocity_from_x1(x1_hat, xt, t, t_min: float = X1_T_MIN):
    """Velocity implied by a clean-trajectory estimate ``v = (x1_hat - xt) / max(1 - t, t_min)``.

    On the straight path (Eq. (2)) ``x1 = xt + (1 - t) ut``, so a network that predicts
    ``x1_hat`` defines the field ``(x1_hat - xt) / (1 - t)``; the floor ``t_min`` keeps it
    bounded near ``t = 1`` (there it under-shoots by the factor ``(1 - t) / t_min``).

    Parameters
    ----------
    x1_hat, xt : (..., N, d) float arrays, same frame
    t : float in [0, 1], or a leading-batch-shaped array (as :func:`interpolate`)
    t_min : float in (0, 1], default :data:`X1_T_MIN` (0.05)

    Returns
    -------
    v : (..., N, d) float array

    Examples
    --------
    >>> velocity_from_x1(np.ones((2, 1)), np.zeros((2, 1)), 0.5)
    array([[2.],
           [2.]])
    """
    if not 0.0 < float(t_min) <= 1.0:
        raise ValueError(f"t_min must lie in (0, 1], got {t_min}")
    x1_hat = as_float_array(x1_hat, "x1_hat", min_ndim=2)
    xt = as_float_array(xt, "xt", min_ndim=2)
    check_same_shape(x1_hat, xt, "x1_hat", "xt")
    t = _expand_t(t, xt)
    return (x1_hat - xt) / np.maximum(1.0 - t, float(t_min))


def average_velocity_target(v, dudt, h):
    """The average velocity's identity as a regression target, ``u = v + h du/dt``, Eq. (19).

    The average velocity ``u(x_t, t, h) = (1/h) int_t^{t+h} v(x_s, s) ds`` over the step from
    ``t`` to ``t + h`` (Eq. (17)) satisfies ``u = v(x_t, t) + h d/dt u(x_t, t, h)`` with ``d/dt``
    the total derivative along the path, the step's end ``t + h`` held fixed:
    ``d/dt u = v . grad_x u + du/dt - du/dh`` (Eq. (18)). At ``h = 0`` the target is ``v``
    (plain flow matching), bit for bit.

    Parameters
    ----------
    v : (..., N, d) float array, the (conditional) velocity at ``x_t``, e.g. ``x1 - x0``
    dudt : (..., N, d) float array, the total derivative ``d/dt u(x_t, t, h)`` (network frame)
    h : float in [0, 1], or a leading-batch-shaped array (as :func:`interpolate`'s ``t``), the
        step length

    Returns
    -------
    u_target : (..., N, d) float array

    Examples
    --------
    >>> average_velocity_target(np.ones((2, 1)), np.full((2, 1), 2.0), 0.25)
    array([[1.5],
           [1.5]])
    """
    v = as_float_array(v, "v", min_ndim=2)
    dudt = as_float_array(dudt, "dudt", min_ndim=2)
    check_same_shape(v, dudt, "v", "dudt")
    h = _expand_t(h, v)
    return v + h * dudt
