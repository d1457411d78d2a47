"""Refinement of candidate trajectories, torch twin of :mod:`bfref.refine` (Sec. 8 of
docs/method.md).

(Over 500 lines by intent: the generic loop :func:`descend`, the 2D cost hook and its exact
distance kernels share private helpers and are read together against bfref.)

Batched over tasks and candidates: ``trajectories (B, K, N, 2)`` with ``scenes`` a list of ``B``
scenes (bfref's ``scene`` becomes ``scenes``, as in :func:`bflightning.twins.sampler.plan`); the
obstacles of each scene are padded into tensors and distances are computed for all of them at
once (:func:`bflightning.twins.scene.padded_signed_distance`). Two exact shortcuts make it cheaper
than
a literal translation, with the same results:

- every ``REFRESH_EVERY`` iterations each segment gets the list of obstacles that can come within
  ``margin + clearance`` of it before the next rebuild (waypoints move at most ``max_step`` per
  iteration); distances are taken over those lists only (:func:`_near_geometry`), which leaves
  out only obstacles beyond the hinge;
- a candidate with a cost point below ``margin`` is invalid without the full validity check
  when the cost points are among the check's points.

Candidates that are valid drop out of the batch, so an iteration costs in proportion to the
candidates still active. Runs in the dtype and on the device of ``trajectories`` (float64 for
arrays); the validity in the result is that dtype's check (float64: the check of
:func:`bfref.metrics.evaluate`).

The step's metric ``M`` is applied as a dense ``(N-2) x (N-2)`` inverse computed once in float64
(bfref solves the same banded system with ``scipy.linalg.solveh_banded``); ``M`` is symmetric
positive definite (eigenvalues in ``[damping, damping + 16 smooth_weight]``), inverted once in
float64, so both agree to rounding.

Mirrors bfref.refine.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from bflightning.twins._validate import as_float_tensor
from bflightning.twins.scene import (
    PaddedScenes,
    box_distance_and_gradient,
    pad_scenes,
)
from bfref import metrics
from bfref import refine as _ref
from bfref.refine import (
    DEFAULT_CLEARANCE,
    DEFAULT_DAMPING,
    DEFAULT_ITERATIONS,
    DEFAULT_MAX_STEP,
    DEFAULT_MIN_PROGRESS,
    DEFAULT_PATIENCE,
    DEFAULT_PENALTY,
    DEFAULT_SEGMENT_POINTS,
    DEFAULT_SMOOTH_WEIGHT,
    PENALTIES,
    check_penalty,
)

__all__ = [
    "RefineResult",
    "RefineCost",
    "refine",
    "refine_cost",
    "smoothness_metric",
    "DEFAULT_ITERATIONS",
    "DEFAULT_CLEARANCE",
    "DEFAULT_SEGMENT_POINTS",
    "DEFAULT_SMOOTH_WEIGHT",
    "DEFAULT_DAMPING",
    "DEFAULT_MAX_STEP",
    "DEFAULT_PATIENCE",
    "DEFAULT_MIN_PROGRESS",
    "DEFAULT_PENALTY",
    "PENALTIES",
    "descend",
    "Evaluation",
    "Descent",
    "PlanarCost",
]


class RefineResult(NamedTuple):
    """Mirrors bfref.refine.RefineResult, batched.

    Fields
    ------
    trajectories : (B, K, N, 2) tensor, world frame
    valid : (B, K) bool tensor
    iterations : (B, K) int64 tensor
    cost : (B, K) tensor
    """

    trajectories: torch.Tensor
    valid: torch.Tensor
    iterations: torch.Tensor
    cost: torch.Tensor


class RefineCost(NamedTuple):
    """Mirrors bfref.refine.RefineCost, batched: ``cost (B, K)``, ``gradient (B, K, N, 2)``."""

    cost: torch.Tensor
    gradient: torch.Tensor


def smoothness_metric(
    n: int,
    smooth_weight: float = DEFAULT_SMOOTH_WEIGHT,
    damping: float = DEFAULT_DAMPING,
    *,
    dtype=torch.float64,
    device=None,
):
    """The step's metric ``M`` of Eq. (16) in the upper banded form ``(3, N-2)``.

    Mirrors bfref.refine.smoothness_metric (the same float64 numbers, cast to ``dtype``).
    """
    bands = _ref.smoothness_metric(n, smooth_weight, damping)
    return torch.as_tensor(bands, device=device).to(dtype)


#: Memo of :func:`_dense_inverse`, keyed by its arguments.
_INVERSES: dict = {}


def _dense_inverse(n, smooth_weight, damping, dtype, device):
    """``M^{-1}`` ``(N-2, N-2)`` from the banded form, inverted in float64, memoised (an
    inversion costs ~1.5 ms, as much as two iterations of 40 candidates)."""
    key = (int(n), float(smooth_weight), float(damping), dtype, str(device))
    if key not in _INVERSES:
        _INVERSES[key] = _invert(n, smooth_weight, damping).to(dtype=dtype, device=device)
    return _INVERSES[key]


def _invert(n, smooth_weight, damping):
    bands = _ref.smoothness_metric(n, smooth_weight, damping)
    m = bands.shape[1]
    M = torch.zeros(m, m, dtype=torch.float64)
    for k in range(3):
        d = torch.as_tensor(bands[2 - k, k:])
        M += torch.diag(d, k) + (torch.diag(d, -k) if k else 0)
    return torch.linalg.inv(M)


#: Memo of :func:`_fractions`, keyed by ``(c, dtype, device)``.
_FRACTIONS: dict = {}


def _fractions(c: int, dtype, device):
    """``s = j / (c + 1)``, ``j = 0..c``, as a ``(c + 1, 1)`` tensor (computed in float64, as in
    bfref, then cast), memoised: refinement asks for it at every step."""
    key = (int(c), dtype, str(device))
    if key not in _FRACTIONS:
        s = torch.arange(c + 1, dtype=torch.float64) / (c + 1)
        _FRACTIONS[key] = s.to(dtype=dtype, device=device)[:, None]
    return _FRACTIONS[key]


def dense_points(x, c: int):
    """Mirrors bfref.metrics.dense_points for ``(A, N, 2)``: ``(A, N + (N-1) c, 2)``."""
    A, N, d = x.shape
    s = _fractions(c, x.dtype, x.device)
    seg = (1.0 - s) * x[:, :-1, None, :] + s * x[:, 1:, None, :]
    return torch.cat([seg.reshape(A, -1, d), x[:, -1:, :]], dim=1)


def _cost_terms(x, pen, force, c: int, smooth_weight: float):
    """Mirrors bfref.refine._cost_terms on ``(A, N, 2)``: cost ``(A,)``, gradient ``(A, N, 2)``
    from the collision terms ``pen (A, P)`` and pushes ``force (A, P, 2)`` of the dense points."""
    A, N, _ = x.shape
    w = 1.0 / (c + 1)
    gp = -w * force
    s = _fractions(c, x.dtype, x.device)
    seg = gp[:, :-1].reshape(A, N - 1, c + 1, 2)
    grad = torch.zeros_like(x)
    grad[:, :-1] += ((1.0 - s) * seg).sum(dim=2)
    grad[:, 1:] += (s * seg).sum(dim=2)
    grad[:, -1] += gp[:, -1]
    acc = x[:, :-2] - 2.0 * x[:, 1:-1] + x[:, 2:]
    cost = w * pen.sum(dim=1) + 0.5 * smooth_weight * (acc * acc).sum(dim=(1, 2))
    ga = smooth_weight * acc
    grad[:, :-2] += ga
    grad[:, 1:-1] -= 2.0 * ga
    grad[:, 2:] += ga
    return cost, grad


def _check(trajectories, scenes):
    x = as_float_tensor(trajectories, "trajectories", last_dim=2)
    if x.ndim != 4 or x.shape[2] < 2:
        raise ValueError(
            f"trajectories must have shape (B, K, N, 2) with N >= 2, got {tuple(x.shape)}"
        )
    scenes = list(scenes)
    if len(scenes) != x.shape[0]:
        raise ValueError(f"scenes must hold one scene per task: {x.shape[0]}, got {len(scenes)}")
    return x, scenes


def refine_cost(
    trajectories,
    scenes,
    *,
    margin: float = metrics.DEFAULT_MARGIN,
    clearance: float = DEFAULT_CLEARANCE,
    segment_points: int = DEFAULT_SEGMENT_POINTS,
    smooth_weight: float = DEFAULT_SMOOTH_WEIGHT,
    penalty: str = DEFAULT_PENALTY,
) -> RefineCost:
    """The objective Eq. (15) and its exact gradient, batched.

    Mirrors bfref.refine.refine_cost; ``trajectories (B, K, N, 2)``, world frame, ``scenes`` a
    list of B Scene2D. Returns ``cost (B, K)`` and ``gradient (B, K, N, 2)``.
    """
    x, scenes = _check(trajectories, scenes)
    _ref._check_options(0, margin, clearance, segment_points, 0, smooth_weight, 1.0, 1.0)
    B, K, N, _ = x.shape
    c = int(segment_points)
    flat = x.reshape(B * K, N, 2)
    check_penalty(penalty)
    geometry = pad_scenes(scenes, x.dtype, x.device).select(
        torch.arange(B, device=x.device).repeat_interleave(K)
    )
    near = _near_geometry(flat, geometry, torch.inf)  # every obstacle listed
    _, pen, force = _distance(near, flat, c, True, float(margin) + float(clearance), penalty)
    cost, grad = _cost_terms(flat, pen, force, c, float(smooth_weight))
    return RefineCost(cost.reshape(B, K), grad.reshape(B, K, N, 2))


#: Iterations between two rebuilds of the per-segment obstacle lists (:func:`_near_geometry`).
REFRESH_EVERY = 8


def _grouped_points(x, c: int):
    """The points of :func:`dense_points` grouped by segment: ``(A, N, c + 1, 2)``; row ``i < N-1``
    holds segment ``i``'s points (``s = j / (c + 1)``), row ``N-1`` the last waypoint repeated."""
    A, N, d = x.shape
    s = _fractions(c, x.dtype, x.device)
    seg = (1.0 - s) * x[:, :-1, None, :] + s * x[:, 1:, None, :]
    return torch.cat([seg, x[:, -1:, None, :].expand(A, 1, c + 1, d)], dim=1)


