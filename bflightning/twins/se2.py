"""Planar rigid motions SE(2), torch twin of :mod:`bfref.se2`.

``T(p) = R(theta) p + translation`` on points, ``R(theta) v`` on velocities (Eq. (9) of
docs/method.md). Functions keep the dtype and device of their tensor inputs (arrays that are not
tensors become float64). Quarter-turn angles are exact as in bfref (see
:func:`bfref.se2.quarter_turns`): in a tensor's own dtype, an angle equal to ``j * (pi / 2)``
rounded to that dtype has cosine and sine exactly 0 and +-1.

Mirrors bfref.se2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from bflightning.twins._validate import as_float_tensor
from bfref import se2 as _ref

__all__ = ["rotation", "apply", "rotate", "quarter_turns", "cos_sin", "SE2"]

_QUARTER_COS_SIN = ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))


def quarter_turns(theta) -> int | None:
    """The number ``k`` in {0, 1, 2, 3} of quarter turns that the angle ``theta`` is, or None.

    Mirrors bfref.se2.quarter_turns; ``theta`` a Python float (float64) or a one-element tensor,
    compared in its own dtype as in :func:`cos_sin`.
    """
    if not isinstance(theta, torch.Tensor):
        return _ref.quarter_turns(theta)
    t = as_float_tensor(theta, "theta").reshape(())
    half_pi = torch.tensor(np.pi / 2, dtype=t.dtype, device=t.device)
    j = int(torch.round(t / half_pi))
    return j % 4 if abs(j) <= 4 and bool(j * half_pi == t) else None


def cos_sin(theta):
    """``(cos(theta), sin(theta))``, exact (0 and +-1) for quarter-turn angles.

    Mirrors bfref.se2.cos_sin; an angle is a quarter turn when it equals ``j * (pi / 2)``
    (``|j| <= 4``) computed in its own dtype.

    Parameters
    ----------
    theta : (...,) float tensor, radians

    Returns
    -------
    c, s : (...,) tensors, dtype and device of ``theta``
    """
    theta = as_float_tensor(theta, "theta")
    c, s = torch.cos(theta), torch.sin(theta)
    half_pi = torch.tensor(np.pi / 2, dtype=theta.dtype, device=theta.device)
    j = torch.round(theta / half_pi)
    exact = (j.abs() <= 4) & (j * half_pi == theta)
    if bool(exact.any()):
        k = torch.where(exact, j, torch.zeros_like(j)).to(torch.int64) % 4
        table = torch.tensor(_QUARTER_COS_SIN, dtype=theta.dtype, device=theta.device)
        c = torch.where(exact, table[k, 0], c)
        s = torch.where(exact, table[k, 1], s)
    return c, s


def rotation(theta):
    """Rotation matrices R(theta).

    Mirrors bfref.se2.rotation.

    Parameters
    ----------
    theta : (...,) float tensor, radians

    Returns
    -------
    R : (..., 2, 2) tensor, dtype and device of ``theta``
    """
    c, s = cos_sin(theta)
    return torch.stack([torch.stack([c, -s], dim=-1), torch.stack([s, c], dim=-1)], dim=-2)


def _rotate_cs(c, s, v):
    x, y = v[..., 0], v[..., 1]
    return torch.stack([c * x - s * y, s * x + c * y], dim=-1)


def rotate(theta, vectors):
    """Rotate vectors (velocities) by ``theta``: ``R(theta) v``.

    Mirrors bfref.se2.rotate; ``theta`` is cast to the dtype and device of ``vectors``.

    Parameters
    ----------
    theta : float or (...,) tensor broadcastable against ``vectors[..., 0]``
    vectors : (..., 2) tensor

    Returns
    -------
    (..., 2) tensor
    """
    vectors = as_float_tensor(vectors, "vectors", last_dim=2)
    theta = as_float_tensor(theta, "theta", dtype=vectors.dtype, device=vectors.device)
    return _rotate_cs(*cos_sin(theta), vectors)


def apply(theta, translation, points):
    """Apply ``T(p) = R(theta) p + translation`` to points.

    Mirrors bfref.se2.apply; ``theta`` and ``translation`` take the dtype/device of ``points``.

    Parameters
    ----------
    theta : float or (...,) tensor broadcastable against ``points[..., 0]``
    translation : (2,) or (..., 2) tensor broadcastable against ``points``
    points : (..., 2) tensor

    Returns
    -------
    (..., 2) tensor, the moved points
    """
    points = as_float_tensor(points, "points", last_dim=2)
    translation = as_float_tensor(
        translation, "translation", last_dim=2, dtype=points.dtype, device=points.device
    )
    return rotate(theta, points) + translation


@dataclass(frozen=True)
class SE2:
    """A planar rigid motion stored as ``(cos, sin, translation)`` (Python floats).

    Mirrors bfref.se2.SE2; :meth:`apply` and :meth:`rotate` take and return tensors (dtype and
    device of the input). :meth:`to_bfref` / :meth:`from_bfref` convert exactly.
    """

    cos: float
    sin: float
    translation: tuple[float, float] = (0.0, 0.0)

    @classmethod
    def from_angle(cls, theta: float, translation=(0.0, 0.0)) -> SE2:
        """Mirrors bfref.se2.SE2.from_angle (quarter-turn angles exact)."""
        c, s = _ref.cos_sin(float(theta))
        t = np.asarray(translation, dtype=np.float64).reshape(2)
        return cls(float(c), float(s), (float(t[0]), float(t[1])))

    @classmethod
    def quarter_turn(cls, k: int, translation=(0.0, 0.0)) -> SE2:
        """Rotation by ``k * 90`` degrees (``k`` an integer) with exact cosine and sine."""
        ref = _ref.SE2.quarter_turn(k, translation)
        return cls(ref.cos, ref.sin, ref.translation)

    @property
    def quarter(self) -> int | None:
        """Mirrors bfref.se2.SE2.quarter: ``k`` for an exact quarter turn, else None."""
        pair = (self.cos, self.sin)
        return _QUARTER_COS_SIN.index(pair) if pair in _QUARTER_COS_SIN else None

    @classmethod
    def from_bfref(cls, T) -> SE2:
        return cls(float(T.cos), float(T.sin), (float(T.translation[0]), float(T.translation[1])))

    def to_bfref(self):
        return _ref.SE2(self.cos, self.sin, self.translation)

    @property
    def theta(self) -> float:
        """The rotation angle in (-pi, pi]."""
        return float(np.arctan2(self.sin, self.cos))

    def apply(self, points) -> torch.Tensor:
        """``R p + t`` for points ``(..., 2)``."""
        points = as_float_tensor(points, "points", last_dim=2)
        t = torch.tensor(self.translation, dtype=points.dtype, device=points.device)
        return _rotate_cs(self.cos, self.sin, points) + t

    def rotate(self, vectors) -> torch.Tensor:
        """``R v`` for vectors (velocities) ``(..., 2)``."""
        vectors = as_float_tensor(vectors, "vectors", last_dim=2)
        return _rotate_cs(self.cos, self.sin, vectors)

    def inverse(self) -> SE2:
        c, s = self.cos, -self.sin
        tx, ty = self.translation
        return SE2(c, s, (-(c * tx - s * ty), -(s * tx + c * ty)))

    def __matmul__(self, other: SE2) -> SE2:
        c = self.cos * other.cos - self.sin * other.sin
        s = self.sin * other.cos + self.cos * other.sin
        ox, oy = other.translation
        tx = self.cos * ox - self.sin * oy + self.translation[0]
        ty = self.sin * ox + self.cos * oy + self.translation[1]
        return SE2(float(c), float(s), (float(tx), float(ty)))
