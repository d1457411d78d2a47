"""An independent validity verdict of Panda trajectories from pybullet's own model.

Nothing of the project's checker (:mod:`bflightning.franka.collision`: FCL, its link hulls, its
pair lists, its interpolation) is used: pybullet (DIRECT mode, no GUI) loads
``pybullet_data/franka_panda/panda.urdf`` itself, the scene's table and obstacle boxes are
rebuilt as pybullet bodies, and each trajectory is interpolated here.

Verdict of one candidate ``(N, 7)``: **invalid** when a waypoint is outside the URDF's joint
limits (read with ``getJointInfo``; a straight segment between configurations inside the box
stays inside it, so the waypoints decide), or when at one of its checked configurations some
contact has distance below 0 after the margin correction below:

- checked configurations: every waypoint and, inside each segment, ``n - 1`` evenly spaced ones
  with ``n = max(points_per_segment + 1, ceil(max_j |b_j - a_j| / max_step))``: at least
  ``points_per_segment`` (default 10) per segment and at most ``max_step`` (default 0.01 rad,
  half the project's check spacing) apart in every joint;
- contacts: ``performCollisionDetection`` then ``getContactPoints`` of the robot (the same
  verdicts as per-pair ``getClosestPoints``, measured), robot against every obstacle and the
  table, and robot against itself with ``URDF_USE_SELF_COLLISION``: pybullet skips each
  parent-child pair; on top of that this module skips only the gripper's fixed assembly, the
  pairs of :data:`SKIPPED_SELF_PAIRS` (link 7 and the hand are joined through ``panda_link8``,
  which has no collision shape, so pybullet does not see them as adjacent although their hulls
  overlap in every configuration; the fingers are held at a fixed opening on the hand), and
  link 0 against the table it stands on;
- margin: pybullet inflates every link hull by its collision margin
  (``getDynamicsInfo(...)[11]``, 1 mm for each Panda link) and reports distances of the
  inflated shapes; with ``remove_margin=True`` (the default) the margins of the links in a
  contact are added back, so distance 0 means touching geometry (measured in docs/franka.md:
  pybullet's distance is the true one minus 1 mm for a link and a box, minus 2 mm for two links).

:func:`confusion` compares these verdicts with the project's (:func:`bflightning.franka.metrics.
evaluate`), candidate by candidate.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from bflightning.franka.metrics import joint_trajectories
from bflightning.franka.pybullet_import import import_pybullet
from bflightning.franka.world import as_world, pybullet_bodies
from bflightning.robots import DEFAULT_ROBOT, get_robot
from bflightning.robots.panda import PANDA

__all__ = [
    "SKIPPED_SELF_PAIRS",
    "skipped_self_pairs",
    "PybulletVerdicts",
    "Confusion",
    "PybulletChecker",
    "pybullet_verdicts",
    "confusion",
]

#: Robot link pairs not checked for self-collision besides pybullet's parent-child pairs: the
#: rigid gripper (link 7 -> fixed link 8 without geometry -> hand, fingers at a fixed opening).
SKIPPED_SELF_PAIRS = (
    ("panda_link7", "panda_hand"),
    ("panda_link7", "panda_leftfinger"),
    ("panda_link7", "panda_rightfinger"),
    ("panda_leftfinger", "panda_rightfinger"),
)

#: Finger opening (metres per finger) the project plans with (``robot.DEFAULT_FINGER``).
FINGER = PANDA.finger


def skipped_self_pairs(description) -> tuple:
    """The link pairs a robot's pybullet check filters out besides pybullet's own parent-child
    pairs: its adjacent pairs (parent and child through fixed joints too) and its rigid ones
    (for the Panda these add, to :data:`SKIPPED_SELF_PAIRS`, only pairs pybullet already skips
    as parent and child)."""
    rigid = [p for p, why in description.unchecked_pairs.items() if why == "rigid"]
    return tuple(description.adjacent_pairs) + tuple(rigid)


class PybulletVerdicts(NamedTuple):
    """pybullet's verdicts on ``K`` candidates.

    Fields
    ------
    valid : (K,) bool, within the limits and collision-free
    within_limits : (K,) bool
    collision_free : (K,) bool (checked only for candidates within the limits; False otherwise)
    min_distance : (K,) float, metres, the smallest margin-corrected contact distance seen
        (+inf when no contact was reported; contacts are reported below pybullet's contact
        threshold only); with ``stop_at_first`` the scan of a candidate stops at its first
        collision
    configurations : int, configurations checked over all candidates
    """

    valid: np.ndarray
    within_limits: np.ndarray
    collision_free: np.ndarray
    min_distance: np.ndarray
    configurations: int


class Confusion(NamedTuple):
    """Candidate-by-candidate agreement of the project's verdict with pybullet's.

    Fields
    ------
    both_valid, both_invalid : int
    project_valid_pybullet_invalid : int, candidates the project accepts and pybullet rejects
    project_invalid_pybullet_valid : int
    total : int
    agreement : float in [0, 1], (both_valid + both_invalid) / total (NaN when total is 0)
    """

    both_valid: int
    both_invalid: int
    project_valid_pybullet_invalid: int
    project_invalid_pybullet_valid: int
    total: int
    agreement: float


def confusion(project_valid, pybullet_valid) -> Confusion:
    """The confusion matrix of two boolean verdict arrays of the same shape (any shape).

    Examples
    --------
    >>> confusion([True, True, False], [True, False, False]).agreement
    0.6666666666666666
    """
    a = np.asarray(project_valid, dtype=bool).ravel()
    b = np.asarray(pybullet_valid, dtype=bool).ravel()
    if a.shape != b.shape:
        raise ValueError(f"verdict arrays differ in size: {a.size} and {b.size}")
    tv, ti = int(np.sum(a & b)), int(np.sum(~a & ~b))
    return Confusion(tv, ti, int(np.sum(a & ~b)), int(np.sum(~a & b)), int(a.size),
                     (tv + ti) / a.size if a.size else float("nan"))


def _interpolate(q, points_per_segment: int, max_step: float) -> np.ndarray:
    """Waypoints and the interior configurations of each segment of one ``(N, 7)`` trajectory."""
    out = [q[:1]]
    for a, b in zip(q[:-1], q[1:], strict=True):
        n = max(int(points_per_segment) + 1, int(np.ceil(np.max(np.abs(b - a)) / max_step)))
        s = (np.arange(1, n + 1) / n)[:, None]
        out.append((1.0 - s) * a + s * b)
    return np.concatenate(out)


class PybulletChecker:
    """pybullet's model of a robot (default the Panda; ``robot``: a name, description or Arm)
    in one tabletop scene (one DIRECT client, kept until :meth:`close`).

    Parameters
    ----------
    scene : World or TabletopScene (:func:`bflightning.franka.world.as_world`): its primitives;
        the support (table) is not checked against link 0, the world's allowed pairs not at all
    points_per_segment : int >= 10, default 10, fewest checked configurations inside a segment
    max_step : float > 0, radians, default 0.01, largest joint step between checked
        configurations
    remove_margin : bool, default True, add pybullet's link margins back (see the module)
    """

    def __init__(self, scene, *, points_per_segment: int = 10, max_step: float = 0.01,
                 remove_margin: bool = True, robot=None):
        pb = import_pybullet()  # optional heavy dependency, its banner silenced

        if int(points_per_segment) < 10:
            raise ValueError(f"points_per_segment must be >= 10, got {points_per_segment}")
        if not (np.isfinite(max_step) and max_step > 0):
            raise ValueError(f"max_step must be a finite number > 0 (radians), got {max_step}")
        self.points_per_segment, self.max_step = int(points_per_segment), float(max_step)
        self._pb = pb
        self._cid = cid = pb.connect(pb.DIRECT)
        desc = get_robot(DEFAULT_ROBOT if robot is None else getattr(robot, "description", robot))
        self.robot = desc
        urdf = str(desc.urdf_path())
        self._body = body = pb.loadURDF(urdf, useFixedBase=True, flags=pb.URDF_USE_SELF_COLLISION,
                                        physicsClientId=cid)
        links = {-1: pb.getBodyInfo(body, physicsClientId=cid)[0].decode()}
        self._arm, lo, hi = [], [], []
        for j in range(pb.getNumJoints(body, physicsClientId=cid)):
            info = pb.getJointInfo(body, j, physicsClientId=cid)
            links[j] = info[12].decode()
            if info[2] == pb.JOINT_REVOLUTE:
                self._arm.append(j)
                lo.append(info[8])
                hi.append(info[9])
            elif info[2] == pb.JOINT_PRISMATIC:
                pb.resetJointState(body, j, desc.finger, physicsClientId=cid)
        if len(self._arm) != desc.dof:
            raise ValueError(f"{urdf}: expected {desc.dof} revolute joints, found {len(self._arm)}")
        self.lower, self.upper = np.array(lo), np.array(hi)
        index = {name: i for i, name in links.items()}
        for a, b in skipped_self_pairs(desc):
            pb.setCollisionFilterPair(body, body, index[a], index[b], 0, physicsClientId=cid)
        self._margin = {i: (pb.getDynamicsInfo(body, i, physicsClientId=cid)[11]
                            if remove_margin else 0.0) for i in links}
        world = as_world(scene)
        for a, b in world.allowed_pairs:  # the scene's allowed collision matrix
            if a in index and b in index:
                pb.setCollisionFilterPair(body, body, index[a], index[b], 0, physicsClientId=cid)
        self._bodies = pybullet_bodies(world, pb, cid)
        base = index[desc.collision_links[0]]
        for b, sup in zip(self._bodies, world.support, strict=True):
            if sup:  # the support (table) is not checked against the base link
                pb.setCollisionFilterPair(body, b, base, -1, 0, physicsClientId=cid)

    def close(self) -> None:
        if self._cid is not None:
            self._pb.disconnect(self._cid)
            self._cid = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def distance(self, q) -> float:
        """The smallest margin-corrected contact distance (metres) of one configuration ``(7,)``
        over every checked pair (+inf when pybullet reports no contact)."""
        pb, cid, body = self._pb, self._cid, self._body
        for j, v in zip(self._arm, q, strict=True):
            pb.resetJointState(body, j, float(v), physicsClientId=cid)
        pb.performCollisionDetection(physicsClientId=cid)
        d = np.inf
        for pt in pb.getContactPoints(bodyA=body, physicsClientId=cid):
            body_b, link_a, link_b, dist = pt[2], pt[3], pt[4], pt[8]
            corr = self._margin[link_a] + (self._margin[link_b] if body_b == body else 0.0)
            d = min(d, dist + corr)
        return d

    def verdicts(self, trajectories, *, stop_at_first: bool = True) -> PybulletVerdicts:
        """pybullet's verdict on each candidate (the module's rules).

        Parameters
        ----------
        trajectories : (K, N, 7) float array, radians
        stop_at_first : bool, default True, stop scanning a candidate at its first collision

        Returns
        -------
        PybulletVerdicts
        """
        x = joint_trajectories(trajectories, self.robot.dof)
        K = x.shape[0]
        inside = np.all((x >= self.lower) & (x <= self.upper), axis=(1, 2))
        free = np.zeros(K, dtype=bool)
        dmin = np.full(K, np.inf)
        n = 0
        for k in np.flatnonzero(inside):
            free[k] = True
            for q in _interpolate(x[k], self.points_per_segment, self.max_step):
                n += 1
                dmin[k] = min(dmin[k], self.distance(q))
                if dmin[k] < 0:
                    free[k] = False
                    if stop_at_first:
                        break
        return PybulletVerdicts(inside & free, inside, free, dmin, n)


def pybullet_verdicts(trajectories, scene, *, points_per_segment: int = 10,
                      max_step: float = 0.01, remove_margin: bool = True,
                      stop_at_first: bool = True, robot=None) -> PybulletVerdicts:
    """:meth:`PybulletChecker.verdicts` of one task's candidates (a client for this call only).

    Parameters
    ----------
    trajectories : (K, N, 7) float array, radians
    scene : World or TabletopScene
    points_per_segment, max_step, remove_margin : see :class:`PybulletChecker`
    stop_at_first : see :meth:`PybulletChecker.verdicts`

    Returns
    -------
    PybulletVerdicts
    """
    with PybulletChecker(scene, points_per_segment=points_per_segment, max_step=max_step,
                         remove_margin=remove_margin, robot=robot) as checker:
        return checker.verdicts(trajectories, stop_at_first=stop_at_first)
