"""Planar scenes of circles and oriented boxes, with exact signed distances and canonical maps.

Geometry is analytic, so occupancy is sampled from the geometry itself, never from a raster:
the canonical map of a moved scene and task is the same array (Sec. 4 of docs/method.md).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import numpy as np

from bfref import canon, se2
from bfref._validate import as_float_array, check_number

__all__ = ["Scene2D", "SignedDistance", "canonical_grid", "sample_canonical_map",
           "DEFAULT_MAP_SIZE", "DEFAULT_MAP_RESOLUTION"]

#: Side of the square canonical map window (world units) and its number of cells per side.
DEFAULT_MAP_SIZE = 3.0
DEFAULT_MAP_RESOLUTION = 64

_UNIT_SQUARE = np.array([0.0, 0.0, 1.0, 1.0, 0.0])


def _box_signed_distance(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Signed distance of points ``(P, 2)`` to oriented boxes ``(k, 5)``: ``(P, k)``."""
    c, s = np.cos(boxes[:, 4]), np.sin(boxes[:, 4])
    dx = points[:, None, 0] - boxes[None, :, 0]
    dy = points[:, None, 1] - boxes[None, :, 1]
    qx = np.abs(c * dx + s * dy) - boxes[None, :, 2]
    qy = np.abs(c * dy - s * dx) - boxes[None, :, 3]
    outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))
    inside = np.minimum(np.maximum(qx, qy), 0.0)
    return outside + inside


def _box_signed_distance_and_gradient(points: np.ndarray, boxes: np.ndarray):
    """Signed distance of each point ``(P, 2)`` to its own oriented box ``(P, 5)``, and its
    gradient: ``(P,)`` and ``(P, 2)``, world frame.

    In the box frame ``l = R(-angle) (p - centre)``, ``q = |l| - half``. Outside (``max(q) > 0``)
    the distance is ``||max(q, 0)||`` with gradient ``sign(l) * max(q, 0) / ||max(q, 0)||``;
    inside it is ``max(q)`` with gradient ``sign(l)`` along the axis of the larger ``q`` (the first
    axis on a tie). ``sign(0)`` is taken as +1, so the gradient is a unit vector everywhere.
    """
    c, s = np.cos(boxes[:, 4]), np.sin(boxes[:, 4])
    dx = points[:, 0] - boxes[:, 0]
    dy = points[:, 1] - boxes[:, 1]
    lx, ly = c * dx + s * dy, c * dy - s * dx
    sx, sy = np.where(lx >= 0.0, 1.0, -1.0), np.where(ly >= 0.0, 1.0, -1.0)
    qx, qy = np.abs(lx) - boxes[:, 2], np.abs(ly) - boxes[:, 3]
    ox, oy = np.maximum(qx, 0.0), np.maximum(qy, 0.0)
    outside = np.hypot(ox, oy)
    is_out = outside > 0.0
    safe = np.where(is_out, outside, 1.0)
    x_axis = qx >= qy
    gx = np.where(is_out, sx * ox / safe, np.where(x_axis, sx, 0.0))
    gy = np.where(is_out, sy * oy / safe, np.where(x_axis, 0.0, sy))
    sd = outside + np.minimum(np.maximum(qx, qy), 0.0)
    return sd, np.stack([c * gx - s * gy, s * gx + c * gy], axis=-1)


class SignedDistance(NamedTuple):
    """The scene's signed distance at points and its gradient.

    Fields
    ------
    distance : (...,) float array, negative inside an obstacle or outside the workspace
    gradient : (..., 2) float array, world frame, d distance / d point (a unit vector)
    """

    distance: np.ndarray
    gradient: np.ndarray


def canonical_grid(start, goal, *, size: float = DEFAULT_MAP_SIZE,
                   resolution: int = DEFAULT_MAP_RESOLUTION):
    """Cell centres of the canonical map window, in the canonical frame.

    The window is a square of side ``size`` centred on the start-goal midpoint
    ``(||goal - start|| / 2, 0)``; row ``i`` is canonical ``y`` (ascending), column ``j`` is
    canonical ``x`` (ascending), so rows ``i`` and ``H - 1 - i`` are exact mirror images across
    the canonical x-axis.

    Parameters
    ----------
    start, goal : (2,) float arrays, world frame
    size : float > 0, default 3.0
    resolution : int >= 1, default 64 (``H = W = resolution``)

    Returns
    -------
    grid_canon : (H, W, 2) float array, canonical frame
    """
    if not (np.isfinite(size) and size > 0):
        raise ValueError(f"size must be a finite number > 0, got {size}")
    if isinstance(resolution, bool) or int(resolution) != resolution or resolution < 1:
        raise ValueError(f"resolution must be an integer >= 1, got {resolution!r}")
    resolution = int(resolution)
    g = canon.goal_canon(start, goal)
    if g.ndim != 1:
        raise ValueError(f"canonical_grid takes one task: start/goal of shape (2,), got {g.shape}")
    h = size / resolution
    offsets = ((np.arange(resolution) + 0.5) - resolution / 2) * h
    xs = 0.5 * g[0] + offsets
    ys = offsets
    X, Y = np.meshgrid(xs, ys, indexing="xy")
    return np.stack([X, Y], axis=-1)


