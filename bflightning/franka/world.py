"""A world of primitives for the arm: boxes, cylinders and spheres with full poses.

The tabletop scene (:class:`bflightning.franka.scene.TabletopScene`) is one case of it
(:func:`as_world`); a MoveIt planning scene (MotionBenchMaker's ``sceneNNNN.yaml``) is another
(:mod:`bflightning.scenes.franka.moveit`). Every consumer of a scene (the FCL checker, the sphere
model's distances and the per-waypoint features, the canonical map, refinement, the pybullet
check, the renderer) reads the :class:`World`.

Frames
------
World = the robot's base frame (``panda_link0`` at the origin, ``z`` the axis of joint 1). A
primitive's pose is ``world_from_prim = (Rz(yaw) R(tilt), position)``: a turn ``yaw`` about the
base axis after a residual ``tilt`` (a unit quaternion ``[x, y, z, w]``, the identity for every
upright primitive). Turning the world about the base axis by ``alpha`` adds ``alpha`` to every
yaw and leaves the tilts alone, so the q1 shift of the canonical frame acts on the yaw alone,
exactly as it did on the tabletop's yaw-only boxes (same floating-point operations, so the
tabletop's features and maps are bit-identical through this type).

Sizes
-----
``size`` ``(k, 3)`` in metres, by kind: a box's half extents ``(hx, hy, hz)``; a cylinder's
``(radius, radius, half_height)`` with its axis the primitive's local ``z``; a sphere's
``(radius, radius, radius)``.

``support`` marks the surface the robot stands on (the tabletop's table): it is not checked
against ``panda_link0`` and ``panda_link1`` (link 0 stands on it; link 1 cannot reach it).

Examples
--------
>>> w = World.from_primitives([
...     {"type": "box", "position": [0.5, 0.0, 0.2], "dimensions": [0.1, 0.1, 0.4]},
...     {"type": "sphere", "position": [0.0, 0.5, 0.3], "dimensions": [0.05]}])
>>> len(w), w.kinds
(2, ('box', 'sphere'))
>>> w2 = World.from_dict(w.to_dict())
>>> bool(np.array_equal(w2.position, w.position) and np.array_equal(w2.size, w.size))
True
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "KINDS",
    "BOX",
    "CYLINDER",
    "SPHERE",
    "WORLD_FORMAT",
    "MAX_PRIMITIVES",
    "MAX_EXTENT",
    "MAX_YAW",
    "QUATERNION_TOLERANCE",
    "World",
    "as_world",
    "quaternion_matrix",
    "matrix_quaternion",
    "yaw_matrix",
    "split_yaw",
    "finite_number",
]

KINDS = ("box", "cylinder", "sphere")
BOX, CYLINDER, SPHERE = 0, 1, 2
WORLD_FORMAT = "bridgeflow-world/1"
#: most primitives in one world (MotionBenchMaker's largest family has 15)
MAX_PRIMITIVES = 1024
#: metres: every coordinate and every full size is at most this (the Panda reaches 0.855 m)
MAX_EXTENT = 100.0
#: radians: the largest |yaw| read (a turn beyond it is meaningless in float64)
MAX_YAW = 1e4
#: a quaternion is normalised when its norm is within this of 1, refused otherwise
QUATERNION_TOLERANCE = 1e-6
_IDENTITY_Q = (0.0, 0.0, 0.0, 1.0)


def quaternion_matrix(q) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of unit quaternions ``(..., 4)`` ``[x, y, z, w]``.

    >>> quaternion_matrix([0.0, 0.0, 0.0, 1.0]).tolist()
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    """
    q = np.asarray(q, dtype=np.float64)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return R.reshape(q.shape[:-1] + (3, 3))


def matrix_quaternion(R) -> np.ndarray:
    """A unit quaternion ``[x, y, z, w]`` (``w >= 0``) of one rotation matrix ``(3, 3)``."""
    R = np.asarray(R, dtype=np.float64)
    t = np.trace(R)
    if t > 0:
        s = 2.0 * math.sqrt(t + 1.0)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, s / 4]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + R[i, i] - R[j, j] - R[k, k], 1e-300))
        q = [0.0, 0.0, 0.0, (R[k, j] - R[j, k]) / s]
        q[i] = s / 4
        q[j] = (R[j, i] + R[i, j]) / s
        q[k] = (R[k, i] + R[i, k]) / s
    q = np.asarray(q)
    q = q / np.linalg.norm(q)
    return -q if q[3] < 0 else q


