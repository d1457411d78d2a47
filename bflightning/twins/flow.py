"""The straight flow path, torch twin of :mod:`bfref.flow` (Eqs. (2)-(3) of docs/method.md).

Mirrors bfref.flow.
"""

from __future__ import annotations

import torch

from bflightning.twins._validate import as_float_tensor, check_same_shape
from bfref.flow import X1_T_MIN

__all__ = ["interpolate", "target_velocity", "velocity_from_x1", "average_velocity_target",
           "X1_T_MIN"]


def _expand_t(t, x0: torch.Tensor) -> torch.Tensor:
    t = as_float_tensor(t, "t", dtype=x0.dtype, device=x0.device)
    if bool(((t < 0) | (t > 1)).any()):
        raise ValueError("t must lie in [0, 1]")
    if t.ndim == 0:
        return t
    if tuple(t.shape) != tuple(x0.shape[: t.ndim]) or t.ndim > x0.ndim - 2:
        raise ValueError(
            f"t of shape {tuple(t.shape)} must be a scalar or the leading batch shape of x0 "
            f"{tuple(x0.shape)}"
        )
    return t.reshape(tuple(t.shape) + (1,) * (x0.ndim - t.ndim))


def interpolate(x0, x1, t):
    """Point on the straight path ``xt = (1 - t) x0 + t x1``, Eq. (2); ``t = 1`` gives ``x1``
    bit for bit.

    Mirrors bfref.flow.interpolate; ``t`` is cast to the dtype/device of ``x0``.

    Parameters
    ----------
    x0, x1 : (..., N, d) tensors, same frame
    t : float in [0, 1], or a leading-batch-shaped tensor (e.g. (B,))

    Returns
    -------
    xt : (..., N, d) tensor
    """
    x0 = as_float_tensor(x0, "x0", min_ndim=2)
    x1 = as_float_tensor(x1, "x1", min_ndim=2, dtype=x0.dtype, device=x0.device)
    check_same_shape(x0, x1, "x0", "x1")
    t = _expand_t(t, x0)
    return (1.0 - t) * x0 + t * x1


def target_velocity(x0, x1):
    """Regression target ``ut = x1 - x0``, Eq. (3).

    Mirrors bfref.flow.target_velocity.

    Parameters
    ----------
    x0, x1 : (..., N, d) tensors, same frame

    Returns
    -------
    ut : (..., N, d) tensor
    """
    x0 = as_float_tensor(x0, "x0", min_ndim=2)
    x1 = as_float_tensor(x1, "x1", min_ndim=2, dtype=x0.dtype, device=x0.device)
    check_same_shape(x0, x1, "x0", "x1")
    return x1 - x0


def velocity_from_x1(x1_hat, xt, t, t_min: float = X1_T_MIN):
    """Velocity implied by a clean-trajectory estimate ``v = (x1_hat - xt) / max(1 - t, t_min)``.

    Mirrors bfref.flow.velocity_from_x1; ``t`` is cast to the dtype/device of ``xt``
    (differentiable in ``x1_hat`` and ``xt``).

    Parameters
    ----------
    x1_hat, xt : (..., N, d) tensors, same frame
    t : float in [0, 1], or a leading-batch-shaped tensor (e.g. (B, M))
    t_min : float in (0, 1], default :data:`bfref.flow.X1_T_MIN` (0.05)

    Returns
    -------
    v : (..., N, d) tensor
    """
    if not 0.0 < float(t_min) <= 1.0:
        raise ValueError(f"t_min must lie in (0, 1], got {t_min}")
    xt = as_float_tensor(xt, "xt", min_ndim=2)
    x1_hat = as_float_tensor(x1_hat, "x1_hat", min_ndim=2, dtype=xt.dtype, device=xt.device)
    check_same_shape(x1_hat, xt, "x1_hat", "xt")
    t = _expand_t(t, xt)
    return (x1_hat - xt) / torch.clamp(1.0 - t, min=float(t_min))


def average_velocity_target(v, dudt, h):
    """The average velocity's regression target ``u = v + h du/dt``, Eq. (19).

    Mirrors bfref.flow.average_velocity_target; ``h`` is cast to the dtype/device of ``v``.
    Differentiable in its inputs: a training loss detaches ``dudt`` (the stop-gradient) itself.

    Parameters
    ----------
    v, dudt : (..., N, d) tensors
    h : float in [0, 1], or a leading-batch-shaped tensor (e.g. (B, M))

    Returns
    -------
    u_target : (..., N, d) tensor
    """
    v = as_float_tensor(v, "v", min_ndim=2)
    dudt = as_float_tensor(dudt, "dudt", min_ndim=2, dtype=v.dtype, device=v.device)
    check_same_shape(v, dudt, "v", "dudt")
    return v + _expand_t(h, v) * dudt
