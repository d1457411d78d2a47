"""Panda kinematics: URDF limits, NumPy FK against pybullet and against an independent
double-precision composition (scipy Rotation)."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from bflightning.franka.robot import (
    DOF,
    LINKS,
    check_configuration,
    load_panda,
    pybullet_link_frames,
    urdf_path,
)

#: pybullet stores link orientations as float32 quaternions (measured: its link-1 quaternion is
#: float32-rounded), so its frames agree with float64 FK to about 6e-7, never 1e-9.
PYBULLET_ATOL = 2e-6


@pytest.fixture(scope="module")
def robot():
    return load_panda()


def test_limits_come_from_the_urdf(robot):
    root = ET.parse(urdf_path()).getroot()
    for k, name in enumerate(robot.joint_names):
        lim = root.find(f"joint[@name='{name}']/limit")
        assert robot.limits.lower[k] == float(lim.get("lower"))
        assert robot.limits.upper[k] == float(lim.get("upper"))
    assert robot.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))


def test_fk_matches_pybullet(robot):
    q = np.random.default_rng(0).uniform(*robot.limits, (100, DOF))
    np.testing.assert_allclose(robot.fk(q), pybullet_link_frames(q), rtol=0, atol=PYBULLET_ATOL)


def _oracle_fk(q, finger):
    """Chain composition with scipy: origin rotation from the URDF rpy ('xyz' extrinsic),
    joint rotation from the axis-angle vector."""
    root = ET.parse(urdf_path()).getroot()
    by_child = {j.find("child").get("link"): j for j in root.findall("joint")}
    poses = {"panda_link0": (np.eye(3), np.zeros(3))}
    k = 0
    for name in LINKS[1:]:
        j = by_child[name]
        R_p, t_p = poses[j.find("parent").get("link")]
        o = j.find("origin")
        xyz = np.array([float(v) for v in o.get("xyz", "0 0 0").split()])
        rpy = [float(v) for v in o.get("rpy", "0 0 0").split()]
        R_o = Rotation.from_euler("xyz", rpy).as_matrix()
        R, t = R_p @ R_o, t_p + R_p @ xyz
        axis = (
            np.array([float(v) for v in j.find("axis").get("xyz").split()])
            if j.find("axis") is not None
            else np.zeros(3)
        )
        if j.get("type") == "revolute":
            R = R @ Rotation.from_rotvec(axis * q[k]).as_matrix()
            k += 1
        elif j.get("type") == "prismatic":
            t = t + R @ (axis * finger)
        poses[name] = (R, t)
    return poses


def test_fk_matches_an_independent_float64_oracle(robot):
    q = np.random.default_rng(1).uniform(*robot.limits, (20, DOF))
    T = robot.fk(q)
    for b in range(len(q)):
        oracle = _oracle_fk(q[b], robot.finger)
        for i, name in enumerate(LINKS):
            R, t = oracle[name]
            np.testing.assert_allclose(T[b, i, :3, :3], R, rtol=0, atol=1e-12)
            np.testing.assert_allclose(T[b, i, :3, 3], t, rtol=0, atol=1e-12)
            np.testing.assert_array_equal(T[b, i, 3], [0, 0, 0, 1])


def test_first_joint_turns_everything_about_the_base_axis(robot):
    """q1 -> q1 + alpha turns every link frame but the base's by Rz(alpha) (the scene
    symmetry's action)."""
    rng = np.random.default_rng(2)
    q = rng.uniform(-1.0, 1.0, (10, DOF))
    alpha = 0.7
    q2 = q.copy()
    q2[:, 0] += alpha
    Rz = np.eye(4)
    Rz[:2, :2] = [[np.cos(alpha), -np.sin(alpha)], [np.sin(alpha), np.cos(alpha)]]
    np.testing.assert_allclose(robot.fk(q2)[:, 1:], Rz @ robot.fk(q)[:, 1:], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(robot.fk(q2)[:, 0], np.eye(4)[None].repeat(10, 0))


def test_bad_configurations_raise_one_line_errors(robot):
    with pytest.raises(ValueError, match="7 joint values"):
        check_configuration(robot, np.zeros(6))
    q = np.zeros(7)
    q[3] = 0.5
    with pytest.raises(ValueError, match="joint 4 = 0.5000 rad is outside its limits"):
        check_configuration(robot, q)
    with pytest.raises(ValueError, match="NaN"):
        check_configuration(robot, np.full(7, np.nan))
    with pytest.raises(ValueError, match=r"shape \(B, 7\)"):
        robot.fk(np.zeros((3, 6)))
