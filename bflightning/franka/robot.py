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

from functools import lru_cache
from pathlib import Path

import numpy as np

from bflightning.franka.pybullet_import import import_pybullet
from bflightning.robots.description import Arm, JointLimits
from bflightning.robots.panda import LINKS, PANDA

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

#: Number of the Panda's arm joints (its configuration dimension ``d``; other code asks the
#: robot: ``arm.dof``).
DOF = PANDA.dof
#: Opening of each finger (metres) used for kinematics and collision; the URDF allows [0, 0.04].
DEFAULT_FINGER = 0.04
#: The end-effector link (the point between the fingertips, 0.105 m below the hand's flange).
EE_LINK = PANDA.ee_link


def urdf_path() -> Path:
    """Path of the Panda URDF shipped in ``pybullet_data`` (nothing is downloaded)."""
    return PANDA.urdf_path()


class Panda(Arm):
    """The Panda's kinematic tree, read from its URDF: the :class:`~bflightning.robots.Arm` of
    the Panda's description (:data:`bflightning.robots.panda.PANDA`).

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
        if not 0.0 <= finger <= 0.04:
            raise ValueError(f"finger opening must be in [0, 0.04] m, got {finger}")
        super().__init__(PANDA, path, finger=finger)


@lru_cache(maxsize=4)
def load_panda(finger: float = DEFAULT_FINGER) -> Panda:
    """The (cached) Panda of ``pybullet_data`` with fingers held at ``finger`` metres."""
    return Panda(finger=finger)


def check_configuration(robot: Arm, q, name: str = "q") -> np.ndarray:
    """A float64 configuration array ``(..., dof)``, or a one-line ``ValueError``
    (:meth:`bflightning.robots.Arm.check_configuration`).

    Raises when the last dimension is not the robot's dof ("wrong number of joints"), a value is
    not finite, or a joint is outside the URDF limits (the message names the joint and the limit).
    """
    return robot.check_configuration(q, name)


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
