"""IK tasks on the Panda's tabletop scene: a gripper-down IK solver (pybullet), random region
targets, and start/goal pairs that are within the joint limits and collision-free.

Frames: world = the robot's base frame (:mod:`bflightning.franka.scene`); configurations are
``(7,)`` joint angles in radians.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bflightning.franka.collision import FrankaCollisionChecker
from bflightning.franka.pybullet_import import import_pybullet
from bflightning.franka.robot import check_configuration, load_panda
from bflightning.franka.scene import TabletopScene
from bflightning.robots import Arm

__all__ = [
    "Task",
    "IKSolver",
    "gripper_down_quaternion",
    "sample_region_point",
    "sample_task",
    "region_configuration",
    "check_task",
    "polish_pose",
]


def gripper_down_quaternion(yaw: float) -> np.ndarray:
    """Quaternion ``(x, y, z, w)`` of ``Rz(yaw) Rx(pi)``: the gripper pointing straight down,
    turned by ``yaw`` about the vertical."""
    return np.array([np.cos(yaw / 2), np.sin(yaw / 2), 0.0, 0.0])


def sample_region_point(scene: TabletopScene, region: str, rng: np.random.Generator) -> np.ndarray:
    """A uniform random IK target ``(x, y, z)`` over a region's footprint, world frame."""
    centre = scene.region_centre(region)
    az = scene.region_azimuth(region)
    u, v = rng.uniform(-scene.region_half, scene.region_half, size=2)
    c, s = np.cos(az), np.sin(az)
    z = rng.uniform(*scene.target_height)
    return np.array([centre[0] + c * u - s * v, centre[1] + s * u + c * v, z])


