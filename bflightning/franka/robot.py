"""The Franka Emika Panda from ``pybullet_data/franka_panda/panda.urdf``: joint limits and a
batched NumPy forward kinematics read from the URDF's joint origins and axes.

Frames
------
``world`` is the frame of the robot's base (``panda_link0``): the origin is the base's foot on
the table top, ``z`` is up and is the axis of joint 1 (the "base axis" of the scene symmetry).
Every link pose below is ``world_from_link``, a ``(4, 4)`` homogeneous transform of the URDF
link frame (not pybullet's inertial frame).

The fingers are prismatic joints; they are held at a fixed opening ``finger`` (metres per
finger, default ``DEFAULT_FINGER``) so a configuration is the 7 arm joints only.

No pybullet is needed for the kinematics; :func:`pybullet_link_frames` is the oracle the tests
compare against (pybullet DIRECT, never a GUI).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import NamedTuple

import numpy as np

from bflightning.franka.pybullet_import import import_pybullet

__all__ = [
    "DOF",
    "DEFAULT_FINGER",
    "LINKS",
    "EE_LINK",
    "urdf_path",
    "Panda",
    "load_panda",
    "JointLimits",
    "check_configuration",
    "pybullet_link_frames",
]

#: Number of arm joints (the configuration dimension ``d``).
DOF = 7
#: Opening of each finger (metres) used for kinematics and collision; the URDF allows [0, 0.04].
DEFAULT_FINGER = 0.04
#: The links with a pose, in kinematic order; index ``i`` of ``Panda.fk``'s link axis.
LINKS = (
    "panda_link0",
    "panda_link1",
    "panda_link2",
    "panda_link3",
    "panda_link4",
    "panda_link5",
    "panda_link6",
    "panda_link7",
    "panda_link8",
    "panda_hand",
    "panda_leftfinger",
    "panda_rightfinger",
    "panda_grasptarget",
)
#: The end-effector link (the point between the fingertips, 0.105 m below the hand's flange).
EE_LINK = "panda_grasptarget"


def urdf_path() -> Path:
    """Path of the Panda URDF shipped in ``pybullet_data`` (nothing is downloaded)."""
    import pybullet_data  # optional heavy dependency: loaded only to locate the URDF

    path = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
    if not path.exists():
        raise ValueError(
            f"Panda URDF not found at {path}: is pybullet installed with pybullet_data?"
        )
    return path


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
    """Position limits of the 7 arm joints from the URDF ``<limit lower upper>``.

    Fields
    ------
    lower, upper : (7,) float arrays, radians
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


class Panda:
    """The Panda's kinematic tree, read from its URDF.

    Parameters
    ----------
    path : path of ``panda.urdf``, default :func:`urdf_path`
    finger : float in [0, 0.04], default ``DEFAULT_FINGER``; fixed opening of each finger

    Attributes
    ----------
    limits : JointLimits, the 7 arm joints
    joint_names : tuple of 7 str
    collisions : tuple of (link, mesh path, link_from_mesh) for every ``<collision>`` mesh

    Examples
    --------
    >>> robot = load_panda()
    >>> T = robot.fk(np.zeros((1, 7)))
    >>> T.shape
    (1, 13, 4, 4)
    """

    def __init__(self, path=None, *, finger: float = DEFAULT_FINGER):
        path = Path(path) if path is not None else urdf_path()
        if not 0.0 <= finger <= 0.04:
            raise ValueError(f"finger opening must be in [0, 0.04] m, got {finger}")
        root = ET.parse(path).getroot()
        self.path = path
        self.finger = float(finger)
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
        arm = [joints[name] for name in LINKS[1:8]]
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
        for name in LINKS[1:]:
            j = joints[name]
            origin = j.origin.copy()
            if j.kind == "revolute" and not np.array_equal(j.axis, [0.0, 0.0, 1.0]):
                raise ValueError(
                    f"joint {j.name} has axis {j.axis}; only +z revolute axes are supported"
                )
            if j.kind == "prismatic":  # held at the finger opening
                origin[:3, 3] += origin[:3, :3] @ (j.axis * self.finger)
            chain.append((j.kind, origin, LINKS.index(j.parent)))
        self._chain = tuple(chain)

    def fk(self, q) -> np.ndarray:
        """Batched forward kinematics of every link in :data:`LINKS`.

        Parameters
        ----------
        q : (B, 7) float array, radians (no limit check: see :func:`check_configuration`)

        Returns
        -------
        world_from_link : (B, L, 4, 4) float array, ``L = len(LINKS)`` = 13, URDF link frames
        """
        q = np.asarray(q, dtype=np.float64)
        if q.ndim != 2 or q.shape[1] != DOF:
            raise ValueError(f"q must have shape (B, {DOF}) (7 Panda joints), got {q.shape}")
        B = q.shape[0]
        out = np.empty((B, len(LINKS), 4, 4))
        out[:, 0] = np.eye(4)
        cq, sq = np.cos(q), np.sin(q)
        for i, (kind, origin, parent) in enumerate(self._chain, start=1):
            out[:, i] = out[:, parent] @ origin  # world_from_joint at zero position
            if kind == "revolute":
                # world_from_joint @ Rz(q_k): mix the first two rotation columns
                c, s = cq[:, i - 1, None], sq[:, i - 1, None]
                x, y = out[:, i, :3, 0].copy(), out[:, i, :3, 1].copy()
                out[:, i, :3, 0] = c * x + s * y
                out[:, i, :3, 1] = c * y - s * x
        return out

    def ee_pose(self, q) -> np.ndarray:
        """``world_from_ee`` of :data:`EE_LINK`, shape ``(B, 4, 4)`` for ``q`` of shape (B, 7)."""
        return self.fk(q)[:, LINKS.index(EE_LINK)]

    def ee_position(self, q) -> np.ndarray:
        """End-effector positions ``(..., 3)``, world frame, for ``q`` of shape ``(..., 7)``."""
        q = np.asarray(q, dtype=np.float64)
        flat = q.reshape(-1, q.shape[-1]) if q.ndim else q
        return self.ee_pose(flat)[:, :3, 3].reshape(q.shape[:-1] + (3,))

    def within_limits(self, q, *, tol: float = 0.0) -> np.ndarray:
        """``lower - tol <= q <= upper + tol`` for every joint: ``(...,)`` bool for ``(..., 7)``."""
        q = np.asarray(q, dtype=np.float64)
        lo, hi = self.limits
        return np.all((q >= lo - tol) & (q <= hi + tol), axis=-1)