def _ungroup(v, N: int, c: int):
    """``(A, N, c + 1, ...)`` grouped values back to the order of :func:`dense_points`."""
    A = v.shape[0]
    head = v[:, : N - 1].reshape((A, (N - 1) * (c + 1)) + tuple(v.shape[3:]))
    return torch.cat([head, v[:, N - 1, :1]], dim=1)


class _Near(NamedTuple):
    """Per-segment obstacle lists of ``A`` candidates (row ``i < N-1``: segment ``i``; row
    ``N-1``: the last waypoint, with the last segment's list).

    Circles and boxes share one layout, a rounded box ``[cx, cy, half_w, half_h, cos, sin, r]``
    whose distance is the box's minus ``r``: a box has ``r = 0``, a circle is the point box
    ``half_w = half_h = 0``, ``(cos, sin) = (1, 0)`` rounded by its radius. Both give the same
    bits as their own formulas (``||l|| - r`` and the box distance; the centre of a circle gets
    the gradient ``(1, 0)`` either way), and one pass over the list replaces two.

    Fields
    ------
    obstacles : (A, N, K, 7) rounded boxes, circles first (so a tie goes to the circle, as in
        bfref)
    wall : (A, N, 6), the workspace box ``[cx, cy, half_w, half_h, cos, sin]``
    """

    obstacles: torch.Tensor
    wall: torch.Tensor

    def select(self, keep) -> _Near:
        return _Near(*(t[keep] for t in self))


