"""FCL collision checking of the Panda against a tabletop scene, self-collision included.

Geometry
--------
Each ``<collision>`` mesh of the URDF (links 0-7, hand, two fingers) is loaded with trimesh and
replaced by its **convex hull** (``hull=True``, the default) or used as a triangle BVH
(``hull=False``). pybullet itself turns every ``.obj`` collision mesh of a moving link into a
convex hull, so hulls are also what the pybullet cross-check compares against (see
``tests/test_franka_collision.py`` and docs/franka.md for the measured agreement).

The scene (table top and obstacle boxes, :class:`bflightning.franka.scene.TabletopScene`) is a
set of z-yawed boxes in the world frame (the frame of the robot's base).

What is checked
---------------
* every link except ``panda_link0`` against the obstacles, and every link except ``panda_link0``
  and ``panda_link1`` against the table (link 0 stands on the table; link 1 cannot reach it);
  ``panda_link0`` against the obstacles once, when the checker is built (an obstacle on the
  base is a ``ValueError``);
* self-collision of the 22 pairs in :data:`SELF_COLLISION_PAIRS`: every pair of links more than
  one joint apart except those in :data:`UNCHECKED_PAIRS` (parts of the rigid gripper, and pairs
  measured never to come within 3 cm of each other inside the joint limits). Every one of the 55
  link pairs is in exactly one of ``SELF_COLLISION_PAIRS``, ``UNCHECKED_PAIRS`` and
  :data:`ADJACENT_PAIRS` (a test checks it).

Every list above is the robot description's (``robot.description``: ``collision_links``,
``self_collision_groups``, ``unchecked_pairs``, ``adjacent_pairs``; :mod:`bflightning.robots`),
so the checker runs any described arm; the Panda's lists are re-exported here under their old
names.

``margin`` (metres, default 0) inflates the check against the scene: a configuration collides
when some link is closer than ``margin`` to the table or an obstacle. Self-collision is always
checked at contact (margin 0).
"""

from __future__ import annotations

import numpy as np

from bflightning.franka.pybullet_import import import_pybullet
from bflightning.franka.robot import load_panda
from bflightning.franka.world import (
    BOX,
    CYLINDER,
    World,
    as_world,
    pybullet_bodies,
    quaternion_matrix,
    yaw_matrix,
)
from bflightning.robots import Arm
from bflightning.robots.panda import (
    ADJACENT_PAIRS,
    COLLISION_LINKS,
    PANDA,
    SELF_COLLISION_GROUPS,
    UNCHECKED_PAIRS,
)

__all__ = [
    "COLLISION_LINKS",
    "SELF_COLLISION_GROUPS",
    "SELF_COLLISION_PAIRS",
    "UNCHECKED_PAIRS",
    "ADJACENT_PAIRS",
    "FrankaCollisionChecker",
    "PybulletOracle",
    "link_meshes",
    "pair_distances",
]

#: The self-collision pairs checked for the Panda (its description's groups, crossed).
SELF_COLLISION_PAIRS = PANDA.self_collision_pairs


def link_meshes(robot: Arm | None = None, *, hull: bool = True) -> dict:
    """Collision meshes of each link in its URDF link frame.

    Parameters
    ----------
    robot : Panda, default :func:`load_panda`
    hull : bool, default True; the convex hull of each mesh (else the mesh itself)

    Returns
    -------
    dict link name -> (vertices (V, 3) float array, faces (F, 3) int array), link frame
    """
    import trimesh  # optional heavy dependency: loaded when meshes are read

    robot = robot or load_panda()
    out = {}
    for c in robot.collisions:
        mesh = trimesh.load(str(c.mesh), force="mesh", process=True)
        if hull:
            mesh = mesh.convex_hull
        v = (
            np.asarray(mesh.vertices, dtype=np.float64) @ c.link_from_mesh[:3, :3].T
            + c.link_from_mesh[:3, 3]
        )
        out[c.link] = (v, np.asarray(mesh.faces, dtype=np.int64))
    return out


