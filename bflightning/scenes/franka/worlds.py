"""Random worlds of five MotionBenchMaker-like families for the arm, with grasp targets.

Each family is a fixed rigid *fixture* (a table, a box, a bookshelf) holding objects, placed
around the robot by a random *frame*: its anchor primitive (the table top, the box's base, the
bottom shelf) at distance ``r`` from the base axis, azimuth ``az`` and height ``z``, turned by
``yaw = az + dyaw``. Every other primitive is given in the anchor's frame (``local``: ``x``
away from the robot when ``dyaw = 0``, ``z`` up) and mapped to the world (the robot's base
frame) by ``world_from_local = (Rz(yaw), p_anchor)``.

The ranges below were measured (min and max over the 100 problems of each family) on
MotionBenchMaker's Panda problems as the project's benchmark holds them; no world or file of the
benchmark is used here: these samplers draw their own worlds inside those ranges. Sizes are half
extents (:mod:`bflightning.franka.world`); a cylinder is ``(radius, half height)``.

``table_pick`` (12 primitives)
    table top ``(0.6, 1.0, 0.02)``: ``r`` 1.038..1.191, ``az`` -1.463..1.654, ``z``
    0.100..0.298, ``dyaw`` -0.193..0.029; four legs ``(0.025, 0.025, 0.35)`` at local
    ``(+-0.45, +-0.85, -0.35)``; ``Can1`` (cylinder 0.03, 0.06) at local ``x`` -0.25..-0.15,
    ``y`` -0.05..0.05, ``z`` 0.10, upright with the table's yaw; ``Cube`` ``(0.125,)*3`` at
    ``x`` -0.40..-0.20, ``y`` 0.30..0.50, ``z`` 0.15, any relative yaw in +-pi/2; five
    ``Object`` s at ``x`` -0.50..0.40, ``y`` -0.30..0.30, any relative yaw in +-pi/2, one cylinder
    ``(0.05, 0.175)`` and four boxes of half sizes ``(0.1, 0.01, 0.2)``, ``(0.01, 0.1, 0.2)``,
    ``(0.1, 0.025, 0.175)`` (twice), each at local ``z`` = its half height + one of -0.025, 0,
    0.025 (clipped to 0.15..0.20).
``table_under_pick``
    the same fixture with the table top at ``r`` 1.020..1.163, ``z`` 0.162..0.300, ``dyaw``
    -0.183..0.022; its benchmark start is **under the table**: the grasp target at local
    ``(-0.315, 0, -0.30)`` with the gripper's approach axis horizontal (local ``+x``).
``box`` (7 primitives)
    base ``(0.35, 0.35, 0.02)``: ``r`` 0.535..0.651, ``az`` -1.633..1.539, ``z`` -0.56..-0.48,
    ``dyaw`` -0.194..0.170; walls ``side_back`` ``(0.02, 0.35, 0.35)`` at ``(0.35, 0, 0.36)``,
    ``side_front`` ``(0.02, 0.35, 0.30)`` at ``(-0.35, 0, 0.26)``, ``side_left`` /
    ``side_right`` ``(0.35, 0.02, 0.35)`` at ``(0, -+0.35, 0.36)``; the lid ``side_cap``
    ``(0.35, 0.35, 0.02)`` at ``(0.10, 0, 0.91)``, **tilted** 45 degrees about its local ``y``
    (tilt ``[0, sin(pi/8), 0, cos(pi/8)]``); ``Can1`` (0.03, 0.07) at ``(0, -0.20..0.20,
    0.11)``.
``bookshelf_small`` (7 primitives)
    bottom shelf ``(0.6, 0.5, 0.02)``: ``r`` 1.065..1.304, ``az`` -1.605..1.590, ``z``
    -0.077..0.697, ``dyaw`` -0.087..0.101; top shelf at local ``z`` 0.30; sides
    ``(0.6, 0.02, 0.17)`` at ``(0, -+0.5, 0.15)``; three cans (0.03, 0.07) at ``x``
    -0.50..-0.10, ``y`` -0.445..0.445, ``z`` 0.08.
``bookshelf_tall`` (15 primitives)
    bottom shelf ``(0.6, 0.5, 0.02)``: ``r`` 1.190..1.415, ``az`` -1.574..1.612, ``z`` 0
    exactly, ``dyaw`` -0.087..0.087; shelves at local ``z`` 0, 0.3, 0.6, 0.9; sides
    ``(0.65, 0.02, 0.82)`` at ``(0, -+0.5, 0.12)``; nine cans, three on each of the lower three
    shelves (local ``z`` 0.08, 0.38, 0.68), ``x`` -0.50..-0.10, ``y`` -0.446..0.446.

Cans here never overlap (centres at least :data:`CAN_GAP` apart in the plane), and a table's
objects keep :data:`OBJECT_CLEARANCE` from its can (redrawn until they do), as measured.

Grasps (measured from the benchmark goals' ``panda_grasptarget`` pose relative to the nearest
can, local frame): the tables and shelves grasp a can from the side, the approach axis (the
gripper's ``z``) along local ``+x`` and its ``y`` along local ``y`` (``R_local = [[0, 0, 1],
[0, 1, 0], [-1, 0, 0]]``), at the can's centre plus ``(-0.015, 0, 0.025)`` (tables) or
``(-0.022..-0.009, -0.007..0.007, 0.045..0.056)`` (shelves); the box grasps its can from
above (``R_local = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]``) at ``(0, 0, 0.06..0.07)`` above its
centre. Each grasp is also tried turned by pi about its approach axis (the two fingers are
symmetric). The benchmark's starts are the ready pose :data:`READY` (all but
``table_under_pick``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from bflightning.franka.world import World, matrix_quaternion, quaternion_matrix, yaw_matrix

__all__ = [
    "FAMILIES",
    "READY",
    "CAN_GAP",
    "OBJECT_CLEARANCE",
    "Grasp",
    "FamilyFrame",
    "sample_frame",
    "sample_world",
    "grasp_targets",
    "under_table_target",
    "family_frame",
    "STANDOFFS",
    "grasp_configuration",
]

FAMILIES = ("table_pick", "table_under_pick", "box", "bookshelf_small", "bookshelf_tall")
#: the benchmark's start configuration (radians)
READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
#: metres: least planar distance between two can centres (two radii and 1 cm)
CAN_GAP = 0.07
#: metres: retreats along the approach axis tried in turn when a grasp collides at the margin
#: (the benchmark's grasps hug the can: most are in collision at a 1 cm margin)
STANDOFFS = (0.0, 0.02, 0.04)
#: metres: an object's planar half-diagonal plus this is at most its distance to the table's
#: can (measured: at least 0.029 in the benchmark)
OBJECT_CLEARANCE = 0.03
#: draws of one can's position before the world is refused
_CAN_TRIES = 100

#: per family: anchor name, ``r``, ``az``, ``z``, ``dyaw`` ranges (module docstring)
_FRAMES = {
    "table_pick": ("table_top", (1.038, 1.191), (-1.463, 1.654), (0.100, 0.298),
                   (-0.193, 0.029)),
    "table_under_pick": ("table_top", (1.020, 1.163), (-1.491, 1.702), (0.162, 0.300),
                         (-0.183, 0.022)),
    "box": ("base", (0.535, 0.651), (-1.633, 1.539), (-0.56, -0.48), (-0.194, 0.170)),
    "bookshelf_small": ("shelf_bottom", (1.065, 1.304), (-1.605, 1.590), (-0.077, 0.697),
                        (-0.087, 0.101)),
    "bookshelf_tall": ("shelf_bottom", (1.190, 1.415), (-1.574, 1.612), (0.0, 0.0),
                       (-0.087, 0.087)),
}

_SIDE = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # approach local +x
_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # approach local -z
_FLIP = np.diag([-1.0, -1.0, 1.0])  # a half turn about the gripper's approach axis
_CAP_TILT = [0.0, math.sin(math.pi / 8), 0.0, math.cos(math.pi / 8)]
_CAN = {"table": [0.12, 0.03], "other": [0.14, 0.03]}  # MoveIt [height, radius]
_OBJECT_BOXES = ([0.2, 0.02, 0.4], [0.02, 0.2, 0.4], [0.2, 0.05, 0.35], [0.2, 0.05, 0.35])


class Grasp(NamedTuple):
    """A grasp target: where ``panda_grasptarget`` goes.

    Fields
    ------
    position : (3,) float array, metres, world frame
    quaternion : (4,) float array ``[x, y, z, w]``, world_from_grasptarget
    target : str, the grasped primitive's name
    """

    position: np.ndarray
    quaternion: np.ndarray
    target: str


class FamilyFrame(NamedTuple):
    """The frame of a family's fixture: anchor position ``(3,)`` (world frame) and yaw (rad)."""

    position: np.ndarray
    yaw: float