class _Table(NamedTuple):
    """The obstacles of ``B`` scenes in the layout of :class:`_Near`, built once per call.

    Fields
    ------
    obstacles : (B, M, 7) rounded boxes, circles first; radii : (B, M) bounding radii (padding:
    ``-inf``); wall : (B, 6)
    """

    obstacles: torch.Tensor
    radii: torch.Tensor
    wall: torch.Tensor


def _table(geometry: PaddedScenes) -> _Table:
    """The rounded-box table of :class:`_Near` for the scenes of ``geometry``."""
    g = geometry
    zeros = torch.zeros_like(g.circles[..., :1])
    circles = torch.cat([g.circles[..., :2], zeros, zeros, zeros + 1.0, zeros,
                         g.circles[..., 2:]], dim=-1)
    boxes = torch.cat([g.boxes[..., :4], g.box_axes, torch.zeros_like(g.boxes[..., :1])], dim=-1)
    hw, hh = g.boxes[..., 2], g.boxes[..., 3]
    box_r = torch.where(hw > 0, torch.sqrt(hw * hw + hh * hh), -torch.inf)  # padding: -inf
    return _Table(torch.cat([circles, boxes], dim=1), torch.cat([g.circles[..., 2], box_r], dim=1),
                  torch.cat([g.workspace[..., :4], g.workspace_axes], dim=-1))