class Scene2D:
    """A planar scene: circles and oriented boxes inside a (possibly moved) rectangular workspace.

    Parameters
    ----------
    circles : (m, 3) float array, rows ``[cx, cy, r]``, world frame, ``r > 0``
    boxes : (k, 5) float array, rows ``[cx, cy, half_w, half_h, angle]``, world frame
    workspace : (5,) float array, a box of the same form; default the square [-1, 1]^2

    Examples
    --------
    >>> scene = Scene2D([[0.0, 0.0, 0.5]], np.zeros((0, 5)))
    >>> scene.signed_distance([[0.0, 0.0], [0.75, 0.0], [2.0, 0.0]])
    array([-0.5 ,  0.25, -1.  ])
    """

    def __init__(self, circles, boxes, workspace=None):
        circles = as_float_array(np.reshape(circles, (-1, 3)) if np.size(circles) == 0 else circles,
                                 "circles")
        boxes = as_float_array(np.reshape(boxes, (-1, 5)) if np.size(boxes) == 0 else boxes,
                               "boxes")
        if circles.ndim != 2 or circles.shape[1] != 3:
            raise ValueError(
                f"circles must have shape (m, 3) rows [cx, cy, r], got {circles.shape}")
        if boxes.ndim != 2 or boxes.shape[1] != 5:
            raise ValueError(f"boxes must have shape (k, 5) rows [cx, cy, half_w, half_h, angle], "
                             f"got {boxes.shape}")
        if np.any(circles[:, 2] <= 0):
            raise ValueError("circle radii must be > 0")
        if np.any(boxes[:, 2:4] <= 0):
            raise ValueError("box half sizes must be > 0")
        workspace = _UNIT_SQUARE if workspace is None else as_float_array(workspace, "workspace")
        if workspace.shape != (5,) or np.any(workspace[2:4] <= 0):
            raise ValueError(
                "workspace must be (5,) [cx, cy, half_w, half_h, angle] with half sizes > 0")
        self.circles = circles.copy()
        self.boxes = boxes.copy()
        self.workspace = workspace.copy()
        for a in (self.circles, self.boxes, self.workspace):
            a.setflags(write=False)

    # -- geometry ------------------------------------------------------------------------------
    def signed_distance(self, points):
        """Distance to the nearest obstacle or workspace wall, world frame.

        Negative inside an obstacle or outside the workspace.

        Parameters
        ----------
        points : (..., 2) float array, world frame

        Returns
        -------
        sd : (...,) float array
        """
        points = as_float_array(points, "points", last_dim=2)
        P = points.reshape(-1, 2)
        sd = -_box_signed_distance(P, self.workspace[None, :])[:, 0]
        if len(self.circles):
            dc = np.hypot(P[:, None, 0] - self.circles[None, :, 0],
                          P[:, None, 1] - self.circles[None, :, 1]) - self.circles[None, :, 2]
            sd = np.minimum(sd, dc.min(axis=1))
        if len(self.boxes):
            sd = np.minimum(sd, _box_signed_distance(P, self.boxes).min(axis=1))
        return sd.reshape(points.shape[:-1])

    def signed_distance_and_gradient(self, points) -> SignedDistance:
        """:meth:`signed_distance` and its exact analytic gradient, world frame.

        The scene's distance is the minimum of the wall term (minus the workspace box's signed
        distance), the circles' ``||p - c|| - r`` and the boxes' signed distances; its gradient
        is that of the minimising term (the first one on a tie). Each term's gradient is a unit
        vector: ``(p - c) / ||p - c||`` for a circle (``(1, 0)`` at its exact centre) and, for a
        box, the outward normal of the nearest face or the direction from the nearest corner
        (see ``_box_signed_distance_and_gradient``). The distance is not differentiable on the
        medial axes (equidistant from two faces or obstacles) and at centres: there one of the
        one-sided gradients is returned. ``distance`` equals :meth:`signed_distance` exactly.

        Parameters
        ----------
        points : (..., 2) float array, world frame

        Returns
        -------
        SignedDistance
            ``distance (...,)`` and ``gradient (..., 2)``, world frame

        Examples
        --------
        >>> scene = Scene2D([[0.0, 0.0, 0.5]], [[0.5, 0.5, 0.1, 0.1, 0.0]])
        >>> sd = scene.signed_distance_and_gradient([[0.0, -0.7], [0.5, 0.65], [0.95, 0.0]])
        >>> sd.distance
        array([0.2 , 0.05, 0.05])
        >>> sd.gradient                   # away from the circle, the box's top face, the wall
        array([[ 0., -1.],
               [ 0.,  1.],
               [-1., -0.]])
        """
        points = as_float_array(points, "points", last_dim=2)
        P = points.reshape(-1, 2)
        rows = np.arange(len(P))
        ws = np.broadcast_to(self.workspace, (len(P), 5))
        ws_sd, ws_grad = _box_signed_distance_and_gradient(P, ws)
        sd, grad = -ws_sd, -ws_grad
        if len(self.circles):
            vx = P[:, None, 0] - self.circles[None, :, 0]
            vy = P[:, None, 1] - self.circles[None, :, 1]
            norm = np.hypot(vx, vy)
            dc = norm - self.circles[None, :, 2]
            j = dc.argmin(axis=1)
            d, n = dc[rows, j], norm[rows, j]
            at_centre = n == 0.0
            safe = np.where(at_centre, 1.0, n)
            g = np.stack([np.where(at_centre, 1.0, vx[rows, j] / safe),
                          np.where(at_centre, 0.0, vy[rows, j] / safe)], axis=-1)
            closer = d < sd
            sd, grad = np.where(closer, d, sd), np.where(closer[:, None], g, grad)
        if len(self.boxes):
            j = _box_signed_distance(P, self.boxes).argmin(axis=1)
            d, g = _box_signed_distance_and_gradient(P, self.boxes[j])
            closer = d < sd
            sd, grad = np.where(closer, d, sd), np.where(closer[:, None], g, grad)
        return SignedDistance(sd.reshape(points.shape[:-1]), grad.reshape(points.shape))

    def term_distances_and_gradients(self, points) -> SignedDistance:
        """The terms whose minimum is :meth:`signed_distance`, each with its exact gradient.

        Term 0 is the wall (minus the workspace box's signed distance), then one term per circle
        (``||p - c|| - r``), then one per box, in the scene's order; gradients as in
        :meth:`signed_distance_and_gradient`. ``distance.min(axis=-1)`` equals
        :meth:`signed_distance` exactly.

        Parameters
        ----------
        points : (..., 2) float array, world frame

        Returns
        -------
        SignedDistance
            ``distance (..., T)`` and ``gradient (..., T, 2)``, world frame, ``T = 1 +
            len(circles) + len(boxes)``

        Examples
        --------
        >>> scene = Scene2D([[0.0, 0.0, 0.5]], [[0.5, 0.5, 0.1, 0.1, 0.0]])
        >>> scene.term_distances_and_gradients([[0.0, -0.7]]).distance
        array([[0.3       , 0.2       , 1.17046999]])
        """
        points = as_float_array(points, "points", last_dim=2)
        P = points.reshape(-1, 2)
        ws_sd, ws_grad = _box_signed_distance_and_gradient(P, np.broadcast_to(self.workspace,
                                                                              (len(P), 5)))
        ds, gs = [-ws_sd[:, None]], [-ws_grad[:, None]]
        if len(self.circles):
            vx = P[:, None, 0] - self.circles[None, :, 0]
            vy = P[:, None, 1] - self.circles[None, :, 1]
            norm = np.hypot(vx, vy)
            at_centre = norm == 0.0
            safe = np.where(at_centre, 1.0, norm)
            ds.append(norm - self.circles[None, :, 2])
            gs.append(np.stack([np.where(at_centre, 1.0, vx / safe),
                                np.where(at_centre, 0.0, vy / safe)], axis=-1))
        if len(self.boxes):
            m = len(self.boxes)
            d, g = _box_signed_distance_and_gradient(np.repeat(P, m, axis=0),
                                                     np.tile(self.boxes, (len(P), 1)))
            ds.append(d.reshape(len(P), m))
            gs.append(g.reshape(len(P), m, 2))
        T = sum(d.shape[1] for d in ds)
        return SignedDistance(np.concatenate(ds, axis=1).reshape(points.shape[:-1] + (T,)),
                              np.concatenate(gs, axis=1).reshape(points.shape[:-1] + (T, 2)))

    def occupied(self, points, margin: float = 0.0):
        """``signed_distance(points) < margin``: inside an obstacle inflated by ``margin``, or
        closer than ``margin`` to (or beyond) the workspace boundary.

        Parameters
        ----------
        points : (..., 2) float array, world frame
        margin : finite float, default 0 (a point robot); the point mass's radius in the
            benchmark. NaN or inf raise ``ValueError`` (NaN would mark every point free).

        Returns
        -------
        (...,) bool array
        """
        return self.signed_distance(points) < check_number(margin, "margin")

    def transformed(self, theta, translation):
        """The scene moved by ``T(p) = R(theta) p + translation``, workspace included.

        A quarter turn (``theta`` one of the angles of :func:`bfref.se2.quarter_turns`, e.g.
        ``SE2.quarter_turn(k).theta``) is applied exactly: centres are permuted and negated with
        exact cosine and sine, and a box keeps its angle with its half sizes swapped for an odd
        ``k`` (the same box; adding ``pi / 2`` to the angle would round). With no translation the
        moved scene's signed distance at ``R p`` is then bit-identical to the original's at ``p``.

        Parameters
        ----------
        theta : float, radians
        translation : (2,) float array

        Returns
        -------
        Scene2D
        """
        theta = float(as_float_array(theta, "theta"))
        translation = as_float_array(translation, "translation", last_dim=2)
        k = se2.quarter_turns(theta)

        def move(rows):
            out = rows.copy()
            out[:, :2] = se2.apply(theta, translation, rows[:, :2])
            if out.shape[1] == 5:  # boxes: turn the box itself
                if k is None:
                    out[:, 4] += theta
                elif k % 2:
                    out[:, [2, 3]] = out[:, [3, 2]]
            return out

        return Scene2D(move(self.circles), move(self.boxes), move(self.workspace[None, :])[0])

    # -- canonical maps ------------------------------------------------------------------------
    def canonical_signed_distance(self, start, goal, *, size: float = DEFAULT_MAP_SIZE,
                                  resolution: int = DEFAULT_MAP_RESOLUTION):
        """Signed distance sampled at the canonical grid's cell centres mapped to the world.

        Returns
        -------
        sdf_canon : (H, W) float array, row = canonical y, column = canonical x (see
        :func:`canonical_grid`)
        """
        grid = canonical_grid(start, goal, size=size, resolution=resolution)
        return self.signed_distance(canon.decanonicalize(grid, start, goal))

    def canonical_sdf_gradient(self, start, goal, *, size: float = DEFAULT_MAP_SIZE,
                               resolution: int = DEFAULT_MAP_RESOLUTION):
        """Analytic gradient of the signed distance at the canonical grid's cell centres, in the
        canonical frame: ``R(-theta) grad sd(world_from_canon(p_canon))``.

        The gradient is :meth:`signed_distance_and_gradient`'s (exact, a unit vector; one of the
        one-sided gradients on a medial axis), evaluated at the grid's world points and rotated
        into the task's canonical frame, so that the map of a moved scene and task is the same
        array (the map channels ``"sdf_dx"``, ``"sdf_dy"`` of the network).

        Parameters
        ----------
        start, goal : (2,) float arrays, world frame
        size : float, default 3.0; resolution : int, default 64

        Returns
        -------
        grad_canon : (H, W, 2) float array, canonical frame ``(d/dx_canon, d/dy_canon)``; row =
        canonical y, column = canonical x (see :func:`canonical_grid`)
        """
        grid = canonical_grid(start, goal, size=size, resolution=resolution)
        grad_world = self.signed_distance_and_gradient(
            canon.decanonicalize(grid, start, goal)).gradient
        return canon.velocity_to_canon(grad_world, start, goal)

    def canonical_occupancy(self, start, goal, *, size: float = DEFAULT_MAP_SIZE,
                            resolution: int = DEFAULT_MAP_RESOLUTION, margin: float = 0.0):
        """Occupancy in the task's canonical frame, sampled from the geometry (never a rotated
        raster). Points outside the workspace are occupied.

        Parameters
        ----------
        start, goal : (2,) float arrays, world frame
        size : float, default 3.0, side of the square window centred on the start-goal midpoint
        resolution : int, default 64
        margin : finite float, default 0

        Returns
        -------
        map_canon : (H, W) bool array, row = canonical y, column = canonical x
        """
        margin = check_number(margin, "margin")
        sdf = self.canonical_signed_distance(start, goal, size=size, resolution=resolution)
        return sdf < margin

    # -- io --------------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {"circles": self.circles.tolist(), "boxes": self.boxes.tolist(),
                "workspace": self.workspace.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> Scene2D:
        unknown = set(d) - {"circles", "boxes", "workspace"}
        if unknown:
            raise ValueError(f"unknown scene keys: {sorted(unknown)}")
        return cls(d.get("circles", np.zeros((0, 3))), d.get("boxes", np.zeros((0, 5))),
                   d.get("workspace"))

    def save(self, path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1) + "\n")

    @classmethod
    def load(cls, path) -> Scene2D:
        path = Path(path)
        try:
            d = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ValueError(f"scene file not found: {path}") from None
        except IsADirectoryError:
            raise ValueError(f"scene file {path} is a directory") from None
        except PermissionError:
            raise ValueError(f"scene file {path} is not readable (permission denied)") from None
        except UnicodeDecodeError as exc:
            raise ValueError(f"scene file {path} is not UTF-8 text (byte {exc.start})") from None
        except json.JSONDecodeError as exc:
            raise ValueError(
                f"scene file {path} is not valid JSON: {exc.msg} (line {exc.lineno})") from None
        if not isinstance(d, dict):
            raise ValueError(f"scene file {path} must hold a JSON object")
        try:
            return cls.from_dict(d)
        except ValueError as exc:
            raise ValueError(f"scene file {path}: {exc}") from None

    def __eq__(self, other) -> bool:
        return (isinstance(other, Scene2D) and np.array_equal(self.circles, other.circles)
                and np.array_equal(self.boxes, other.boxes)
                and np.array_equal(self.workspace, other.workspace))

    __hash__ = None

    def __repr__(self) -> str:
        return f"Scene2D({len(self.circles)} circles, {len(self.boxes)} boxes)"