def sample_frame(family: str, rng: np.random.Generator) -> FamilyFrame:
    """The fixture's frame drawn uniformly in the family's measured ranges (module docstring)."""
    _, r_range, az_range, z_range, dyaw_range = _frame_spec(family)
    r, az, z, dyaw = (rng.uniform(*rg) for rg in (r_range, az_range, z_range, dyaw_range))
    return FamilyFrame(np.array([r * math.cos(az), r * math.sin(az), z]), float(az + dyaw))


def _frame_spec(family: str):
    if family not in _FRAMES:
        raise ValueError(f"unknown world family {family!r}; families are {', '.join(FAMILIES)}")
    return _FRAMES[family]


def _prim(frame: FamilyFrame, name, kind, local, dims, rel_yaw=0.0, tilt=None) -> dict:
    """A primitive record (:meth:`World.from_primitives`) at ``local`` ``(3,)`` in the frame."""
    p = frame.position + yaw_matrix(frame.yaw) @ np.asarray(local, dtype=np.float64)
    rec = {"type": kind, "name": name, "position": [float(v) for v in p],
           "dimensions": [float(v) for v in dims], "yaw": float(frame.yaw + rel_yaw)}
    if tilt is not None:
        rec["tilt"] = [float(v) for v in tilt]
    return rec