def _fcl_geometry(vertices, faces, hull: bool):
    import fcl  # optional heavy dependency (python-fcl): loaded when a checker runs

    if hull:
        flat = np.hstack([np.full((len(faces), 1), 3), faces]).ravel()
        return fcl.Convex(vertices, len(faces), flat)
    m = fcl.BVHModel()
    m.beginModel(len(vertices), len(faces))
    m.addSubModel(vertices, faces)
    m.endModel()
    return m


def primitive_rotation(world: World, i: int) -> np.ndarray:
    """``world_from_prim`` rotation ``(3, 3)`` of primitive ``i``: ``Rz(yaw)`` built from the
    yaw's cosine and sine for an upright primitive (the tabletop's boxes, bit for bit), else
    ``Rz(yaw) R(tilt)``."""
    R = yaw_matrix(float(world.yaw[i]))
    return R if world.upright[i] else R @ quaternion_matrix(world.tilt[i])


def _primitive_object(world: World, i: int, grow: float = 0.0):
    """FCL object of primitive ``i`` of ``world`` (world frame), its size grown by ``grow``
    metres (a box's half extents, a cylinder's radius and half height, a sphere's radius): the
    grown shape holds the primitive's Minkowski sum with a ball of radius ``grow``."""
    import fcl  # optional heavy dependency (python-fcl): loaded when a checker runs

    a, b, c = (float(v) + grow for v in world.size[i])
    kind = int(world.kind[i])
    if kind == BOX:
        geom = fcl.Box(2 * a, 2 * b, 2 * c)
    elif kind == CYLINDER:
        geom = fcl.Cylinder(a, 2 * c)
    else:
        geom = fcl.Sphere(a)
    return fcl.CollisionObject(
        geom, fcl.Transform(primitive_rotation(world, i), [float(v) for v in world.position[i]])
    )


