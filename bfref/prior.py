"""Priors of the flow: the Brownian bridge (Eq. (1) of docs/method.md) and the standard Gaussian.

The bridge prior of a task ``(start, goal)`` with ``n`` waypoints is, for ``gamma_i = i / (n - 1)``
(``i = 0 .. n-1``)::

    x0_i = (1 - gamma_i) start + gamma_i goal + sigma * sqrt(gamma_i (1 - gamma_i)) * eps_i

Its variance is exactly zero at both ends, so ``x0[0] == start`` and ``x0[-1] == goal`` bit for bit.
"""

from __future__ import annotations

import numpy as np

from bfref._validate import as_float_array, check_n, check_sigma

__all__ = ["bridge_gamma", "bridge_mean", "bridge_std", "bridge_from_noise", "sample_bridge",
           "sample_gaussian"]


def bridge_gamma(n):
    """Normalized waypoint index ``gamma_i = i / (n - 1)``: ``(n,)``, exactly 0 and 1 at the ends.

    Examples
    --------
    >>> bridge_gamma(5)
    array([0.  , 0.25, 0.5 , 0.75, 1.  ])
    """
    n = check_n(n)
    return np.arange(n, dtype=np.float64) / (n - 1)


def bridge_mean(start, goal, n):
    """Linear interpolation ``(1 - gamma_i) start + gamma_i goal``.

    Parameters
    ----------
    start, goal : (..., d) float arrays, any frame (both in the same one)
    n : int >= 2, number of waypoints

    Returns
    -------
    mean : (..., n, d) float array, ``mean[..., 0, :] == start`` and ``mean[..., -1, :] == goal``
    """
    start = as_float_array(start, "start", min_ndim=1)
    goal = as_float_array(goal, "goal", min_ndim=1)
    if start.shape != goal.shape:
        raise ValueError(
            f"start and goal must have the same shape, got {start.shape} and {goal.shape}"
        )
    gamma = bridge_gamma(n)[:, None]
    return (1.0 - gamma) * start[..., None, :] + gamma * goal[..., None, :]


def bridge_std(n, sigma):
    """Per-waypoint standard deviation ``sigma * sqrt(gamma_i (1 - gamma_i))``.

    Parameters
    ----------
    n : int >= 2
    sigma : float >= 0, the prior scale

    Returns
    -------
    std : (n,) float array, exactly 0 at both ends, largest (``sigma / 2``) in the middle

    Examples
    --------
    >>> bridge_std(3, 1.0)
    array([0. , 0.5, 0. ])
    """
    sigma = check_sigma(sigma)
    gamma = bridge_gamma(n)
    return sigma * np.sqrt(gamma * (1.0 - gamma))


def bridge_from_noise(start, goal, eps, sigma):
    """Deterministic bridge-prior sample from standard-normal noise, Eq. (1).

    Parameters
    ----------
    start, goal : (d,) or (..., d) float arrays broadcastable against ``eps[..., 0, :]``
    eps : (..., n, d) float array, standard normal noise (in the frame of ``start``/``goal``)
    sigma : float >= 0

    Returns
    -------
    x0 : (..., n, d) float array, ``x0[..., 0, :] == start`` and ``x0[..., -1, :] == goal`` exactly

    Examples
    --------
    >>> x0 = bridge_from_noise([0.0, 0.0], [1.0, 0.0], np.ones((3, 2)), 1.0)
    >>> x0
    array([[0. , 0. ],
           [1. , 0.5],
           [1. , 0. ]])
    """
    eps = as_float_array(eps, "eps", min_ndim=2)
    n = eps.shape[-2]
    mean = bridge_mean(start, goal, n)
    if mean.shape[-1] != eps.shape[-1]:
        raise ValueError(
            f"eps has state dimension {eps.shape[-1]} but start/goal have {mean.shape[-1]}"
        )
    return mean + bridge_std(n, sigma)[:, None] * eps


def sample_bridge(start, goal, n, sigma, rng: np.random.Generator, size=None):
    """Draw bridge-prior samples: ``eps ~ N(0, I)`` from ``rng``, then :func:`bridge_from_noise`.

    Parameters
    ----------
    start, goal : (d,) float arrays
    n : int >= 2
    sigma : float >= 0
    rng : numpy.random.Generator
    size : int or tuple, optional; leading sample shape ``S``

    Returns
    -------
    x0 : (*S, n, d) float array
    """
    start = as_float_array(start, "start", min_ndim=1)
    n = check_n(n)
    lead = () if size is None else ((size,) if np.isscalar(size) else tuple(size))
    eps = rng.standard_normal(lead + (n, start.shape[-1]))
    return bridge_from_noise(start, goal, eps, sigma)


def sample_gaussian(n, d, rng: np.random.Generator, size=None):
    """Standard-Gaussian prior of plain flow matching (the FlowMP-style baseline).

    Returns
    -------
    x0 : (*S, n, d) float array of i.i.d. N(0, 1) entries
    """
    n = check_n(n)
    if isinstance(d, bool) or int(d) != d or int(d) < 1:
        raise ValueError(f"d (state dimension) must be an integer >= 1, got {d!r}")
    lead = () if size is None else ((size,) if np.isscalar(size) else tuple(size))
    return rng.standard_normal(lead + (n, int(d)))
