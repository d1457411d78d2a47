"""Per-waypoint collision features of the Panda: what the arm's network reads of the scene at
every waypoint (torch, batched, differentiable FK of :mod:`bflightning.franka.spheres`).

The 2D network reads its map at every waypoint; the arm's network used to see only a global
embedding of a coarse top-down occupancy, so it could not tell which waypoint of a candidate is
in collision. These features give it that view, in the canonical frame.

Frames
------
The arm's canonical frame is the q1 shift of :mod:`bflightning.twins.joint`: ``q_canon = q -
q1_start e1``, with the scene turned about the base's z-axis by ``-q1_start``
(:func:`canonical_boxes`). Forward kinematics commutes with that pair: the sphere centres of
``q_canon`` in the turned scene are the world centres of ``q`` turned by ``-q1_start``, so every
distance below is the same in both frames and a network reading the features in the canonical
frame stays exactly equivariant (up to float rounding of the rotation).

Features (``F = 2 G + 3 + 7`` channels per waypoint, ``G`` = 10 link groups)
------------------------------------------------------------------------------
- ``tanh(sd_obstacles / scale)`` per link: the smallest signed distance (metres) of the link's
  spheres to the obstacles, squashed (``scale`` 0.1 m);
- ``tanh(sd_table / scale)`` per link (links that never meet the table read ``+1``);
- the end effector's canonical position (metres, base frame);
- ``tanh(d P / d q)``: the gradient in joint space of the soft penetration potential
  ``P(q) = tau sum_g softplus((clearance - sd_g(q)) / tau)`` (``clearance`` 0.05 m, ``tau``
  0.02 m), summed over the links' obstacle and table distances: the direction a waypoint would
  move to clear the scene (``torch.func.grad``, so the features compose with the jvp of the
  average-velocity objective).

The scene's primitives (a :class:`~bflightning.franka.world.World`'s boxes, cylinders and
spheres, or a tabletop's boxes) travel as one packed tensor ``(B, nb, 19)``: ``[cx, cy, cz, sx,
sy, sz, yaw, is_table, valid, kind, R(tilt) (9, row-major)]`` (:func:`pack_boxes`;
:func:`unpack_boxes` also reads the older 9-column rows, upright boxes), so they survive
batching, dtype casts and CFG doubling like any other conditioning tensor. A tabletop scene's
features are bit-identical to those of its World (:func:`~bflightning.franka.world.as_world`).
"""

from __future__ import annotations

import math

import torch

from bflightning.franka.spheres import (
    SceneBoxes,
    SphereCollision,
    primitive_signed_distance,
    primitive_signed_distance_all_pairs,
    scene_boxes,
)

__all__ = [
    "FEATURE_SCALE",
    "CLEARANCE",
    "TAU",
    "PACKED_COLUMNS",
    "pack_boxes",
    "unpack_boxes",
    "canonical_boxes",
    "packed_canonical_boxes",
    "WaypointFeatures",
]

#: metres: the signed distances are fed as ``tanh(sd / FEATURE_SCALE)``
FEATURE_SCALE = 0.1
#: metres: the soft potential's clearance and temperature
CLEARANCE, TAU = 0.05, 0.02
#: columns of a packed primitive row (:func:`pack_boxes`); :func:`unpack_boxes` also reads the
#: older rows of ``PACKED_COLUMNS_BOXES`` (upright boxes: box7, is_table, valid)
PACKED_COLUMNS, PACKED_COLUMNS_BOXES = 19, 9


def pack_boxes(boxes: SceneBoxes) -> torch.Tensor:
    """``(..., nb, 19)`` tensor ``[row (7), is_table, valid, kind, R(tilt) (9, row-major)]`` of
    :class:`SceneBoxes` (``kind`` 0 and the identity when they are None: upright boxes)."""
    b = boxes.boxes
    kind = (torch.zeros(b.shape[:-1], dtype=b.dtype, device=b.device) if boxes.kind is None
            else boxes.kind.to(b.dtype))
    tilt = (torch.eye(3, dtype=b.dtype, device=b.device).expand(*b.shape[:-1], 3, 3)
            if boxes.tilt is None else boxes.tilt.to(b.dtype))
    return torch.cat([b, boxes.is_table.to(b.dtype)[..., None], boxes.valid.to(b.dtype)[..., None],
                      kind[..., None], tilt.flatten(-2)], -1)


