"""Planar rigid motions SE(2).

A transform ``T = (theta, translation)`` acts on points as ``T(p) = R(theta) p + translation``
(Eq. (9) of docs/method.md) and on velocities as ``R(theta) v``: velocities rotate, never translate.

Functions take the angle; :class:`SE2` stores ``(cos, sin)`` instead, so that quarter turns
(:meth:`SE2.quarter_turn`) are exact in floating point, which the bit-exact equivariance tests use.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bfref._validate import as_float_array

__all__ = ["rotation", "apply", "rotate", "SE2"]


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
    theta = as_float_array(theta, "theta")
    c, s = np.cos(theta), np.sin(theta)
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
    theta = as_float_array(theta, "theta")
    vectors = as_float_array(vectors, "vectors", last_dim=2)
    return _rotate_cs(np.cos(theta), np.sin(theta), vectors)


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
    ``SE2.quarter_turn(k, t)`` has exact cosine and sine in {-1, 0, 1}.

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
        theta = float(as_float_array(theta, "theta"))
        t = as_float_array(translation, "translation", last_dim=2)
        return cls(float(np.cos(theta)), float(np.sin(theta)), (float(t[0]), float(t[1])))

    @classmethod
    def quarter_turn(cls, k: int, translation=(0.0, 0.0)) -> SE2:
        """Rotation by ``k * 90`` degrees with exact cosine and sine."""
        c, s = [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)][int(k) % 4]
        t = as_float_array(translation, "translation", last_dim=2)
        return cls(c, s, (float(t[0]), float(t[1])))

    @property
    def theta(self) -> float:
        """The rotation angle in (-pi, pi]."""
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
