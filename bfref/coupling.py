"""Mini-batch optimal-transport couplings (Sec. 3.3, Algorithm 1; Eqs. (4)-(5) of docs/method.md).

Samples are flattened over their waypoint and state axes and paired by the squared Euclidean
distance; the assignment is solved exactly with the Hungarian algorithm
(``scipy.optimize.linear_sum_assignment``).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from bfref._validate import as_float_array, check_same_shape

__all__ = ["cost_matrix", "ot_permutation", "context_ot_permutation", "transport_cost"]


def _pair(x0, x1):
    x0 = as_float_array(x0, "x0", min_ndim=1)
    x1 = as_float_array(x1, "x1", min_ndim=1)
    check_same_shape(x0, x1, "x0", "x1")
    B = x0.shape[0]
    return x0.reshape(B, -1), x1.reshape(B, -1)


def cost_matrix(x0, x1):
    """Squared distances ``C[i, j] = ||x0[i] - x1[j]||^2``.

    Parameters
    ----------
    x0, x1 : (B, ...) float arrays (e.g. (B, N, d)), same frame

    Returns
    -------
    C : (B, B) float array
    """
    a, b = _pair(x0, x1)
    diff = a[:, None, :] - b[None, :, :]
    return np.einsum("ijk,ijk->ij", diff, diff)


def ot_permutation(x0, x1):
    """Permutation minimising ``sum_k ||x0[k] - x1[perm[k]]||^2`` over the whole batch.

    Parameters
    ----------
    x0, x1 : (B, ...) float arrays

    Returns
    -------
    perm : (B,) int array; pair ``x0[k]`` with ``x1[perm[k]]``

    Examples
    --------
    >>> ot_permutation(np.array([[0.0], [1.0]]), np.array([[1.1], [0.1]]))
    array([1, 0])
    """
    C = cost_matrix(x0, x1)
    rows, cols = linear_sum_assignment(C)
    perm = np.empty(C.shape[0], dtype=np.int64)
    perm[rows] = cols
    return perm


def context_ot_permutation(x0, x1, context):
    """Context-aware OT: the Hungarian assignment solved separately inside each group of equal
    ``context`` labels (samples of the same task). Never pairs across groups.

    Parameters
    ----------
    x0, x1 : (B, ...) float arrays
    context : (B,) array of labels (task ids); equal labels form one group

    Returns
    -------
    perm : (B,) int array of global indices; ``context[perm] == context``

    Examples
    --------
    >>> x0 = np.array([[0.0], [1.0], [0.0]])
    >>> x1 = np.array([[1.0], [0.0], [5.0]])
    >>> context_ot_permutation(x0, x1, [0, 0, 1])
    array([1, 0, 2])
    """
    a, b = _pair(x0, x1)
    context = np.asarray(context)
    if context.shape != (a.shape[0],):
        raise ValueError(f"context must have shape ({a.shape[0]},), got {context.shape}")
    _, labels = np.unique(context, return_inverse=True)
    labels = labels.reshape(-1)
    perm = np.empty(a.shape[0], dtype=np.int64)
    for g in range(labels.max() + 1 if labels.size else 0):
        idx = np.flatnonzero(labels == g)
        perm[idx] = idx[ot_permutation(a[idx], b[idx])]
    return perm


def transport_cost(x0, x1, perm=None):
    """Mean squared transport cost ``mean_k ||x0[k] - x1[perm[k]]||^2`` (identity if ``perm``
    is None).

    Parameters
    ----------
    x0, x1 : (B, ...) float arrays
    perm : (B,) int array, optional

    Returns
    -------
    float
    """
    a, b = _pair(x0, x1)
    if perm is not None:
        b = b[np.asarray(perm)]
    return float(np.mean(np.sum((a - b) ** 2, axis=1)))
