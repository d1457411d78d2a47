"""MoveIt planning scenes and motion plan requests (MotionBenchMaker's YAML files), read and
written.

A scene (``sceneNNNN.yaml``) holds ``world.collision_objects``, each with ``primitives``
(``type`` ``box`` / ``cylinder`` / ``sphere`` and MoveIt's ``dimensions``: a box's full sides,
a cylinder's ``[height, radius]``, a sphere's ``[radius]``) and as many ``primitive_poses``
(``position`` in metres, ``orientation`` a quaternion ``[x, y, z, w]``), in the robot's base
frame, and an ``allowed_collision_matrix`` over the robot's links. A request
(``requestNNNN.yaml``) holds ``start_state.joint_state`` (``name`` and ``position``) and
``goal_constraints[0].joint_constraints`` (one ``joint_name`` and ``position`` per arm joint).

Reading is data only (``yaml.safe_load``, a key written twice refused) and every field is
checked before any work: finite numbers, positive sizes, unit quaternions (normalised when the
norm is within 1e-6 of 1, refused otherwise), bounded counts; a bad field is one ``ValueError``
line naming the file and the field (``FILE: world.collision_objects[2].primitive_poses[0].
orientation: ...``). Only joint-space goals are planned: a goal of another kind is refused.

Examples
--------
>>> from bflightning.franka.world import World
>>> w = World.from_primitives([{"type": "cylinder", "position": [0.5, 0.0, 0.1],
...                             "dimensions": [0.2, 0.03], "name": "can"}])
>>> back = world_from_moveit(moveit_scene(w))
>>> back.names, back.kinds, back.size.tolist()
(('can',), ('cylinder',), [[0.03, 0.03, 0.1]])
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np
import yaml

from bflightning.franka.world import MAX_PRIMITIVES, World, finite_number
from bflightning.robots.panda import PANDA
from bflightning.scenes.config import DuplicateKeyError, load_yaml_data, read_text, show

__all__ = [
    "ARM_JOINTS",
    "FINGER_JOINTS",
    "MAX_MOVEIT_BYTES",
    "MotionRequest",
    "world_from_moveit",
    "moveit_scene",
    "read_moveit_scene",
    "request_from_moveit",
    "moveit_request",
    "read_moveit_request",
    "write_yaml",
]

ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, PANDA.dof + 1))  # MoveIt's Panda
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
#: largest scene or request file read (bytes): MotionBenchMaker's are under 10 KB
MAX_MOVEIT_BYTES = 4 << 20
#: most links named by an allowed collision matrix
MAX_ACM_ENTRIES = 256


class MotionRequest(NamedTuple):
    """A joint-space motion plan request.

    Fields
    ------
    start, goal : (7,) float64 arrays, radians (``panda_joint1..7``)
    finger : float or None, metres: the start state's finger opening (the mean of the finger
        joints it names), None when it names none
    """

    start: np.ndarray
    goal: np.ndarray
    finger: float | None


def _mapping(value, where: str) -> dict:
    if not isinstance(value, dict):
        raise ValueError(f"{where}: must be a mapping, got {show(value)}")
    return value


def _list(value, where: str, limit: int) -> list:
    if not isinstance(value, list):
        raise ValueError(f"{where}: must be a list, got {show(value)}")
    if len(value) > limit:
        raise ValueError(f"{where}: {len(value)} items, over the limit of {limit}")
    return value


_finite = finite_number  # the world's check of one number (one-line errors)


def _allowed_pairs(acm, where: str) -> tuple:
    if acm is None:
        return ()
    acm = _mapping(acm, where)
    names = _list(acm.get("entry_names", []), f"{where}.entry_names", MAX_ACM_ENTRIES)
    values = _list(acm.get("entry_values", []), f"{where}.entry_values", MAX_ACM_ENTRIES)
    if not all(isinstance(n, str) for n in names):
        raise ValueError(f"{where}.entry_names: must be a list of link names")
    if len(values) != len(names):
        raise ValueError(f"{where}.entry_values: {len(values)} rows for {len(names)} entry_names")
    pairs = set()
    for i, row in enumerate(values):
        at = f"{where}.entry_values[{i}]"
        if not isinstance(row, list) or len(row) != len(names) or not all(
            isinstance(v, bool) for v in row
        ):
            raise ValueError(f"{at}: must be a list of {len(names)} true/false values")
        for j, v in enumerate(row):
            if v and i != j:
                pairs.add(tuple(sorted((names[i], names[j]))))
    return tuple(sorted(pairs))


def world_from_moveit(d: dict, where: str = "scene") -> World:
    """The :class:`~bflightning.franka.world.World` of a MoveIt planning scene (a mapping).

    Every primitive of every collision object becomes one primitive named ``id`` (``id/k`` for
    an object's ``k``-th primitive when it has several); the allowed collision matrix's true
    entries become the world's ``allowed_pairs``.
    """
    d = _mapping(d, where)
    world = _mapping(d.get("world", {}), f"{where}.world")
    objects = _list(world.get("collision_objects", []), f"{where}.world.collision_objects",
                    MAX_PRIMITIVES)
    records = []
    for i, obj in enumerate(objects):
        at = f"{where}.world.collision_objects[{i}]"
        obj = _mapping(obj, at)
        if obj.get("operation", 0) not in (0, "ADD", "add"):
            raise ValueError(f"{at}.operation: only ADD objects are read, got "
                             f"{show(obj.get('operation'))}")
        for key in ("meshes", "planes"):
            if obj.get(key):
                raise ValueError(f"{at}.{key}: only primitives (box, cylinder, sphere) are read")
        oid = obj.get("id", f"object{i}")
        if not isinstance(oid, str):
            raise ValueError(f"{at}.id: must be a text, got {show(oid)}")
        prims = _list(obj.get("primitives", []), f"{at}.primitives", MAX_PRIMITIVES)
        poses = _list(obj.get("primitive_poses", []), f"{at}.primitive_poses", MAX_PRIMITIVES)
        if len(prims) != len(poses):
            raise ValueError(f"{at}: {len(prims)} primitives but {len(poses)} primitive_poses")
        if "pose" in obj:  # an object pose composes with each primitive's: not written by MBM
            raise ValueError(f"{at}.pose: object poses are not read; give each primitive's pose")
        for k, (prim, pose) in enumerate(zip(prims, poses, strict=True)):
            prim = _mapping(prim, f"{at}.primitives[{k}]")
            pose = _mapping(pose, f"{at}.primitive_poses[{k}]")
            t = prim.get("type")
            if isinstance(t, int) and t in (1, 2, 3):  # shape_msgs/SolidPrimitive constants
                t = {1: "box", 2: "sphere", 3: "cylinder"}[t]
            if t not in ("box", "cylinder", "sphere"):
                raise ValueError(f"{at}.primitives[{k}].type: must be box, cylinder or sphere, "
                                 f"got {show(t)}")
            for key in ("position", "orientation"):
                if key not in pose:
                    raise ValueError(f"{at}.primitive_poses[{k}]: missing key {key!r}")
            records.append({
                "type": t,
                "name": oid if len(prims) == 1 else f"{oid}/{k}",
                "position": pose["position"],
                "orientation": pose["orientation"],
                "dimensions": prim.get("dimensions"),
            })
        if len(records) > MAX_PRIMITIVES:
            raise ValueError(f"{where}.world: over {MAX_PRIMITIVES} primitives")
    try:
        out = World.from_primitives(records, where="primitives")
    except ValueError as exc:
        raise ValueError(_moveit_where(str(exc), records, where, objects)) from None
    return out._with(allowed_pairs=_allowed_pairs(d.get("allowed_collision_matrix"),
                                                  f"{where}.allowed_collision_matrix"))


def _moveit_where(message: str, records, where, objects) -> str:
    """A :meth:`World.from_primitives` message (``primitives[r].field...``) with the record
    named by its place in the MoveIt scene (``world.collision_objects[i].primitive_poses[k]``)."""
    if not message.startswith("primitives["):
        return f"{where}: {message}"
    r = int(message[len("primitives["):message.index("]")])
    rest = message[message.index("]") + 1:]
    count = 0
    for i, obj in enumerate(objects):
        n = len(obj.get("primitives", []))
        if r < count + n:
            k = r - count
            field, _, tail = rest.lstrip(".").partition(":")
            head, _, index = field.partition("[")
            index = f"[{index}" if index else ""
            group = "primitives" if head in ("dimensions", "type") else "primitive_poses"
            return (f"{where}.world.collision_objects[{i}].{group}[{k}].{head}{index}:"
                    f"{tail}")
        count += n
    return f"{where}: {message}"


def moveit_scene(world: World, *, name: str = "") -> dict:
    """A MoveIt planning scene (a mapping, :func:`write_yaml`) of ``world``: one collision object
    per primitive, named by the primitive, and the allowed collision matrix of its
    ``allowed_pairs`` when it has any."""
    objects = []
    q = world.quaternions()
    for i in range(len(world)):
        kind = world.kinds[i]
        s = [float(v) for v in world.size[i]]
        dims = {"box": [2 * s[0], 2 * s[1], 2 * s[2]], "cylinder": [2 * s[2], s[0]],
                "sphere": [s[0]]}[kind]
        objects.append({
            "id": world.names[i],
            "primitives": [{"type": kind, "dimensions": dims}],
            "primitive_poses": [{"position": [float(v) for v in world.position[i]],
                                 "orientation": [float(v) for v in q[i]]}],
        })
    out = {"name": name, "robot_model_name": "panda", "world": {"collision_objects": objects}}
    if world.allowed_pairs:
        names = sorted({n for p in world.allowed_pairs for n in p})
        allowed = set(world.allowed_pairs)
        out["allowed_collision_matrix"] = {
            "entry_names": names,
            "entry_values": [[tuple(sorted((a, b))) in allowed for b in names] for a in names],
        }
    return out


def _joint_values(names, positions, where: str) -> dict:
    names = _list(names, f"{where}.name", 1024)
    positions = _list(positions, f"{where}.position", 1024)
    if len(names) != len(positions):
        raise ValueError(f"{where}: {len(names)} names but {len(positions)} positions")
    out = {}
    for i, (n, v) in enumerate(zip(names, positions, strict=True)):
        if not isinstance(n, str):
            raise ValueError(f"{where}.name[{i}]: must be a joint name, got {show(n)}")
        if n in out:
            raise ValueError(f"{where}.name[{i}]: joint {n!r} named twice")
        out[n] = _finite(v, f"{where}.position[{i}]")
    return out


def request_from_moveit(d: dict, where: str = "request") -> MotionRequest:
    """The :class:`MotionRequest` of a MoveIt motion plan request (a mapping)."""
    d = _mapping(d, where)
    start_state = _mapping(d.get("start_state"), f"{where}.start_state")
    js = _mapping(start_state.get("joint_state"), f"{where}.start_state.joint_state")
    values = _joint_values(js.get("name"), js.get("position"), f"{where}.start_state.joint_state")
    missing = [j for j in ARM_JOINTS if j not in values]
    if missing:
        raise ValueError(f"{where}.start_state.joint_state: missing joint {missing[0]!r}")
    start = np.array([values[j] for j in ARM_JOINTS])
    fingers = [values[j] for j in FINGER_JOINTS if j in values]
    finger = float(np.mean(fingers)) if fingers else None
    goals = _list(d.get("goal_constraints"), f"{where}.goal_constraints", 1024)
    if not goals:
        raise ValueError(f"{where}.goal_constraints: no goal given")
    g = _mapping(goals[0], f"{where}.goal_constraints[0]")
    for key in ("position_constraints", "orientation_constraints", "visibility_constraints"):
        if g.get(key):
            raise ValueError(f"{where}.goal_constraints[0].{key}: only joint goals "
                             "(joint_constraints) are planned")
    jc = _list(g.get("joint_constraints"), f"{where}.goal_constraints[0].joint_constraints", 1024)
    goal = {}
    for i, c in enumerate(jc):
        at = f"{where}.goal_constraints[0].joint_constraints[{i}]"
        c = _mapping(c, at)
        n = c.get("joint_name")
        if not isinstance(n, str):
            raise ValueError(f"{at}.joint_name: must be a joint name, got {show(n)}")
        if n in goal:
            raise ValueError(f"{at}.joint_name: joint {n!r} constrained twice")
        goal[n] = _finite(c.get("position"), f"{at}.position")
    missing = [j for j in ARM_JOINTS if j not in goal]
    if missing:
        raise ValueError(f"{where}.goal_constraints[0].joint_constraints: missing joint "
                         f"{missing[0]!r}")
    return MotionRequest(start, np.array([goal[j] for j in ARM_JOINTS]), finger)


def moveit_request(start, goal, *, finger: float | None = None) -> dict:
    """A MoveIt motion plan request (a mapping) from ``start`` to the joint goal ``goal``
    ``(7,)`` radians, the start's fingers at ``finger`` metres when given."""
    start = np.asarray(start, float).reshape(PANDA.dof)
    goal = np.asarray(goal, float).reshape(PANDA.dof)
    names, pos = list(ARM_JOINTS), [float(v) for v in start]
    if finger is not None:
        names += list(FINGER_JOINTS)
        pos += [float(finger)] * 2
    return {
        "start_state": {"joint_state": {"name": names, "position": pos}},
        "goal_constraints": [{"joint_constraints": [
            {"joint_name": j, "position": float(v), "tolerance_above": 0.0,
             "tolerance_below": 0.0, "weight": 1.0} for j, v in zip(ARM_JOINTS, goal, strict=True)
        ]}],
        "group_name": "panda_arm",
    }


def _read(path, what: str) -> dict:
    text = read_text(path, what, MAX_MOVEIT_BYTES)
    try:
        d = load_yaml_data(text)
    except DuplicateKeyError as exc:
        raise ValueError(f"{what} {path}: {exc}") from None
    except (yaml.YAMLError, ValueError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ValueError(f"{what} {path} is not valid YAML: {first}") from None
    except RecursionError:
        raise ValueError(f"{what} {path} is nested too deeply to be read") from None
    if not isinstance(d, dict):
        raise ValueError(f"{what} {path}: must be a YAML mapping, got {show(d)}")
    return d


def read_moveit_scene(path) -> World:
    """The world of a MoveIt scene file (one-line ValueError naming the file and the field)."""
    d = _read(path, "scene file")
    if "world" not in d:
        raise ValueError(f"scene file {path}: not a MoveIt planning scene (no 'world' key)")
    try:
        return world_from_moveit(d, "scene")
    except ValueError as exc:
        raise ValueError(f"{path}: {str(exc).removeprefix('scene.')}") from None


def read_moveit_request(path) -> MotionRequest:
    """The request of a MoveIt motion plan request file (one-line ValueError as above)."""
    d = _read(path, "request file")
    try:
        return request_from_moveit(d)
    except ValueError as exc:
        raise ValueError(f"{path}: {str(exc).removeprefix('request.')}") from None


def write_yaml(path, data: dict) -> None:
    """Write ``data`` as YAML to ``path`` atomically (a temporary file renamed over it)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(yaml.safe_dump(data, sort_keys=False, default_flow_style=None))
    tmp.replace(path)