def _near_geometry(x, geometry: PaddedScenes, reach: float) -> _Near:
    """:func:`_near_lists` from padded scenes (one row of ``geometry`` per candidate)."""
    return _near_lists(x, _table(geometry), torch.arange(x.shape[0], device=x.device), reach)


def _near_lists(x, table: _Table, rows, reach: float) -> _Near:
    """Per-segment obstacle lists: every obstacle that can come within ``reach`` of a point of a
    segment.

    A point of segment ``i`` lies in the ball of centre ``(x_i + x_{i+1}) / 2`` and radius
    ``||x_{i+1} - x_i|| / 2``; an obstacle inside its bounding circle ``(c, R)`` is farther than
    ``||mid - c|| - half - R`` from every such point. Obstacles whose bound is ``>= reach`` are
    left out: with ``reach = margin + clearance + delta`` they change neither the cost, nor its
    gradient, nor the validity of a segment whose waypoints move by at most ``delta`` (the
    nearest obstacle of a point with ``sd < margin + clearance`` is always listed). Lists are
    padded to the longest with other obstacles
    of the scene (beyond ``reach``), so no result depends on the padding.
    """
    A, N, _ = x.shape
    obstacles, radii = table.obstacles[rows], table.radii[rows]  # (A, M, 7), (A, M)
    wall = table.wall[rows][:, None].expand(A, N, 6)
    if obstacles.shape[1] == 0:
        return _Near(obstacles[:, None].expand(A, N, 0, 7), wall)
    mid = 0.5 * (x[:, :-1] + x[:, 1:])
    half = 0.5 * torch.sqrt(((x[:, 1:] - x[:, :-1]) ** 2).sum(dim=-1))
    mid, half = torch.cat([mid, mid[:, -1:]], dim=1), torch.cat([half, half[:, -1:]], dim=1)
    v = mid[:, :, None, :] - obstacles[:, None, :, :2]
    bound = torch.sqrt((v * v).sum(dim=-1)) - half[..., None] - radii[:, None, :]
    far = (bound >= reach).to(torch.uint8)  # (A, N, M)
    k = int(obstacles.shape[1] - far.sum(dim=-1).min())
    # the listed ones first, in table order (circles first, as bfref breaks ties): a stable sort
    idx = torch.argsort(far, dim=-1, stable=True)[..., :k]
    return _Near(obstacles[torch.arange(A, device=x.device)[:, None, None], idx], wall)


def _rows_distance(obstacles, wall, px, py):
    """Signed distance ``(R, P)`` of points ``px, py (R, P)``, row ``r`` against its own list
    ``obstacles (R, K, 7)`` and wall ``(R, 6)``: the operations (and bits) of the no-gradient
    path of :func:`_distance`."""
    wx, wy, ww, wh, wc, ws = wall[:, None].unbind(-1)
    dx, dy = px - wx, py - wy
    qx = torch.abs(wc * dx + ws * dy) - ww
    qy = torch.abs(wc * dy - ws * dx) - wh
    ox, oy = torch.clamp(qx, min=0.0), torch.clamp(qy, min=0.0)
    sd = -(torch.sqrt(ox * ox + oy * oy) + torch.clamp(torch.maximum(qx, qy), max=0.0))
    if obstacles.shape[1]:
        bx, by, bw, bh, bc, bs, br = obstacles[:, None].unbind(-1)  # (R, 1, K)
        dx, dy = px[..., None] - bx, py[..., None] - by
        qx = torch.abs(bc * dx + bs * dy) - bw
        qy = torch.abs(bc * dy - bs * dx) - bh
        ox, oy = torch.clamp(qx, min=0.0), torch.clamp(qy, min=0.0)
        d = ((torch.sqrt(ox * ox + oy * oy) + torch.clamp(torch.maximum(qx, qy), max=0.0))
             - br).amin(dim=-1)
        sd = torch.where(d < sd, d, sd)
    return sd


