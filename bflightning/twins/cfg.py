"""Classifier-free guidance on the map, torch twin of :mod:`bfref.cfg` (Eq. (6) of
docs/method.md).

Besides the twin of :func:`bfref.cfg.guided_velocity`, the batching every task space's network
call uses: :func:`needs_null_branch` (when the null-map branch is evaluated at all) and
:func:`guided_batch` (both branches in one call on the doubled batch).

Mirrors bfref.cfg.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from bflightning.twins._validate import as_float_tensor, check_same_shape

__all__ = ["guided_velocity", "needs_null_branch", "guided_batch"]


def guided_velocity(v_cond, v_uncond, omega):
    """Guided field ``v_uncond + omega * (v_cond - v_uncond)``, Eq. (6).

    Mirrors bfref.cfg.guided_velocity; dtype and device of ``v_cond``.

    Parameters
    ----------
    v_cond, v_uncond : (..., N, d) tensors, same frame
    omega : float, guidance weight

    Returns
    -------
    (..., N, d) tensor
    """
    v_cond = as_float_tensor(v_cond, "v_cond")
    v_uncond = as_float_tensor(v_uncond, "v_uncond", dtype=v_cond.dtype, device=v_cond.device)
    check_same_shape(v_cond, v_uncond, "v_cond", "v_uncond")
    omega = float(omega)
    if omega != omega or abs(omega) == float("inf"):
        raise ValueError("omega contains NaN or inf")
    return v_uncond + omega * (v_cond - v_uncond)


def _needs_null(omega) -> bool:
    # the rule itself; kept under this name because bflightning.tasks (the old module's name,
    # an alias of this module) is what tests/test_compat.py patches to b70044d's rule
    return omega is not None and float(omega) != 1.0


def needs_null_branch(omega) -> bool:
    """Whether the guided field of Eq. (6) needs the null-map branch: not for ``omega`` None
    (conditional only) nor for ``omega == 1`` exactly, where ``v_null + 1 (v_M - v_null)`` is
    ``v_M`` (the skip changes the result only at rounding level: float ``v_u + (v_c - v_u)`` is
    not always ``v_c``, and a batch of B may round apart from one of 2B).

    Parameters
    ----------
    omega : float or None, the guidance weight

    Returns
    -------
    bool
    """
    return _needs_null(omega)


def guided_batch(call: Callable, x, t, omega, device, interval=None):
    """The field ``call(x_in, t, null_mask, doubled, interval) -> v`` (float64), guided by
    Eq. (6) when :func:`needs_null_branch`: both branches in one call on the doubled batch
    (maps ``[M, M]``, ``null_mask = [False] * B + [True] * B``); otherwise one call on the batch
    of B, the conditional branch.

    Parameters
    ----------
    call : the network call of a task batch (:meth:`bflightning.spaces.TaskSpace.condition`)
    x : (B, K, N, d) tensor, the network's frame
    t : float, flow time
    omega : float or None, the guidance weight
    device : the device of the null mask
    interval : float or None, the step length of an average-velocity field, passed through

    Returns
    -------
    (B, K, N, d) tensor, the network's frame
    """
    B = x.shape[0]
    no = torch.zeros(B, dtype=torch.bool, device=device)
    if not needs_null_branch(omega):
        return call(x, t, no, False, interval)
    v2 = call(torch.cat([x, x]), t, torch.cat([no, ~no]), True, interval)
    return guided_velocity(v2[:B], v2[B:], float(omega))