def _cans_xy(rng, n: int, x_range, y_range, placed=()) -> list:
    """``n`` planar can centres (local) drawn uniformly, each at least :data:`CAN_GAP` from the
    others and from ``placed``; a one-line ValueError when a can finds no room."""
    out = list(placed)
    for _ in range(n):
        for _ in range(_CAN_TRIES):
            xy = np.array([rng.uniform(*x_range), rng.uniform(*y_range)])
            if all(np.hypot(*(xy - o)) >= CAN_GAP for o in out):
                out.append(xy)
                break
        else:
            raise ValueError(f"no room for {n} cans at least {CAN_GAP} m apart")
    return out[len(placed):]


def _half_diagonal(kind: str, dims) -> float:
    """Planar radius about its centre of an object of MoveIt ``dims``."""
    return dims[1] if kind == "cylinder" else math.hypot(dims[0], dims[1]) / 2


def _table(frame: FamilyFrame, rng: np.random.Generator) -> list:
    recs = [_prim(frame, "table_top", "box", [0, 0, 0], [1.2, 2.0, 0.04])]
    for side, sy in (("left", 0.85), ("right", -0.85)):
        for end, sx in (("front", -0.45), ("back", 0.45)):
            recs.append(_prim(frame, f"table_leg_{side}_{end}", "box", [sx, sy, -0.35],
                              [0.05, 0.05, 0.7]))
    can = [rng.uniform(-0.25, -0.15), rng.uniform(-0.05, 0.05), 0.10]
    recs.append(_prim(frame, "Can1", "cylinder", can, _CAN["table"]))
    cube = [rng.uniform(-0.40, -0.20), rng.uniform(0.30, 0.50), 0.15]
    recs.append(_prim(frame, "Cube", "box", cube, [0.25] * 3, rng.uniform(-math.pi / 2,
                                                                          math.pi / 2)))
    objects = [("cylinder", [0.35, 0.05])] + [("box", d) for d in _OBJECT_BOXES]
    for i, (kind, dims) in enumerate(objects, start=1):
        half_h = dims[0] / 2 if kind == "cylinder" else dims[2] / 2
        z = float(np.clip(half_h + rng.choice([-0.025, 0.0, 0.025]), 0.15, 0.20))
        for _ in range(_CAN_TRIES):
            xy = [rng.uniform(-0.50, 0.40), rng.uniform(-0.30, 0.30)]
            if math.hypot(xy[0] - can[0], xy[1] - can[1]) >= _half_diagonal(kind, dims) + \
                    OBJECT_CLEARANCE:
                break
        else:
            raise ValueError(f"no room for Object{i} {OBJECT_CLEARANCE} m clear of the can")
        recs.append(_prim(frame, f"Object{i}", kind, [*xy, z], dims,
                          rng.uniform(-math.pi / 2, math.pi / 2)))
    return recs


def _box(frame: FamilyFrame, rng: np.random.Generator) -> list:
    return [
        _prim(frame, "base", "box", [0, 0, 0], [0.7, 0.7, 0.04]),
        _prim(frame, "side_back", "box", [0.35, 0, 0.36], [0.04, 0.7, 0.7]),
        _prim(frame, "side_front", "box", [-0.35, 0, 0.26], [0.04, 0.7, 0.6]),
        _prim(frame, "side_left", "box", [0, -0.35, 0.36], [0.7, 0.04, 0.7]),
        _prim(frame, "side_right", "box", [0, 0.35, 0.36], [0.7, 0.04, 0.7]),
        _prim(frame, "side_cap", "box", [0.10, 0, 0.91], [0.7, 0.7, 0.04], tilt=_CAP_TILT),
        _prim(frame, "Can1", "cylinder", [0, rng.uniform(-0.20, 0.20), 0.11], _CAN["other"]),
    ]


