"""A robot description: what the project needs to know of a serial arm, as data.

A :class:`RobotDescription` names a URDF (a path, or ``pybullet_data:<relative path>``), the
links with a pose in kinematic order (the base first; ``dof`` revolute joints among them), the
end-effector link, the links with collision geometry, the self-collision pairs that are checked
(and those that never need checking, with the reason: adjacent, rigid, or never close in
sampled configurations, as MoveIt's setup assistant finds them), the cached sphere model (a JSON
file of package data beside a manifest: the URDF's sha256, the fit's settings), the sphere
counts its fit used, a ready pose, and what the tabletop task needs (the IK orientation of the
tool, the height of the tool's targets above the table).

:class:`Arm` is the kinematic chain read from the URDF: joint limits, batched NumPy forward
kinematics of the links (torch: :class:`bflightning.franka.kinematics.PandaKinematics`, which
takes any ``Arm``), the collision meshes. Every robot-specific question of the models room
(FCL checker, spheres, IK, render, PyBullet check, metrics) is asked of an ``Arm``'s
description (``arm.description``), never of a module constant.

Frames: ``world`` is the frame of the robot's base link (z up, the axis of joint 1); a link pose
is ``world_from_link``, the URDF link frame. Every revolute joint turns about its frame's +z
(checked when the URDF is read).
"""

from __future__ import annotations

import hashlib
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

__all__ = ["RobotDescription", "Arm", "JointLimits", "PybulletIndices", "describe_urdf",
           "resolve_urdf",
           "urdf_sha256", "PYBULLET_DATA"]

#: prefix of a URDF named inside ``pybullet_data`` (resolved by :func:`resolve_urdf`)
PYBULLET_DATA = "pybullet_data:"


def resolve_urdf(urdf) -> Path:
    """The path of a URDF: ``pybullet_data:<relative path>`` inside ``pybullet_data``, else the
    path itself (one-line ``ValueError`` when the file is missing)."""
    text = str(urdf)
    if text.startswith(PYBULLET_DATA):
        import pybullet_data  # optional heavy dependency: loaded only to locate the URDF

        path = Path(pybullet_data.getDataPath()) / text[len(PYBULLET_DATA):]
    else:
        path = Path(text)
    if not path.exists():
        raise ValueError(f"URDF not found at {path}: is pybullet installed with pybullet_data?")
    return path


def urdf_sha256(urdf) -> str:
    """sha256 of the URDF's bytes (what a sphere model's manifest records)."""
    return hashlib.sha256(resolve_urdf(urdf).read_bytes()).hexdigest()


@dataclass(frozen=True, eq=False)
class RobotDescription:
    """A serial arm as data (module docstring).

    Parameters
    ----------
    name : str, the registry key (``"panda"``, ``"xarm6"``)
    title : str, the name messages and pictures use (``"Panda"``, ``"xArm6"``)
    urdf : str, a path or ``pybullet_data:<relative path>``
    links : tuple of L str, the links with a pose, kinematic order, the base first
    dof : int, the revolute arm joints among the joints of ``links[1:]``
    ee_link : str, the tool's link (a name of ``links``)
    collision_links : tuple of str, links with collision geometry, kinematic order, the base
        first (static: checked once against obstacles); the first two are not checked against
        the table (the base and the link above it stand on it)
    self_collision_groups : tuple of (left, right) tuples of link names; every pair across a
        group is checked for self-collision
    unchecked_pairs : dict (a, b) -> reason, pairs more than one joint apart never checked
    adjacent_pairs : tuple of (parent, child) pairs, always in contact, never checked
    spheres : str, the sphere model's path inside the ``bflightning`` package (package data,
        e.g. ``franka/panda_spheres.json``; see :attr:`spheres_path`)
    sphere_counts : dict link -> spheres the fit places on it
    ready : tuple of ``dof`` floats, radians: a collision-free pose above the table
    finger : float, the fixed opening of prismatic joints (metres; 0 when there are none)
    ik_seed : tuple of ``dof`` floats, the first IK seed of a tabletop target (joint 1 replaced
        by the target's azimuth), default ``ready``
    check_pair : (start, goal) tuples of ``dof`` floats, the fixed task of the equivariance
        checks (:mod:`bflightning.evaluation.equivariance_arm`), inside the limits
    tool_down : bool, the tabletop task's IK points the tool's +z straight down
    tool_height : float, metres above the table top of the tool's IK targets
    """

    name: str
    title: str
    urdf: str
    links: tuple
    dof: int
    ee_link: str
    collision_links: tuple
    self_collision_groups: tuple
    unchecked_pairs: dict
    adjacent_pairs: tuple
    spheres: str
    sphere_counts: dict
    ready: tuple
    finger: float = 0.0
    ik_seed: tuple = ()
    check_pair: tuple = ()
    tool_down: bool = True
    tool_height: float = 0.0

    @property
    def self_collision_pairs(self) -> tuple:
        """Every checked pair, ``(a, b)`` across each group of :attr:`self_collision_groups`."""
        return tuple((a, b) for left, right in self.self_collision_groups
                     for a in left for b in right)

    @property
    def spheres_path(self) -> Path:
        """The cached sphere model (package data)."""
        return Path(__file__).resolve().parent.parent / self.spheres

    @property
    def manifest_path(self) -> Path:
        """The sphere model's manifest beside it (``<stem>.manifest.json``)."""
        p = self.spheres_path
        return p.with_name(p.stem + ".manifest.json")

    def urdf_path(self) -> Path:
        return resolve_urdf(self.urdf)


