"""The straight flow path, torch twin of :mod:`bfref.flow` (Eqs. (2)-(3) of docs/method.md)."""

from __future__ import annotations

import torch

from bflightning._validate import as_float_tensor, check_same_shape

__all__ = ["interpolate", "target_velocity"]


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