def _valid_between(near: _Near, x, sd, c: int, cv: int, margin: float, slack: float):
    """Validity at ``dense_points(x, cv)`` of candidates whose cost points ``sd (A, P)`` (at
    ``dense_points(x, c)``, a subset: ``(cv + 1) % (c + 1) == 0``) are all ``>= margin``: ``(A,)``.

    The scene's distance is 1-Lipschitz, so on a piece of length ``h`` between two cost points
    of distances ``a, b`` every point has distance ``>= (a + b - h) / 2``; a piece whose bound is
    ``>= margin + slack`` (``slack`` covers rounding) holds no invalid check point and is not
    checked. The others' check points are computed as bfref computes them (same bits).
    """
    A, N, _ = x.shape
    m = (cv + 1) // (c + 1)
    seg_len = torch.sqrt(((x[:, 1:] - x[:, :-1]) ** 2).sum(dim=-1))  # (A, N-1)
    h = (seg_len / (c + 1)).repeat_interleave(c + 1, dim=1)  # (A, (N-1)(c+1)), per piece
    risky = 0.5 * (sd[:, :-1] + sd[:, 1:] - h) < margin + slack
    if m == 1 or not bool(risky.any()):
        return torch.ones(A, dtype=torch.bool, device=x.device)
    a, t = risky.nonzero(as_tuple=True)  # pieces to check
    i, j = t // (c + 1), t % (c + 1)  # segment, piece within it
    s = _fractions(cv, x.dtype, x.device)[:, 0]  # (cv + 1,)
    u = s[j[:, None] * m + torch.arange(1, m, device=x.device)]  # (R, m-1)
    p0, p1 = x[a, i][:, None, :], x[a, i + 1][:, None, :]
    p = (1.0 - u[..., None]) * p0 + u[..., None] * p1
    d = _rows_distance(near.obstacles[a, i], near.wall[a, i], p[..., 0], p[..., 1])
    bad = (d < margin).any(dim=1)
    ok = torch.ones(A, dtype=torch.bool, device=x.device)
    ok[a[bad]] = False
    return ok


def _distance(near: _Near, x, c: int, gradient: bool, eps: float = 0.0, penalty: str = "nearest"):
    """Signed distance ``(A, P)`` at :func:`dense_points` from the per-segment lists (the
    operations of :func:`bflightning.twins.scene.padded_signed_distance`, on the listed obstacles
    only), the collision term ``(A, P)`` of each point (:func:`_penalty_terms`) and, when
    ``gradient``, the point's push ``(A, P, 2)``: ``sum_o r_o grad sd_o`` (``None`` otherwise)."""
    A, N, _ = x.shape
    px, py = _grouped_points(x, c).unbind(-1)  # (A, N, c + 1)
    wx, wy, ww, wh, wc, ws = near.wall[:, :, None].unbind(-1)  # (A, N, 1)
    dx, dy = px - wx, py - wy
    lx, ly = wc * dx + ws * dy, wc * dy - ws * dx
    qx, qy = torch.abs(lx) - ww, torch.abs(ly) - wh
    summed = penalty == "sum"
    if gradient or summed:
        wd, wgx, wgy = box_distance_and_gradient(lx, ly, qx, qy, wc, ws)
        sd, gx, gy = -wd, -wgx, -wgy
    else:
        ox, oy = torch.clamp(qx, min=0.0), torch.clamp(qy, min=0.0)
        sd = -(torch.sqrt(ox * ox + oy * oy) + torch.clamp(torch.maximum(qx, qy), max=0.0))
    if summed:
        r = torch.clamp(eps - sd, min=0.0)
        pen = 0.5 * r * r
        fx, fy = r * gx, r * gy
    if near.obstacles.shape[2]:
        bx, by, bw, bh, bc, bs, br = near.obstacles[:, :, None].unbind(-1)  # (A, N, 1, K)
        dx, dy = px[..., None] - bx, py[..., None] - by
        lx, ly = bc * dx + bs * dy, bc * dy - bs * dx
        qx, qy = torch.abs(lx) - bw, torch.abs(ly) - bh
        if summed:
            d, ux, uy = box_distance_and_gradient(lx, ly, qx, qy, bc, bs)
            d = d - br
            ro = torch.clamp(eps - d, min=0.0)  # padding rows: d = inf, ro = 0
            hit = ro > 0.0
            pen = pen + (0.5 * ro * ro).sum(dim=-1)
            if gradient:
                fx = fx + torch.where(hit, ro * ux, 0.0).sum(dim=-1)
                fy = fy + torch.where(hit, ro * uy, 0.0).sum(dim=-1)
            sd = torch.minimum(sd, d.amin(dim=-1))
        else:
            ox, oy = torch.clamp(qx, min=0.0), torch.clamp(qy, min=0.0)
            outside = torch.sqrt(ox * ox + oy * oy)
            d, j = ((outside + torch.clamp(torch.maximum(qx, qy), max=0.0)) - br).min(dim=-1)
            closer = d < sd
            sd = torch.where(closer, d, sd)
            if gradient:
                j = j[..., None]
                pick = lambda t: t.expand_as(lx).gather(-1, j)[..., 0]  # noqa: E731
                _, ux, uy = box_distance_and_gradient(pick(lx), pick(ly), pick(qx), pick(qy),
                                                      pick(bc), pick(bs))
                gx, gy = torch.where(closer, ux, gx), torch.where(closer, uy, gy)
    if not summed:
        r = torch.clamp(eps - sd, min=0.0)
        pen = 0.5 * r * r
        fx, fy = (r * gx, r * gy) if gradient else (None, None)
    sd, pen = _ungroup(sd, N, c), _ungroup(pen, N, c)
    force = _ungroup(torch.stack([fx, fy], dim=-1), N, c) if gradient else None
    return sd, pen, force


