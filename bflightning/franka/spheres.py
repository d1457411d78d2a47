"""A conservative sphere model of the Panda and a differentiable joint-space collision cost against
a scene's primitives (a World's boxes, cylinders and spheres, or a tabletop's boxes), batched.

Model
-----
Every collision link of :data:`~bflightning.franka.collision.COLLISION_LINKS` carries a few spheres
(centres in the link frame, radii) whose union **covers** the convex hull of its URDF collision
mesh, the same hull :class:`~bflightning.franka.collision.FrankaCollisionChecker` checks; the fit
and its guarantee are in :mod:`bflightning.franka.sphere_fit`. The shipped model is
``bflightning/franka/panda_spheres.json`` (package data), written by
``fixtures/franka/make_panda_spheres.py``
(:class:`~bflightning.franka.sphere_fit.SphereModel`, re-exported here).

Hence **sphere-free implies FCL-free**: when no sphere touches a box, no hull does. The converse
fails (false alarms) where a sphere bulges past its hull. ``tests/test_franka_spheres.py`` checks
it against FCL on 500 seeded random configurations; ``benchmarks/bench_franka_spheres.py``
measured, on 10,000 uniform configurations in 10 scenes (56 spheres, 52 counted): 2,207 FCL
collisions, 0 missed, 276 false alarms (3.5% of the 7,793 free ones); the sphere distance is never
above FCL's hull distance, and below it by 15 mm (median) / 28 mm (95th percentile).

Which pairs count (mirroring the FCL checker): every link except ``panda_link0`` against the
obstacles (the base is static; FCL checks it once), and every link except ``panda_link0`` and
``panda_link1`` against the table. Self-collision is not modelled: these spheres bulge about a
centimetre past the hulls, which for the close wrist pairs flags 53% of the self-collision-free
uniform configurations (3,000 measured; FCL's checker stays the judge of validity).

Frames and shapes
-----------------
World = the base frame of :mod:`bflightning.franka.robot`. Primitives are rows
``[cx, cy, cz, sx, sy, sz, yaw]`` (:class:`~bflightning.franka.scene.TabletopScene`'s boxes, or a
:class:`~bflightning.franka.world.World`'s primitives with their kinds and tilts alongside:
:class:`SceneBoxes`; every "box" below is any primitive, its distance
:func:`primitive_signed_distance`). Tasks may
carry different scenes: boxes are ``(*T, nb, 7)`` and configurations ``(*T, *M, 7)``, the task
shape ``T`` leading (as ``q_start`` in :mod:`bflightning.twins.joint`): e.g. boxes ``(B, nb, 7)``
and ``q`` ``(B, K, N, 7)``, or boxes ``(nb, 7)`` shared by every configuration.

Cost
----
``sd[s, b] = sdf_b(c_s(q)) - r_s``, the signed distance of sphere ``s`` to box ``b`` (exact
Euclidean distance of the centre to the box outside, minus the depth inside), and

    cost(q) = sum_{s, b} max(0, margin - sd[s, b])

a hinge, zero exactly when every counted sphere is at least ``margin`` from every box, and
differentiable in ``q`` wherever no ``sd`` equals ``margin`` (autograd; a subgradient there).
:meth:`SphereCollision.collision_cost` skips, before any gradient is recorded, the pairs whose
link's (then sphere's) bounding ball is ``margin`` clear of a box's z slab or footprint circle;
those hinges are exactly 0, so the sum equals the dense one. ``q`` is in world joint angles:
decanonicalize a canonical plan (``q1 + q1_start``) first; the gradient is the same in both.
Joint limits are not part of the cost: :func:`bflightning.franka.kinematics.project_to_limits`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from bflightning.franka.collision import FrankaCollisionChecker
from bflightning.franka.kinematics import PandaKinematics
from bflightning.franka.robot import load_panda
from bflightning.franka.sphere_fit import (
    SPHERES_FORMAT,
    SPHERES_PATH,
    SphereModel,
    load_sphere_model,
)
from bflightning.franka.world import BOX, CYLINDER, World, as_world, quaternion_matrix
from bflightning.robots import Arm
from bflightning.twins._validate import as_float_tensor

__all__ = [
    "SPHERES_PATH",
    "SPHERES_FORMAT",
    "SphereModel",
    "load_sphere_model",
    "SceneBoxes",
    "scene_boxes",
    "box_signed_distance",
    "box_signed_distance_all_pairs",
    "primitive_signed_distance",
    "primitive_signed_distance_all_pairs",
    "SphereCollision",
    "Conservativeness",
    "check_conservative",
]

# -- primitives -----------------------------------------------------------------------------------
class SceneBoxes(NamedTuple):
    """The primitives of one or more scenes (:class:`~bflightning.franka.world.World` or tabletop)
    as tensors.

    Fields
    ------
    boxes : (*T, nb, 7) tensor, rows ``[cx, cy, cz, sx, sy, sz, yaw]``, world frame: the centre,
        the size of :mod:`bflightning.franka.world` (a box's half extents, a cylinder's
        ``(r, r, half_height)``, a sphere's ``(r, r, r)``) and the turn about the base axis
    is_table : (*T, nb) bool tensor; a ``support`` primitive (the table top: not checked
        against ``panda_link1``)
    valid : (*T, nb) bool tensor; False for the padding of scenes with fewer primitives
    kind : (*T, nb) int64 tensor of indices into :data:`~bflightning.franka.world.KINDS`, or
        None when every primitive is an upright box (a tabletop scene)
    tilt : (*T, nb, 3, 3) tensor, ``R(tilt)`` (applied before the yaw: ``world_from_prim =
        Rz(yaw) R(tilt)``), or None when every primitive is an upright box
    """

    boxes: torch.Tensor
    is_table: torch.Tensor
    valid: torch.Tensor
    kind: torch.Tensor | None = None
    tilt: torch.Tensor | None = None


def scene_boxes(scenes, *, dtype=torch.float64, device=None) -> SceneBoxes:
    """The primitives of a scene, or of a list of ``T`` scenes (padded).

    Parameters
    ----------
    scenes : World or TabletopScene (:func:`~bflightning.franka.world.as_world`: a tabletop's
        obstacles, then its table), or a sequence of them (one per task)
    dtype, device : of ``boxes`` (and ``tilt``)

    Returns
    -------
    SceneBoxes with ``boxes`` ``(nb, 7)`` for one scene (a tabletop: ``nb`` = obstacles + 1, the
    table last), ``(T, nb_max, 7)`` for a sequence (padding rows are unit boxes marked invalid);
    ``kind`` and ``tilt`` are None when every primitive of every scene is an upright box, so a
    tabletop scene gives the tensors (and every number computed from them) it always gave
    """
    single = hasattr(scenes, "obstacles") or isinstance(scenes, World)
    worlds = [as_world(s) for s in ([scenes] if single else list(scenes))]
    if not worlds:
        raise ValueError("scene_boxes needs at least one scene")
    nb = max(len(w) for w in worlds)
    boxes = np.zeros((len(worlds), nb, 7))
    boxes[:, :, 3:6] = 1.0
    is_table = np.zeros((len(worlds), nb), dtype=bool)
    valid = np.zeros((len(worlds), nb), dtype=bool)
    kind = np.zeros((len(worlds), nb), dtype=np.int64)
    tilt = np.tile(np.eye(3), (len(worlds), nb, 1, 1))
    for i, w in enumerate(worlds):
        k = len(w)
        boxes[i, :k, :3], boxes[i, :k, 3:6], boxes[i, :k, 6] = w.position, w.size, w.yaw
        is_table[i, :k] = w.support
        valid[i, :k] = True
        kind[i, :k] = w.kind
        tilt[i, :k] = np.where(w.upright[:, None, None], np.eye(3), quaternion_matrix(w.tilt))
    plain = not np.any(kind != BOX) and np.array_equal(tilt, np.broadcast_to(np.eye(3), tilt.shape))
    out = SceneBoxes(
        torch.from_numpy(boxes).to(dtype=dtype, device=device),
        torch.from_numpy(is_table).to(device=device),
        torch.from_numpy(valid).to(device=device),
        None if plain else torch.from_numpy(kind).to(device=device),
        None if plain else torch.from_numpy(tilt).to(dtype=dtype, device=device),
    )
    return SceneBoxes(*(None if t is None else t[0] for t in out)) if single else out


def _safe_sqrt(sq) -> torch.Tensor:
    """sqrt(sq) for sq >= 0 with a zero gradient where sq == 0, not sqrt's infinite one."""
    pos = sq > 0
    return torch.where(pos, torch.sqrt(torch.where(pos, sq, torch.ones_like(sq))), 0.0)


def _untilt(local, tilt) -> torch.Tensor:
    """``R(tilt)^T local`` for local ``(..., 3)`` and tilt ``(..., 3, 3)``, written out (so the
    identity gives the coordinates bit for bit)."""
    x, y, z = local[..., 0], local[..., 1], local[..., 2]
    return torch.stack([x * tilt[..., 0, j] + y * tilt[..., 1, j] + z * tilt[..., 2, j]
                        for j in range(3)], -1)


def _local_distance(local, size, kind) -> torch.Tensor:
    """Signed distance ``(...)`` of primitive-frame points ``local`` ``(..., 3)`` to primitives
    of ``size`` ``(..., 3)`` and ``kind`` ``(...)`` (None: boxes), differentiable."""
    a = local.abs() - size
    box = _safe_sqrt(torch.relu(a).square().sum(dim=-1)) + torch.clamp(
        a.max(dim=-1).values, max=0.0)
    if kind is None:
        return box
    rho = _safe_sqrt(local[..., 0].square() + local[..., 1].square())
    dc = torch.stack([rho - size[..., 0], local[..., 2].abs() - size[..., 2]], -1)
    cyl = _safe_sqrt(torch.relu(dc).square().sum(dim=-1)) + torch.clamp(
        dc.max(dim=-1).values, max=0.0)
    ball = _safe_sqrt(local.square().sum(dim=-1)) - size[..., 0]
    return torch.where(kind == BOX, box, torch.where(kind == CYLINDER, cyl, ball))


def box_signed_distance(p, boxes) -> torch.Tensor:
    """Signed distance of points to z-yawed boxes (negative inside), differentiable in ``p``.

    Parameters
    ----------
    p : (..., 3) tensor, world frame
    boxes : (..., nb, 7) tensor, broadcastable against ``p[..., None, :]``

    Returns
    -------
    (..., nb) tensor, metres: the Euclidean distance to the box outside it, minus the distance to
    its surface inside it
    """
    d = p.unsqueeze(-2) - boxes[..., :3]
    c, s = torch.cos(boxes[..., 6]), torch.sin(boxes[..., 6])
    local = torch.stack(
        [c * d[..., 0] + s * d[..., 1], c * d[..., 1] - s * d[..., 0], d[..., 2]], dim=-1
    )
    a = local.abs() - boxes[..., 3:6]
    sq = torch.relu(a).square().sum(dim=-1)
    out = sq > 0
    # sqrt(sq) with a zero gradient where sq == 0 (inside), not sqrt's infinite one
    outside = torch.where(out, torch.sqrt(torch.where(out, sq, torch.ones_like(sq))), 0.0)
    inside = torch.clamp(a.max(dim=-1).values, max=0.0)
    return outside + inside


def primitive_signed_distance(p, boxes, kind=None, tilt=None) -> torch.Tensor:
    """Signed distance of points to oriented boxes, cylinders and spheres (negative inside),
    differentiable in ``p`` (finite gradients everywhere, also on a cylinder's axis and at a
    sphere's centre).

    The primitive-frame point is ``R(tilt)^T (Rz(yaw)^T (p - c))``, the yaw turn computed as
    :func:`box_signed_distance` does it; a box's distance is :func:`box_signed_distance`'s, a
    cylinder's (axis local z) ``|max(d, 0)| + min(max(d), 0)`` with ``d = (|xy| - r, |z| - h)``,
    a sphere's ``|p - c| - r``. With ``kind`` and ``tilt`` None it is
    :func:`box_signed_distance`, bit for bit (and so for upright boxes in any world).

    Parameters
    ----------
    p : (..., 3) tensor, world frame
    boxes : (..., nb, 7) tensor (:class:`SceneBoxes` rows), broadcastable against
        ``p[..., None, :]``
    kind : (..., nb) int tensor or None (boxes); tilt : (..., nb, 3, 3) tensor or None (upright)

    Returns
    -------
    (..., nb) tensor, metres
    """
    if kind is None and tilt is None:
        return box_signed_distance(p, boxes)
    d = p.unsqueeze(-2) - boxes[..., :3]
    c, s = torch.cos(boxes[..., 6]), torch.sin(boxes[..., 6])
    local = torch.stack(
        [c * d[..., 0] + s * d[..., 1], c * d[..., 1] - s * d[..., 0], d[..., 2]], dim=-1
    )
    if tilt is not None:
        local = _untilt(local, tilt)
    return _local_distance(local, boxes[..., 3:6], kind)


def box_signed_distance_all_pairs(p, boxes) -> torch.Tensor:
    """The values of :func:`box_signed_distance` for every point against every box of its task,
    without gradients, two to three times faster on one CPU thread (1.8x and 3.0x in two runs of
    ``benchmarks/bench_franka_features.py`` on a loaded 2-core machine): each task's points are
    moved into all of its box frames by one ``(P, 3) x (3, 3 nb)`` matrix product and the rest is
    done in place. For the argmin of a minimum whose winner is then recomputed differentiably
    (:meth:`bflightning.franka.features.WaypointFeatures._link_distances`).

    Parameters
    ----------
    p : (T, ..., 3) tensor, world frame
    boxes : (T, nb, 7) tensor, the boxes of each of the T tasks

    Returns
    -------
    (T, ..., nb) tensor, metres; equal to :func:`box_signed_distance` up to float rounding (the
    rotation is applied as ``R p - R t`` instead of ``R (p - t)``: a few ulp of the coordinates)

    Examples
    --------
    >>> p = torch.tensor([[[0.0, 0.0, 2.0], [0.0, 0.0, 0.0]]], dtype=torch.float64)
    >>> b = torch.tensor([[[0.0, 0.0, 0.0, 0.5, 0.5, 0.5, 0.3]]], dtype=torch.float64)
    >>> box_signed_distance_all_pairs(p, b)[0, :, 0].tolist()
    [1.5, -0.5]
    """
    return primitive_signed_distance_all_pairs(p, boxes)


def primitive_signed_distance_all_pairs(p, boxes, kind=None, tilt=None) -> torch.Tensor:
    """The values of :func:`primitive_signed_distance` for every point against every primitive
    of its task, without gradients, by :func:`box_signed_distance_all_pairs`'s matrix product
    (the rotation rows ``R(tilt)^T Rz(yaw)^T``). A task of upright boxes takes exactly
    :func:`box_signed_distance_all_pairs`'s operations (the same numbers).

    Parameters
    ----------
    p : (T, ..., 3) tensor, world frame
    boxes : (T, nb, 7) tensor; kind : (T, nb) int tensor or None; tilt : (T, nb, 3, 3) or None

    Returns
    -------
    (T, ..., nb) tensor, metres; equal to :func:`primitive_signed_distance` up to float rounding
    """
    if p.shape[0] != boxes.shape[0] or boxes.ndim != 3 or boxes.shape[-1] != 7:
        raise ValueError(f"points {tuple(p.shape)} and boxes {tuple(boxes.shape)}: expected "
                         "(T, ..., 3) and (T, nb, 7)")
    with torch.no_grad():
        T, nb = boxes.shape[0], boxes.shape[1]
        out = []
        for i in range(T):
            b = boxes[i]
            c, s = torch.cos(b[:, 6]), torch.sin(b[:, 6])
            z, o = torch.zeros_like(c), torch.ones_like(c)
            # rows of R: local = R (p - centre), as box_signed_distance's yaw turn
            R = torch.stack([torch.stack([c, s, z], -1), torch.stack([-s, c, z], -1),
                             torch.stack([z, z, o], -1)], -2)  # (nb, 3, 3)
            ki = None if kind is None else kind[i]
            plain = ki is None or not bool(ki.any())
            if tilt is not None and not bool((tilt[i] == torch.eye(3, dtype=tilt.dtype,
                                                                   device=tilt.device)).all()):
                R = tilt[i].transpose(-1, -2) @ R
                plain = False
            W = R.permute(2, 0, 1).reshape(3, 3 * nb)  # W[j, 3 b + k] = R[b, k, j]
            off = (R @ b[:, :3, None])[..., 0].reshape(3 * nb)
            local = (p[i].reshape(-1, 3) @ W).sub_(off).view(-1, nb, 3)
            if plain:
                a = local.abs_().sub_(b[:, 3:6])
                inside = a.amax(-1).clamp_(max=0.0)
                outside = a.clamp_(min=0.0).square_().sum(-1).sqrt_()
                sd = outside.add_(inside)
            else:
                sd = _local_distance(local, b[:, 3:6], ki)
            out.append(sd.view(*p.shape[1:-1], nb))
        return torch.stack(out)


# -- the collision model ---------------------------------------------------------------------------
class SphereCollision:
    """Sphere-box distances, collision test and hinge cost of Panda configurations.

    Parameters
    ----------
    model : SphereModel, default the robot's cached one (:func:`load_sphere_model`)
    robot : Arm (any robot description), default :func:`~bflightning.franka.robot.load_panda`
    dtype : torch dtype, default float64
    device : torch device or None

    Attributes
    ----------
    kinematics : PandaKinematics (``.lower``, ``.upper``: the URDF joint limits)
    links : tuple of S str, the link of each counted sphere (``panda_link0`` is not counted)
    radii : (S,) tensor

    Examples
    --------
    >>> from bflightning.franka.scene import default_scene
    >>> col = SphereCollision()
    >>> boxes = scene_boxes(default_scene())
    >>> ready = torch.tensor([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    >>> float(col.collision_cost(ready, boxes))
    0.0
    """

    def __init__(
        self,
        model: SphereModel | None = None,
        *,
        robot: Arm | None = None,
        dtype=torch.float64,
        device=None,
    ):
        robot = robot or load_panda()
        model = model or load_sphere_model(robot=robot)
        self.kinematics = PandaKinematics(robot, dtype=dtype, device=device)
        self.dtype, self.device = dtype, device
        self.dof = robot.dof
        base, link1 = robot.description.collision_links[:2]  # static; not checked on the table
        order = robot.links
        keep = [i for i, name in enumerate(model.links) if name != base]
        self.model = model
        self.links = tuple(model.links[i] for i in keep)
        # spheres of one link are contiguous (SphereModel orders them by COLLISION_LINKS)
        self._groups = []
        for name in dict.fromkeys(self.links):
            idx = [i for i, n in enumerate(self.links) if n == name]
            if idx != list(range(idx[0], idx[-1] + 1)):
                raise ValueError(f"sphere model: the spheres of {name} are not contiguous")
            self._groups.append((order.index(name), slice(idx[0], idx[-1] + 1)))
        self._centres = torch.from_numpy(model.centres[keep].copy()).to(dtype=dtype, device=device)
        self.radii = torch.from_numpy(model.radii[keep].copy()).to(dtype=dtype, device=device)
        self._on_link1 = torch.tensor([n == link1 for n in self.links], device=device)
        # broad phase: one bounding sphere per link around its spheres (link frame)
        c, r = model.centres[keep], model.radii[keep]
        g_centre = np.stack([c[sl].mean(axis=0) for _, sl in self._groups])
        g_radius = [
            np.max(np.linalg.norm(c[sl] - g, axis=1) + r[sl])
            for g, (_, sl) in zip(g_centre, self._groups, strict=True)
        ]
        self._g_link = torch.tensor([link for link, _ in self._groups], device=device)
        self._g_centre = torch.from_numpy(g_centre).to(dtype=dtype, device=device)
        self._g_radius = torch.tensor(g_radius, dtype=dtype, device=device)
        self._g_start = torch.tensor([sl.start for _, sl in self._groups], device=device)
        self._g_count = torch.tensor([sl.stop - sl.start for _, sl in self._groups], device=device)
        self._g_link1 = self._g_link == order.index(link1)

    def sphere_centres(self, q) -> torch.Tensor:
        """World positions ``(..., S, 3)`` of the counted spheres for ``q`` ``(..., 7)``."""
        return self._world(*self.kinematics.link_frames(q), self._centres)

    def _world(self, Rs, ts, points, slices=None) -> torch.Tensor:
        """``(..., X, 3)`` world positions of ``points`` (X, 3): ``points[slices[g]]`` lie in the
        frame of link group ``g`` (default: the spheres of each group)."""
        slices = slices or [sl for _, sl in self._groups]
        parts = []
        for (link, _), sl in zip(self._groups, slices, strict=True):
            R, t = Rs[link], ts[link]
            local = points[sl]  # (k, 3): world = R @ local + t, as one flat matrix product
            world = (R.reshape(-1, 3) @ local.T).reshape(R.shape[:-1] + (len(local),))
            parts.append(world.transpose(-1, -2) + t.unsqueeze(-2))
        return torch.cat(parts, dim=-2)

    def signed_distance(self, q, boxes: SceneBoxes) -> torch.Tensor:
        """Signed distance of every counted sphere to every box.

        Parameters
        ----------
        q : (*T, *M, 7) tensor, radians
        boxes : SceneBoxes with ``boxes`` ``(*T, nb, 7)`` (:func:`scene_boxes`)

        Returns
        -------
        sd : (*T, *M, S, nb) tensor, metres (negative in penetration); ``+inf`` for the pairs that
        are not checked (``panda_link1`` and the table, padding boxes)
        """
        q, (b, kind, tilt), shape = self._inputs(q, boxes)
        centres = self.sphere_centres(q)
        sd = primitive_signed_distance(
            centres, b[:, None, None], None if kind is None else kind[:, None, None],
            None if tilt is None else tilt[:, None, None]) - self.radii[:, None]
        sd = torch.where(self._checked(boxes, self._on_link1), sd, torch.inf)
        return sd.reshape(shape + sd.shape[-2:])

    def _inputs(self, q, boxes: SceneBoxes):
        """``q`` as ``(Tn, Mn, 7)``, the primitives as ``(boxes (Tn, nb, 7), kind (Tn, nb) or
        None, tilt (Tn, nb, 3, 3) or None)`` and the shape ``(*T, *M)``."""
        q = as_float_tensor(q, "q", last_dim=self.dof, dtype=self.dtype, device=self.device)
        b = boxes.boxes.to(dtype=self.dtype, device=self.device)
        T = tuple(b.shape[:-2])
        if q.ndim - 1 < len(T) or tuple(q.shape[: len(T)]) != T:
            raise ValueError(
                f"q of shape {tuple(q.shape)} does not start with the task shape {T} of the boxes"
            )
        M = tuple(q.shape[len(T) : -1])
        Tn = int(np.prod(T)) if T else 1
        nb = b.shape[-2]
        kind = None if boxes.kind is None else boxes.kind.to(self.device).reshape(Tn, nb)
        tilt = (None if boxes.tilt is None else
                boxes.tilt.to(dtype=self.dtype, device=self.device).reshape(Tn, nb, 3, 3))
        return q.reshape(Tn, -1, self.dof), (b.reshape(Tn, nb, 7), kind, tilt), T + M

    def _checked(self, boxes: SceneBoxes, on_link1) -> torch.Tensor:
        """``(Tn, 1, X, nb)`` bool: pairs that count, for X spheres or links (``on_link1``)."""
        nb = boxes.boxes.shape[-2]
        table = boxes.is_table.to(self.device).reshape(-1, 1, 1, nb)
        valid = boxes.valid.to(self.device).reshape(-1, 1, 1, nb)
        return valid & ~(table & on_link1[:, None])

    @staticmethod
    def _near(p, radius, b, margin: float, ball=None) -> torch.Tensor:
        """Broad phase, ``(..., X, nb)`` bool for centres ``p`` ``(..., X, 3)`` of radii ``(X,)``
        and boxes ``b`` ``(..., nb, 7)``: False where the ball is ``margin`` clear of the box's z
        slab or of the vertical cylinder around its footprint, so that every sphere inside the
        ball has a hinge of exactly 0 against that box.

        ``ball`` ``(..., nb)``: the bounding radius of each primitive that is not an upright box
        (:meth:`~bflightning.franka.world.World.bounding_radius`), 0 for an upright box, or None
        (upright boxes only). Such a primitive is near where the ball reaches within ``margin``
        of its bounding ball."""
        p, b = p.unsqueeze(-2), b.unsqueeze(-3)
        reach = radius[:, None] + margin
        dz = (p[..., 2] - b[..., 2]).abs() - b[..., 5]
        dxy2 = (p[..., 0] - b[..., 0]).square() + (p[..., 1] - b[..., 1]).square()
        foot2 = b[..., 3].square() + b[..., 4].square()
        # hypot(dx, dy) < reach + hypot(hx, hy), squared (both sides >= 0)
        near = (dz < reach) & (dxy2 < (reach + foot2.sqrt()).square())
        if ball is None:
            return near
        ball = ball.unsqueeze(-2)
        d2 = dxy2 + (p[..., 2] - b[..., 2]).square()
        return torch.where(ball > 0, d2 < (reach + ball).square(), near)

    @staticmethod
    def _ball(b, kind, tilt):
        """``(Tn, nb)`` bounding radii of the primitives that are not upright boxes (0 for an
        upright box), or None when all are upright boxes (:meth:`_near`)."""
        if kind is None and tilt is None:
            return None
        size = b[..., 3:6]
        r = torch.where(kind == BOX, size.norm(dim=-1),
                        torch.where(kind == CYLINDER, torch.hypot(size[..., 0], size[..., 2]),
                                    size[..., 0]))
        upright_box = kind == BOX
        if tilt is not None:
            eye = torch.eye(3, dtype=tilt.dtype, device=tilt.device)
            upright_box = upright_box & (tilt == eye).flatten(-2).all(-1)
        return torch.where(upright_box, torch.zeros_like(r), r)

    def min_distance(self, q, boxes: SceneBoxes) -> torch.Tensor:
        """Smallest sphere-box signed distance ``(*T, *M)``: a lower bound of the hull distance
        FCL measures (when positive)."""
        return self.signed_distance(q, boxes).flatten(-2).min(dim=-1).values

    def in_collision(self, q, boxes: SceneBoxes, *, margin: float = 0.0) -> torch.Tensor:
        """``(*T, *M)`` bool: some counted sphere is closer than ``margin`` to a box (at
        ``margin = 0``, False implies FCL reports no scene collision)."""
        return self.min_distance(q, boxes) < margin

    def collision_cost(self, q, boxes: SceneBoxes, *, margin: float = 0.0) -> torch.Tensor:
        """Hinge collision cost ``sum_{s,b} max(0, margin - sd[s, b])`` (module docstring).

        Parameters
        ----------
        q : (*T, *M, 7) tensor, radians; gradients flow to it
        boxes : SceneBoxes with ``boxes`` ``(*T, nb, 7)``
        margin : float >= 0, metres, default 0

        Returns
        -------
        cost : (*T, *M) tensor, metres; exactly 0 where every sphere is ``margin`` clear
        """
        if not (np.isfinite(margin) and margin >= 0):
            raise ValueError(f"margin must be a finite number >= 0, got {margin}")
        q, (b, kind, tilt), shape = self._inputs(q, boxes)
        ball = self._ball(b, kind, tilt)
        Tn, Mn = q.shape[:2]
        Rs, ts = self.kinematics.link_frames(q)
        centres = self._world(Rs, ts, self._centres)  # (Tn, Mn, S, 3)
        with torch.no_grad():
            # broad phase per link, then per sphere of the links that are near a box
            one = [slice(g, g + 1) for g in range(len(self._groups))]
            g_world = self._world(Rs, ts, self._g_centre, one)  # (Tn, Mn, G, 3)
            near = self._near(g_world, self._g_radius, b[:, None], margin,
                              None if ball is None else ball[:, None])
            near &= self._checked(boxes, self._g_link1)
            ti, mi, gi, ki = torch.nonzero(near, as_tuple=True)
            rep = self._g_count[gi]
            first = torch.cumsum(rep, 0) - rep
            within = torch.arange(int(rep.sum()), device=rep.device) - first.repeat_interleave(rep)
            si = self._g_start[gi].repeat_interleave(rep) + within
            ti, mi, ki = (x.repeat_interleave(rep) for x in (ti, mi, ki))
            p, bk = centres[ti, mi, si].detach(), b[ti, ki]
            keep = self._near(p[:, None], self.radii[si, None], bk[:, None], margin,
                              None if ball is None else ball[ti, ki][:, None])[:, 0, 0]
            ti, mi, si, ki = ti[keep], mi[keep], si[keep], ki[keep]
        sd = primitive_signed_distance(
            centres[ti, mi, si], b[ti, ki].unsqueeze(-2),
            None if kind is None else kind[ti, ki].unsqueeze(-1),
            None if tilt is None else tilt[ti, ki].unsqueeze(-3))[:, 0]
        sd = sd - self.radii[si]
        cost = torch.zeros(Tn * Mn, dtype=sd.dtype, device=sd.device)
        cost = cost.index_add(0, ti * Mn + mi, torch.relu(margin - sd))
        return cost.reshape(shape)

    def cost_and_grad(self, q, boxes: SceneBoxes, *, margin: float = 0.0):
        """The cost ``(*T, *M)`` and its gradient ``(*T, *M, 7)`` in ``q`` (detached tensors);
        configurations are independent, so the gradient of the sum is each one's gradient."""
        q = as_float_tensor(q, "q", last_dim=self.dof, dtype=self.dtype, device=self.device)
        with torch.enable_grad():
            q = q.detach().requires_grad_(True)
            cost = self.collision_cost(q, boxes, margin=margin)
            (grad,) = torch.autograd.grad(cost.sum(), q)
        return cost.detach(), grad


# -- the check against FCL -------------------------------------------------------------------------
class Conservativeness(NamedTuple):
    """Sphere model against FCL on configurations of scenes (counts over all of them).

    Fields
    ------
    n : int, configurations checked
    fcl_collisions : int, configurations FCL finds in collision with the table or an obstacle
    sphere_collisions : int, configurations with a sphere touching a box
    missed : int, FCL collisions with every sphere clear (0 for a conservative model)
    false_alarms : int, sphere collisions FCL finds free
    false_alarm_rate : float, ``false_alarms / (n - fcl_collisions)`` (of the free ones)
    """

    n: int
    fcl_collisions: int
    sphere_collisions: int
    missed: int
    false_alarms: int
    false_alarm_rate: float


def check_conservative(collision: SphereCollision, scenes, q) -> Conservativeness:
    """Compare sphere collision with FCL's (hull meshes, scene only, margin 0).

    Parameters
    ----------
    collision : SphereCollision
    scenes : sequence of T World or TabletopScene
    q : (T, M, 7) float array, radians; row ``i`` is checked in ``scenes[i]``

    Returns
    -------
    Conservativeness
    """
    q = np.asarray(q, dtype=np.float64)
    scenes = list(scenes)
    d = collision.dof
    if q.ndim != 3 or q.shape[0] != len(scenes) or q.shape[2] != d:
        raise ValueError(f"q must have shape ({len(scenes)}, M, {d}), got {q.shape}")
    fcl = np.stack(
        [
            FrankaCollisionChecker(s, robot=collision.kinematics.robot, self_collision=False)
            .in_collision(qi)
            for s, qi in zip(scenes, q, strict=True)
        ]
    )
    with torch.no_grad():
        mine = collision.in_collision(torch.from_numpy(q), scene_boxes(scenes)).cpu().numpy()
    free = int((~fcl).sum())
    false_alarms = int((mine & ~fcl).sum())
    return Conservativeness(
        n=int(q.shape[0] * q.shape[1]),
        fcl_collisions=int(fcl.sum()),
        sphere_collisions=int(mine.sum()),
        missed=int((fcl & ~mine).sum()),
        false_alarms=false_alarms,
        false_alarm_rate=false_alarms / free if free else 0.0,
    )