def sample_canonical_map(map_canon, points_canon, distance, *, size: float = DEFAULT_MAP_SIZE):
    """Bilinear read of a canonical map at canonical points (border values outside the window).

    The per-waypoint map feature of the planner; the same as torch's
    ``grid_sample(..., mode="bilinear", padding_mode="border", align_corners=False)`` with
    normalised coordinates ``u = (x - distance / 2) / (size / 2)``, ``v = y / (size / 2)``.

    Parameters
    ----------
    map_canon : (H, W) or (C, H, W) float array, laid out as :func:`canonical_grid`
    points_canon : (..., 2) float array, canonical frame
    distance : float, the task's ``||goal - start||`` (the window is centred on ``(distance/2, 0)``)
    size : float, window side, default 3.0

    Returns
    -------
    (...,) or (C, ...) float array

    Examples
    --------
    >>> m = np.array([[0.0, 1.0], [2.0, 3.0]])      # 2x2 window of side 2 centred at (0.5, 0)
    >>> float(sample_canonical_map(m, [0.5, 0.0], 1.0, size=2.0))
    1.5
    """
    m = as_float_array(map_canon, "map_canon")
    squeeze = m.ndim == 2
    if squeeze:
        m = m[None]
    if m.ndim != 3:
        raise ValueError(f"map_canon must have shape (H, W) or (C, H, W), got {m.shape}")
    p = as_float_array(points_canon, "points_canon", last_dim=2)
    _, H, W = m.shape
    u = (p[..., 0] - 0.5 * float(distance)) / (0.5 * size)
    v = p[..., 1] / (0.5 * size)
    # align_corners=False: index = ((coord + 1) * size_in_cells - 1) / 2, then clamp (border)
    jx = np.clip(((u + 1.0) * W - 1.0) / 2.0, 0.0, W - 1.0)
    iy = np.clip(((v + 1.0) * H - 1.0) / 2.0, 0.0, H - 1.0)
    j0 = np.floor(jx).astype(np.int64)
    i0 = np.floor(iy).astype(np.int64)
    j1 = np.minimum(j0 + 1, W - 1)
    i1 = np.minimum(i0 + 1, H - 1)
    wx = jx - j0
    wy = iy - i0
    out = ((1 - wy) * ((1 - wx) * m[:, i0, j0] + wx * m[:, i0, j1])
           + wy * ((1 - wx) * m[:, i1, j0] + wx * m[:, i1, j1]))
    return out[0] if squeeze else out