def yaw_matrix(yaw) -> np.ndarray:
    """``Rz(yaw)`` ``(..., 3, 3)``."""
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s, z, o = np.cos(yaw), np.sin(yaw), np.zeros_like(yaw), np.ones_like(yaw)
    return np.stack([c, -s, z, s, c, z, z, z, o], axis=-1).reshape(yaw.shape + (3, 3))


def split_yaw(q) -> tuple[float, np.ndarray]:
    """A unit quaternion ``[x, y, z, w]`` as ``(yaw, tilt)`` with ``R(q) = Rz(yaw) R(tilt)``.

    An upright rotation (``x = y = 0``) gives ``yaw = 2 atan2(z, w)`` and the identity tilt
    exactly; otherwise ``yaw`` is the heading of the local ``x`` axis (0 when it is vertical).

    >>> y, t = split_yaw([0.0, 0.0, math.sin(0.3), math.cos(0.3)])
    >>> round(y, 12), t.tolist()
    (0.6, [0.0, 0.0, 0.0, 1.0])
    """
    q = np.asarray(q, dtype=np.float64)
    if q[0] == 0.0 and q[1] == 0.0:
        return 2.0 * math.atan2(q[2], q[3]), np.array(_IDENTITY_Q)
    R = quaternion_matrix(q)
    yaw = math.atan2(R[1, 0], R[0, 0]) if math.hypot(R[0, 0], R[1, 0]) > 1e-12 else 0.0
    tilt = matrix_quaternion(yaw_matrix(-yaw) @ R)
    return yaw, tilt


def finite_number(value, where: str) -> float:
    """``value`` as a float, or a one-line ValueError naming ``where`` unless it is a finite
    number (an int or float, never a boolean; an integer too long for a float refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{where}: must be a number, got {value!r:.40}")
    try:
        v = float(value)
    except OverflowError:  # an integer of more digits than a float holds
        raise ValueError(f"{where}: must be a finite number, got an integer of "
                         f"{len(str(abs(value)))} digits") from None
    if not math.isfinite(v):
        raise ValueError(f"{where}: must be a finite number, got {value}")
    return v


def _numbers(value, n, where: str) -> list:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise ValueError(f"{where}: must be a list of {n} numbers, got {value!r:.60}")
    return [finite_number(v, f"{where}[{i}]") for i, v in enumerate(value)]


def unit_quaternion(value, where: str) -> np.ndarray:
    """A quaternion ``[x, y, z, w]`` normalised, refused (one-line ValueError naming ``where``)
    unless its norm is within :data:`QUATERNION_TOLERANCE` of 1."""
    q = np.asarray(_numbers(value, 4, where))
    if np.any(np.abs(q) > 2.0):  # no unit quaternion has such a component (and no overflow)
        raise ValueError(f"{where}: must be a unit quaternion [x, y, z, w], got a component "
                         f"of size {float(np.max(np.abs(q))):.3g}")
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > QUATERNION_TOLERANCE:
        raise ValueError(f"{where}: must be a unit quaternion [x, y, z, w] (norm within "
                         f"{QUATERNION_TOLERANCE:g} of 1), got norm {norm:.9g}")
    return q / norm


def size_from_dimensions(kind: str, dims, where: str) -> np.ndarray:
    """``size`` ``(3,)`` (module docstring) from MoveIt's ``dimensions``: a box's full sides
    ``[x, y, z]``, a cylinder's ``[height, radius]``, a sphere's ``[radius]``."""
    n = {"box": 3, "cylinder": 2, "sphere": 1}[kind]
    d = _numbers(dims, n, where)
    for i, v in enumerate(d):
        if not 0.0 < v <= MAX_EXTENT:
            raise ValueError(
                f"{where}[{i}]: must be a size in (0, {MAX_EXTENT:g}] metres, got {v:g}")
    if kind == "box":
        return np.array(d) / 2.0
    if kind == "cylinder":
        return np.array([d[1], d[1], d[0] / 2.0])
    return np.array([d[0]] * 3)


def dimensions_from_size(kind: str, size) -> list:
    """MoveIt's ``dimensions`` of a ``size`` row (the inverse of :func:`size_from_dimensions`)."""
    s = [float(v) for v in size]
    if kind == "box":
        return [2.0 * s[0], 2.0 * s[1], 2.0 * s[2]]
    if kind == "cylinder":
        return [2.0 * s[2], s[0]]
    return [s[0]]