def refine(
    trajectories,
    scenes,
    *,
    iterations: int = DEFAULT_ITERATIONS,
    margin: float = metrics.DEFAULT_MARGIN,
    clearance: float = DEFAULT_CLEARANCE,
    segment_points: int = DEFAULT_SEGMENT_POINTS,
    checks_per_segment: int = metrics.DEFAULT_CHECKS_PER_SEGMENT,
    smooth_weight: float = DEFAULT_SMOOTH_WEIGHT,
    damping: float = DEFAULT_DAMPING,
    max_step: float = DEFAULT_MAX_STEP,
    patience: int | None = DEFAULT_PATIENCE,
    min_progress: float = DEFAULT_MIN_PROGRESS,
    penalty: str = DEFAULT_PENALTY,
) -> RefineResult:
    """Refine candidates by preconditioned gradient steps, batched over tasks and candidates.

    Mirrors bfref.refine.refine: ``trajectories (B, K, N, 2)``, world frame, ``scenes`` a list of
    B Scene2D; returns ``trajectories (B, K, N, 2)`` (end waypoints bit-identical to the input),
    ``valid (B, K)``, ``iterations (B, K)``, ``cost (B, K)``. Runs under ``torch.no_grad``.

    When ``checks_per_segment + 1`` is a multiple of ``segment_points + 1`` the cost points are
    among the validity points (the same numbers, bit for bit), so a candidate with a cost point
    below ``margin`` is known invalid without the full check; only the others are checked at
    ``checks_per_segment``. The result is that of bfref either way.
    """
    x, scenes = _check(trajectories, scenes)
    B, K, N, _ = x.shape
    if N < 3:
        raise ValueError(f"trajectories need N >= 3 waypoints to refine, got N = {N}")
    _ref._check_options(iterations, margin, clearance, segment_points, checks_per_segment,
                        smooth_weight, damping, max_step, patience, min_progress)
    check_penalty(penalty)
    with torch.no_grad():
        hook = PlanarCost(scenes, x.dtype, x.device, margin=margin, clearance=clearance,
                          segment_points=segment_points, checks_per_segment=checks_per_segment,
                          max_step=max_step, penalty=penalty)
        task = torch.arange(B, device=x.device).repeat_interleave(K)
        out = descend(x.reshape(B * K, N, 2), task, hook, iterations=iterations,
                      smooth_weight=smooth_weight, damping=damping, max_step=max_step,
                      patience=patience, min_progress=min_progress)
    # every candidate left the loop as done (valid, stalled, or at the last iteration): the cost
    # from the listed obstacles is the full one (unlisted ones are beyond the hinge)
    return RefineResult(out.trajectories.reshape(B, K, N, 2), out.valid.reshape(B, K),
                        out.iterations.reshape(B, K), out.cost.reshape(B, K))


class Evaluation(NamedTuple):
    """What a cost hook of :func:`descend` reports on the active candidates ``(A, N, d)``.

    Fields
    ------
    valid : (A,) bool, the candidate passes the hook's validity check
    depth : (A,) the deepest violation (smaller is better; ``patience`` watches it)
    cost : (A,) the collision part of the objective (:func:`descend` adds the smoothness term)
    aux : tuple of (A, ...) tensors the hook needs for its gradient (selected with the batch)
    """

    valid: torch.Tensor
    depth: torch.Tensor
    cost: torch.Tensor
    aux: tuple