class IKSolver:
    """pybullet (DIRECT) inverse kinematics of the Panda's gripper, checked with the NumPy FK.

    Parameters
    ----------
    robot : Panda, default :func:`load_panda`
    pos_tol : float, default 1e-3; accepted position error (metres) of the NumPy FK
    rot_tol : float, default 1e-2; accepted orientation error (radians)
    restarts : int, default 20; random seeds tried per target
    """

    def __init__(
        self,
        robot: Arm | None = None,
        *,
        pos_tol: float = 1e-3,
        rot_tol: float = 1e-2,
        restarts: int = 20,
    ):
        pb = import_pybullet()  # optional heavy dependency, its banner silenced

        self.robot = robot or load_panda()
        self.pos_tol, self.rot_tol, self.restarts = float(pos_tol), float(rot_tol), int(restarts)
        self._pb = pb
        self._client = pb.connect(pb.DIRECT)
        self._body = pb.loadURDF(str(self.robot.path), useFixedBase=True,
                                 physicsClientId=self._client)
        idx = self.robot.pybullet_reset(pb, self._body, self._client, np.zeros(self.robot.dof))
        self._ee = idx.link[self.robot.ee_link]
        self._joints, self._prismatic = idx.joints, idx.prismatic
        # pybullet's IK answers for every movable joint, in joint-index order
        movable = sorted(self._joints + self._prismatic)
        self._arm_slots = [movable.index(j) for j in self._joints]
        self._movable = movable
        self._prismatic_upper = [
            pb.getJointInfo(self._body, j, physicsClientId=self._client)[9] for j in self._prismatic
        ]

    def close(self):
        if self._client is not None:
            self._pb.disconnect(self._client)
            self._client = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    def solve(self, position, yaw: float, rng: np.random.Generator, *, checker=None):
        """A configuration reaching ``position`` with the gripper down at ``yaw``, or None.

        Parameters
        ----------
        position : (3,) float array, world frame (the grasp target between the fingertips)
        yaw : float, radians
        rng : numpy Generator, draws the IK seeds
        checker : FrankaCollisionChecker or None; when given, colliding solutions are rejected

        Returns
        -------
        q : (7,) float array within the joint limits, or None when no seed converged
        """
        return self.solve_pose(position, gripper_down_quaternion(yaw), rng, checker=checker)

    def solve_pose(self, position, quaternion, rng: np.random.Generator, *, checker=None,
                   polish: bool = False):
        """A configuration putting the grasp target (``panda_grasptarget``) at ``position``
        with orientation ``quaternion``, or None (:meth:`solve` is the gripper-down case).

        Parameters
        ----------
        position : (3,) float array, world frame
        quaternion : (4,) float array ``[x, y, z, w]``, world_from_grasptarget rotation
        rng : numpy Generator, draws the IK seeds
        checker : FrankaCollisionChecker or None; when given, colliding solutions are rejected
        polish : bool, default False; clamp pybullet's answer to the limits and refine it with
            :func:`polish_pose` (pybullet alone often misses side and low grasps)

        Returns
        -------
        q : (7,) float array within the joint limits, or None when no seed converged
        """
        pb, cid, body = self._pb, self._client, self._body
        lo, hi = self.robot.limits
        desc = self.robot.description
        # pybullet's lists run over the movable joints in index order: the arm's, then fingers'
        lo_by = dict(zip(self._joints, lo, strict=True)) | dict.fromkeys(self._prismatic, 0.0)
        hi_by = dict(zip(self._joints, hi, strict=True)) | dict(
            zip(self._prismatic, self._prismatic_upper, strict=True))
        lo9 = [float(lo_by[j]) for j in self._movable]
        hi9 = [float(hi_by[j]) for j in self._movable]
        ranges = list(np.asarray(hi9) - np.asarray(lo9))
        orn = [float(v) for v in quaternion]
        target_R = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        for attempt in range(self.restarts):
            seed = rng.uniform(lo, hi)
            if attempt == 0:  # first try from a comfortable elbow-up posture facing the target
                seed = np.array(desc.ik_seed or desc.ready, dtype=np.float64)
                seed[0] = np.arctan2(position[1], position[0])
                seed = np.clip(seed, lo, hi)
            for k, j in enumerate(self._joints):
                pb.resetJointState(body, j, float(seed[k]), physicsClientId=cid)
            rest_by = dict(zip(self._joints, seed, strict=True)) | dict.fromkeys(
                self._prismatic, self.robot.finger)
            rest = [float(rest_by[j]) for j in self._movable]
            for _ in range(3):
                sol = pb.calculateInverseKinematics(
                    body,
                    self._ee,
                    list(map(float, position)),
                    orn,
                    lowerLimits=lo9,
                    upperLimits=hi9,
                    jointRanges=ranges,
                    restPoses=rest,
                    maxNumIterations=200,
                    residualThreshold=1e-6,
                    physicsClientId=cid,
                )
                q = np.asarray(sol)[self._arm_slots]
                for k, j in enumerate(self._joints):
                    pb.resetJointState(body, j, float(q[k]), physicsClientId=cid)
            if polish:
                q = polish_pose(self.robot, q, position, target_R)
            if not self.robot.within_limits(q):
                continue
            T = self.robot.ee_pose(q[None])[0]
            if np.linalg.norm(T[:3, 3] - position) > self.pos_tol:
                continue
            cos_err = (np.trace(T[:3, :3].T @ target_R) - 1.0) / 2.0
            if np.arccos(np.clip(cos_err, -1.0, 1.0)) > self.rot_tol:
                continue
            if checker is not None and checker.in_collision(q[None])[0]:
                continue
            return q
        return None


def polish_pose(robot: Arm, q, position, R, *, iterations: int = 50, damping: float = 1e-2,
                step: float = 1e-6) -> np.ndarray:
    """Damped least squares on the grasp target's pose from ``q``, kept within the limits.

    Each iteration: the error ``e = (p* - p, log(R* R^T))`` ``(6,)`` (world frame), the
    Jacobian by forward differences of ``step`` radians (one batched FK of 8 configurations),
    ``dq = J^T (J J^T + damping^2 I)^-1 e``, then ``q`` clipped to the limits.

    Parameters
    ----------
    robot : Panda; q : (7,) radians, the start
    position : (3,) world frame; R : (3, 3), world_from_grasptarget target rotation
    iterations : int >= 0; damping : float > 0; step : float > 0, radians

    Returns
    -------
    q : (7,) float array within the limits (the caller checks the remaining error)
    """
    lo, hi = robot.limits
    q = np.clip(np.asarray(q, dtype=np.float64), lo, hi)
    p_target = np.asarray(position, dtype=np.float64)

    def error(T):
        E = R @ T[:3, :3].T
        angle = np.arccos(np.clip((np.trace(E) - 1.0) / 2.0, -1.0, 1.0))
        w = np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
        s = np.sin(angle)
        w = w * (0.5 if s < 1e-9 else angle / (2.0 * s))
        return np.concatenate([p_target - T[:3, 3], w])

    for _ in range(int(iterations)):
        Q = np.vstack([q, q + step * np.eye(robot.dof)])
        T = robot.ee_pose(Q)
        e0 = error(T[0])
        if np.linalg.norm(e0[:3]) < 1e-5 and np.linalg.norm(e0[3:]) < 1e-5:
            break
        J = np.stack([(e0 - error(T[k + 1])) / step for k in range(robot.dof)], axis=1)
        dq = J.T @ np.linalg.solve(J @ J.T + damping**2 * np.eye(6), e0)
        q = np.clip(q + dq, lo, hi)
    return q


