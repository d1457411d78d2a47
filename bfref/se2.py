"""Planar rigid motions SE(2).

A transform ``T = (theta, translation)`` acts on points as ``T(p) = R(theta) p + translation``
(Eq. (9) of docs/method.md) and on velocities as ``R(theta) v``: velocities rotate, never translate.

Functions take the angle; :class:`SE2` stores ``(cos, sin)`` instead, so that quarter turns
(:meth:`SE2.quarter_turn`) are exact in floating point, which the bit-exact equivariance tests use.

Quarter turns stay exact end to end: an angle that is the float64 nearest to a multiple of
``pi / 2`` (``np.pi / 2``, ``np.pi``, ``-np.pi / 2``, ``SE2.quarter_turn(k).theta``, ...; see
:func:`quarter_turns`) is treated as that exact quarter turn by every function here and by
``Scene2D.transformed``: its cosine and sine are exactly 0 and +-1, not ``np.sin(np.pi) =
1.2e-16``. The difference from rotating by the rounded angle is below 2.5e-16 rad.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bfref._validate import as_float_array, check_int

__all__ = ["rotation", "apply", "rotate", "quarter_turns", "cos_sin", "SE2"]

#: (cos, sin) of k quarter turns, k = 0, 1, 2, 3, exactly
_QUARTER_COS_SIN = ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))


def quarter_turns(theta) -> int | None:
    """The number ``k`` in {0, 1, 2, 3} of quarter turns that the angle ``theta`` is, or None.

    ``theta`` counts as ``k`` quarter turns when it equals the float64 ``j * (np.pi / 2)`` for an
    integer ``j`` in [-4, 4] with ``j = k (mod 4)``: the angles that ``np.pi / 2``, ``np.pi``,
    ``-np.pi / 2``, ``2 * np.pi`` and :attr:`SE2.theta` of a quarter turn produce.

    Parameters
    ----------
    theta : float, radians

    Returns
    -------
    int in {0, 1, 2, 3}, or None when ``theta`` is not a quarter turn

    Examples
    --------
    >>> quarter_turns(np.pi), quarter_turns(-np.pi / 2), quarter_turns(1.0)
    (2, 3, None)
    """
    theta = float(as_float_array(theta, "theta"))
    j = round(theta / (np.pi / 2))
    if abs(j) <= 4 and j * (np.pi / 2) == theta:
        return j % 4
    return None


def cos_sin(theta):
    """``(cos(theta), sin(theta))``, exact (0 and +-1) for the quarter turns of
    :func:`quarter_turns`.

    Parameters
    ----------
    theta : (...,) float array, radians

    Returns
    -------
    c, s : (...,) float arrays

    Examples
    --------
    >>> cos_sin(np.pi)
    (array(-1.), array(0.))
    """
    theta = as_float_array(theta, "theta")
    c, s = np.cos(theta), np.sin(theta)
    j = np.rint(theta / (np.pi / 2))
    exact = (np.abs(j) <= 4) & (j * (np.pi / 2) == theta)
    if np.any(exact):
        k = np.where(exact, j, 0).astype(np.int64) % 4
        table = np.asarray(_QUARTER_COS_SIN)
        c = np.where(exact, table[k, 0], c)
        s = np.where(exact, table[k, 1], s)
    return c, s


def rotation(theta):
    """Rotation matrices R(theta).

    Parameters
    ----------
    theta : (...,) float array, radians

    Returns
    -------
    R : (..., 2, 2) float array, ``R @ v`` rotates ``v`` counter-clockwise by ``theta``

    Examples
    --------
    >>> rotation(0.0)
    array([[ 1., -0.],
           [ 0.,  1.]])
    """
    c, s = cos_sin(theta)
    return np.stack([np.stack([c, -s], axis=-1), np.stack([s, c], axis=-1)], axis=-2)


def _rotate_cs(c, s, v):
    """``R v`` for a rotation given by its cosine and sine (broadcast against ``v[..., 0]``)."""
    x, y = v[..., 0], v[..., 1]
    return np.stack([c * x - s * y, s * x + c * y], axis=-1)


def rotate(theta, vectors):
    """Rotate vectors (velocities) by ``theta``: ``R(theta) v``.

    Parameters
    ----------
    theta : float or (...,) float array broadcastable against ``vectors[..., 0]``
    vectors : (..., 2) float array

    Returns
    -------
    (..., 2) float array, same frame convention as ``apply`` without the translation.

    Examples
    --------
    >>> np.round(rotate(np.pi / 2, [1.0, 0.0]), 12)
    array([0., 1.])
    """
    c, s = cos_sin(theta)
    vectors = as_float_array(vectors, "vectors", last_dim=2)
    return _rotate_cs(c, s, vectors)


def apply(theta, translation, points):
    """Apply the rigid motion ``T(p) = R(theta) p + translation`` to points.

    Parameters
    ----------
    theta : float or (...,) float array broadcastable against ``points[..., 0]``
    translation : (2,) or (..., 2) float array broadcastable against ``points``
    points : (..., 2) float array

    Returns
    -------
    (..., 2) float array, the moved points
    """
    translation = as_float_array(translation, "translation", last_dim=2)
    return rotate(theta, points) + translation


@dataclass(frozen=True)
class SE2:
    """A planar rigid motion stored as ``(cos, sin, translation)``.

    Compose with ``@`` (``(a @ b)(p) == a(b(p))``), invert with :meth:`inverse`.
    ``SE2.quarter_turn(k, t)`` has exact cosine and sine in {-1, 0, 1}, so its integer ``k`` is
    kept exactly (:attr:`quarter`), also through ``@``, :meth:`inverse` and :attr:`theta`
    (which :func:`quarter_turns` maps back to ``k``).

    Examples
    --------
    >>> T = SE2.quarter_turn(1, [0.5, 0.0])
    >>> T.apply([1.0, 0.0])
    array([0.5, 1. ])
    >>> (T.inverse() @ T).apply([0.25, -2.0])
    array([ 0.25, -2.  ])
    """

    cos: float
    sin: float
    translation: tuple[float, float] = (0.0, 0.0)

    @classmethod
    def from_angle(cls, theta: float, translation=(0.0, 0.0)) -> SE2:
        """Rotation by ``theta`` radians followed by ``translation`` (2,)."""
        c, s = cos_sin(float(as_float_array(theta, "theta")))
        t = as_float_array(translation, "translation", last_dim=2)
        return cls(float(c), float(s), (float(t[0]), float(t[1])))

    @classmethod
    def quarter_turn(cls, k: int, translation=(0.0, 0.0)) -> SE2:
        """Rotation by ``k * 90`` degrees (``k`` an integer) with exact cosine and sine."""
        c, s = _QUARTER_COS_SIN[check_int(k, "k") % 4]
        t = as_float_array(translation, "translation", last_dim=2)
        return cls(c, s, (float(t[0]), float(t[1])))

    @property
    def quarter(self) -> int | None:
        """``k`` in {0, 1, 2, 3} when this is an exact quarter turn (``cos, sin`` in {-1, 0, 1}),
        else None."""
        pair = (self.cos, self.sin)
        return _QUARTER_COS_SIN.index(pair) if pair in _QUARTER_COS_SIN else None

    @property
    def theta(self) -> float:
        """The rotation angle in (-pi, pi]; for a quarter turn the float64 nearest to
        ``k * pi / 2``, which :func:`quarter_turns` maps back to ``k`` exactly."""
        return float(np.arctan2(self.sin, self.cos))

    def apply(self, points) -> np.ndarray:
        """``R p + t`` for points ``(..., 2)``."""
        points = as_float_array(points, "points", last_dim=2)
        return _rotate_cs(self.cos, self.sin, points) + np.asarray(self.translation)

    def rotate(self, vectors) -> np.ndarray:
        """``R v`` for vectors (velocities) ``(..., 2)``."""
        vectors = as_float_array(vectors, "vectors", last_dim=2)
        return _rotate_cs(self.cos, self.sin, vectors)

    def inverse(self) -> SE2:
        """The inverse motion: ``T.inverse().apply(T.apply(p)) == p`` up to rounding."""
        c, s = self.cos, -self.sin
        tx, ty = self.translation
        return SE2(c, s, (-(c * tx - s * ty), -(s * tx + c * ty)))

    def __matmul__(self, other: SE2) -> SE2:
        c = self.cos * other.cos - self.sin * other.sin
        s = self.sin * other.cos + self.cos * other.sin
        t = self.apply(np.asarray(other.translation))
        return SE2(float(c), float(s), (float(t[0]), float(t[1])))
