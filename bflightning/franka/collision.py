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

``margin`` (metres, default 0) inflates the check against the scene: a configuration collides
when some link is closer than ``margin`` to the table or an obstacle. Self-collision is always
checked at contact (margin 0).
"""

from __future__ import annotations

from itertools import combinations

import numpy as np

from bflightning.franka.robot import LINKS, Panda, load_panda

__all__ = ["COLLISION_LINKS", "SELF_COLLISION_GROUPS", "SELF_COLLISION_PAIRS", "UNCHECKED_PAIRS",
           "ADJACENT_PAIRS", "FrankaCollisionChecker", "link_meshes"]

#: Links with collision geometry, in kinematic order.
COLLISION_LINKS = ("panda_link0", "panda_link1", "panda_link2", "panda_link3", "panda_link4",
                   "panda_link5", "panda_link6", "panda_link7", "panda_hand", "panda_leftfinger",
                   "panda_rightfinger")

#: Self-collision is checked between these two groups of links (every pair across them) ...
SELF_COLLISION_GROUPS = (
    (("panda_link0", "panda_link1", "panda_link2"),
     ("panda_link5", "panda_link6", "panda_link7", "panda_hand", "panda_leftfinger",
      "panda_rightfinger")),
    (("panda_link5",),
     ("panda_link7", "panda_hand", "panda_leftfinger", "panda_rightfinger")),
)
#: ... which gives these 22 pairs.
SELF_COLLISION_PAIRS = tuple((a, b) for left, right in SELF_COLLISION_GROUPS
                             for a in left for b in right)

#: Pairs of links more than one joint apart that are **not** checked, with the reason.
#: ``rigid``: the hand, both fingers and link 7 are one rigid gripper (link 8 is a fixed joint,
#: the fingers are held at a fixed opening). ``never close``: in 5,000 uniform random
#: configurations within the joint limits the pair's hulls stayed at least this far apart
#: (metres), because the links between them keep them apart (measured by
#: ``benchmarks/bench_franka_collision.py --pairs``).
UNCHECKED_PAIRS = {
    ("panda_link7", "panda_leftfinger"): "rigid",
    ("panda_link7", "panda_rightfinger"): "rigid",
    ("panda_leftfinger", "panda_rightfinger"): "rigid",
    ("panda_link0", "panda_link2"): "never close (0.117)",
    ("panda_link0", "panda_link3"): "never close (0.130)",
    ("panda_link0", "panda_link4"): "never close (0.043)",
    ("panda_link1", "panda_link3"): "never close (0.119)",
    ("panda_link1", "panda_link4"): "never close (0.096)",
    ("panda_link2", "panda_link4"): "never close (0.042)",
    ("panda_link3", "panda_link5"): "never close (0.045)",
    ("panda_link3", "panda_link6"): "never close (0.153)",
    ("panda_link3", "panda_link7"): "never close (0.157)",
    ("panda_link3", "panda_hand"): "never close (0.091)",
    ("panda_link3", "panda_leftfinger"): "never close (0.055)",
    ("panda_link3", "panda_rightfinger"): "never close (0.045)",
    ("panda_link4", "panda_link6"): "never close (0.133)",
    ("panda_link4", "panda_link7"): "never close (0.148)",
    ("panda_link4", "panda_hand"): "never close (0.082)",
    ("panda_link4", "panda_leftfinger"): "never close (0.037)",
    ("panda_link4", "panda_rightfinger"): "never close (0.036)",
    ("panda_link6", "panda_hand"): "never close (0.030)",
    ("panda_link6", "panda_leftfinger"): "never close (0.114)",
    ("panda_link6", "panda_rightfinger"): "never close (0.114)",
}

#: Adjacent pairs (parent and child, through fixed joints too): always in contact, never checked.
ADJACENT_PAIRS = (("panda_link0", "panda_link1"), ("panda_link1", "panda_link2"),
                  ("panda_link2", "panda_link3"), ("panda_link3", "panda_link4"),
                  ("panda_link4", "panda_link5"), ("panda_link5", "panda_link6"),
                  ("panda_link6", "panda_link7"), ("panda_link7", "panda_hand"),
                  ("panda_hand", "panda_leftfinger"), ("panda_hand", "panda_rightfinger"))


def link_meshes(robot: Panda | None = None, *, hull: bool = True) -> dict:
    """Collision meshes of each link in its URDF link frame.

    Parameters
    ----------
    robot : Panda, default :func:`load_panda`
    hull : bool, default True; the convex hull of each mesh (else the mesh itself)

    Returns
    -------
    dict link name -> (vertices (V, 3) float array, faces (F, 3) int array), link frame
    """
    import trimesh

    robot = robot or load_panda()
    out = {}
    for c in robot.collisions:
        mesh = trimesh.load(str(c.mesh), force="mesh", process=True)
        if hull:
            mesh = mesh.convex_hull
        v = np.asarray(mesh.vertices, dtype=np.float64) @ c.link_from_mesh[:3, :3].T \
            + c.link_from_mesh[:3, 3]
        out[c.link] = (v, np.asarray(mesh.faces, dtype=np.int64))
    return out


def _fcl_geometry(vertices, faces, hull: bool):
    import fcl

    if hull:
        flat = np.hstack([np.full((len(faces), 1), 3), faces]).ravel()
        return fcl.Convex(vertices, len(faces), flat)
    m = fcl.BVHModel()
    m.beginModel(len(vertices), len(faces))
    m.addSubModel(vertices, faces)
    m.endModel()
    return m


def _box_object(box):
    """FCL box of a row ``[cx, cy, cz, hx, hy, hz, yaw]`` (world frame)."""
    import fcl

    cx, cy, cz, hx, hy, hz, yaw = (float(v) for v in box)
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return fcl.CollisionObject(fcl.Box(2 * hx, 2 * hy, 2 * hz), fcl.Transform(R, [cx, cy, cz]))


class FrankaCollisionChecker:
    """Collision checker of the Panda in one tabletop scene.

    Parameters
    ----------
    scene : TabletopScene (world frame = base frame), or None for the robot alone (self-collision)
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

    def __init__(self, scene=None, *, robot: Panda | None = None, margin: float = 0.0,
                 hull: bool = True, self_collision: bool = True):
        import fcl

        if not (np.isfinite(margin) and margin >= 0):
            raise ValueError(f"margin must be a finite number >= 0, got {margin}")
        self.robot = robot or load_panda()
        self.margin = float(margin)
        self.hull = bool(hull)
        self.self_collision = bool(self_collision)
        meshes = link_meshes(self.robot, hull=hull)
        self._geoms = {name: _fcl_geometry(*meshes[name], hull) for name in COLLISION_LINKS}
        self._objects = {name: fcl.CollisionObject(g) for name, g in self._geoms.items()}
        self._link_index = [LINKS.index(name) for name in COLLISION_LINKS]
        self._moving = COLLISION_LINKS[1:]
        self._pairs = [(self._objects[a], self._objects[b]) for a, b in SELF_COLLISION_PAIRS]
        self._self_groups = []
        for left, right in SELF_COLLISION_GROUPS:
            managers = []
            for group in (left, right):
                m = fcl.DynamicAABBTreeCollisionManager()
                m.registerObjects([self._objects[n] for n in group])
                m.setup()
                managers.append(m)
            self._self_groups.append(tuple(managers))

        obstacles = np.zeros((0, 7)) if scene is None else np.asarray(scene.obstacles, float)
        table = None if scene is None else np.asarray(scene.table, float)
        self._obstacle_objects = [_box_object(b) for b in obstacles]
        self._table_object = None if table is None else _box_object(table)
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
            # the static base against the obstacles, once
            self._set_poses(self.robot.fk(np.zeros((1, 7)))[0])
            base = self._objects["panda_link0"]
            if self._min_distance_to(base, self._obstacle_objects) < self.margin or any(
                    self._collide(base, o) for o in self._obstacle_objects):
                raise ValueError("an obstacle overlaps the robot's base (panda_link0)")

    # -- internals -------------------------------------------------------------------------------
    def _set_poses(self, world_from_link):
        import fcl

        for name, k in zip(COLLISION_LINKS, self._link_index):
            T = world_from_link[k]
            self._objects[name].setTransform(fcl.Transform(T[:3, :3], T[:3, 3]))

    @staticmethod
    def _collide(a, b) -> bool:
        import fcl

        return fcl.collide(a, b, fcl.CollisionRequest(), fcl.CollisionResult()) > 0

    @staticmethod
    def _min_distance_to(obj, others) -> float:
        import fcl

        d = np.inf
        for o in others:
            d = min(d, fcl.distance(obj, o, fcl.DistanceRequest(), fcl.DistanceResult()))
        return d

    def _env_collides(self) -> bool:
        import fcl

        self._arm.update()
        self._arm_no_link1.update()
        if self.margin == 0.0:
            if self._env is not None:
                data = fcl.CollisionData()
                self._arm.collide(self._env, data, fcl.defaultCollisionCallback)
                if data.result.is_collision:
                    return True
            if self._table_object is not None:
                data = fcl.CollisionData()
                self._arm_no_link1.collide(self._table_object, data, fcl.defaultCollisionCallback)
                if data.result.is_collision:
                    return True
            return False
        if self._env is not None:
            data = fcl.DistanceData()
            self._arm.distance(self._env, data, fcl.defaultDistanceCallback)
            if data.result.min_distance < self.margin:
                return True
        if self._table_object is not None:
            data = fcl.DistanceData()
            self._arm_no_link1.distance(self._table_object, data, fcl.defaultDistanceCallback)
            if data.result.min_distance < self.margin:
                return True
        return False

    def _self_collides(self) -> bool:
        import fcl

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
        if q.ndim == 0 or q.shape[-1] != 7:
            raise ValueError(f"q must have 7 joint values (Panda arm), got shape {q.shape}")
        flat = q.reshape(-1, 7)
        poses = self.robot.fk(flat)
        out = np.empty(len(flat), dtype=bool)
        for b in range(len(flat)):
            self._set_poses(poses[b])
            out[b] = self._env_collides() or (self.self_collision and self._self_collides())
        return out.reshape(q.shape[:-1])

    def is_valid(self, q) -> bool:
        """One configuration ``(7,)`` within the joint limits and collision-free (a Python bool,
        as OMPL's validity callback needs)."""
        q = np.asarray(q, dtype=np.float64).reshape(1, 7)
        return bool(self.robot.within_limits(q)[0]) and not bool(self.in_collision(q)[0])

    def scene_distance(self, q) -> np.ndarray:
        """Smallest distance between the moving links and the table or obstacles (metres;
        0 or negative when touching), ``(...,)`` for ``q`` of shape ``(..., 7)``."""
        import fcl

        q = np.asarray(q, dtype=np.float64)
        flat = q.reshape(-1, 7)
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
            if self._table_object is not None:
                data = fcl.DistanceData()
                self._arm_no_link1.distance(self._table_object, data, fcl.defaultDistanceCallback)
                out[b] = min(out[b], data.result.min_distance)
        return out.reshape(q.shape[:-1])

    def self_collision_pairs(self, q) -> list:
        """The checked pairs ``(link_a, link_b)`` in contact at one configuration ``(7,)``."""
        self._set_poses(self.robot.fk(np.asarray(q, dtype=np.float64).reshape(1, 7))[0])
        return [ab for ab, (a, b) in zip(SELF_COLLISION_PAIRS, self._pairs) if self._collide(a, b)]
