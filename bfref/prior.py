"""Priors of the flow: the Brownian bridge (Eq. (1) of docs/method.md) and the standard Gaussian.

The bridge prior of a task ``(start, goal)`` with ``n`` waypoints is, for ``gamma_i = i / (n - 1)``
(``i = 0 .. n-1``)::

    x0_i = (1 - gamma_i) start + gamma_i goal + sigma * sqrt(gamma_i (1 - gamma_i)) * eps_i

Its variance is exactly zero at both ends, so ``x0[0] == start`` and ``x0[-1] == goal`` bit for bit.

Correlated bridges (an option beyond the paper, docs/method.md "Correlated bridge priors"): the
noise term becomes ``sigma * (L @ eps)_i`` with a fixed ``(n, n)`` factor ``L`` along the waypoint
axis (:func:`bridge_noise_factor`) whose rows have squared norm exactly ``gamma_i (1 - gamma_i)``:
the same mean and per-waypoint variance as Eq. (1), correlated along the trajectory.
``correlation="independent"`` (the default) is Eq. (1) itself, bit for bit.
"""

from __future__ import annotations

import functools

import numpy as np

from bfref._validate import as_float_array, check_n, check_number, check_sigma

__all__ = ["CORRELATIONS", "bridge_gamma", "bridge_mean", "bridge_std", "bridge_noise_factor",
           "bridge_from_noise", "sample_bridge", "sample_gaussian"]

#: correlations of the bridge prior's noise along the waypoints (:func:`bridge_noise_factor`)
CORRELATIONS = ("independent", "walk", "smooth")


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


def _check_correlation(correlation, length) -> tuple[str, float]:
    """``(correlation, length)`` validated: one of :data:`CORRELATIONS` and a finite ``length > 0``.

    Raises
    ------
    ValueError
        one line naming the bad value.
    """
    if not isinstance(correlation, str) or correlation not in CORRELATIONS:
        raise ValueError(f"correlation must be one of {CORRELATIONS}, got {correlation!r}")
    return correlation, check_number(length, "length", minimum=0.0, strict=True)


@functools.lru_cache(maxsize=64)
def _factor(n: int, correlation: str, length: float, jitter: float) -> np.ndarray:
    gamma = bridge_gamma(n)
    std = np.sqrt(gamma * (1.0 - gamma))
    if correlation == "independent":
        L = np.diag(std)
    elif correlation == "walk":
        # W_i = sum_{1 <= j <= i} eps_j / sqrt(n - 1) (W_0 = 0), B_i = W_i - gamma_i W_{n-1}
        walk = np.tril(np.ones((n, n)), k=0)
        walk[:, 0] = 0.0
        walk /= np.sqrt(n - 1)
        L = walk - gamma[:, None] * walk[-1][None, :]
    else:
        diff = gamma[:, None] - gamma[None, :]
        corr = np.exp(-(diff * diff) / (2.0 * length * length))
        try:
            A = np.linalg.cholesky(corr + jitter * np.eye(n))
        except np.linalg.LinAlgError:
            raise ValueError(f"the smooth prior's correlation (n={n}, length={length:g}) is not "
                             f"positive definite with jitter={jitter:g}; raise jitter") from None
        A /= np.linalg.norm(A, axis=1, keepdims=True)  # unit rows: the variance is exact
        L = std[:, None] * A
    L.setflags(write=False)
    return L


