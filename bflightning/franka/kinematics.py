"""Differentiable, batched forward kinematics of the Panda in torch, and its joint limits.

The torch twin of :meth:`bflightning.franka.robot.Panda.fk`: the same kinematic chain (read by
:class:`~bflightning.franka.robot.Panda` from ``pybullet_data/franka_panda/panda.urdf``, fingers
held at the robot's fixed opening), the same link order (:data:`~bflightning.franka.robot.LINKS`)
and the same frames, but batched over any leading shape, in float32 or float64, on any device,
and differentiable in ``q`` by autograd.

Frames
------
``world`` is the frame of the robot's base (``panda_link0``, z up along joint 1), as in
:mod:`bflightning.franka.robot`. A link pose is ``world_from_link``: a rotation ``R`` (3, 3)
(columns = the link's axes in world coordinates) and a translation ``t`` (3,) (the link origin in
world coordinates), so ``p_world = R @ p_link + t``.

Joint limits are those of the URDF (``robot.limits``), never written by hand here;
:func:`project_to_limits` is the hard projection (a clamp) onto them.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from bflightning.franka.robot import load_panda
from bflightning.robots import Arm
from bflightning.twins._validate import as_float_tensor

__all__ = [
    "LinkPoses",
    "PandaKinematics",
    "joint_limits",
    "project_to_limits",
]


class LinkPoses(NamedTuple):
    """``world_from_link`` of every link of :data:`~bflightning.franka.robot.LINKS`.

    Fields
    ------
    R : (..., L, 3, 3) tensor, ``L = len(LINKS)`` = 13; link axes in the world frame
    t : (..., L, 3) tensor; link origins in the world frame (metres)
    """

    R: torch.Tensor
    t: torch.Tensor

    def homogeneous(self) -> torch.Tensor:
        """The poses as ``(..., L, 4, 4)`` homogeneous transforms (as ``Panda.fk`` returns)."""
        R, t = self.R, self.t
        top = torch.cat([R, t.unsqueeze(-1)], dim=-1)
        bottom = torch.zeros(top.shape[:-2] + (1, 4), dtype=R.dtype, device=R.device)
        bottom[..., 0, 3] = 1.0
        return torch.cat([top, bottom], dim=-2)


class PandaKinematics:
    """Torch forward kinematics of a :class:`~bflightning.franka.robot.Panda`.

    Parameters
    ----------
    robot : Arm (any robot description's chain), default
        :func:`~bflightning.franka.robot.load_panda`; its chain (joint origins, parents, kinds,
        the finger opening) is copied once
    dtype : torch dtype, default float64
    device : torch device or None (CPU)

    Attributes
    ----------
    robot : Panda
    lower, upper : (7,) tensors, the URDF joint limits (radians) in ``dtype`` on ``device``

    Examples
    --------
    >>> kin = PandaKinematics()
    >>> poses = kin.link_poses(torch.zeros(2, 5, 7))
    >>> tuple(poses.R.shape), tuple(poses.t.shape)
    ((2, 5, 13, 3, 3), (2, 5, 13, 3))
    """

    def __init__(self, robot: Arm | None = None, *, dtype=torch.float64, device=None):
        self.robot = robot or load_panda()
        self.dtype, self.device = dtype, device
        # Panda keeps its chain as (kind, parent_from_joint at zero position (4, 4), parent index)
        # per link of LINKS[1:]; a revolute joint turns about its frame's +z (Panda checks it)
        chain = self.robot._chain
        origins = torch.from_numpy(np.stack([origin for _, origin, _ in chain])).to(
            dtype=dtype, device=device
        )
        self._R0 = origins[:, :3, :3]  # (L - 1, 3, 3)
        self._t0 = origins[:, :3, 3]  # (L - 1, 3)
        self._parents = tuple(parent for _, _, parent in chain)
        joint = 0
        self._joint_of = []
        for kind, _, _ in chain:
            self._joint_of.append(joint if kind == "revolute" else None)
            joint += kind == "revolute"
        self.dof = int(self.robot.dof)
        if joint != self.dof:
            raise ValueError(f"expected {self.dof} revolute arm joints in the chain, found {joint}")
        self._ee = self.robot.links.index(self.robot.ee_link)
        self.lower, self.upper = joint_limits(self.robot, dtype=dtype, device=device)

    def link_poses(self, q) -> LinkPoses:
        """Batched, differentiable ``world_from_link`` of every link of ``LINKS``.

        Parameters
        ----------
        q : (..., 7) tensor (or array), radians; cast to this object's dtype and device. No limit
            check (see :func:`project_to_limits`).

        Returns
        -------
        LinkPoses with ``R`` (..., 13, 3, 3) and ``t`` (..., 13, 3), world frame; equal to
        ``Panda.fk`` (rotation and translation blocks) up to rounding
        """
        Rs, ts = self.link_frames(q)
        return LinkPoses(torch.stack(Rs, dim=-3), torch.stack(ts, dim=-2))

    def link_frames(self, q) -> tuple:
        """:meth:`link_poses` as two lists of 13 tensors, ``R[i]`` (..., 3, 3) and ``t[i]``
        (..., 3) for link ``LINKS[i]`` (no stacking: cheaper when only some links are used)."""
        q = as_float_tensor(q, "q", last_dim=self.dof, dtype=self.dtype, device=self.device)
        lead = q.shape[:-1]
        c, s = torch.cos(q), torch.sin(q)
        Rs = [torch.eye(3, dtype=q.dtype, device=q.device).expand(lead + (3, 3))]
        ts = [torch.zeros(lead + (3,), dtype=q.dtype, device=q.device)]
        for i, parent in enumerate(self._parents):
            # world_from_joint at zero position
            if parent == 0:  # the base frame is the world frame
                R, t = self._R0[i].expand(lead + (3, 3)), self._t0[i].expand(lead + (3,))
            else:  # one flat matrix product each (batched tiny matmuls are slower on a CPU)
                Rp, tp = Rs[parent], ts[parent]
                R = (Rp.reshape(-1, 3) @ self._R0[i]).reshape(lead + (3, 3))
                t = tp + (Rp.reshape(-1, 3) @ self._t0[i]).reshape(lead + (3,))
            k = self._joint_of[i]
            if k is not None:  # R @ Rz(q_k): mix the first two columns
                ck, sk = c[..., k, None], s[..., k, None]
                x, y = R[..., :, 0], R[..., :, 1]
                R = torch.stack([ck * x + sk * y, ck * y - sk * x, R[..., :, 2]], dim=-1)
            Rs.append(R)
            ts.append(t)
        return Rs, ts

    def fk(self, q) -> torch.Tensor:
        """``(..., 13, 4, 4)`` homogeneous link frames: the twin of ``Panda.fk`` (which takes
        ``(B, 7)`` only)."""
        return self.link_poses(q).homogeneous()

    def ee_position(self, q) -> torch.Tensor:
        """End-effector (``panda_grasptarget``) positions ``(..., 3)``, world frame."""
        return self.link_poses(q).t[..., self._ee, :]


def joint_limits(robot: Arm | None = None, *, dtype=torch.float64, device=None):
    """The URDF position limits of the 7 arm joints as tensors.

    Parameters
    ----------
    robot : Panda, default :func:`~bflightning.franka.robot.load_panda` (limits read from its URDF)
    dtype, device : of the returned tensors

    Returns
    -------
    lower, upper : (7,) tensors, radians
    """
    robot = robot or load_panda()
    lo, hi = robot.limits
    return (
        torch.tensor(lo.tolist(), dtype=torch.float64).to(dtype=dtype, device=device),
        torch.tensor(hi.tolist(), dtype=torch.float64).to(dtype=dtype, device=device),
    )


def project_to_limits(q, lower, upper) -> torch.Tensor:
    """Hard projection of configurations onto the joint-limit box: ``clamp(q, lower, upper)``.

    Parameters
    ----------
    q : (..., 7) tensor, radians
    lower, upper : (7,) tensors (or arrays), e.g. :func:`joint_limits` or
        ``PandaKinematics.lower/.upper``; cast to ``q``'s dtype and device

    Returns
    -------
    (..., 7) tensor, the nearest point of the box ``[lower, upper]`` (Euclidean and per joint);
    its gradient is 1 inside the box and 0 on a clamped joint

    Examples
    --------
    >>> lo, hi = joint_limits()
    >>> project_to_limits(torch.tensor([[9.0, 0, 0, 1.0, 0, 0, 0]]), lo, hi)[0, [0, 3]]
    tensor([2.9671, 0.0000])
    """
    d = np.shape(lower)[-1]  # the robot's dof
    q = as_float_tensor(q, "q", last_dim=d)
    lower = as_float_tensor(lower, "lower", last_dim=d, dtype=q.dtype, device=q.device)
    upper = as_float_tensor(upper, "upper", last_dim=d, dtype=q.dtype, device=q.device)
    if bool((lower > upper).any()):
        raise ValueError("joint limits must satisfy lower <= upper for every joint")
    return torch.clamp(q, lower, upper)