@lru_cache(maxsize=4)
def load_panda(finger: float = DEFAULT_FINGER) -> Panda:
    """The (cached) Panda of ``pybullet_data`` with fingers held at ``finger`` metres."""
    return Panda(finger=finger)


def check_configuration(robot: Panda, q, name: str = "q") -> np.ndarray:
    """A float64 configuration array ``(..., 7)``, or a one-line ``ValueError``.

    Raises when the last dimension is not 7 ("wrong number of joints"), a value is not finite,
    or a joint is outside the URDF limits (the message names the joint and the limit).
    """
    q = np.asarray(q, dtype=np.float64)
    if q.ndim == 0 or q.shape[-1] != DOF:
        raise ValueError(f"{name} must have {DOF} joint values (Panda arm), got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"{name} contains NaN or inf")
    lo, hi = robot.limits
    bad = (q < lo) | (q > hi)
    if np.any(bad):
        idx = np.argwhere(bad)[0]
        k = int(idx[-1])
        v = float(q[tuple(idx)])
        raise ValueError(
            f"{name}: joint {k + 1} = {v:.4f} rad is outside its limits [{lo[k]:.4f}, {hi[k]:.4f}]"
        )
    return q


def pybullet_link_frames(q, *, finger: float = DEFAULT_FINGER, client=None) -> np.ndarray:
    """The oracle: link frames from pybullet (DIRECT), ``(B, L, 4, 4)`` like :meth:`Panda.fk`.

    Each configuration costs 7 + 2 ``resetJointState`` calls and one ``getLinkStates`` call
    (``computeForwardKinematics=True``; positions are ``worldLinkFramePosition``, the URDF frame).
    """
    pb = import_pybullet()  # optional heavy dependency, its banner silenced

    own = client is None
    if own:
        client = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(urdf_path()), useFixedBase=True, physicsClientId=client)
        q = np.asarray(q, dtype=np.float64)
        B = q.shape[0]
        out = np.empty((B, len(LINKS), 4, 4))
        out[:, :] = np.eye(4)
        for f in (9, 10):
            pb.resetJointState(body, f, finger, physicsClientId=client)
        idx = list(range(pb.getNumJoints(body, physicsClientId=client)))
        for b in range(B):
            for k in range(DOF):
                pb.resetJointState(body, k, float(q[b, k]), physicsClientId=client)
            states = pb.getLinkStates(
                body, idx, computeForwardKinematics=True, physicsClientId=client
            )
            for k, st in enumerate(states):
                R = np.array(pb.getMatrixFromQuaternion(st[5])).reshape(3, 3)
                out[b, k + 1, :3, :3] = R
                out[b, k + 1, :3, 3] = st[4]
        pos, orn = pb.getBasePositionAndOrientation(body, physicsClientId=client)
        # the base's URDF frame: pybullet reports the inertial frame of link -1
        inertial = pb.getDynamicsInfo(body, -1, physicsClientId=client)[3]
        out[:, 0, :3, 3] = np.asarray(pos) - np.asarray(inertial)
        pb.removeBody(body, physicsClientId=client)
        return out
    finally:
        if own:
            pb.disconnect(client)