def _rpy_matrix(rpy) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _origin(elem) -> np.ndarray:
    T = np.eye(4)
    if elem is not None:
        xyz = [float(v) for v in elem.get("xyz", "0 0 0").split()]
        rpy = [float(v) for v in elem.get("rpy", "0 0 0").split()]
        T[:3, :3] = _rpy_matrix(rpy)
        T[:3, 3] = xyz
    return T


class JointLimits(NamedTuple):
    """Position limits of the arm joints from the URDF ``<limit lower upper>``.

    Fields
    ------
    lower, upper : (dof,) float arrays, radians
    """

    lower: np.ndarray
    upper: np.ndarray


@dataclass(frozen=True)
class _Joint:
    name: str
    parent: str
    child: str
    kind: str  # "revolute", "prismatic" or "fixed"
    origin: np.ndarray  # (4, 4) parent_from_joint at zero position
    axis: np.ndarray  # (3,) unit axis in the joint frame


@dataclass(frozen=True)
class _Collision:
    link: str
    mesh: Path
    link_from_mesh: np.ndarray  # (4, 4)


class PybulletIndices(NamedTuple):
    """Where an :class:`Arm`'s joints and links sit in a pybullet body of its URDF.

    Fields
    ------
    joints : tuple of dof int, the arm joints' indices (``resetJointState``)
    prismatic : tuple of int, the prismatic joints' (held at the arm's ``finger``)
    link : dict link name -> pybullet link index (the root link is -1)
    """

    joints: tuple
    prismatic: tuple
    link: dict


