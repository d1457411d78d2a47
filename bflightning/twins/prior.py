"""Priors of the flow, torch twin of :mod:`bfref.prior` (Eq. (1) of docs/method.md).

``x0_i = (1 - gamma_i) start + gamma_i goal + sigma * sqrt(gamma_i (1 - gamma_i)) * eps_i`` with
``gamma_i = i / (n - 1)``; the standard deviation is exactly zero at both ends, so
``x0[0] == start``
and ``x0[-1] == goal`` bit for bit in every dtype. Correlated bridges (``correlation="walk"`` or
``"smooth"``) as in :mod:`bfref.prior`: ``x0 = mean + sigma * L @ eps`` along the waypoint axis.

Mirrors bfref.prior.
"""

from __future__ import annotations

import numpy as np
import torch

import bfref.prior
from bflightning.twins._validate import as_float_tensor, check_n, check_same_shape, check_sigma

#: correlations of the bridge prior's noise along the waypoints (:func:`bridge_noise_factor`)
CORRELATIONS = bfref.prior.CORRELATIONS

__all__ = [
    "CORRELATIONS",
    "bridge_noise_factor",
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
    check_same_shape(start, goal, "start", "goal")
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


def bridge_noise_factor(n, correlation="independent", length=0.1, *, jitter=1e-8,
                        dtype: torch.dtype = torch.float64, device=None):
    """Fixed factor ``L`` ``(n, n)`` of the bridge prior's noise along the waypoints, unit scale.

    Mirrors bfref.prior.bridge_noise_factor (``diag(L L^T) = gamma (1 - gamma)``, rows 0 and
    ``n - 1`` exactly zero), cast to ``dtype`` (torch-only keyword, default float64) on ``device``.
    The float64 factor is bfref's own array (a constant, cached per arguments there): the smooth
    prior's Cholesky factor of a numerically singular matrix differs between LAPACK builds by up
    to 1e-7, so one computation serves both sides and the planners sample the same ``x0``.
    """
    L = bfref.prior.bridge_noise_factor(n, correlation, length, jitter=jitter)
    return torch.from_numpy(np.array(L)).to(dtype=dtype, device=device)  # a writable copy


def bridge_from_noise(start, goal, eps, sigma, correlation="independent", length=0.1):
    """Deterministic bridge-prior sample from standard-normal noise, Eq. (1).

    Mirrors bfref.prior.bridge_from_noise; runs in the dtype and on the device of ``eps``
    (``start``/``goal`` are cast to them). Differentiable in ``start``, ``goal`` and ``eps``.

    Parameters
    ----------
    start, goal : (d,) or (..., d) tensors broadcastable against ``eps[..., 0, :]``
    eps : (..., n, d) tensor, standard normal noise (frame of ``start``/``goal``)
    sigma : float >= 0
    correlation : "independent" (default, Eq. (1) bit for bit), "walk" or "smooth":
        ``x0 = mean + sigma * L @ eps`` with ``L`` of :func:`bridge_noise_factor` (same mean and
        per-waypoint variance; ``L`` acts on the waypoint axis only, so the map is
        SE(2)-equivariant as Eq. (1))
    length : float > 0, the smooth prior's length scale (fraction of the trajectory), default 0.1

    Returns
    -------
    x0 : (..., n, d) tensor, ``x0[..., 0, :] == start`` and ``x0[..., -1, :] == goal`` exactly
    """
    eps = as_float_tensor(eps, "eps", min_ndim=2)
    n = eps.shape[-2]
    start = as_float_tensor(start, "start", min_ndim=1, dtype=eps.dtype, device=eps.device)
    L = bridge_noise_factor(n, correlation, length, dtype=eps.dtype, device=eps.device)
    mean = bridge_mean(start, goal, n)
    if mean.shape[-1] != eps.shape[-1]:
        raise ValueError(
            f"eps has state dimension {eps.shape[-1]} but start/goal have {mean.shape[-1]}"
        )
    if correlation == "independent":
        return mean + bridge_std(n, sigma, dtype=eps.dtype, device=eps.device)[:, None] * eps
    sigma = check_sigma(sigma)
    return mean + sigma * (L @ eps)


def _lead(size) -> tuple:
    if size is None:
        return ()
    if isinstance(size, int):
        return (size,)
    return tuple(int(s) for s in size)


def sample_bridge(start, goal, n, sigma, generator: torch.Generator | None = None, size=None,
                  correlation="independent", length=0.1):
    """Draw bridge-prior samples: ``eps ~ N(0, I)`` from ``generator``, then
    :func:`bridge_from_noise`.

    Mirrors bfref.prior.sample_bridge (``rng`` -> ``generator``; None uses torch's default
    generator, never reseeded). dtype/device of ``start``. ``correlation``, ``length``: as
    :func:`bridge_from_noise`.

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
    return bridge_from_noise(start, goal, eps, sigma, correlation, length)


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
