"""Classifier-free guidance on the map, torch twin of :mod:`bfref.cfg` (Eq. (6) of
docs/method.md).

Mirrors bfref.cfg.
"""

from __future__ import annotations

from bflightning.twins._validate import as_float_tensor, check_same_shape

__all__ = ["guided_velocity"]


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
