"""Statistics of evaluation rows: percentile bootstrap intervals and the order in which a user
receives the candidates."""

from __future__ import annotations

import numpy as np

from bfref import metrics

__all__ = ["bootstrap_ci", "rank_candidates"]


def bootstrap_ci(values, *, rng: np.random.Generator, n_boot: int = 1000, level: float = 0.95):
    """Percentile bootstrap interval of the mean of ``values`` (NaNs dropped).

    Parameters
    ----------
    values : (T,) float array, one value per task
    rng : np.random.Generator
    n_boot : int >= 1, resamples; level : float in (0, 1)

    Returns
    -------
    (low, high) : floats (NaN, NaN when no value is finite)

    Examples
    --------
    >>> bootstrap_ci([1.0, 1.0, 1.0], rng=np.random.default_rng(0))
    (1.0, 1.0)
    """
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level}")
    if v.size == 0:
        return (float("nan"), float("nan"))
    means = v[rng.integers(0, v.size, size=(int(n_boot), v.size))].mean(axis=1)
    a = (1.0 - level) / 2.0
    lo, hi = np.quantile(means, [a, 1.0 - a])
    return (float(lo), float(hi))


def rank_candidates(trajectories, valid):
    """Order of candidates as a user receives them: valid first, then by path length.

    Parameters
    ----------
    trajectories : (K, N, 2) float array, world frame
    valid : (K,) bool array

    Returns
    -------
    order : (K,) int array; ``trajectories[order[0]]`` is the shortest valid candidate (or the
        shortest one when none is valid)

    Examples
    --------
    >>> x = np.zeros((3, 2, 2)); x[:, 1, 0] = [3.0, 1.0, 2.0]
    >>> rank_candidates(x, np.array([True, False, True])).tolist()
    [2, 0, 1]
    """
    lengths = metrics.path_length(np.asarray(trajectories, dtype=np.float64))
    return np.lexsort((lengths, ~np.asarray(valid, dtype=bool)))
