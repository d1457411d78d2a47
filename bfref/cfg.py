"""Classifier-free guidance on the map (Sec. 3.4; Eq. (6) of docs/method.md)."""

from __future__ import annotations

from bfref._validate import as_float_array, check_same_shape

__all__ = ["guided_velocity"]


def guided_velocity(v_cond, v_uncond, omega):
    """Guided field ``v_uncond + omega * (v_cond - v_uncond)``, Eq. (6).

    Parameters
    ----------
    v_cond : (..., N, d) float array, the map-conditioned velocity v_M
    v_uncond : (..., N, d) float array, the null-map velocity v_null (same frame)
    omega : float, guidance weight; 0 gives ``v_uncond``, 1 gives ``v_cond`` (up to rounding)

    Returns
    -------
    (..., N, d) float array

    Examples
    --------
    >>> guided_velocity(np.array([2.0]), np.array([1.0]), 3.0)
    array([4.])
    """
    v_cond = as_float_array(v_cond, "v_cond")
    v_uncond = as_float_array(v_uncond, "v_uncond")
    check_same_shape(v_cond, v_uncond, "v_cond", "v_uncond")
    omega = float(as_float_array(omega, "omega"))
    return v_uncond + omega * (v_cond - v_uncond)
