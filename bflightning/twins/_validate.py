"""Input checks shared by the torch twins (mirrors :mod:`bfref._validate`).

Arrays that are not tensors become float64 tensors; tensors keep their floating dtype and device
(integer tensors become float64). Errors are ``ValueError`` with one line naming the argument.

Mirrors bfref._validate.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from bfref._validate import check_n, check_sigma, check_steps

__all__ = ["as_float_tensor", "replace_fields", "check_n", "check_sigma", "check_steps",
           "check_same_shape"]


def check_same_shape(a, b, name_a: str, name_b: str) -> None:
    """One-line ValueError unless ``a`` and ``b`` (tensors or arrays) have the same shape.

    Mirrors bfref._validate.check_same_shape; shapes are printed as tuples.
    """
    if tuple(a.shape) != tuple(b.shape):
        raise ValueError(f"{name_a} and {name_b} must have the same shape, got "
                         f"{tuple(a.shape)} and {tuple(b.shape)}")


def as_float_tensor(
    x,
    name: str,
    *,
    last_dim: int | None = None,
    min_ndim: int = 0,
    dtype: torch.dtype | None = None,
    device=None,
    check_finite: bool = True,
) -> torch.Tensor:
    """``x`` as a floating tensor, checking finiteness and the trailing dimension."""
    if isinstance(x, torch.Tensor):
        t = x if x.is_floating_point() else x.to(torch.float64)
        if dtype is not None or device is not None:
            t = t.to(dtype=dtype or t.dtype, device=device or t.device)
    else:
        try:
            arr = np.asarray(x, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name} must be a numeric array, got {type(x).__name__}") from exc
        t = torch.as_tensor(arr, dtype=dtype or torch.float64, device=device)
    if t.ndim < min_ndim:
        raise ValueError(
            f"{name} must have at least {min_ndim} dimension(s), got shape {tuple(t.shape)}"
        )
    if last_dim is not None and (t.ndim == 0 or t.shape[-1] != last_dim):
        raise ValueError(
            f"{name} must have a last dimension of size {last_dim}, got shape {tuple(t.shape)}"
        )
    if check_finite and not bool(torch.isfinite(t).all()):
        raise ValueError(f"{name} contains NaN or inf")
    return t


def replace_fields(obj, changes: dict):
    """``dataclasses.replace(obj, **changes)`` with a one-line ValueError naming unknown keys (the
    dataclass's own ``__post_init__`` checks the values)."""
    names = {f.name for f in dataclasses.fields(obj)}
    unknown = sorted(set(changes) - names)
    if unknown:
        raise ValueError(f"unknown {type(obj).__name__} key(s) {unknown}; known: {sorted(names)}")
    return dataclasses.replace(obj, **changes)
