"""Canonical maps of planar scenes, torch twin of :mod:`bfref.scene`.

Scenes stay :class:`bfref.scene.Scene2D` objects (plain geometry); the functions here take one as
their first argument where bfref has a method (``signed_distance(scene, points)`` mirrors
``scene.signed_distance(points)``).

This file is over 500 lines on purpose: it is the twin of :mod:`bfref.scene` file for file (the
twin-signature test walks both), and it also holds the padded, batched distance kernels that
refinement needs, which share the geometry helpers above them.

Canonical maps are computed in the canonical frame: the scene's circles, boxes and workspace are
canonicalized (centres by Eq. (10), box axes rotated by ``R(-theta)`` as unit vectors) and the
signed distance is evaluated at the canonical grid directly. This agrees with bfref's world-frame
evaluation to rounding (~1e-15) and, unlike it, gives bit-identical maps for a quarter-turned task
whose coordinates are exactly representable (dyadic): every canonical quantity is then computed
from the same numbers in permuted order. Maps are float64 (dtype of ``start``), computed once per
task.

The second half holds the batched signed distance and its analytic gradient
(:func:`signed_distance_and_gradient`, :func:`padded_signed_distance`) for refinement, kept next
to the distance they differentiate (so the file is about 600 lines). Last,
:func:`transform_scene` moves a scene by an :class:`bfref.se2.SE2` with its stored cosine and
sine (the evaluation's ``"se2"`` split; NumPy).

Mirrors bfref.scene.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F

from bflightning.twins import canon
from bflightning.twins._validate import as_float_tensor
from bfref.scene import DEFAULT_MAP_RESOLUTION, DEFAULT_MAP_SIZE, Scene2D

__all__ = [
    "Scene2D",
    "canonical_grid",
    "sample_canonical_map",
    "signed_distance",
    "signed_distance_and_gradient",
    "term_distances_and_gradients",
    "SignedDistance",
    "PaddedScenes",
    "pad_scenes",
    "padded_signed_distance",
    "box_distance_and_gradient",
    "occupied",
    "canonical_signed_distance",
    "canonical_occupancy",
    "canonical_sdf_gradient",
    "canonical_map",
    "transform_scene",
    "MAP_CHANNELS",
    "MAP_CHANNEL_NAMES",
    "DEFAULT_MAP_SIZE",
    "DEFAULT_MAP_RESOLUTION",
]

#: Channels :func:`canonical_map` can produce: occupancy (1.0 inside an obstacle or outside the
#: workspace, else 0.0) and the signed distance (world units, negative inside).
MAP_CHANNELS = ("occupancy", "sdf")

#: Every channel :func:`canonical_map` knows: :data:`MAP_CHANNELS` and the signed distance's
#: analytic gradient in the canonical frame (:func:`canonical_sdf_gradient`; unit vectors).
MAP_CHANNEL_NAMES = MAP_CHANNELS + ("sdf_dx", "sdf_dy")


def _box_sd(px, py, cx, cy, hw, hh, c, s):
    """Signed distance of points ``(P,)`` to boxes ``(k,)`` with axis ``(c, s)``: ``(P, k)``."""
    dx = px[:, None] - cx[None, :]
    dy = py[:, None] - cy[None, :]
    qx = torch.abs(c * dx + s * dy) - hw
    qy = torch.abs(c * dy - s * dx) - hh
    outside = torch.hypot(torch.clamp(qx, min=0.0), torch.clamp(qy, min=0.0))
    inside = torch.clamp(torch.maximum(qx, qy), max=0.0)
    return outside + inside


def _geometry(scene: Scene2D, dtype, device):
    if not isinstance(scene, Scene2D):
        raise ValueError(f"scene must be a bfref.scene.Scene2D, got {type(scene).__name__}")
    t = lambda a: torch.as_tensor(np.array(a, dtype=np.float64), device=device).to(dtype)  # noqa: E731
    circles, boxes, ws = t(scene.circles), t(scene.boxes), t(scene.workspace)[None, :]
    return circles, boxes, ws


def _sd_points(P, circles, boxes_axes, ws_axes):
    """Signed distance at points ``(P, 2)`` of geometry given as (centre xy, half sizes, axis)."""
    px, py = P[:, 0], P[:, 1]
    wc, wh, wa = ws_axes
    sd = -_box_sd(px, py, wc[:, 0], wc[:, 1], wh[:, 0], wh[:, 1], wa[:, 0], wa[:, 1])[:, 0]
    if circles[0].shape[0]:
        cc, r = circles
        dc = torch.hypot(px[:, None] - cc[None, :, 0], py[:, None] - cc[None, :, 1]) - r[None, :]
        sd = torch.minimum(sd, dc.min(dim=1).values)
    bc, bh, ba = boxes_axes
    if bc.shape[0]:
        db = _box_sd(px, py, bc[:, 0], bc[:, 1], bh[:, 0], bh[:, 1], ba[:, 0], ba[:, 1])
        sd = torch.minimum(sd, db.min(dim=1).values)
    return sd


def signed_distance(scene: Scene2D, points):
    """Distance to the nearest obstacle or workspace wall, world frame; negative inside an
    obstacle or outside the workspace.

    Mirrors bfref.scene.Scene2D.signed_distance; dtype/device of ``points``.

    Parameters
    ----------
    scene : bfref.scene.Scene2D
    points : (..., 2) tensor, world frame

    Returns
    -------
    sd : (...,) tensor
    """
    points = as_float_tensor(points, "points", last_dim=2)
    circles, boxes, ws = _geometry(scene, points.dtype, points.device)
    axes = lambda b: torch.stack([torch.cos(b[:, 4]), torch.sin(b[:, 4])], dim=-1)  # noqa: E731
    P = points.reshape(-1, 2)
    sd = _sd_points(
        P,
        (circles[:, :2], circles[:, 2]),
        (boxes[:, :2], boxes[:, 2:4], axes(boxes)),
        (ws[:, :2], ws[:, 2:4], axes(ws)),
    )
    return sd.reshape(points.shape[:-1])


class SignedDistance(NamedTuple):
    """Mirrors bfref.scene.SignedDistance (tensors).

    Fields
    ------
    distance : (...,) tensor
    gradient : (..., 2) tensor, world frame
    """

    distance: torch.Tensor
    gradient: torch.Tensor


class PaddedScenes(NamedTuple):
    """The geometry of ``B`` scenes as padded tensors.

    No bfref twin: the batched form of a list of scenes for :func:`padded_signed_distance`.
    Padding rows have an infinite distance everywhere (circles of radius ``-inf``, boxes of half
    sizes ``-inf``), so they never win the minimum and need no mask.

    Fields
    ------
    circles : (B, Mc, 3) tensor ``[cx, cy, r]``
    boxes : (B, Mb, 5) tensor ``[cx, cy, half_w, half_h, angle]``
    box_axes : (B, Mb, 2) tensor, ``(cos, sin)`` of the angle
    workspace : (B, 5) tensor; workspace_axes : (B, 2)
    """

    circles: torch.Tensor
    boxes: torch.Tensor
    box_axes: torch.Tensor
    workspace: torch.Tensor
    workspace_axes: torch.Tensor

    def select(self, index) -> PaddedScenes:
        """The geometry of scenes ``index`` (an int tensor ``(A,)``): ``A`` rows."""
        return PaddedScenes(*(t[index] for t in self))


def pad_scenes(scenes, dtype, device) -> PaddedScenes:
    """Stack the circles, boxes and workspaces of ``scenes`` (a list of B Scene2D) as tensors.

    No bfref twin (torch batching); returns :class:`PaddedScenes` of ``dtype`` on ``device``.
    """
    scenes = list(scenes)
    for sc in scenes:
        if not isinstance(sc, Scene2D):
            raise ValueError(
                f"scenes must hold bfref.scene.Scene2D objects, got {type(sc).__name__}")
    B = len(scenes)
    mc = max([len(sc.circles) for sc in scenes], default=0)
    mb = max([len(sc.boxes) for sc in scenes], default=0)
    circles, boxes = np.zeros((B, mc, 3)), np.zeros((B, mb, 5))
    circles[..., 2], boxes[..., 2:4] = -np.inf, -np.inf  # padding: +inf distance, never nearest
    for b, sc in enumerate(scenes):
        circles[b, : len(sc.circles)] = sc.circles
        boxes[b, : len(sc.boxes)] = sc.boxes
    ws = np.array([sc.workspace for sc in scenes], dtype=np.float64).reshape(B, 5)
    t = lambda a: torch.as_tensor(a, device=device).to(dtype)  # noqa: E731
    boxes_t, ws_t = t(boxes), t(ws)
    axes = lambda r: torch.stack([torch.cos(r[..., 4]), torch.sin(r[..., 4])], dim=-1)  # noqa: E731
    return PaddedScenes(t(circles), boxes_t, axes(boxes_t), ws_t, axes(ws_t))


def _norm(x, y):
    """``sqrt(x^2 + y^2)``: torch.hypot is not vectorised on CPU and was measured 6x slower; this
    agrees with ``np.hypot`` (bfref) to an ulp for the coordinates of a scene, and is symmetric
    in ``x, y`` bit for bit (a quarter turn swaps them)."""
    return torch.sqrt(x * x + y * y)


def _box_sd_grad(px, py, cx, cy, hw, hh, c, s):
    """Mirrors bfref.scene._box_signed_distance_and_gradient: points and their own boxes, all
    of one shape; returns the distance and the world-frame gradient ``(gx, gy)``."""
    dx, dy = px - cx, py - cy
    lx, ly = c * dx + s * dy, c * dy - s * dx
    qx, qy = torch.abs(lx) - hw, torch.abs(ly) - hh
    return box_distance_and_gradient(lx, ly, qx, qy, c, s)


def box_distance_and_gradient(lx, ly, qx, qy, c, s):
    """A box's signed distance and world-frame gradient from a point's box-frame coordinates
    ``l = R(-angle) (p - centre)`` and ``q = |l| - half``, all of one shape, and the box axis
    ``(c, s) = (cos, sin)(angle)``: ``(sd, gx, gy)``.

    No bfref twin: the last part of bfref.scene._box_signed_distance_and_gradient, shared by
    :func:`padded_signed_distance` and :mod:`bflightning.twins.refine` (same operations, same bits).
    """
    one = torch.ones_like(lx)
    sx, sy = torch.where(lx >= 0.0, one, -one), torch.where(ly >= 0.0, one, -one)
    ox, oy = torch.clamp(qx, min=0.0), torch.clamp(qy, min=0.0)
    outside = _norm(ox, oy)
    is_out = outside > 0.0
    safe = torch.where(is_out, outside, one)
    x_axis = qx >= qy
    zero = torch.zeros_like(lx)
    gx = torch.where(is_out, sx * ox / safe, torch.where(x_axis, sx, zero))
    gy = torch.where(is_out, sy * oy / safe, torch.where(x_axis, zero, sy))
    sd = outside + torch.clamp(torch.maximum(qx, qy), max=0.0)
    return sd, c * gx - s * gy, s * gx + c * gy


def _box_sd_broadcast(px, py, cx, cy, hw, hh, c, s):
    """Signed distance only, the same operations as :func:`_box_sd_grad` (broadcasting)."""
    dx, dy = px - cx, py - cy
    qx = torch.abs(c * dx + s * dy) - hw
    qy = torch.abs(c * dy - s * dx) - hh
    outside = _norm(torch.clamp(qx, min=0.0), torch.clamp(qy, min=0.0))
    return outside + torch.clamp(torch.maximum(qx, qy), max=0.0)


def padded_signed_distance(geometry: PaddedScenes, points, *, gradient: bool = True):
    """Signed distance (and its gradient) of points ``(A, P, 2)`` in the scenes of ``geometry``
    (``A`` rows, one scene per row), vectorised over the obstacles.

    No bfref twin: the batched kernel of :func:`signed_distance_and_gradient`, with the same
    terms, ties and formulas as bfref.scene.Scene2D.signed_distance_and_gradient. The minimum
    over obstacles is taken on distances alone; the gradient is then computed for the nearest
    obstacle of each point only.

    Returns
    -------
    distance : (A, P) tensor; gradient : (A, P, 2) tensor, world frame (None when
        ``gradient=False``)
    """
    g = geometry
    px, py = points[..., 0], points[..., 1]
    ws, wa = g.workspace[:, None, :], g.workspace_axes[:, None, :]
    args = (ws[..., 0], ws[..., 1], ws[..., 2], ws[..., 3], wa[..., 0], wa[..., 1])
    if gradient:
        wd, wgx, wgy = _box_sd_grad(px, py, *args)
        sd, gx, gy = -wd, -wgx, -wgy
    else:
        sd = -_box_sd_broadcast(px, py, *args)
    if g.circles.shape[1]:
        cc = g.circles[:, None, :, :]  # (A, 1, Mc, 3)
        vx, vy = px[..., None] - cc[..., 0], py[..., None] - cc[..., 1]
        norm = _norm(vx, vy)
        d, j = (norm - cc[..., 2]).min(dim=-1)
        closer = d < sd
        sd = torch.where(closer, d, sd)
        if gradient:
            j = j[..., None]
            n = norm.gather(-1, j)[..., 0]
            at_centre = n == 0.0
            safe = torch.where(at_centre, torch.ones_like(n), n)
            cx = torch.where(at_centre, 1.0, vx.gather(-1, j)[..., 0] / safe)
            cy = torch.where(at_centre, 0.0, vy.gather(-1, j)[..., 0] / safe)
            gx, gy = torch.where(closer, cx, gx), torch.where(closer, cy, gy)
    if g.boxes.shape[1]:
        bb, ba = g.boxes[:, None, :, :], g.box_axes[:, None, :, :]  # (A, 1, Mb, .)
        db = _box_sd_broadcast(px[..., None], py[..., None], bb[..., 0], bb[..., 1],
                               bb[..., 2], bb[..., 3], ba[..., 0], ba[..., 1])
        d, j = db.min(dim=-1)
        closer = d < sd
        sd = torch.where(closer, d, sd)
        if gradient:
            rows = torch.arange(j.shape[0], device=j.device)[:, None]
            sel, axs = g.boxes[rows, j], g.box_axes[rows, j]  # (A, P, 5), (A, P, 2)
            _, bx, by = _box_sd_grad(px, py, sel[..., 0], sel[..., 1], sel[..., 2], sel[..., 3],
                                     axs[..., 0], axs[..., 1])
            gx, gy = torch.where(closer, bx, gx), torch.where(closer, by, gy)
    return sd, (torch.stack([gx, gy], dim=-1) if gradient else None)


def signed_distance_and_gradient(scene: Scene2D, points) -> SignedDistance:
    """The scene's signed distance and its exact analytic gradient, world frame.

    Mirrors bfref.scene.Scene2D.signed_distance_and_gradient; dtype/device of ``points``.

    Parameters
    ----------
    scene : bfref.scene.Scene2D
    points : (..., 2) tensor, world frame

    Returns
    -------
    SignedDistance
        ``distance (...,)``, ``gradient (..., 2)`` world frame
    """
    points = as_float_tensor(points, "points", last_dim=2)
    geometry = pad_scenes([scene], points.dtype, points.device)
    sd, grad = padded_signed_distance(geometry, points.reshape(1, -1, 2))
    return SignedDistance(sd.reshape(points.shape[:-1]), grad.reshape(points.shape))


def term_distances_and_gradients(scene: Scene2D, points) -> SignedDistance:
    """The wall's, each circle's and each box's signed distance and gradient, world frame.

    Mirrors bfref.scene.Scene2D.term_distances_and_gradients; dtype/device of ``points``.
    Returns ``distance (..., T)``, ``gradient (..., T, 2)``, ``T = 1 + circles + boxes``.
    """
    points = as_float_tensor(points, "points", last_dim=2)
    P = points.reshape(-1, 1, 2)
    px, py = P[..., 0], P[..., 1]
    t = lambda a: torch.as_tensor(a, device=points.device).to(points.dtype)  # noqa: E731
    ws = t(scene.workspace)
    wa = torch.stack([torch.cos(ws[4]), torch.sin(ws[4])])
    wd, wgx, wgy = _box_sd_grad(px, py, ws[0], ws[1], ws[2], ws[3], wa[0], wa[1])
    ds, gs = [-wd], [torch.stack([-wgx, -wgy], dim=-1)]
    if len(scene.circles):
        c = t(scene.circles)
        vx, vy = px - c[:, 0], py - c[:, 1]
        norm = _norm(vx, vy)
        centre = norm == 0.0
        safe = torch.where(centre, torch.ones_like(norm), norm)
        ds.append(norm - c[:, 2])
        gs.append(torch.stack([torch.where(centre, 1.0, vx / safe),
                               torch.where(centre, 0.0, vy / safe)], dim=-1))
    if len(scene.boxes):
        b = t(scene.boxes)
        cb, sb = torch.cos(b[:, 4]), torch.sin(b[:, 4])
        d, gx, gy = _box_sd_grad(px, py, b[:, 0], b[:, 1], b[:, 2], b[:, 3], cb, sb)
        ds.append(d)
        gs.append(torch.stack([gx, gy], dim=-1))
    d, g = torch.cat(ds, dim=1), torch.cat(gs, dim=1)
    T = d.shape[1]
    return SignedDistance(d.reshape(points.shape[:-1] + (T,)),
                          g.reshape(points.shape[:-1] + (T, 2)))


def occupied(scene: Scene2D, points, margin: float = 0.0):
    """``signed_distance(scene, points) < margin``.

    Mirrors bfref.scene.Scene2D.occupied.

    Returns
    -------
    (...,) bool tensor
    """
    return signed_distance(scene, points) < float(margin)


def canonical_grid(
    start, goal, *, size: float = DEFAULT_MAP_SIZE, resolution: int = DEFAULT_MAP_RESOLUTION
):
    """Cell centres of the canonical map window, canonical frame.

    Mirrors bfref.scene.canonical_grid; dtype/device of ``start`` (float64 for arrays).

    Parameters
    ----------
    start, goal : (2,) tensors, world frame
    size : float > 0, default 3.0
    resolution : int >= 1, default 64

    Returns
    -------
    grid_canon : (H, W, 2) tensor, row = canonical y, column = canonical x (both ascending)
    """
    size = float(size)
    if not (size == size and abs(size) != float("inf") and size > 0):
        raise ValueError(f"size must be a finite number > 0, got {size}")
    if isinstance(resolution, bool) or int(resolution) != resolution or resolution < 1:
        raise ValueError(f"resolution must be an integer >= 1, got {resolution!r}")
    resolution = int(resolution)
    g = canon.goal_canon(start, goal)
    if g.ndim != 1:
        raise ValueError(
            f"canonical_grid takes one task: start/goal of shape (2,), got {tuple(g.shape)}"
        )
    h = size / resolution
    offsets = (
        (torch.arange(resolution, dtype=torch.float64, device=g.device) + 0.5) - resolution / 2
    ) * h
    offsets = offsets.to(g.dtype)
    xs = 0.5 * g[0] + offsets
    ys = offsets
    Y, X = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([X, Y], dim=-1)


def canonical_signed_distance(
    scene: Scene2D,
    start,
    goal,
    *,
    size: float = DEFAULT_MAP_SIZE,
    resolution: int = DEFAULT_MAP_RESOLUTION,
):
    """Signed distance of the scene at the canonical grid's cell centres.

    Mirrors bfref.scene.Scene2D.canonical_signed_distance; evaluated in the canonical frame (see
    the module docstring), dtype/device of ``start``.

    Returns
    -------
    sdf_canon : (H, W) tensor, row = canonical y, column = canonical x
    """
    start = as_float_tensor(start, "start", last_dim=2)
    goal = as_float_tensor(goal, "goal", last_dim=2, dtype=start.dtype, device=start.device)
    grid = canonical_grid(start, goal, size=size, resolution=resolution)
    f = canon.frame(start, goal)
    c, s = f.cos, f.sin
    circles, boxes, ws = _geometry(scene, start.dtype, start.device)

    def to_canon(rows):
        centre = canon.canonicalize(rows[:, :2], start, goal)
        cb, sb = torch.cos(rows[:, 4]), torch.sin(rows[:, 4])
        axis = torch.stack([c * cb + s * sb, c * sb - s * cb], dim=-1)
        return centre, rows[:, 2:4], axis

    cc = canon.canonicalize(circles[:, :2], start, goal)
    sd = _sd_points(grid.reshape(-1, 2), (cc, circles[:, 2]), to_canon(boxes), to_canon(ws))
    return sd.reshape(grid.shape[:-1])


def canonical_sdf_gradient(
    scene: Scene2D,
    start,
    goal,
    *,
    size: float = DEFAULT_MAP_SIZE,
    resolution: int = DEFAULT_MAP_RESOLUTION,
):
    """Analytic gradient of the signed distance at the canonical grid's cell centres, canonical
    frame.

    Mirrors bfref.scene.Scene2D.canonical_sdf_gradient; like :func:`canonical_signed_distance`
    it is evaluated in the canonical frame (the geometry canonicalized, then the kernel of
    :func:`padded_signed_distance` at the canonical grid), which equals bfref's rotated
    world-frame gradient to rounding away from medial axes, and is bit-identical for a
    quarter-turned dyadic task. dtype/device of ``start``.

    Returns
    -------
    grad_canon : (H, W, 2) tensor, canonical frame; row = canonical y, column = canonical x
    """
    start = as_float_tensor(start, "start", last_dim=2)
    goal = as_float_tensor(goal, "goal", last_dim=2, dtype=start.dtype, device=start.device)
    grid = canonical_grid(start, goal, size=size, resolution=resolution)
    f = canon.frame(start, goal)
    c, s = f.cos, f.sin
    g = pad_scenes([scene], start.dtype, start.device)

    def to_canon(rows):  # (1, M, 5) world rows -> canonical centres, half sizes, axes
        centre = canon.canonicalize(rows[0, :, :2], start, goal)
        cb, sb = torch.cos(rows[0, :, 4]), torch.sin(rows[0, :, 4])
        axis = torch.stack([c * cb + s * sb, c * sb - s * cb], dim=-1)
        return (torch.cat([centre, rows[0, :, 2:4], rows[0, :, 4:5]], -1)[None], axis[None])

    boxes, box_axes = to_canon(g.boxes)
    ws, ws_axes = to_canon(g.workspace[:, None, :])
    circles = torch.cat([canon.canonicalize(g.circles[0, :, :2], start, goal),
                         g.circles[0, :, 2:3]], -1)[None]
    geometry = PaddedScenes(circles, boxes, box_axes, ws[:, 0], ws_axes[:, 0])
    _, grad = padded_signed_distance(geometry, grid.reshape(1, -1, 2))
    return grad.reshape(grid.shape)


def canonical_occupancy(
    scene: Scene2D,
    start,
    goal,
    *,
    size: float = DEFAULT_MAP_SIZE,
    resolution: int = DEFAULT_MAP_RESOLUTION,
    margin: float = 0.0,
):
    """Occupancy in the task's canonical frame, sampled from the geometry.

    Mirrors bfref.scene.Scene2D.canonical_occupancy.

    Returns
    -------
    map_canon : (H, W) bool tensor, row = canonical y, column = canonical x
    """
    return canonical_signed_distance(scene, start, goal, size=size, resolution=resolution) < margin


def canonical_map(
    scene: Scene2D,
    start,
    goal,
    *,
    size: float = DEFAULT_MAP_SIZE,
    resolution: int = DEFAULT_MAP_RESOLUTION,
    channels=MAP_CHANNELS,
):
    """The network's canonical map of one task: stacked channels of :data:`MAP_CHANNELS`.

    No bfref twin; equals ``np.stack([scene.canonical_occupancy(...),
    scene.canonical_signed_distance(...)])`` (and the planes of
    ``scene.canonical_sdf_gradient(...)`` for the gradient channels) to rounding (see
    :func:`bflightning.evaluation.equivariance.bfref_map_fn`).

    Parameters
    ----------
    scene : bfref.scene.Scene2D
    start, goal : (2,) tensors, world frame
    size, resolution : window side (default 3.0) and cells per side (default 64)
    channels : sequence of names from :data:`MAP_CHANNEL_NAMES` (``"occupancy"``, ``"sdf"``,
        ``"sdf_dx"``, ``"sdf_dy"``: the signed distance's analytic gradient in the canonical
        frame), in the order given; default ``("occupancy", "sdf")``

    Returns
    -------
    map_canon : (C, H, W) tensor, dtype of ``start`` (float64 for arrays); occupancy as 0.0/1.0
    """
    channels = tuple(channels)
    if not channels or any(ch not in MAP_CHANNEL_NAMES for ch in channels):
        raise ValueError(
            f"channels must be a non-empty sequence of {MAP_CHANNEL_NAMES}, got {channels}")
    sdf = canonical_signed_distance(scene, start, goal, size=size, resolution=resolution)
    planes = {"occupancy": (sdf < 0).to(sdf.dtype), "sdf": sdf}
    if "sdf_dx" in channels or "sdf_dy" in channels:
        grad = canonical_sdf_gradient(scene, start, goal, size=size, resolution=resolution)
        planes["sdf_dx"], planes["sdf_dy"] = grad[..., 0], grad[..., 1]
    return torch.stack([planes[ch] for ch in channels])


class _GridSampleBorder(torch.autograd.Function):
    """``F.grid_sample(mode="bilinear", padding_mode="border", align_corners=False)`` with a
    forward-mode derivative (``jvp``), which torch's ``grid_sampler_2d`` lacks: the
    average-velocity objective differentiates the network along the flow with
    ``torch.func.jvp``. The forward and the backward are torch's own kernels, so values and
    gradients are those of ``F.grid_sample`` bit for bit (first-order backward only)."""

    @staticmethod
    def forward(m, grid):
        return F.grid_sample(m, grid, mode="bilinear", padding_mode="border",
                             align_corners=False)

    @staticmethod
    def setup_context(ctx, inputs, output):
        m, grid = inputs
        ctx.save_for_backward(m, grid)
        ctx.save_for_forward(m, grid)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out):
        m, grid = ctx.saved_tensors
        mask = [bool(ctx.needs_input_grad[0]), bool(ctx.needs_input_grad[1])]
        # interpolation 0 = bilinear, padding 1 = border, align_corners False
        gm, gg = torch.ops.aten.grid_sampler_2d_backward(grad_out, m, grid, 0, 1, False, mask)
        return (gm if mask[0] else None), (gg if mask[1] else None)

    @staticmethod
    def jvp(ctx, dm, dgrid):
        m, grid = ctx.saved_tensors
        out = 0.0
        if dm is not None:  # linear in the map
            out = F.grid_sample(dm, grid, mode="bilinear", padding_mode="border",
                                align_corners=False)
        if dgrid is not None:
            out = out + _grid_sample_grid_jvp(m, grid, dgrid)
        return out


def _grid_sample_grid_jvp(m, grid, dgrid):
    """The derivative of the border-padded bilinear read along the grid tangent ``dgrid``:
    ``dout = d(out)/d(ix) dix + d(out)/d(iy) diy`` with ``ix = ((gx + 1) W - 1) / 2`` clipped to
    ``[0, W - 1]`` (its derivative is 0 where clipped), ``iy`` likewise; ``(B, C, Ho, Wo)``."""
    B, C, H, W = m.shape
    _, Ho, Wo, _ = grid.shape
    ix = ((grid[..., 0] + 1) * W - 1) / 2
    iy = ((grid[..., 1] + 1) * H - 1) / 2
    sx = torch.where((ix > 0) & (ix < W - 1), W / 2, 0.0).to(m.dtype)
    sy = torch.where((iy > 0) & (iy < H - 1), H / 2, 0.0).to(m.dtype)
    ix, iy = ix.clamp(0, W - 1), iy.clamp(0, H - 1)
    x0, y0 = ix.floor(), iy.floor()
    wx, wy = (ix - x0)[:, None], (iy - y0)[:, None]
    x0, y0 = x0.long(), y0.long()
    x1, y1 = (x0 + 1).clamp(max=W - 1), (y0 + 1).clamp(max=H - 1)
    flat = m.reshape(B, C, H * W)

    def at(yy, xx):
        idx = (yy * W + xx).reshape(B, 1, Ho * Wo).expand(B, C, Ho * Wo)
        return flat.gather(2, idx).reshape(B, C, Ho, Wo)

    v00, v01, v10, v11 = at(y0, x0), at(y0, x1), at(y1, x0), at(y1, x1)
    d_ix = (1 - wy) * (v01 - v00) + wy * (v11 - v10)
    d_iy = (1 - wx) * (v10 - v00) + wx * (v11 - v01)
    return d_ix * (sx * dgrid[..., 0])[:, None] + d_iy * (sy * dgrid[..., 1])[:, None]


def grid_sample_border(m, grid):
    """``F.grid_sample(m, grid, mode="bilinear", padding_mode="border", align_corners=False)``
    (the same numbers and gradients) that ``torch.func.jvp`` can differentiate.

    Parameters
    ----------
    m : (B, C, H, W) tensor; grid : (B, Ho, Wo, 2) tensor in [-1, 1] (x, y)

    Returns
    -------
    (B, C, Ho, Wo) tensor
    """
    return _GridSampleBorder.apply(m, grid)


def sample_canonical_map(map_canon, points_canon, distance, *, size: float = DEFAULT_MAP_SIZE):
    """Bilinear read of a canonical map at canonical points (border values outside the window).

    Mirrors bfref.scene.sample_canonical_map, by ``torch.nn.functional.grid_sample(mode="bilinear",
    padding_mode="border", align_corners=False)``; differentiable in the map and the points.
    Generalises bfref by a task batch: a ``(B, C, H, W)`` map is read at ``(B, ..., 2)`` points
    with ``(B,)`` distances. Runs in the dtype of ``map_canon`` (points are cast to it).

    Parameters
    ----------
    map_canon : (H, W), (C, H, W) or (B, C, H, W) tensor, laid out as :func:`canonical_grid`
    points_canon : (..., 2), or (B, ..., 2) for a batched map; canonical frame
    distance : float (unbatched) or (B,) tensor, ``||goal - start||`` of each task
    size : float, window side, default 3.0

    Returns
    -------
    (...,), (C, ...) or (B, C, ...) tensor
    """
    m = as_float_tensor(map_canon, "map_canon", check_finite=False)
    if m.ndim not in (2, 3, 4):
        raise ValueError(
            f"map_canon must have shape (H, W), (C, H, W) or (B, C, H, W), got {tuple(m.shape)}"
        )
    p = as_float_tensor(
        points_canon, "points_canon", last_dim=2, dtype=m.dtype, device=m.device, check_finite=False
    )
    half = 0.5 * float(size)
    if m.ndim == 4:
        B = m.shape[0]
        if p.ndim < 2 or p.shape[0] != B:
            raise ValueError(
                f"points_canon of shape {tuple(p.shape)} must start with the map batch {B}"
            )
        d = as_float_tensor(distance, "distance", dtype=m.dtype, device=m.device).reshape(-1)
        if d.shape[0] != B:
            raise ValueError(f"distance must have shape ({B},), got {tuple(d.shape)}")
        lead = tuple(p.shape[1:-1])
        q = p.reshape(B, 1, -1, 2)
        u = (q[..., 0] - 0.5 * d[:, None, None]) / half
        v = q[..., 1] / half
        out = grid_sample_border(m, torch.stack([u, v], dim=-1))
        return out.reshape((B, m.shape[1]) + lead)
    squeeze = m.ndim == 2
    mm = m[None, None] if squeeze else m[None]
    lead = tuple(p.shape[:-1])
    q = p.reshape(1, 1, -1, 2)
    u = (q[..., 0] - 0.5 * float(distance)) / half
    v = q[..., 1] / half
    out = grid_sample_border(mm, torch.stack([u, v], dim=-1))
    out = out.reshape((mm.shape[1],) + lead)
    return out[0] if squeeze else out


def transform_scene(scene: Scene2D, T) -> Scene2D:
    """The scene moved by the rigid motion ``T`` (a :class:`bfref.se2.SE2`), world frame (NumPy,
    float64; no torch).

    Circle and box centres and the workspace centre are mapped by ``T``; box and workspace
    angles gain ``T.theta``.

    Not :meth:`bfref.scene.Scene2D.transformed`: that takes an angle and rebuilds cosine and sine
    from it, while ``T`` of :func:`bfref.testing.random_se2` stores its own; ``cos(atan2(s, c))``
    differs from ``c`` in the last bit for some angles, which would move the scenes of the
    recorded ``"se2"`` rows (for quarter turns the two agree exactly). ``Scene2D`` is bfref's
    class (the NumPy spec, not edited here), so this stays a function of the scene, as every
    scene function of this module is.

    Parameters
    ----------
    scene : Scene2D, world frame
    T : bfref.se2.SE2 (``apply(points)``, ``theta``)

    Returns
    -------
    Scene2D, world frame
    """
    circles = np.array(scene.circles, dtype=np.float64)
    boxes = np.array(scene.boxes, dtype=np.float64)
    ws = np.array(scene.workspace, dtype=np.float64)
    if len(circles):
        circles[:, :2] = T.apply(circles[:, :2])
    if len(boxes):
        boxes[:, :2] = T.apply(boxes[:, :2])
        boxes[:, 4] = boxes[:, 4] + T.theta
    ws[:2] = T.apply(ws[:2])
    ws[4] = ws[4] + T.theta
    return Scene2D(circles, boxes, ws)
