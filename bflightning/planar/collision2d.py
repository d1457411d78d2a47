"""FCL collision checking of a point mass in a planar :class:`bfref.scene.Scene2D`.

The scene is lifted to 3D: a circle is a z-aligned cylinder, an oriented box a z-aligned box, and
the workspace boundary four thick wall boxes around the workspace rectangle; the point mass is a
sphere of radius ``margin`` in the plane ``z = 0``. A point is occupied when that sphere touches
an obstacle or a wall, which is ``Scene2D.occupied(p, margin)`` (``signed_distance < margin``)
except on the boundary ``signed_distance == margin`` itself (FCL counts touching as contact).

This is the checker used for data generation (OMPL validity checks and the dense re-check of
expert trajectories); ``bfref`` stays the analytic specification it is tested against.
"""

from __future__ import annotations

import numpy as np

from bfref.metrics import DEFAULT_CHECKS_PER_SEGMENT, DEFAULT_MARGIN, dense_points
from bfref.scene import Scene2D

__all__ = ["FCLChecker2D", "DEFAULT_WALL_THICKNESS"]

#: Thickness of each workspace wall, in units of the workspace's larger half size. A point
#: farther than this beyond the workspace is not seen by the walls; ``occupied`` still reports
#: it occupied through an exact containment test of the (wall-extended) region.
DEFAULT_WALL_THICKNESS = 100.0

