"""Mini-batch optimal-transport couplings, torch twin of :mod:`bfref.coupling` (Eqs. (4)-(5) of
docs/method.md).

Costs are computed in torch (any device, dtype of ``x0``); the exact assignment is solved by
``scipy.optimize.linear_sum_assignment`` on a float64 CPU copy of the cost matrix, and the
permutation comes back as an int64 tensor on the device of ``x0``. No gradients flow through a
permutation.

Mirrors bfref.coupling.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from bflightning.twins._validate import as_float_tensor, check_same_shape

__all__ = ["cost_matrix", "ot_permutation", "context_ot_permutation", "transport_cost"]


def _pair(x0, x1):
    x0 = as_float_tensor(x0, "x0", min_ndim=1)
    x1 = as_float_tensor(x1, "x1", min_ndim=1, dtype=x0.dtype, device=x0.device)
    check_same_shape(x0, x1, "x0", "x1")
    B = x0.shape[0]
    return x0.reshape(B, -1), x1.reshape(B, -1)


def cost_matrix(x0, x1):
    """Squared distances ``C[i, j] = ||x0[i] - x1[j]||^2``.

    Mirrors bfref.coupling.cost_matrix (computed from differences, not by the expanded
    ``|a|^2 + |b|^2 - 2ab``, so it matches the reference to rounding).

    Parameters
    ----------
    x0, x1 : (B, ...) tensors, same frame

    Returns
    -------
    C : (B, B) tensor
    """
    a, b = _pair(x0, x1)
    diff = a[:, None, :] - b[None, :, :]
    return torch.einsum("ijk,ijk->ij", diff, diff)


def _assign(C: torch.Tensor) -> np.ndarray:
    rows, cols = linear_sum_assignment(C.detach().to("cpu", torch.float64).numpy())
    perm = np.empty(C.shape[0], dtype=np.int64)
    perm[rows] = cols
    return perm


def ot_permutation(x0, x1):
    """Permutation minimising ``sum_k ||x0[k] - x1[perm[k]]||^2`` over the batch.

    Mirrors bfref.coupling.ot_permutation.

    Returns
    -------
    perm : (B,) int64 tensor on the device of ``x0``; pair ``x0[k]`` with ``x1[perm[k]]``
    """
    C = cost_matrix(x0, x1)
    return torch.as_tensor(_assign(C), device=C.device)


def context_ot_permutation(x0, x1, context):
    """Context-aware OT: the Hungarian assignment inside each group of equal ``context`` labels
    (samples of the same task); never pairs across groups.

    Mirrors bfref.coupling.context_ot_permutation. Only within-group cost blocks are computed.

    Parameters
    ----------
    x0, x1 : (B, ...) tensors
    context : (B,) tensor or array of labels

    Returns
    -------
    perm : (B,) int64 tensor of global indices; ``context[perm] == context``
    """
    a, b = _pair(x0, x1)
    ctx = (
        context.detach().cpu().numpy() if isinstance(context, torch.Tensor) else np.asarray(context)
    )
    if ctx.shape != (a.shape[0],):
        raise ValueError(f"context must have shape ({a.shape[0]},), got {ctx.shape}")
    _, labels = np.unique(ctx, return_inverse=True)
    labels = labels.reshape(-1)
    perm = np.empty(a.shape[0], dtype=np.int64)
    for g in range(labels.max() + 1 if labels.size else 0):
        idx = np.flatnonzero(labels == g)
        it = torch.as_tensor(idx, device=a.device)
        perm[idx] = idx[_assign(cost_matrix(a[it], b[it]))]
    return torch.as_tensor(perm, device=a.device)


def transport_cost(x0, x1, perm=None):
    """Mean squared transport cost ``mean_k ||x0[k] - x1[perm[k]]||^2`` (identity if None).

    Mirrors bfref.coupling.transport_cost; returns a Python float (no gradient).
    """
    a, b = _pair(x0, x1)
    if perm is not None:
        b = b[torch.as_tensor(perm, device=b.device)]
    return float(((a - b) ** 2).sum(dim=1).mean())