class Descent(NamedTuple):
    """Result of :func:`descend` on ``C`` candidates: ``trajectories (C, N, d)``, ``valid (C,)``,
    ``iterations (C,)``, ``cost (C,)`` (collision + smoothness at the returned trajectory)."""

    trajectories: torch.Tensor
    valid: torch.Tensor
    iterations: torch.Tensor
    cost: torch.Tensor


def _smoothness(x, smooth_weight: float):
    """Cost ``(A,)`` and gradient ``(A, N, d)`` of ``smooth_weight/2 sum ||x_{i-1} - 2 x_i +
    x_{i+1}||^2``."""
    acc = x[:, :-2] - 2.0 * x[:, 1:-1] + x[:, 2:]
    ga = smooth_weight * acc
    grad = torch.zeros_like(x)
    grad[:, :-2] += ga
    grad[:, 1:-1] -= 2.0 * ga
    grad[:, 2:] += ga
    return 0.5 * smooth_weight * (acc * acc).sum(dim=(1, 2)), grad


def descend(
    x,
    rows,
    hook,
    *,
    iterations: int = DEFAULT_ITERATIONS,
    smooth_weight: float = DEFAULT_SMOOTH_WEIGHT,
    damping: float = DEFAULT_DAMPING,
    max_step: float = DEFAULT_MAX_STEP,
    patience: int | None = DEFAULT_PATIENCE,
    min_progress: float = DEFAULT_MIN_PROGRESS,
) -> Descent:
    """The refinement algorithm of Sec. 8 of docs/method.md for any collision cost: one loop, the
    2D scenes and the Panda's joint space differ only in ``hook``.

    Each iteration the hook evaluates the active candidates (validity, depth, collision cost);
    a valid one, or one whose depth has not fallen by ``min_progress`` for more than
    ``patience`` checks, is done and returned as it is. The others take the step
    ``dx = -M^{-1} (grad_collision + grad_smoothness)`` of Eq. (16) on their interior
    waypoints, shrunk so that no waypoint moves by more than ``max_step``, then the hook's
    ``project`` (e.g. joint limits; identity in 2D). After ``iterations`` steps every candidate
    is checked once more and returned.

    Parameters
    ----------
    x : (C, N, d) tensor, N >= 3; end waypoints are never written (bit-identical on return)
    rows : (C,) int64 tensor, the task (scene) of each candidate, passed to the hook
    hook : object with ``start()``, ``evaluate(state, x, rows, it, last) -> (state,
        Evaluation)``, ``select(state, keep) -> state``, ``gradient(x, aux) -> (A, N, d)``
        (collision part) and ``project(x) -> x``; see :class:`PlanarCost`
    iterations, smooth_weight, damping, max_step, patience, min_progress : as in
        :func:`refine`

    Returns
    -------
    Descent
    """
    C, N, d = x.shape
    dev = x.device
    sw = float(smooth_weight)
    Minv = _dense_inverse(N, smooth_weight, damping, x.dtype, dev)
    flat = x.clone()
    valid = torch.zeros(C, dtype=torch.bool, device=dev)
    used = torch.zeros(C, dtype=torch.int64, device=dev)
    cost = torch.zeros(C, dtype=x.dtype, device=dev)
    # the state of the active candidates, compacted (written back to `flat`, `used`, ... when a
    # candidate is done): no scatter/gather of the whole batch per iteration
    active = torch.arange(C, device=dev)
    xa = flat.clone()
    best = torch.full((C,), torch.inf, dtype=x.dtype, device=dev)
    since = torch.zeros(C, dtype=torch.int64, device=dev)
    steps_a = torch.zeros(C, dtype=torch.int64, device=dev)
    tiny = torch.finfo(x.dtype).tiny
    state = hook.start()
    for it in range(int(iterations) + 1):
        last = it == int(iterations)
        state, ev = hook.evaluate(state, xa, rows[active], it, last)
        ok = ev.valid
        done = torch.ones_like(ok) if last else ok.clone()
        if patience is not None and not last:
            better = ev.depth < best - float(min_progress)
            best = torch.where(better, ev.depth, best)
            since = torch.where(better, 0, since + 1)
            done |= since > int(patience)
        aux = ev.aux
        if bool(done.any()):
            gone = active[done]
            valid[gone] = ok[done]
            flat[gone] = xa[done]
            used[gone] = steps_a[done]
            xd = xa[done]
            acc = xd[:, :-2] - 2.0 * xd[:, 1:-1] + xd[:, 2:]
            cost[gone] = ev.cost[done] + 0.5 * sw * (acc * acc).sum(dim=(1, 2))
            if last or bool(done.all()):
                break
            keep = ~done
            active, xa, best, since, steps_a = (t[keep] for t in (active, xa, best, since,
                                                                     steps_a))
            aux = tuple(t[keep] for t in aux)
            state = hook.select(state, keep)
        grad = hook.gradient(xa, aux)
        _, g_smooth = _smoothness(xa, sw)
        grad = grad + g_smooth
        A = xa.shape[0]  # one GEMM for every candidate and every coordinate
        rhs = grad[:, 1:-1].transpose(0, 1).reshape(N - 2, d * A)
        step = -(Minv @ rhs).reshape(N - 2, A, d).transpose(0, 1)  # (A, N-2, d)
        longest = torch.sqrt((step * step).sum(dim=-1)).amax(dim=1)
        scale = torch.clamp(float(max_step) / torch.clamp(longest, min=tiny), max=1.0)
        xa[:, 1:-1] = hook.project(xa[:, 1:-1] + scale[:, None, None] * step)
        steps_a += 1
    return Descent(flat, valid, used, cost)