def bridge_noise_factor(n, correlation="independent", length=0.1, *, jitter=1e-8):
    """Fixed factor ``L`` of the bridge prior's noise along the waypoints, unit scale.

    The prior is ``x0 = mean + sigma * L @ eps`` (:func:`bridge_from_noise`); its covariance
    along the waypoints (the same for each of the ``d`` coordinates, which stay independent) is
    ``sigma^2 L L^T``, with ``diag(L L^T) = gamma (1 - gamma)`` for every ``correlation``:

    - ``"independent"``: ``L = diag(sqrt(gamma (1 - gamma)))``, Eq. (1) of docs/method.md;
    - ``"walk"``: the pinned random walk (a discrete Brownian bridge): ``W_0 = 0``,
      ``W_i = sum_{1 <= j <= i} eps_j / sqrt(n - 1)`` (``Var W_i = gamma_i``), ``B_i = W_i -
      gamma_i W_{n-1}``, whose variance is ``gamma_i - 2 gamma_i^2 + gamma_i^2 = gamma_i (1 -
      gamma_i)`` exactly (``eps_0`` is unused);
    - ``"smooth"``: a Gaussian-process bridge with covariance ``diag(s) R diag(s)``,
      ``s = sqrt(gamma (1 - gamma))``, ``R_ij = exp(-(gamma_i - gamma_j)^2 / (2 length^2))``:
      ``L = diag(s) A`` with ``A`` the Cholesky factor of ``R + jitter I`` with its rows scaled to
      unit norm (so ``A A^T`` is ``R`` up to ``jitter`` and its diagonal is exactly 1).

    Rows 0 and ``n - 1`` are exactly zero, so the ends are exact. Cached per arguments (a
    read-only array). ``L`` acts on the waypoint axis only, so it commutes with any rotation of
    the state coordinates: the map ``eps -> x0`` is SE(2)-equivariant exactly as Eq. (1).

    Parameters
    ----------
    n : int >= 2, number of waypoints
    correlation : "independent" (default), "walk" or "smooth"
    length : float > 0, the smooth prior's length scale in units of ``gamma`` (the fraction of the
        trajectory), default 0.1; unused by the other two
    jitter : float > 0, default 1e-8: added to the diagonal of ``R`` before its Cholesky
        factorisation (the squared-exponential matrix is numerically singular); unused by the
        other two

    Returns
    -------
    L : (n, n) float64 array, read-only; ``(L @ L.T).diagonal() == gamma (1 - gamma)`` to rounding

    Examples
    --------
    >>> bridge_noise_factor(3, "walk") * np.sqrt(2)
    array([[ 0. ,  0. ,  0. ],
           [ 0. ,  0.5, -0.5],
           [ 0. ,  0. ,  0. ]])
    >>> L = bridge_noise_factor(9, "smooth", 0.2)
    >>> np.allclose((L @ L.T).diagonal(), bridge_std(9, 1.0) ** 2, rtol=0, atol=1e-15)
    True
    """
    n = check_n(n)
    correlation, length = _check_correlation(correlation, length)
    jitter = check_number(jitter, "jitter", minimum=0.0, strict=True)
    return _factor(n, correlation, length, jitter)


def bridge_from_noise(start, goal, eps, sigma, correlation="independent", length=0.1):
    """Deterministic bridge-prior sample from standard-normal noise, Eq. (1).

    Parameters
    ----------
    start, goal : (d,) or (..., d) float arrays broadcastable against ``eps[..., 0, :]``
    eps : (..., n, d) float array, standard normal noise (in the frame of ``start``/``goal``)
    sigma : float >= 0
    correlation : "independent" (default: Eq. (1), bit for bit as without it), "walk" or "smooth":
        ``x0 = mean + sigma * L @ eps`` along the waypoint axis with ``L`` of
        :func:`bridge_noise_factor` (same mean, same per-waypoint variance ``sigma^2 gamma_i
        (1 - gamma_i)``, correlated along the trajectory). ``L`` does not touch the state axis,
        so rotating ``eps``, ``start`` and ``goal`` and translating ``start`` and ``goal`` moves
        ``x0`` by the same rigid motion, for every correlation.
    length : float > 0, the smooth prior's length scale (fraction of the trajectory), default 0.1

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
    >>> x0 = bridge_from_noise([0.0, 0.0], [1.0, 0.0], np.ones((5, 2)), 1.0, "walk")
    >>> bool(np.all(x0[0] == 0.0) and np.all(x0[-1] == [1.0, 0.0]))
    True
    """
    eps = as_float_array(eps, "eps", min_ndim=2)
    n = eps.shape[-2]
    correlation, length = _check_correlation(correlation, length)
    mean = bridge_mean(start, goal, n)
    if mean.shape[-1] != eps.shape[-1]:
        raise ValueError(
            f"eps has state dimension {eps.shape[-1]} but start/goal have {mean.shape[-1]}"
        )
    if correlation == "independent":
        return mean + bridge_std(n, sigma)[:, None] * eps
    sigma = check_sigma(sigma)
    return mean + sigma * (bridge_noise_factor(n, correlation, length) @ eps)


def sample_bridge(start, goal, n, sigma, rng: np.random.Generator, size=None,
                  correlation="independent", length=0.1):
    """Draw bridge-prior samples: ``eps ~ N(0, I)`` from ``rng``, then :func:`bridge_from_noise`.

    Parameters
    ----------
    start, goal : (d,) float arrays
    n : int >= 2
    sigma : float >= 0
    rng : numpy.random.Generator
    size : int or tuple, optional; leading sample shape ``S``
    correlation, length : as :func:`bridge_from_noise` (default: Eq. (1))

    Returns
    -------
    x0 : (*S, n, d) float array
    """
    start = as_float_array(start, "start", min_ndim=1)
    n = check_n(n)
    lead = () if size is None else ((size,) if np.isscalar(size) else tuple(size))
    eps = rng.standard_normal(lead + (n, start.shape[-1]))
    return bridge_from_noise(start, goal, eps, sigma, correlation, length)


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
