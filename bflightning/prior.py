"""Priors of the flow, torch twin of :mod:`bfref.prior` (Eq. (1) of docs/method.md).

``x0_i = (1 - gamma_i) start + gamma_i goal + sigma * sqrt(gamma_i (1 - gamma_i)) * eps_i`` with
``gamma_i = i / (n - 1)``; the standard deviation is exactly zero at both ends, so
``x0[0] == start``
and ``x0[-1] == goal`` bit for bit in every dtype.
"""

from __future__ import annotations

import torch

from bflightning._validate import as_float_tensor, check_n, check_sigma

__all__ = [
    "bridge_gamma",
    "bridge_mean",
    "bridge_std",
    "bridge_from_noise",
    "sample_bridge",
    "sample_gaussian",
]


def bridge_gamma(n, *, dtype: torch.dtype = torch.float64, device=None):
    """Normalized waypoint index ``gamma_i = i / (n - 1)``: ``(n,)``, exactly 0 and 1 at the ends.

    Mirrors bfref.prior.bridge_gamma; computed in float64 then cast to ``dtype`` (torch-only
    keyword, default float64) on ``device``.
    """
    n = check_n(n)
    return (torch.arange(n, dtype=torch.float64, device=device) / (n - 1)).to(dtype)


def bridge_mean(start, goal, n):
    """Linear interpolation ``(1 - gamma_i) start + gamma_i goal``.

    Mirrors bfref.prior.bridge_mean; dtype and device of ``start`` (``goal`` is cast to them).

    Parameters
    ----------
    start, goal : (..., d) tensors, same frame
    n : int >= 2

    Returns
    -------
    mean : (..., n, d) tensor, ``mean[..., 0, :] == start`` and ``mean[..., -1, :] == goal``
    """
    start = as_float_tensor(start, "start", min_ndim=1)
    goal = as_float_tensor(goal, "goal", min_ndim=1, dtype=start.dtype, device=start.device)
    if start.shape != goal.shape:
        raise ValueError(
            f"start and goal must have the same shape, got {tuple(start.shape)} and "
            f"{tuple(goal.shape)}"
        )
    gamma = bridge_gamma(n, dtype=start.dtype, device=start.device)[:, None]
    return (1.0 - gamma) * start[..., None, :] + gamma * goal[..., None, :]


def bridge_std(n, sigma, *, dtype: torch.dtype = torch.float64, device=None):
    """Per-waypoint standard deviation ``sigma * sqrt(gamma_i (1 - gamma_i))``: ``(n,)``, exactly 0
    at both ends.

    Mirrors bfref.prior.bridge_std; computed in float64 then cast to ``dtype`` (torch-only keyword).
    """
    sigma = check_sigma(sigma)
    gamma = bridge_gamma(n, device=device)
    return (sigma * torch.sqrt(gamma * (1.0 - gamma))).to(dtype)


def bridge_from_noise(start, goal, eps, sigma):
    """Deterministic bridge-prior sample from standard-normal noise, Eq. (1).

    Mirrors bfref.prior.bridge_from_noise; runs in the dtype and on the device of ``eps``
    (``start``/``goal`` are cast to them). Differentiable in ``start``, ``goal`` and ``eps``.

    Parameters
    ----------
    start, goal : (d,) or (..., d) tensors broadcastable against ``eps[..., 0, :]``
    eps : (..., n, d) tensor, standard normal noise (frame of ``start``/``goal``)
    sigma : float >= 0

    Returns
    -------
    x0 : (..., n, d) tensor, ``x0[..., 0, :] == start`` and ``x0[..., -1, :] == goal`` exactly
    """
    eps = as_float_tensor(eps, "eps", min_ndim=2)
    n = eps.shape[-2]
    start = as_float_tensor(start, "start", min_ndim=1, dtype=eps.dtype, device=eps.device)
    mean = bridge_mean(start, goal, n)
    if mean.shape[-1] != eps.shape[-1]:
        raise ValueError(
            f"eps has state dimension {eps.shape[-1]} but start/goal have {mean.shape[-1]}"
        )
    return mean + bridge_std(n, sigma, dtype=eps.dtype, device=eps.device)[:, None] * eps


def _lead(size) -> tuple:
    if size is None:
        return ()
    if isinstance(size, int):
        return (size,)
    return tuple(int(s) for s in size)


def sample_bridge(start, goal, n, sigma, generator: torch.Generator | None = None, size=None):
    """Draw bridge-prior samples: ``eps ~ N(0, I)`` from ``generator``, then
    :func:`bridge_from_noise`.

    Mirrors bfref.prior.sample_bridge (``rng`` -> ``generator``; None uses torch's default
    generator, never reseeded). dtype/device of ``start``.

    Returns
    -------
    x0 : (*S, n, d) tensor
    """
    start = as_float_tensor(start, "start", min_ndim=1)
    n = check_n(n)
    eps = torch.randn(
        _lead(size) + (n, start.shape[-1]),
        generator=generator,
        dtype=start.dtype,
        device=start.device,
    )
    return bridge_from_noise(start, goal, eps, sigma)


def sample_gaussian(
    n,
    d,
    generator: torch.Generator | None = None,
    size=None,
    *,
    dtype: torch.dtype = torch.float64,
    device=None,
):
    """Standard-Gaussian prior of plain flow matching.

    Mirrors bfref.prior.sample_gaussian (``rng`` -> ``generator``; torch-only ``dtype``/``device``).

    Returns
    -------
    x0 : (*S, n, d) tensor of i.i.d. N(0, 1) entries
    """
    n = check_n(n)
    if isinstance(d, bool) or int(d) != d or int(d) < 1:
        raise ValueError(f"d (state dimension) must be an integer >= 1, got {d!r}")
    return torch.randn(_lead(size) + (n, int(d)), generator=generator, dtype=dtype, device=device)