class FrankaCollisionChecker:
    """Collision checker of the Panda in one tabletop scene.

    Parameters
    ----------
    scene : World or TabletopScene (:func:`~bflightning.franka.world.as_world`; world frame =
        base frame), or None for the robot alone (self-collision). Its ``support`` primitives
        (the table) are not checked against ``panda_link1``; the link pairs its
        ``allowed_pairs`` name are not checked for self-collision.
    robot : Panda, default :func:`load_panda`
    margin : float >= 0, default 0; clearance to the table and obstacles (metres)
    hull : bool, default True; convex hulls of the link meshes (False: triangle BVHs)
    self_collision : bool, default True

    Examples
    --------
    >>> from bflightning.franka.scene import default_scene
    >>> checker = FrankaCollisionChecker(default_scene())
    >>> bool(checker.in_collision(np.array([[0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]]))[0])
    False
    """

    def __init__(
        self,
        scene=None,
        *,
        robot: Arm | None = None,
        margin: float = 0.0,
        hull: bool = True,
        self_collision: bool = True,
    ):
        import fcl  # optional heavy dependency (python-fcl): loaded when a checker runs

        if not (np.isfinite(margin) and margin >= 0):
            raise ValueError(f"margin must be a finite number >= 0, got {margin}")
        self.robot = robot or load_panda()
        self.margin = float(margin)
        self.hull = bool(hull)
        self.self_collision = bool(self_collision)
        desc = self.robot.description
        links = desc.collision_links
        meshes = link_meshes(self.robot, hull=hull)
        self._geoms = {name: _fcl_geometry(*meshes[name], hull) for name in links}
        self._objects = {name: fcl.CollisionObject(g) for name, g in self._geoms.items()}
        self._link_index = [self.robot.links.index(name) for name in links]
        self._object_list = [self._objects[name] for name in links]
        self._moving = links[1:]
        self._base, self._on_table = links[0], links[1]  # the links the table does not check
        self.world = None if scene is None else as_world(scene)
        allowed = set(self.world.allowed_pairs) if self.world is not None else set()
        pairs = desc.self_collision_pairs
        self.self_pairs = tuple(p for p in pairs if tuple(sorted(p)) not in allowed)
        self._pairs = [(self._objects[a], self._objects[b]) for a, b in self.self_pairs]
        self._self_groups = []
        if len(self.self_pairs) == len(pairs):
            for left, right in desc.self_collision_groups:
                managers = []
                for group in (left, right):
                    m = fcl.DynamicAABBTreeCollisionManager()
                    m.registerObjects([self._objects[n] for n in group])
                    m.setup()
                    managers.append(m)
                self._self_groups.append(tuple(managers))
        else:  # the scene allows some of the pairs: one manager pair per checked pair
            for a, b in self.self_pairs:
                managers = []
                for name in (a, b):
                    m = fcl.DynamicAABBTreeCollisionManager()
                    m.registerObjects([self._objects[name]])
                    m.setup()
                    managers.append(m)
                self._self_groups.append(tuple(managers))

        world = self.world if self.world is not None else World.empty()
        obstacles = np.flatnonzero(~world.support)
        supports = np.flatnonzero(world.support)
        self._obstacle_objects = [_primitive_object(world, i) for i in obstacles]
        self._table_objects = [_primitive_object(world, i) for i in supports]
        self._arm = fcl.DynamicAABBTreeCollisionManager()
        self._arm.registerObjects([self._objects[n] for n in self._moving])
        self._arm.setup()
        self._arm_no_link1 = fcl.DynamicAABBTreeCollisionManager()
        self._arm_no_link1.registerObjects([self._objects[n] for n in self._moving[1:]])
        self._arm_no_link1.setup()
        self._env = None
        if self._obstacle_objects:
            self._env = fcl.DynamicAABBTreeCollisionManager()
            self._env.registerObjects(self._obstacle_objects)
            self._env.setup()
        # margin > 0: boxes grown by the margin contain the margin's Minkowski sum, so a
        # configuration that misses them all is free; only the others need distance queries
        self._table = self._table_grown = None
        if self._table_objects:
            self._table = fcl.DynamicAABBTreeCollisionManager()
            self._table.registerObjects(self._table_objects)
            self._table.setup()
        self._env_grown = None
        if self.margin > 0:
            if len(obstacles):
                self._env_grown = fcl.DynamicAABBTreeCollisionManager()
                self._env_grown.registerObjects(
                    [_primitive_object(world, i, self.margin) for i in obstacles])
                self._env_grown.setup()
            if len(supports):
                self._table_grown = fcl.DynamicAABBTreeCollisionManager()
                self._table_grown.registerObjects(
                    [_primitive_object(world, i, self.margin) for i in supports])
                self._table_grown.setup()
        if self._obstacle_objects:
            # the static base against the obstacles, once
            self._set_poses(self.robot.fk(np.zeros((1, self.robot.dof)))[0])
            base = self._objects[self._base]
            if self._min_distance_to(base, self._obstacle_objects) < self.margin or any(
                self._collide(base, o) for o in self._obstacle_objects
            ):
                raise ValueError(f"an obstacle overlaps the robot's base ({self._base})")

    # -- internals -------------------------------------------------------------------------------
    def _set_poses(self, world_from_link):
        T = np.ascontiguousarray(world_from_link[self._link_index])
        R, t = T[:, :3, :3].copy(), T[:, :3, 3].copy()
        for k, obj in enumerate(self._object_list):
            obj.setRotation(R[k])
            obj.setTranslation(t[k])

    @staticmethod
    def _collide(a, b) -> bool:
        import fcl  # optional heavy dependency (python-fcl): loaded when a checker runs

        return fcl.collide(a, b, fcl.CollisionRequest(), fcl.CollisionResult()) > 0

    @staticmethod
    def _min_distance_to(obj, others) -> float:
        import fcl  # optional heavy dependency (python-fcl): loaded when a checker runs

        d = np.inf
        for o in others:
            d = min(d, fcl.distance(obj, o, fcl.DistanceRequest(), fcl.DistanceResult()))
        return d

    def _env_collides(self) -> bool:
        import fcl  # optional heavy dependency (python-fcl): loaded when a checker runs

        self._arm.update()
        self._arm_no_link1.update()
        if self.margin == 0.0:
            if self._env is not None:
                data = fcl.CollisionData()
                self._arm.collide(self._env, data, fcl.defaultCollisionCallback)
                if data.result.is_collision:
                    return True
            if self._table is not None:
                data = fcl.CollisionData()
                self._arm_no_link1.collide(self._table, data, fcl.defaultCollisionCallback)
                if data.result.is_collision:
                    return True
            return False
        if self._env is not None:
            data = fcl.CollisionData()
            self._arm.collide(self._env_grown, data, fcl.defaultCollisionCallback)
            if data.result.is_collision:
                data = fcl.DistanceData()
                self._arm.distance(self._env, data, fcl.defaultDistanceCallback)
                if data.result.min_distance < self.margin:
                    return True
        if self._table is not None:
            data = fcl.CollisionData()
            self._arm_no_link1.collide(self._table_grown, data, fcl.defaultCollisionCallback)
            if data.result.is_collision:
                data = fcl.DistanceData()
                self._arm_no_link1.distance(self._table, data, fcl.defaultDistanceCallback)
                if data.result.min_distance < self.margin:
                    return True
        return False

    def _self_collides(self) -> bool:
        import fcl  # optional heavy dependency (python-fcl): loaded when a checker runs

        for left, right in self._self_groups:
            left.update()
            right.update()
            data = fcl.CollisionData()
            left.collide(right, data, fcl.defaultCollisionCallback)
            if data.result.is_collision:
                return True
        return False

    # -- public ----------------------------------------------------------------------------------
    def in_collision(self, q) -> np.ndarray:
        """Collision of each configuration (scene within ``margin``, or self-collision).

        No joint-limit check: combine with :meth:`Panda.within_limits` for validity.

        Parameters
        ----------
        q : (..., 7) float array, radians

        Returns
        -------
        (...,) bool array, True where the arm touches the table, an obstacle or itself
        """
        q = np.asarray(q, dtype=np.float64)
        d = self.robot.dof
        if q.ndim == 0 or q.shape[-1] != d:
            raise ValueError(f"q must have {d} joint values ({self.robot.title} arm), "
                             f"got shape {q.shape}")
        flat = q.reshape(-1, d)
        poses = self.robot.fk(flat)
        out = np.empty(len(flat), dtype=bool)
        for b in range(len(flat)):
            self._set_poses(poses[b])
            out[b] = self._env_collides() or (self.self_collision and self._self_collides())
        return out.reshape(q.shape[:-1])

    def is_valid(self, q) -> bool:
        """One configuration ``(7,)`` within the joint limits and collision-free (a Python bool,
        as OMPL's validity callback needs)."""
        q = np.asarray(q, dtype=np.float64).reshape(1, self.robot.dof)
        return bool(self.robot.within_limits(q)[0]) and not bool(self.in_collision(q)[0])

    def scene_distance(self, q) -> np.ndarray:
        """Smallest distance between the moving links and the table or obstacles (metres;
        0 or negative when touching), ``(...,)`` for ``q`` of shape ``(..., 7)``."""
        import fcl  # optional heavy dependency (python-fcl): loaded when a checker runs

        q = np.asarray(q, dtype=np.float64)
        flat = q.reshape(-1, self.robot.dof)
        poses = self.robot.fk(flat)
        out = np.full(len(flat), np.inf)
        for b in range(len(flat)):
            self._set_poses(poses[b])
            self._arm.update()
            self._arm_no_link1.update()
            if self._env is not None:
                data = fcl.DistanceData()
                self._arm.distance(self._env, data, fcl.defaultDistanceCallback)
                out[b] = min(out[b], data.result.min_distance)
            if self._table is not None:
                data = fcl.DistanceData()
                self._arm_no_link1.distance(self._table, data, fcl.defaultDistanceCallback)
                out[b] = min(out[b], data.result.min_distance)
        return out.reshape(q.shape[:-1])

    def self_collision_pairs(self, q) -> list:
        """The checked pairs ``(link_a, link_b)`` in contact at one configuration ``(7,)``."""
        q = np.asarray(q, dtype=np.float64).reshape(1, self.robot.dof)
        self._set_poses(self.robot.fk(q)[0])
        return [ab for ab, (a, b) in zip(self.self_pairs, self._pairs, strict=True)
                if self._collide(a, b)]

    def contacts(self, q) -> list:
        """What touches at one configuration ``(7,)``: ``(link, object)`` pairs, the moving
        links against the world's primitives (``object`` a primitive's name; closer than the
        checker's ``margin`` counts, link 1 is not checked against a support, as
        :meth:`in_collision`), then the checked self-collision pairs (``object`` the other
        link). Empty exactly when :meth:`in_collision` is False (up to FCL's distance
        tolerance for ``margin > 0``)."""
        import fcl  # optional heavy dependency (python-fcl): loaded when a checker runs

        q = np.asarray(q, dtype=np.float64).reshape(1, self.robot.dof)
        self._set_poses(self.robot.fk(q)[0])
        world = self.world if self.world is not None else World.empty()
        out = []
        for i in range(len(world)):
            prim = _primitive_object(world, i)
            for name in self._moving:
                if world.support[i] and name == self._on_table:
                    continue
                link = self._objects[name]
                if self.margin == 0.0:
                    hit = self._collide(link, prim)
                else:
                    hit = self._collide(link, prim) or fcl.distance(
                        link, prim, fcl.DistanceRequest(), fcl.DistanceResult()) < self.margin
                if hit:
                    out.append((name, world.names[i]))
        if self.self_collision:
            out.extend(self.self_collision_pairs(q))
        return out