class PlanarCost:
    """The 2D cost hook of :func:`descend`: Eq. (15)'s collision hinge over per-segment obstacle
    lists, the validity of :func:`bfref.metrics.evaluate` (nested and Lipschitz-culled when the
    cost points are among the check points), no projection.

    Parameters
    ----------
    scenes : list of B Scene2D; dtype, device : of the candidates
    margin, clearance, segment_points, checks_per_segment, max_step, penalty : as in
        :func:`refine`
    """

    def __init__(self, scenes, dtype, device, *, margin, clearance, segment_points,
                 checks_per_segment, max_step, penalty):
        self.c, self.cv = int(segment_points), int(checks_per_segment)
        self.nested = (self.cv + 1) % (self.c + 1) == 0
        self.eps, self.margin = float(margin) + float(clearance), float(margin)
        self.reach = self.eps + REFRESH_EVERY * float(max_step)
        self.penalty = penalty
        self.table = _table(pad_scenes(scenes, dtype, device))
        self.slack = 1024 * torch.finfo(dtype).eps

    def start(self):
        return None

    def select(self, near, keep):
        return near.select(keep)

    def project(self, x):
        return x

    def evaluate(self, near, xa, rows, it, last):
        c, cv, margin = self.c, self.cv, self.margin
        if it % REFRESH_EVERY == 0:
            near = _near_lists(xa, self.table, rows, self.reach)
        sd, pen, force = _distance(near, xa, c, not last, self.eps, self.penalty)
        ok = (sd >= margin).all(dim=1)
        if cv != c and self.nested:
            if bool(ok.any()):
                idx = ok.nonzero()[:, 0]
                ok = ok.clone()
                ok[idx] = _valid_between(near.select(idx), xa[idx], sd[idx], c, cv, margin,
                                         self.slack)
        elif cv != c:
            sdv = _distance(near, xa, cv, False)[0]
            ok = (sdv >= margin).all(dim=1)
        depth = (margin - torch.clamp(sd, max=self.eps)).amax(dim=1)  # as bfref: exact
        cost = (1.0 / (c + 1)) * pen.sum(dim=1)
        return near, Evaluation(ok, depth, cost, (pen, force) if force is not None else ())

    def gradient(self, xa, aux):
        pen, force = aux
        return collision_gradient(xa, force, self.c)


def collision_gradient(x, force, c: int):
    """d(collision cost)/dx ``(A, N, d)`` from the pushes ``force (A, P, d)`` at the dense points
    (a point at fraction ``s`` of a segment passes ``1 - s`` to its first and ``s`` to its last
    waypoint)."""
    A, N, d = x.shape
    gp = -(1.0 / (c + 1)) * force
    s = _fractions(c, x.dtype, x.device)
    seg = gp[:, :-1].reshape(A, N - 1, c + 1, d)
    grad = torch.zeros_like(x)
    grad[:, :-1] += ((1.0 - s) * seg).sum(dim=2)
    grad[:, 1:] += (s * seg).sum(dim=2)
    grad[:, -1] += gp[:, -1]
    return grad