class Arm:
    """A serial arm's kinematic chain, read from its description's URDF.

    Parameters
    ----------
    description : RobotDescription
    path : path of the URDF, default the description's
    finger : float >= 0, default the description's; fixed opening of the prismatic joints

    Attributes
    ----------
    description : RobotDescription
    name, dof, links, ee_link : the description's
    limits : JointLimits, the ``dof`` arm joints
    joint_names : tuple of ``dof`` str
    collisions : tuple of (link, mesh path, link_from_mesh) for every ``<collision>`` mesh
    """

    def __init__(self, description: RobotDescription, path=None, *, finger: float | None = None):
        self.description = description
        path = Path(path) if path is not None else description.urdf_path()
        finger = description.finger if finger is None else finger
        root = ET.parse(path).getroot()
        self.path = path
        self.finger = float(finger)
        self.name, self.title, self.dof = description.name, description.title, int(description.dof)
        self.links, self.ee_link = tuple(description.links), description.ee_link
        links = self.links
        joints = {}
        for j in root.findall("joint"):
            axis = j.find("axis")
            a = (
                np.array([float(v) for v in axis.get("xyz").split()])
                if axis is not None
                else np.zeros(3)
            )
            joints[j.find("child").get("link")] = _Joint(
                j.get("name"),
                j.find("parent").get("link"),
                j.find("child").get("link"),
                j.get("type"),
                _origin(j.find("origin")),
                a,
            )
        self._joints = joints
        arm = [joints[name] for name in links[1:] if joints[name].kind == "revolute"]
        if len(arm) != self.dof:
            raise ValueError(f"{description.name}: {len(arm)} revolute joints among the links, "
                             f"expected {self.dof}")
        self.joint_names = tuple(j.name for j in arm)
        lims = [root.find(f"joint[@name='{n}']/limit") for n in self.joint_names]
        self.limits = JointLimits(
            np.array([float(e.get("lower")) for e in lims]),
            np.array([float(e.get("upper")) for e in lims]),
        )
        for a in self.limits:
            a.setflags(write=False)
        collisions = []
        for link in root.findall("link"):
            for c in link.findall("collision"):
                mesh = c.find("geometry/mesh")
                if mesh is None:
                    continue
                rel = mesh.get("filename").replace("package://", "")
                collisions.append(
                    _Collision(link.get("name"), path.parent / rel, _origin(c.find("origin")))
                )
        self.collisions = tuple(collisions)
        chain = []
        for name in links[1:]:
            j = joints[name]
            origin = j.origin.copy()
            if j.kind == "revolute" and not np.array_equal(j.axis, [0.0, 0.0, 1.0]):
                raise ValueError(
                    f"joint {j.name} has axis {j.axis}; only +z revolute axes are supported"
                )
            if j.kind == "prismatic":  # held at the finger opening
                origin[:3, 3] += origin[:3, :3] @ (j.axis * self.finger)
            chain.append((j.kind, origin, links.index(j.parent)))
        self._chain = tuple(chain)

    def fk(self, q) -> np.ndarray:
        """Batched forward kinematics of every link of ``links``.

        Parameters
        ----------
        q : (B, dof) float array, radians (no limit check)

        Returns
        -------
        world_from_link : (B, L, 4, 4) float array, ``L = len(links)``, URDF link frames
        """
        q = np.asarray(q, dtype=np.float64)
        if q.ndim != 2 or q.shape[1] != self.dof:
            raise ValueError(f"q must have shape (B, {self.dof}) ({self.dof} {self.title} joints), "
                             f"got {q.shape}")
        B = q.shape[0]
        out = np.empty((B, len(self.links), 4, 4))
        out[:, 0] = np.eye(4)
        cq, sq = np.cos(q), np.sin(q)
        k = 0
        for i, (kind, origin, parent) in enumerate(self._chain, start=1):
            out[:, i] = out[:, parent] @ origin  # world_from_joint at zero position
            if kind == "revolute":
                # world_from_joint @ Rz(q_k): mix the first two rotation columns
                c, s = cq[:, k, None], sq[:, k, None]
                x, y = out[:, i, :3, 0].copy(), out[:, i, :3, 1].copy()
                out[:, i, :3, 0] = c * x + s * y
                out[:, i, :3, 1] = c * y - s * x
                k += 1
        return out

    def ee_pose(self, q) -> np.ndarray:
        """``world_from_ee`` of the tool link, shape ``(B, 4, 4)`` for ``q`` of shape (B, dof)."""
        return self.fk(q)[:, self.links.index(self.ee_link)]

    def ee_position(self, q) -> np.ndarray:
        """Tool positions ``(..., 3)``, world frame, for ``q`` of shape ``(..., dof)``."""
        q = np.asarray(q, dtype=np.float64)
        flat = q.reshape(-1, q.shape[-1]) if q.ndim else q
        return self.ee_pose(flat)[:, :3, 3].reshape(q.shape[:-1] + (3,))

    def within_limits(self, q, *, tol: float = 0.0) -> np.ndarray:
        """``lower - tol <= q <= upper + tol`` for every joint: ``(...,)`` bool for
        ``(..., dof)``."""
        q = np.asarray(q, dtype=np.float64)
        lo, hi = self.limits
        return np.all((q >= lo - tol) & (q <= hi + tol), axis=-1)

    def pybullet_indices(self, pb, body: int, client: int) -> PybulletIndices:
        """The joint and link indices of this arm in a pybullet ``body`` loaded from its URDF
        (``pb`` the pybullet module, ``client`` its client id)."""
        link, names, prismatic = {}, {}, []
        for j in range(pb.getNumJoints(body, physicsClientId=client)):
            info = pb.getJointInfo(body, j, physicsClientId=client)
            names[info[1].decode()] = j
            link[info[12].decode()] = j
            if info[2] == pb.JOINT_PRISMATIC:
                prismatic.append(j)
        for name in self.links:
            link.setdefault(name, -1)  # the root link
        return PybulletIndices(tuple(names[n] for n in self.joint_names), tuple(prismatic), link)

    def pybullet_reset(self, pb, body: int, client: int, q) -> PybulletIndices:
        """Set a pybullet body of this arm to ``q`` ``(dof,)`` (prismatic joints at ``finger``);
        returns its :meth:`pybullet_indices`."""
        idx = self.pybullet_indices(pb, body, client)
        for f in idx.prismatic:
            pb.resetJointState(body, f, self.finger, physicsClientId=client)
        for k, j in enumerate(idx.joints):
            pb.resetJointState(body, j, float(q[k]), physicsClientId=client)
        return idx

    def check_configuration(self, q, name: str = "q") -> np.ndarray:
        """A float64 configuration array ``(..., dof)``, or a one-line ``ValueError``: a wrong
        number of joints, a value not finite, or a joint outside the URDF limits."""
        q = np.asarray(q, dtype=np.float64)
        if q.ndim == 0 or q.shape[-1] != self.dof:
            raise ValueError(f"{name} must have {self.dof} joint values ({self.title} arm), "
                             f"got shape {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError(f"{name} contains NaN or inf")
        lo, hi = self.limits
        bad = (q < lo) | (q > hi)
        if np.any(bad):
            idx = np.argwhere(bad)[0]
            k = int(idx[-1])
            v = float(q[tuple(idx)])
            raise ValueError(f"{name}: joint {k + 1} = {v:.4f} rad is outside its limits "
                             f"[{lo[k]:.4f}, {hi[k]:.4f}]")
        return q


def describe_urdf(urdf, name: str = "", *, spheres_per_link: int = 4) -> RobotDescription:
    """A first description of a serial arm read from its URDF alone (what ``bf robot spheres
    --urdf PATH`` fits before the arm has a description of its own).

    The chain runs from the root link through each link's only child (a fork stops it at the
    last link before it); its collision links are those with a ``<collision>`` mesh; every pair
    of them more than one link apart is checked (measure the pairs that never need checking
    with :func:`bflightning.franka.collision.pair_distances`), each link gets
    ``spheres_per_link`` spheres, the ready pose is the middle of the joint limits.

    Parameters
    ----------
    urdf : path or ``pybullet_data:<relative path>``
    name : str, default the URDF's ``<robot name>``
    spheres_per_link : int >= 1
    """
    path = resolve_urdf(urdf)
    root = ET.parse(path).getroot()
    children: dict = {}
    parents = set()
    for j in root.findall("joint"):
        parent, child = j.find("parent").get("link"), j.find("child").get("link")
        children.setdefault(parent, []).append((child, j))
        parents.add(child)
    start = next(lk.get("name") for lk in root.findall("link") if lk.get("name") not in parents)
    links, dof, lower, upper = [], 0, [], []
    link = start
    while True:
        links.append(link)
        nxt = children.get(link, [])
        if len(nxt) != 1:
            break
        link, joint = nxt[0]
        if joint.get("type") == "revolute":
            dof += 1
            lim = joint.find("limit")
            lower.append(float(lim.get("lower")))
            upper.append(float(lim.get("upper")))
    meshed = {lk.get("name") for lk in root.findall("link") if lk.find("collision/geometry/mesh")
              is not None}
    # a root without geometry (a "world" link) is not part of the arm
    while len(links) > 1 and links[0] not in meshed:
        links.pop(0)
    collision = tuple(lk for lk in links if lk in meshed)
    groups = tuple(((a,), tuple(collision[i + 2:])) for i, a in enumerate(collision[:-2]))
    return RobotDescription(
        name=name or root.get("name", path.stem), title=name or root.get("name", path.stem),
        urdf=str(urdf), links=tuple(links), dof=dof, ee_link=links[-1],
        collision_links=collision, self_collision_groups=groups, unchecked_pairs={},
        adjacent_pairs=tuple(zip(collision[:-1], collision[1:], strict=True)),
        spheres="", sphere_counts=dict.fromkeys(collision, int(spheres_per_link)),
        ready=tuple((a + b) / 2 for a, b in zip(lower, upper, strict=True)),
    )