@dataclass(frozen=True)
class World:
    """Primitives with poses in the robot's base frame (module docstring).

    Parameters
    ----------
    kind : (k,) int array, indices into :data:`KINDS`
    position : (k, 3) float array, metres, world frame
    size : (k, 3) float array, metres (module docstring, "Sizes")
    yaw : (k,) float array, radians about the base axis
    tilt : (k, 4) float array, unit quaternions ``[x, y, z, w]`` applied before the yaw
    support : (k,) bool array; the surface the robot stands on
    names : tuple of k str
    allowed_pairs : tuple of (str, str), robot link pairs allowed to touch (a MoveIt scene's
        allowed collision matrix), sorted; empty when the world does not say
    """

    kind: np.ndarray
    position: np.ndarray
    size: np.ndarray
    yaw: np.ndarray
    tilt: np.ndarray
    support: np.ndarray
    names: tuple = ()
    allowed_pairs: tuple = field(default=())

    def __post_init__(self):
        kind = np.asarray(self.kind, dtype=np.int64).reshape(-1)
        k = len(kind)
        if k > MAX_PRIMITIVES:
            raise ValueError(f"{k} primitives, over the limit of {MAX_PRIMITIVES}")
        arrays = {
            "position": (np.asarray(self.position, dtype=np.float64).reshape(k, 3)),
            "size": np.asarray(self.size, dtype=np.float64).reshape(k, 3),
            "yaw": np.asarray(self.yaw, dtype=np.float64).reshape(k),
            "tilt": np.asarray(self.tilt, dtype=np.float64).reshape(k, 4),
        }
        if np.any((kind < 0) | (kind >= len(KINDS))):
            raise ValueError(f"primitive kinds must be indices into {KINDS}")
        for name, a in arrays.items():
            if not np.all(np.isfinite(a)):
                raise ValueError(f"primitive {name} contains NaN or inf")
        if np.any(np.abs(arrays["position"]) > MAX_EXTENT):
            raise ValueError(f"primitive positions must be within {MAX_EXTENT:g} m of the base")
        if np.any(arrays["size"] <= 0) or np.any(arrays["size"] > MAX_EXTENT):
            raise ValueError(f"primitive sizes must be in (0, {MAX_EXTENT:g}] metres")
        if np.any(np.abs(arrays["yaw"]) > MAX_YAW):
            raise ValueError(f"primitive yaws must be within {MAX_YAW:g} rad")
        norms = np.linalg.norm(arrays["tilt"], axis=1)
        if np.any(np.abs(norms - 1.0) > QUATERNION_TOLERANCE):
            raise ValueError("primitive tilts must be unit quaternions")
        support = np.asarray(self.support, dtype=bool).reshape(k)
        names = tuple(str(n) for n in self.names) if self.names else tuple(
            f"{KINDS[c]}{i}" for i, c in enumerate(kind))
        if len(names) != k:
            raise ValueError(f"{len(names)} names for {k} primitives")
        pairs = tuple(sorted(tuple(sorted((str(a), str(b)))) for a, b in self.allowed_pairs))
        for name, a in (("kind", kind), ("support", support), *arrays.items()):
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "allowed_pairs", pairs)

    def __len__(self) -> int:
        return len(self.kind)

    @property
    def kinds(self) -> tuple:
        """The kind name of each primitive."""
        return tuple(KINDS[c] for c in self.kind)

    @property
    def upright(self) -> np.ndarray:
        """``(k,)`` bool: the tilt is exactly the identity."""
        return np.all(self.tilt == np.array(_IDENTITY_Q), axis=1)

    def rotations(self) -> np.ndarray:
        """``world_from_prim`` rotations ``(k, 3, 3)``: ``Rz(yaw) R(tilt)``."""
        return yaw_matrix(self.yaw) @ quaternion_matrix(self.tilt)

    def quaternions(self) -> np.ndarray:
        """``(k, 4)`` unit quaternions ``[x, y, z, w]`` of :meth:`rotations` (MoveIt's
        ``orientation``)."""
        out = []
        for yaw, tilt, up in zip(self.yaw, self.tilt, self.upright, strict=True):
            if up:
                out.append([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])
            else:
                out.append(matrix_quaternion(yaw_matrix(yaw) @ quaternion_matrix(tilt)))
        return np.asarray(out, dtype=np.float64).reshape(-1, 4)

    def bounding_radius(self) -> np.ndarray:
        """``(k,)`` metres: the radius of a ball about each position holding the primitive."""
        s = self.size
        box = np.linalg.norm(s, axis=1)
        cyl = np.hypot(s[:, 0], s[:, 2])
        return np.where(self.kind == BOX, box, np.where(self.kind == CYLINDER, cyl, s[:, 0]))

    # -- symmetry ------------------------------------------------------------------------------
    def rotated(self, alpha: float, *, cs: tuple | None = None) -> World:
        """The world turned by ``alpha`` (radians) about the base axis (``cs``: its exact
        cosine and sine, e.g. for quarter turns)."""
        alpha = float(alpha)
        c, s = cs if cs is not None else (math.cos(alpha), math.sin(alpha))
        p = self.position.copy()
        x, y = self.position[:, 0], self.position[:, 1]
        p[:, 0] = c * x - s * y
        p[:, 1] = s * x + c * y
        return self._with(position=p, yaw=self.yaw + alpha)

    def quarter_turned(self, k: int) -> World:
        """The world turned by ``k`` quarter turns, with exact cosines and sines."""
        cs = [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)][int(k) % 4]
        return self.rotated((int(k) % 4) * (math.pi / 2), cs=cs)

    def translated(self, offset) -> World:
        """The world moved by ``offset`` ``(3,)`` metres."""
        return self._with(position=self.position + np.asarray(offset, dtype=np.float64))

    def _with(self, **changes) -> World:
        fields = {name: getattr(self, name) for name in
                  ("kind", "position", "size", "yaw", "tilt", "support", "names",
                   "allowed_pairs")}
        fields.update(changes)
        return World(**fields)

    def subset(self, index) -> World:
        """The primitives at ``index`` (an index array or a boolean mask)."""
        idx = np.arange(len(self))[np.asarray(index)]
        return World(self.kind[idx], self.position[idx], self.size[idx], self.yaw[idx],
                     self.tilt[idx], self.support[idx], tuple(self.names[i] for i in idx),
                     self.allowed_pairs)

    def __add__(self, other: World) -> World:
        return World(
            np.concatenate([self.kind, other.kind]),
            np.concatenate([self.position, other.position]),
            np.concatenate([self.size, other.size]),
            np.concatenate([self.yaw, other.yaw]),
            np.concatenate([self.tilt, other.tilt]),
            np.concatenate([self.support, other.support]),
            self.names + other.names,
            tuple(dict.fromkeys(self.allowed_pairs + other.allowed_pairs)),
        )

    # -- construction and io -------------------------------------------------------------------
    @classmethod
    def empty(cls) -> World:
        return cls(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0),
                   np.zeros((0, 4)), np.zeros(0, bool))

    @classmethod
    def from_boxes(cls, boxes, *, support=None, names=None) -> World:
        """Upright boxes from rows ``[cx, cy, cz, hx, hy, hz, yaw]`` ``(k, 7)`` (the tabletop's
        format), bit for bit."""
        b = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
        k = len(b)
        tilt = np.tile(np.array(_IDENTITY_Q), (k, 1))
        sup = np.zeros(k, bool) if support is None else np.asarray(support, bool)
        return cls(np.full(k, BOX), b[:, :3], b[:, 3:6], b[:, 6], tilt, sup,
                   tuple(names) if names is not None else ())

    @classmethod
    def from_primitives(cls, items: Sequence[dict], *, where: str = "primitives",
                        allowed_pairs=()) -> World:
        """A world from primitive records, every field checked (one-line ValueError naming
        ``where[i].field``).

        Each record: ``type`` (``box``, ``cylinder``, ``sphere``), ``position`` (3 numbers,
        metres), ``dimensions`` (MoveIt's: a box's full sides, a cylinder's ``[height,
        radius]``, a sphere's ``[radius]``), the orientation as either ``orientation`` (a
        quaternion ``[x, y, z, w]``) or ``yaw`` (radians) with an optional ``tilt`` (a
        quaternion), optional ``name`` (text) and ``support`` (boolean).
        """
        if not isinstance(items, (list, tuple)):
            raise ValueError(f"{where}: must be a list of primitives, got {type(items).__name__}")
        if len(items) > MAX_PRIMITIVES:
            raise ValueError(f"{where}: {len(items)} primitives, over the limit of "
                             f"{MAX_PRIMITIVES}")
        known = {"type", "position", "dimensions", "orientation", "yaw", "tilt", "name",
                 "support"}
        kind, pos, size, yaw, tilt, sup, names = [], [], [], [], [], [], []
        for i, rec in enumerate(items):
            at = f"{where}[{i}]"
            if not isinstance(rec, dict):
                raise ValueError(f"{at}: must be a mapping, got {type(rec).__name__}")
            unknown = sorted(set(rec) - known, key=str)
            if unknown:
                raise ValueError(f"{at}: unknown key {unknown[0]!r}; keys are "
                                 f"{', '.join(sorted(known))}")
            t = rec.get("type")
            if t not in KINDS:
                raise ValueError(f"{at}.type: must be one of {', '.join(KINDS)}, got {t!r:.40}")
            for key in ("position", "dimensions"):
                if key not in rec:
                    raise ValueError(f"{at}: missing key {key!r}")
            p = _numbers(rec["position"], 3, f"{at}.position")
            for j, v in enumerate(p):
                if abs(v) > MAX_EXTENT:
                    raise ValueError(f"{at}.position[{j}]: must be within {MAX_EXTENT:g} m of "
                                     f"the base, got {v:g}")
            s = size_from_dimensions(t, rec["dimensions"], f"{at}.dimensions")
            if "orientation" in rec and ("yaw" in rec or "tilt" in rec):
                raise ValueError(f"{at}: give 'orientation' or 'yaw' (and 'tilt'), not both")
            if "orientation" in rec:
                y, tq = split_yaw(unit_quaternion(rec["orientation"], f"{at}.orientation"))
            else:
                y = finite_number(rec.get("yaw", 0.0), f"{at}.yaw")
                if abs(y) > MAX_YAW:
                    raise ValueError(f"{at}.yaw: must be within {MAX_YAW:g} rad, got {y:g}")
                tq = (unit_quaternion(rec["tilt"], f"{at}.tilt") if "tilt" in rec
                      else np.array(_IDENTITY_Q))
            name = rec.get("name", f"{t}{i}")
            if not isinstance(name, str) or len(name) > 256:
                raise ValueError(f"{at}.name: must be a text of at most 256 characters")
            support = rec.get("support", False)
            if not isinstance(support, bool):
                raise ValueError(f"{at}.support: must be true or false, got {support!r:.40}")
            kind.append(KINDS.index(t))
            pos.append(p)
            size.append(s)
            yaw.append(y)
            tilt.append(tq)
            sup.append(support)
            names.append(name)
        if not items:
            return cls.empty()._with(allowed_pairs=tuple(allowed_pairs))
        return cls(np.array(kind), np.array(pos), np.array(size), np.array(yaw), np.array(tilt),
                   np.array(sup), tuple(names), tuple(allowed_pairs))

    def to_dict(self) -> dict:
        """The project's JSON form (:meth:`from_dict` reads it back bit for bit)."""
        prims = []
        for i in range(len(self)):
            kind = KINDS[self.kind[i]]
            rec = {"name": self.names[i], "type": kind,
                   "position": [float(v) for v in self.position[i]],
                   "dimensions": dimensions_from_size(kind, self.size[i]),
                   "yaw": float(self.yaw[i])}
            if not self.upright[i]:
                rec["tilt"] = [float(v) for v in self.tilt[i]]
            if self.support[i]:
                rec["support"] = True
            prims.append(rec)
        out = {"format": WORLD_FORMAT, "primitives": prims}
        if self.allowed_pairs:
            out["allowed_pairs"] = [list(p) for p in self.allowed_pairs]
        return out

    @classmethod
    def from_dict(cls, d: dict, *, where: str = "world") -> World:
        """Read :meth:`to_dict`'s form, every field checked."""
        if not isinstance(d, dict):
            raise ValueError(f"{where}: a world is a mapping, got {type(d).__name__}")
        if d.get("format") != WORLD_FORMAT:
            raise ValueError(f"{where}.format: must be {WORLD_FORMAT!r}, got "
                             f"{d.get('format')!r:.40}")
        unknown = sorted(set(d) - {"format", "primitives", "allowed_pairs"}, key=str)
        if unknown:
            raise ValueError(f"{where}: unknown key {unknown[0]!r}")
        pairs = d.get("allowed_pairs", [])
        if not isinstance(pairs, list) or not all(
            isinstance(p, list) and len(p) == 2 and all(isinstance(n, str) for n in p)
            for p in pairs
        ):
            raise ValueError(f"{where}.allowed_pairs: must be a list of [link, link] pairs")
        if len(pairs) > 10_000:
            raise ValueError(f"{where}.allowed_pairs: {len(pairs)} pairs, over the limit of 10000")
        return cls.from_primitives(d.get("primitives", []), where=f"{where}.primitives",
                                   allowed_pairs=tuple(tuple(p) for p in pairs))