_HEIGHT = 1.0  # z-extent of the lifted obstacles; the query sphere sits at z = 0


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class FCLChecker2D:
    """Point-mass collision checker of one scene, backed by an FCL broad-phase manager.

    Parameters
    ----------
    scene : Scene2D, world frame
    margin : float > 0, default 0.01, the point mass's radius (the benchmark's margin)
    wall_thickness : float > 0, default 100, in units of the workspace's larger half size

    Examples
    --------
    >>> chk = FCLChecker2D(Scene2D([[0.0, 0.0, 0.3]], np.zeros((0, 5))), margin=0.01)
    >>> chk.occupied([[0.0, 0.0], [0.5, 0.0], [0.995, 0.0], [1.5, 0.0]])
    array([ True, False,  True,  True])
    """

    def __init__(
        self,
        scene: Scene2D,
        margin: float = DEFAULT_MARGIN,
        *,
        wall_thickness: float = DEFAULT_WALL_THICKNESS,
    ):
        import fcl  # optional heavy dependency (python-fcl): loaded when a checker runs

        margin = float(margin)
        if not (np.isfinite(margin) and margin > 0):
            raise ValueError(
                f"margin must be a finite number > 0 (the point mass's radius), got {margin}"
            )
        if not (np.isfinite(wall_thickness) and wall_thickness > 0):
            raise ValueError(f"wall_thickness must be a finite number > 0, got {wall_thickness}")
        self.scene = scene
        self.margin = margin
        self._fcl = fcl
        objects = []
        for cx, cy, r in scene.circles:
            objects.append(
                fcl.CollisionObject(
                    fcl.Cylinder(float(r), _HEIGHT), fcl.Transform(np.array([cx, cy, 0.0]))
                )
            )
        for cx, cy, hw, hh, ang in scene.boxes:
            objects.append(
                fcl.CollisionObject(
                    fcl.Box(2.0 * hw, 2.0 * hh, _HEIGHT),
                    fcl.Transform(_rot_z(ang), np.array([cx, cy, 0.0])),
                )
            )
        cx, cy, hw, hh, ang = scene.workspace
        t = float(wall_thickness) * max(hw, hh)
        R = _rot_z(ang)
        # (centre in the workspace frame, half sizes): right, left, top, bottom; each wall
        # overlaps the corners so that the region outside the workspace is fully covered.
        walls = [
            ((hw + t, 0.0), (t, hh + 2 * t)),
            ((-hw - t, 0.0), (t, hh + 2 * t)),
            ((0.0, hh + t), (hw + 2 * t, t)),
            ((0.0, -hh - t), (hw + 2 * t, t)),
        ]
        for (lx, ly), (whw, whh) in walls:
            centre = np.array([cx, cy, 0.0]) + R @ np.array([lx, ly, 0.0])
            objects.append(
                fcl.CollisionObject(
                    fcl.Box(2.0 * whw, 2.0 * whh, _HEIGHT), fcl.Transform(R, centre)
                )
            )
        self._objects = objects  # keep the geometries alive
        self._manager = fcl.DynamicAABBTreeCollisionManager()
        self._manager.registerObjects(objects)
        self._manager.setup()
        self._sphere = fcl.CollisionObject(fcl.Sphere(margin), fcl.Transform(np.zeros(3)))
        self._request = fcl.CollisionRequest()
        self._p = np.zeros(3)
        self._pc = np.zeros(3)
        self._R = np.zeros((3, 3))
        self._R[2, 0] = -1.0
        self._identity = fcl.Transform()
        # exact outer bound of the walls, for points beyond them
        self._outer = np.array([cx, cy, hw + 2 * t, hh + 2 * t, ang])

    def is_free(self, x: float, y: float) -> bool:
        """``True`` when the point ``(x, y)`` (world frame) is collision-free, as a Python bool
        (what OMPL's validity callable must return)."""
        p = self._p
        p[0] = x
        p[1] = y
        self._sphere.setTranslation(p)
        data = self._fcl.CollisionData(request=self._request)
        self._manager.collide(self._sphere, data, self._fcl.defaultCollisionCallback)
        return not data.result.is_collision

    def segment_free(self, a, b) -> bool:
        """``True`` when the straight motion from ``a`` to ``b`` (world frame) keeps the point
        mass collision-free: one FCL query of the swept disc, a capsule of radius ``margin``
        lying in the plane (FCL's GJK tolerance, about 1e-6, applies; the expert pipeline
        re-checks its final trajectories point by point)."""
        fcl = self._fcl
        ax, ay = float(a[0]), float(a[1])
        dx, dy = float(b[0]) - ax, float(b[1]) - ay
        length = float(np.hypot(dx, dy))
        if length < 1e-12:
            return self.is_free(ax, ay)
        c, s = dx / length, dy / length
        # rotation taking the capsule's z axis to the segment direction (c, s, 0)
        R, p = self._R, self._pc
        R[0, 1], R[0, 2], R[1, 1], R[1, 2] = -s, c, c, s
        p[0], p[1] = ax + 0.5 * dx, ay + 0.5 * dy
        obj = fcl.CollisionObject(fcl.Capsule(self.margin, length), self._identity)
        obj.setRotation(R)
        obj.setTranslation(p)
        data = fcl.CollisionData(request=self._request)
        self._manager.collide(obj, data, fcl.defaultCollisionCallback)
        return not data.result.is_collision

    def occupied(self, points) -> np.ndarray:
        """FCL twin of ``Scene2D.occupied(points, margin)``.

        Parameters
        ----------
        points : (..., 2) float array, world frame

        Returns
        -------
        (...,) bool array
        """
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim == 0 or pts.shape[-1] != 2:
            raise ValueError(f"points must have a last dimension of size 2, got shape {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("points contains NaN or inf")
        flat = pts.reshape(-1, 2)
        free = self.is_free
        out = np.fromiter((not free(x, y) for x, y in flat.tolist()), dtype=bool, count=len(flat))
        cx, cy, hw, hh, ang = self._outer
        c, s = np.cos(ang), np.sin(ang)
        dx, dy = flat[:, 0] - cx, flat[:, 1] - cy
        beyond = (np.abs(c * dx + s * dy) >= hw) | (np.abs(c * dy - s * dx) >= hh)
        return (out | beyond).reshape(pts.shape[:-1])

    def trajectories_free(
        self, trajectories, checks_per_segment: int = DEFAULT_CHECKS_PER_SEGMENT
    ) -> np.ndarray:
        """Dense collision check of polylines: waypoints plus ``checks_per_segment`` interior
        points per segment (:func:`bfref.metrics.dense_points`).

        Parameters
        ----------
        trajectories : (K, N, 2) float array, world frame
        checks_per_segment : int >= 0, default 5

        Returns
        -------
        free : (K,) bool array, ``True`` when no checked point is occupied
        """
        x = np.asarray(trajectories, dtype=np.float64)
        if x.ndim != 3 or x.shape[-1] != 2:
            raise ValueError(f"trajectories must have shape (K, N, 2), got {x.shape}")
        pts = dense_points(x, checks_per_segment)
        out = np.empty(len(x), dtype=bool)
        for k, traj in enumerate(pts):
            out[k] = self.segment_free_points(traj)
        return out

    def segment_free_points(self, points) -> bool:
        """``True`` when every point of ``(P, 2)`` is free (stops at the first collision)."""
        free = self.is_free
        for x, y in np.asarray(points, dtype=np.float64).tolist():
            if not free(x, y):
                return False
        return True
