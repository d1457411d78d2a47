"""Robot descriptions and the joint-space task space over every registered robot: the contract
each robot of ``bflightning.robots.ROBOTS`` (and each registered task space) must keep."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from bflightning.franka.collision import FrankaCollisionChecker
from bflightning.franka.kinematics import PandaKinematics
from bflightning.franka.scene import default_scene
from bflightning.franka.spheres import SphereCollision, check_conservative, load_sphere_model
from bflightning.planners import FlowSettings, load, make_planner, save
from bflightning.robots import ROBOTS, describe_urdf, get_robot, load_robot, urdf_sha256
from bflightning.robots.panda import PANDA
from bflightning.spaces import SPACES, JointSpace, PlanarSpace, space_from_dict

ROOT = Path(__file__).resolve().parents[1]
NAMES = sorted(ROBOTS)
SMALL = dict(n_waypoints=8, base_width=8, multipliers=[1, 2], map_width=8, cond_dim=16)


@pytest.mark.parametrize("name", NAMES)
def test_chain_limits_and_fk(name):
    arm = load_robot(name)
    d = arm.description
    lo, hi = arm.limits
    assert arm.dof == d.dof == len(lo) == len(hi) == len(arm.joint_names)
    assert np.all(lo < hi)
    q = np.random.default_rng(0).uniform(lo, hi, (20, arm.dof))
    T = arm.fk(q)
    assert T.shape == (20, len(d.links), 4, 4)
    np.testing.assert_allclose(PandaKinematics(arm).fk(torch.from_numpy(q)).numpy(), T,
                               atol=1e-12)
    with pytest.raises(ValueError, match=f"{arm.dof} joint values"):
        arm.check_configuration(np.zeros(arm.dof + 1))


@pytest.mark.parametrize("name", NAMES)
def test_pairs_partition_the_collision_links(name):
    """Every pair of collision links is checked, unchecked (with a reason) or adjacent: once."""
    d = get_robot(name)
    links = d.collision_links
    every = {tuple(sorted((a, b))) for i, a in enumerate(links) for b in links[i + 1:]}
    parts = [{tuple(sorted(p)) for p in d.self_collision_pairs},
             {tuple(sorted(p)) for p in d.unchecked_pairs}, {tuple(sorted(p)) for p in
                                                              d.adjacent_pairs}]
    assert sum(len(p) for p in parts) == len(every)
    assert set().union(*parts) == every


@pytest.mark.parametrize("name", NAMES)
def test_ready_pose_is_valid(name):
    arm = load_robot(name)
    q = np.array(arm.description.ready)
    assert arm.within_limits(q)
    assert all(arm.within_limits(np.array(p)) for p in arm.description.check_pair)
    assert not FrankaCollisionChecker(default_scene(), robot=arm).in_collision(q[None])[0]


@pytest.mark.parametrize("name", NAMES)
def test_sphere_model_cached_with_its_manifest(name):
    """The cached JSON is the one its manifest describes, fitted to this URDF."""
    d = get_robot(name)
    manifest = json.loads(d.manifest_path.read_text())
    assert hashlib.sha256(d.spheres_path.read_bytes()).hexdigest() == manifest["sha256"]
    assert manifest["urdf_sha256"] == urdf_sha256(d.urdf)
    model = load_sphere_model(robot=d)
    assert model.counts() == manifest["counts"] == d.sphere_counts


@pytest.mark.parametrize("name", NAMES)
def test_spheres_cover_the_hulls(name):
    """Sphere-free implies FCL-free on seeded random configurations (no collision missed)."""
    arm = load_robot(name)
    q = np.random.default_rng(1).uniform(*arm.limits, (1, 150, arm.dof))
    c = check_conservative(SphereCollision(robot=arm), [default_scene()], q)
    assert c.missed == 0 and c.fcl_collisions > 0


def test_panda_is_one_instance():
    """The Panda's description keeps the values measured before descriptions existed."""
    assert len(PANDA.self_collision_pairs) == 22 and PANDA.dof == 7
    assert PANDA.spheres_path == ROOT / "bflightning/franka/panda_spheres.json"
    assert JointSpace().to_dict() == JointSpace(robot="panda").to_dict()
    assert "robot" not in JointSpace().to_dict()  # Panda files keep their bytes


def test_describe_urdf_reads_the_chain():
    d = describe_urdf("pybullet_data:xarm/xarm6_robot.urdf")
    xarm = get_robot("xarm6")
    assert d.links == xarm.links and d.dof == 6 and d.collision_links == xarm.collision_links
    np.testing.assert_array_equal(load_robot("xarm6").fk(np.ones((2, 6))),
                                  load_robot("xarm6").__class__(d).fk(np.ones((2, 6))))


def _spaces():
    out = []
    for _, cls in sorted(SPACES.items()):
        if cls is JointSpace:
            out += [JointSpace(robot=r, condition_on_limits=True) for r in NAMES]
        else:
            out.append(cls())
    return out


@pytest.mark.parametrize("space", _spaces(), ids=lambda s: f"{s.kind}-{getattr(s, 'robot', '')}")
def test_space_contract(space):
    """Round trip of the planner's fields, the network the space builds, and (arms) a plan."""
    back = space_from_dict(json.loads(json.dumps(space.to_dict())))
    assert back == space.planner_space and back.d == space.d
    net = space.build_net(space.net_kwargs(**SMALL))
    if isinstance(space, PlanarSpace):
        assert space.arm is None
        return
    assert space.arm.dof == space.d == net.dof
    torch.manual_seed(0)
    planner = make_planner(space.planner_space, net, FlowSettings(steps=2),
                           net_kwargs=space.net_kwargs(**SMALL))
    lo, hi = np.array(space.lower), np.array(space.upper)
    q = torch.from_numpy(np.stack([(lo + hi) / 2, (2 * lo + hi) / 3]))
    eps = torch.randn(1, 3, 8, space.d, generator=torch.Generator().manual_seed(0),
                      dtype=torch.float64)
    x = planner.plan(q[:1], q[1:], [default_scene()], eps, steps=2)
    assert tuple(x.shape) == (1, 3, 8, space.d)


@pytest.mark.parametrize("name", NAMES)
def test_planner_file_round_trip(name, tmp_path):
    space = JointSpace(robot=name)
    net = space.build_net(space.net_kwargs(**SMALL))
    planner = make_planner(space, net, FlowSettings(steps=2), net_kwargs=space.net_kwargs(**SMALL))
    path = save(planner, tmp_path / "p.pt")
    back = load(path)
    assert back.space.robot == name and back.space.d == get_robot(name).dof
    sd, bd = planner.net.state_dict(), back.net.state_dict()
    assert all(torch.equal(sd[k].float(), bd[k].float()) for k in sd)


def test_old_file_without_robot_reads_as_the_panda():
    d = JointSpace().to_dict()
    assert "robot" not in d and space_from_dict(d).robot == "panda"


def test_xarm6_tiny_dataset():
    space = JointSpace(robot="xarm6")
    data = space.load_dataset(ROOT / "fixtures/data/xarm6-tiny")
    assert data.robot == "xarm6" and data.starts.shape[-1] == 6
    assert data.trajectories.shape[-1] == 6
    arm = space.arm
    assert np.all(arm.within_limits(data.trajectories.astype(np.float64)))