class Task(NamedTuple):
    """A start and a goal configuration with the targets they reach.

    Fields
    ------
    q_start, q_goal : (7,) float arrays, radians
    p_start, p_goal : (3,) float arrays, world frame, the IK targets
    start_region, goal_region : str
    """

    q_start: np.ndarray
    q_goal: np.ndarray
    p_start: np.ndarray
    p_goal: np.ndarray
    start_region: str
    goal_region: str


def sample_task(
    scene: TabletopScene,
    start_region: str,
    goal_region: str,
    rng: np.random.Generator,
    *,
    checker=None,
    solver: IKSolver | None = None,
    max_targets: int = 10,
) -> Task:
    """A task between two regions: IK (gripper down, yaw = the target's azimuth) at a random
    point of each region, both solutions within limits and collision-free.

    Raises ``ValueError`` ("unreachable IK target") when no target of a region could be solved
    in ``max_targets`` draws.
    """
    if start_region == goal_region:
        raise ValueError(f"start and goal region are both {start_region!r}")
    checker = checker or FrankaCollisionChecker(scene)
    solver = solver or IKSolver(checker.robot)
    qs, ps = region_configuration(scene, start_region, rng, checker=checker, solver=solver,
                                  max_targets=max_targets)
    qg, pg = region_configuration(scene, goal_region, rng, checker=checker, solver=solver,
                                  max_targets=max_targets)
    return Task(qs, qg, ps, pg, start_region, goal_region)


def region_configuration(
    scene: TabletopScene,
    region: str,
    rng: np.random.Generator,
    *,
    checker=None,
    solver: IKSolver | None = None,
    max_targets: int = 10,
):
    """A collision-free, within-limits configuration with the gripper down over a region: IK
    (yaw = the target's azimuth) at random points of the region until one is solved.

    Parameters
    ----------
    scene : TabletopScene; region : one of ``REGIONS``
    rng : numpy Generator, draws the targets and the IK seeds (deterministic given its state)
    checker, solver : FrankaCollisionChecker / IKSolver, built when not given
    max_targets : int >= 1, targets drawn before giving up

    Returns
    -------
    (q, p) : (7,) radians and (3,) the IK target, world frame

    Raises
    ------
    ValueError
        an unknown region, or "unreachable IK target" when no target could be solved.
    """
    scene.region_azimuth(region)  # one-line ValueError for an unknown region
    checker = checker or FrankaCollisionChecker(scene)
    solver = solver or IKSolver(checker.robot)
    lift = np.array([0.0, 0.0, solver.robot.description.tool_height])  # the tool above the target
    for _ in range(max_targets):
        p = sample_region_point(scene, region, rng) + lift
        q = solver.solve(p, float(np.arctan2(p[1], p[0])), rng, checker=checker)
        if q is not None:
            return q, p
    raise ValueError(
        f"unreachable IK target: no collision-free gripper-down configuration "
        f"found for region {region} in {max_targets} targets"
    )


def check_task(robot: Arm, checker, q_start, q_goal) -> None:
    """One-line ``ValueError`` for a wrong number of joints, a configuration outside the joint
    limits, or a start/goal in collision."""
    for name, q in (("start", q_start), ("goal", q_goal)):
        q = check_configuration(robot, q, name)
        if checker.in_collision(q.reshape(1, robot.dof))[0]:
            raise ValueError(f"{name} configuration {np.round(q, 3).tolist()} is in collision")