def unpack_boxes(packed) -> SceneBoxes:
    """The :class:`SceneBoxes` of :func:`pack_boxes` output (19 columns), or of the older
    9-column rows (upright boxes). ``kind`` and ``tilt`` are None when every row is an upright
    box, as :func:`~bflightning.franka.spheres.scene_boxes` gives them."""
    width = packed.shape[-1]
    if width not in (PACKED_COLUMNS, PACKED_COLUMNS_BOXES):
        raise ValueError(f"packed boxes must have {PACKED_COLUMNS} or {PACKED_COLUMNS_BOXES} "
                         f"columns, got shape {tuple(packed.shape)}")
    rows, table, valid = packed[..., :7], packed[..., 7] > 0.5, packed[..., 8] > 0.5
    if width == PACKED_COLUMNS_BOXES:
        return SceneBoxes(rows, table, valid)
    kind = packed[..., 9].round().long()
    tilt = packed[..., 10:19].unflatten(-1, (3, 3))
    eye = torch.eye(3, dtype=packed.dtype, device=packed.device)
    if not bool(kind.any()) and bool((tilt == eye).all()):
        return SceneBoxes(rows, table, valid)
    return SceneBoxes(rows, table, valid, kind, tilt)


def canonical_boxes(boxes: SceneBoxes, q1_start) -> SceneBoxes:
    """The boxes turned about the base's z-axis by ``-q1_start`` (the canonical frame).

    Parameters
    ----------
    boxes : SceneBoxes with ``boxes`` ``(B, nb, 7)``, world (base) frame
    q1_start : (B,) tensor, radians

    Returns
    -------
    SceneBoxes, canonical frame: centres ``R(-q1) c``, yaw ``yaw - q1``, sizes, kinds and tilts
    unchanged (the tilt acts before the yaw)
    """
    b = boxes.boxes
    a = torch.as_tensor(q1_start, dtype=b.dtype, device=b.device).reshape(-1, 1)
    c, s = torch.cos(a), torch.sin(a)
    x, y = b[..., 0], b[..., 1]
    out = torch.stack([c * x + s * y, c * y - s * x, b[..., 2], b[..., 3], b[..., 4], b[..., 5],
                       b[..., 6] - a], -1)
    return SceneBoxes(out, boxes.is_table, boxes.valid, boxes.kind, boxes.tilt)


def packed_canonical_boxes(scenes, q_start, *, canonicalize: bool = True) -> torch.Tensor:
    """``(B, nb_max, 19)`` float64 packed primitives of B scenes in the network's frame.

    Parameters
    ----------
    scenes : list of B World or TabletopScene; q_start : (B, 7) tensor, world frame (radians)
    canonicalize : bool, default True: turn by ``-q1_start``; False: the world frame
    """
    q_start = torch.as_tensor(q_start, dtype=torch.float64)
    boxes = scene_boxes(list(scenes), dtype=torch.float64, device=q_start.device)
    if canonicalize:
        boxes = canonical_boxes(boxes, q_start[:, 0])
    return pack_boxes(boxes)