def as_world(scene) -> World:
    """The :class:`World` of a scene: a World itself, or a tabletop scene (its obstacle boxes,
    then its table as the one ``support`` box; bit-identical rows)."""
    if isinstance(scene, World):
        return scene
    to_world = getattr(scene, "world", None)
    if to_world is None:
        raise TypeError(f"not an arm scene: {type(scene).__name__}")
    return to_world() if callable(to_world) else to_world


def pybullet_bodies(world: World, pb, cid: int, *, visual: bool = False, colours=None) -> list:
    """Each primitive of ``world`` as a static pybullet body in client ``cid`` (collision
    shapes, or visual shapes with ``visual``); returns the body ids in primitive order.

    Parameters
    ----------
    world : World; pb : the ``pybullet`` module (the caller imports it); cid : client id
    visual : bool, default False
    colours : sequence of k RGBA tuples, for visual shapes (default grey, the support tan)
    """
    out = []
    for i in range(len(world)):
        kind = int(world.kind[i])
        a, _, c = (float(v) for v in world.size[i])
        make = pb.createVisualShape if visual else pb.createCollisionShape
        extra = {"physicsClientId": cid}
        if visual:
            rgba = (colours[i] if colours is not None else
                    ((0.75, 0.65, 0.5, 1) if world.support[i] else (0.45, 0.45, 0.5, 1)))
            extra["rgbaColor"] = rgba
        if kind == BOX:
            shape = make(pb.GEOM_BOX, halfExtents=[float(v) for v in world.size[i]], **extra)
        elif kind == CYLINDER:
            length = {"length": 2 * c} if visual else {"height": 2 * c}
            shape = make(pb.GEOM_CYLINDER, radius=a, **length, **extra)
        else:
            shape = make(pb.GEOM_SPHERE, radius=a, **extra)
        quat = (pb.getQuaternionFromEuler([0.0, 0.0, float(world.yaw[i])]) if world.upright[i]
                else [float(v) for v in world.quaternions()[i]])
        pos = [float(v) for v in world.position[i]]
        if visual:
            out.append(pb.createMultiBody(0, -1, shape, pos, quat, physicsClientId=cid))
        else:
            out.append(pb.createMultiBody(0, shape, -1, pos, quat, physicsClientId=cid))
    return out