def _shelf(frame: FamilyFrame, rng: np.random.Generator, tall: bool) -> list:
    levels = (0.0, 0.3, 0.6, 0.9) if tall else (0.0, 0.3)
    names = (("shelf_bottom", "shelf_middle_bottom", "shelf_middle_top", "shelf_top") if tall
             else ("shelf_bottom", "shelf_top"))
    recs = [_prim(frame, n, "box", [0, 0, z], [1.2, 1.0, 0.04])
            for n, z in zip(names, levels, strict=True)]
    side_z, side_dims = (0.12, [1.3, 0.04, 1.64]) if tall else (0.15, [1.2, 0.04, 0.34])
    recs.append(_prim(frame, "side_left", "box", [0, -0.5, side_z], side_dims))
    recs.append(_prim(frame, "side_right", "box", [0, 0.5, side_z], side_dims))
    y_half = 0.446 if tall else 0.445
    n = 1
    for z in levels[:-1] if tall else levels[:1]:
        for xy in _cans_xy(rng, 3, (-0.50, -0.10), (-y_half, y_half)):
            recs.append(_prim(frame, f"Can{n}", "cylinder", [*xy, z + 0.08], _CAN["other"]))
            n += 1
    return recs


def sample_world(family: str, rng: np.random.Generator) -> World:
    """A random world of ``family`` (one of :data:`FAMILIES`; module docstring for the ranges).

    Parameters
    ----------
    family : str
    rng : numpy Generator (the world is a pure function of its state)

    Returns
    -------
    World in the robot's base frame; nothing in it is a ``support``
    """
    frame = sample_frame(family, rng)
    if family in ("table_pick", "table_under_pick"):
        recs = _table(frame, rng)
    elif family == "box":
        recs = _box(frame, rng)
    else:
        recs = _shelf(frame, rng, tall=family == "bookshelf_tall")
    return World.from_primitives(recs, where=family)


def family_frame(family: str, world: World) -> FamilyFrame:
    """The fixture frame of a world of ``family`` (its anchor primitive's position and yaw)."""
    anchor = _frame_spec(family)[0]
    if anchor not in world.names:
        raise ValueError(f"not a {family} world: it has no primitive {anchor!r}")
    i = world.names.index(anchor)
    return FamilyFrame(world.position[i].copy(), float(world.yaw[i]))


def _grasp(frame: FamilyFrame, p_world, R_local, target: str) -> list:
    R = yaw_matrix(frame.yaw) @ R_local
    return [Grasp(np.asarray(p_world, dtype=np.float64), matrix_quaternion(Rg), target)
            for Rg in (R, R @ _FLIP)]


def grasp_targets(family: str, world: World, rng: np.random.Generator) -> list:
    """Grasp targets on every can of a world of ``family`` (module docstring, "Grasps"), each
    can's grasp and its half turn about the approach axis, cans in world order.

    Parameters
    ----------
    family : str; world : World (e.g. :func:`sample_world`'s)
    rng : numpy Generator, draws the offsets within the measured ranges

    Returns
    -------
    list of Grasp, world frame
    """
    frame = family_frame(family, world)
    Rz = yaw_matrix(frame.yaw)
    out = []
    for i, name in enumerate(world.names):
        if not name.startswith("Can"):
            continue
        if family == "box":
            offset, R_local = [0.0, 0.0, rng.uniform(0.06, 0.07)], _DOWN
        elif family.startswith("table"):
            offset, R_local = [-0.015, 0.0, 0.025], _SIDE
        else:
            offset = [rng.uniform(-0.022, -0.009), rng.uniform(-0.007, 0.007),
                      rng.uniform(0.045, 0.056)]
            R_local = _SIDE
        out += _grasp(frame, world.position[i] + Rz @ np.asarray(offset), R_local, name)
    return out


def under_table_target(world: World) -> list:
    """``table_under_pick``'s benchmark start target: the grasp target under the table top at
    local ``(-0.315, 0, -0.30)``, approach axis local ``+x`` (and its half turn)."""
    frame = family_frame("table_under_pick", world)
    p = frame.position + yaw_matrix(frame.yaw) @ np.array([-0.315, 0.0, -0.30])
    return _grasp(frame, p, _SIDE, "under_table")


def grasp_configuration(solver, checker, grasp: Grasp, rng: np.random.Generator, *,
                        standoffs=STANDOFFS):
    """A valid configuration at ``grasp`` (IK with orientation,
    :meth:`bflightning.franka.ik.IKSolver.solve_pose` polished), retreating along the approach
    axis by each of ``standoffs`` in turn until one is within the limits and collision-free.

    Parameters
    ----------
    solver : IKSolver; checker : FrankaCollisionChecker of the world (the dataset margin)
    grasp : Grasp; rng : numpy Generator (IK seeds)
    standoffs : sequence of float, metres

    Returns
    -------
    (q, p) : (7,) radians and (3,) the target reached (world frame), or None
    """
    approach = quaternion_matrix(grasp.quaternion)[:, 2]
    for d in standoffs:
        p = grasp.position - float(d) * approach
        q = solver.solve_pose(p, grasp.quaternion, rng, checker=checker, polish=True)
        if q is not None:
            return q, p
    return None