class PybulletOracle:
    """pybullet's own collision detection (DIRECT) of the same robot and scene: the oracle of
    the cross-check in ``tests/test_franka_collision.py``.

    Every moving link is queried with ``getClosestPoints`` against every obstacle and (except
    link 1) the table, and every non-adjacent, non-gripper link pair of the robot against each
    other, including the pairs FCL skips as never close (so a wrong skip would show up).
    pybullet wraps each link's ``.obj`` collision mesh in a convex hull and inflates it by a
    collision margin (``getDynamicsInfo(...)[11]``, 1 mm for every Panda link; its boxes keep
    their margin inside). Measured: pybullet's distances are FCL's minus 1.0 mm for a link and a
    box and minus 2.0 mm for two links. With ``remove_margin=True`` (the default) the oracle adds
    those margins back, so it measures the same geometry as FCL.

    Parameters
    ----------
    scene : TabletopScene or None
    robot : Panda, default :func:`load_panda`
    remove_margin : bool, default True
    """

    def __init__(self, scene=None, *, robot: Arm | None = None, remove_margin: bool = True):
        pb = import_pybullet()  # optional heavy dependency, its banner silenced

        self.robot = robot or load_panda()
        self._pb = pb
        self._cid = pb.connect(pb.DIRECT)
        cid = self._cid
        desc = self.robot.description
        self._body = pb.loadURDF(str(self.robot.path), useFixedBase=True, physicsClientId=cid)
        idx = self.robot.pybullet_reset(pb, self._body, cid, np.zeros(self.robot.dof))
        self._joints = idx.joints
        self._index = {name: idx.link[name] for name in desc.collision_links}  # base is -1
        self._moving_links = desc.collision_links[1:]
        self._obstacles = []
        if scene is not None:
            world = as_world(scene)
            bodies = pybullet_bodies(world, pb, cid)
            self._obstacles = [b for b, sup in zip(bodies, world.support, strict=True) if not sup]
            tables = [b for b, sup in zip(bodies, world.support, strict=True) if sup]
            self._tables = tables
        else:
            self._tables = []
        skipped = [p for p, why in desc.unchecked_pairs.items() if why != "rigid"]
        self._pairs = [
            (self._index[a], self._index[b]) for a, b in list(desc.self_collision_pairs) + skipped
        ]
        self._margin = {
            i: (
                pb.getDynamicsInfo(self._body, i, physicsClientId=cid)[11] if remove_margin else 0.0
            )
            for i in self._index.values()
        }

    def close(self):
        if self._cid is not None:
            self._pb.disconnect(self._cid)
            self._cid = None

    def distance(self, q, *, horizon: float = 0.05) -> np.ndarray:
        """Smallest signed distance (metres, negative in penetration) over all checked pairs,
        capped at ``horizon``; ``(B,)`` for ``q`` of shape ``(B, 7)``."""
        pb, cid, body = self._pb, self._cid, self._body
        q = np.asarray(q, dtype=np.float64).reshape(-1, self.robot.dof)
        moving = [self._index[n] for n in self._moving_links]
        out = np.full(len(q), horizon)
        for b in range(len(q)):
            for k, j in enumerate(self._joints):
                pb.resetJointState(body, j, float(q[b, k]), physicsClientId=cid)
            pb.performCollisionDetection(physicsClientId=cid)
            d = horizon
            for other in self._obstacles + self._tables:
                for link in moving:
                    if other in self._tables and link == moving[0]:
                        continue
                    for pt in pb.getClosestPoints(
                        body, other, horizon, linkIndexA=link, physicsClientId=cid
                    ):
                        d = min(d, pt[8] + self._margin[link])
            for la, lb in self._pairs:
                for pt in pb.getClosestPoints(
                    body, body, horizon, linkIndexA=la, linkIndexB=lb, physicsClientId=cid
                ):
                    d = min(d, pt[8] + self._margin[la] + self._margin[lb])
            out[b] = d
        return out