class WaypointFeatures:
    """The per-waypoint features of the module docstring.

    Parameters
    ----------
    scale : float, metres, default :data:`FEATURE_SCALE`
    clearance, tau : float, metres, the soft potential's (defaults :data:`CLEARANCE`, :data:`TAU`)
    robot : Arm or None (the Panda), keyword-only: whose spheres and FK

    Attributes
    ----------
    groups : int, G link groups; channels : int, F = 2 G + 3 + dof
    """

    def __init__(self, scale: float = FEATURE_SCALE, clearance: float = CLEARANCE,
                 tau: float = TAU, *, robot=None):
        for name, v in (("scale", scale), ("clearance", clearance), ("tau", tau)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"waypoint feature {name} must be a finite number > 0, got {v}")
        self.scale, self.clearance, self.tau = float(scale), float(clearance), float(tau)
        self.robot = robot  # an Arm, or None: the Panda
        self._models: dict = {}
        model = self._model(torch.float64, None)
        self.groups = len(model._groups)
        self.channels = 2 * self.groups + 3 + model.dof

    def _model(self, dtype, device) -> SphereCollision:
        key = (dtype, str(device))
        if key not in self._models:
            self._models[key] = SphereCollision(robot=self.robot, dtype=dtype, device=device)
        return self._models[key]

    def _link_distances(self, model: SphereCollision, q, boxes: SceneBoxes):
        """``(B, M, 2 G)`` signed distances: per link group, its spheres' smallest distance to
        the obstacles (the first ``G``) and to the table (the last ``G``); ``+inf`` where a link
        meets none (``panda_link1`` and the table, padding boxes).

        The minimising (sphere, box) pair is found without gradients over all pairs, then only
        that pair's distance is recomputed, differentiably in ``q``: the same values, and the
        gradient of a minimum (which flows through its argmin only) at a fraction of the cost of
        differentiating every pair."""
        B, M = q.shape[:2]
        centres = model.sphere_centres(q)  # (B, M, S, 3), differentiable
        with torch.no_grad():  # as model.signed_distance, from the same centres
            sd = primitive_signed_distance_all_pairs(centres, boxes.boxes, boxes.kind,
                                                     boxes.tilt).sub_(model.radii[:, None])
            sd.masked_fill_(~model._checked(boxes, model._on_link1), torch.inf)
            table = boxes.is_table[:, None, None, :]
            picks = []
            for part in (sd.masked_fill(table, torch.inf), sd.masked_fill(~table, torch.inf)):
                for _, sl in model._groups:
                    block = part[:, :, sl].flatten(-2)  # (B, M, k nb)
                    best = block.argmin(-1)
                    picks.append((best // part.shape[-1] + sl.start, best % part.shape[-1],
                                  torch.isfinite(block.gather(-1, best[..., None])[..., 0])))
        sphere = torch.stack([p[0] for p in picks], -1)  # (B, M, 2G)
        box = torch.stack([p[1] for p in picks], -1)
        finite = torch.stack([p[2] for p in picks], -1)
        c = centres.gather(2, sphere[..., None].expand(B, M, sphere.shape[-1], 3))
        b = boxes.boxes[:, None].expand(B, M, *boxes.boxes.shape[1:])  # (B, M, nb, 7)
        b = b.gather(2, box[..., None].expand(*box.shape, 7))  # (B, M, 2G, 7)
        kind = tilt = None
        if boxes.kind is not None:
            kind = boxes.kind[:, None].expand(B, M, -1).gather(2, box)[..., None]
        if boxes.tilt is not None:
            t = boxes.tilt[:, None].expand(B, M, *boxes.tilt.shape[1:])  # (B, M, nb, 3, 3)
            tilt = t.gather(2, box[..., None, None].expand(*box.shape, 3, 3))[..., None, :, :]
        d = primitive_signed_distance(c, b[..., None, :], kind, tilt)[..., 0] - model.radii[sphere]
        return torch.where(finite, d, torch.full_like(d, torch.inf))

    def __call__(self, q_canon, packed_boxes) -> torch.Tensor:
        """Features of every waypoint.

        Parameters
        ----------
        q_canon : (B, K, N, 7) tensor, network frame (radians)
        packed_boxes : (B, nb, 19) (or 9) tensor, the same frame (:func:`packed_canonical_boxes`)

        Returns
        -------
        (B, K, F, N) tensor in ``q_canon``'s dtype (channels first, as the U-Net's extra inputs);
        differentiable in ``q_canon`` where it carries a gradient or a tangent (the gradient
        channels through a second derivative), a constant otherwise
        """
        B, K, N, d = q_canon.shape
        dtype, device = q_canon.dtype, q_canon.device
        model = self._model(dtype, device)
        boxes = unpack_boxes(packed_boxes.to(dtype=dtype, device=device))
        q = q_canon.reshape(B, K * N, d)

        def potential(qq):
            both = self._link_distances(model, qq, boxes)
            safe = torch.where(torch.isfinite(both), both, torch.full_like(both, 10.0))
            p = self.tau * torch.nn.functional.softplus((self.clearance - safe) / self.tau)
            return p.sum(), safe

        # torch.func.grad, not autograd: it composes with the jvp of the average-velocity
        # objective and works under no_grad (planning)
        grad, safe = torch.func.grad(potential, has_aux=True)(q)
        ee = model.kinematics.ee_position(q)  # (B, K N, 3)
        feats = torch.cat([torch.tanh(safe / self.scale), ee, torch.tanh(grad)], -1)
        return feats.reshape(B, K, N, self.channels).permute(0, 1, 3, 2).contiguous()