def pair_distances(robot: Arm, samples: int = 5000, seed: int = 0) -> dict:
    """The smallest distance of every pair of collision links more than one link apart over
    uniform random configurations within the joint limits (FCL, convex hulls): how the pairs
    that never need a self-collision check are found, as MoveIt's setup assistant samples them.

    Parameters
    ----------
    robot : Arm
    samples : int >= 1, configurations drawn from ``np.random.default_rng(seed)``
    seed : int

    Returns
    -------
    dict (a, b) -> float, metres (0 when the pair touched in some configuration), in
    ``collision_links`` order; ``(a, b)`` with ``a`` before ``b``
    """
    import fcl  # optional heavy dependency (python-fcl): loaded when a checker runs

    desc = robot.description
    links = desc.collision_links
    adjacent = {tuple(sorted(p)) for p in desc.adjacent_pairs}
    pairs = [(a, b) for i, a in enumerate(links) for b in links[i + 1:]
             if tuple(sorted((a, b))) not in adjacent]
    checker = FrankaCollisionChecker(None, robot=robot, self_collision=False)
    lo, hi = robot.limits
    q = np.random.default_rng(seed).uniform(lo, hi, size=(int(samples), robot.dof))
    poses = robot.fk(q)
    out = dict.fromkeys(pairs, np.inf)
    for b in range(len(q)):
        checker._set_poses(poses[b])
        for a, c in pairs:
            req, res = fcl.DistanceRequest(), fcl.DistanceResult()
            d = fcl.distance(checker._objects[a], checker._objects[c], req, res)
            out[(a, c)] = min(out[(a, c)], max(float(d), 0.0))
    return out
