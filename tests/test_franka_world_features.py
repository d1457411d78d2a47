"""The sphere model, the per-waypoint features, the canonical map and refinement on a World of
tilted boxes, cylinders and spheres: distances against FCL, finite gradients, conservativeness,
the broad phase, and bit-identity of every tabletop result through ``as_world``."""

import json
import math

import numpy as np
import pytest
import torch

from bflightning.evaluation.equivariance_arm import check, equivariance_world
from bflightning.franka.collision import _primitive_object
from bflightning.franka.features import (
    PACKED_COLUMNS,
    WaypointFeatures,
    canonical_boxes,
    pack_boxes,
    packed_canonical_boxes,
    unpack_boxes,
)
from bflightning.franka.refine import refine_joint
from bflightning.franka.robot import load_panda
from bflightning.franka.scene import (
    TabletopScene,
    canonical_grid,
    canonical_map,
    default_scene,
    random_scene,
    scene_from_dict,
)
from bflightning.franka.spheres import (
    SphereCollision,
    check_conservative,
    primitive_signed_distance,
    primitive_signed_distance_all_pairs,
    scene_boxes,
)
from bflightning.franka.world import World, as_world
from bflightning.nets import FrankaNet
from bflightning.planners import FlowPlanner, FlowSettings
from bflightning.spaces.joint import JointSpace, _tabletop_scene, waypoint_feature_channels

#: python-fcl's distance of a 1e-9 m probe sphere to a convex primitive: measured within 1.0e-9
#: of the closed form (the probe's radius), on 880 points of the three kinds
FCL_ATOL = 1e-7
#: float64 closed forms computed two ways (two-step turn vs one composed matrix; R p - R t vs
#: R (p - t)): a few ulp of coordinates below 1.5 m
F64_ATOL = 1e-12
#: central differences of a float64 distance, step 1e-6 m: truncation O(h^2 / curvature radius)
#: plus rounding 1e-16 / 1e-6
FD_ATOL = 1e-6


def _q(axis, angle):
    """Unit quaternion [x, y, z, w] of a turn ``angle`` about a unit ``axis``."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    return [*(math.sin(angle / 2) * a), math.cos(angle / 2)]


def small_world(with_table: bool = True) -> World:
    """A tilted box, a tilted cylinder, an upright cylinder, a sphere and an upright box within
    the Panda's reach (0.3 to 0.7 m from the base axis), on the tabletop's table."""
    prims = [
        {"type": "box", "position": [0.45, 0.2, 0.25], "dimensions": [0.1, 0.2, 0.3],
         "orientation": _q([0.6, 0.8, 0.0], 0.4)},
        {"type": "cylinder", "position": [-0.1, 0.5, 0.3], "dimensions": [0.3, 0.06],
         "yaw": 0.5, "tilt": _q([1.0, 0.0, 0.0], 0.6)},
        {"type": "cylinder", "position": [-0.45, -0.2, 0.2], "dimensions": [0.4, 0.05]},
        {"type": "sphere", "position": [0.2, -0.5, 0.4], "dimensions": [0.08]},
        {"type": "box", "position": [0.0, -0.6, 0.1], "dimensions": [0.1, 0.1, 0.2],
         "yaw": 0.3},
    ]
    world = World.from_primitives(prims)
    return world + TabletopScene(np.zeros((0, 7))).world if with_table else world


@pytest.fixture(scope="module")
def robot():
    return load_panda()


@pytest.fixture(scope="module")
def collision(robot):
    return SphereCollision(robot=robot)


def uniform_q(robot, shape, seed):
    return np.random.default_rng(seed).uniform(*robot.limits, tuple(shape) + (7,))


def _sd(world, p):
    sb = scene_boxes(world)
    return primitive_signed_distance(p, sb.boxes, sb.kind, sb.tilt)


# -- distances ------------------------------------------------------------------------------------
def test_signed_distance_matches_fcl_outside_and_depth_inside():
    import fcl  # optional heavy dependency (python-fcl): the independent oracle

    world = small_world(with_table=False)
    rng = np.random.default_rng(21)
    R = world.rotations()  # one composed matrix: a second computation of the frame
    for i, kind in enumerate(world.kinds):
        p = world.position[i] + rng.uniform(-0.3, 0.3, (300, 3))
        sd = _sd(world, torch.from_numpy(p)).numpy()[:, i]
        obj = _primitive_object(world, i)
        outside = np.flatnonzero(sd > 1e-3)
        assert len(outside) >= 200
        for j in outside:
            pt = fcl.CollisionObject(fcl.Sphere(1e-9), fcl.Transform(p[j]))
            d = fcl.distance(pt, obj, fcl.DistanceRequest(), fcl.DistanceResult())
            np.testing.assert_allclose(sd[j], d, rtol=0, atol=FCL_ATOL, err_msg=kind)
        local = (p - world.position[i]) @ R[i]  # rows: R^T (p - c)
        size = world.size[i]
        if kind == "box":
            depth = np.min(size - np.abs(local), axis=1)
        elif kind == "cylinder":
            depth = np.minimum(size[0] - np.hypot(local[:, 0], local[:, 1]),
                               size[2] - np.abs(local[:, 2]))
        else:
            depth = size[0] - np.linalg.norm(local, axis=1)
        inside = depth > 0
        assert inside.sum() >= 3, kind
        np.testing.assert_allclose(sd[inside], -depth[inside], rtol=0, atol=F64_ATOL,
                                   err_msg=kind)


def test_signed_distance_gradient_is_finite_and_matches_differences():
    world = small_world(with_table=False)
    rng = np.random.default_rng(22)
    sb = scene_boxes(world)
    # the singular points of the closed forms: centres (box, sphere), a cylinder's axis
    special = [world.position[i] for i in range(len(world))]
    special.append(world.position[1] + 0.1 * world.rotations()[1][:, 2])  # on the tilted axis
    p = np.concatenate([np.array(special), world.position[rng.integers(0, 5, 200)]
                        + rng.uniform(-0.25, 0.25, (200, 3))])
    pt = torch.from_numpy(p).requires_grad_(True)
    sd = primitive_signed_distance(pt, sb.boxes, sb.kind, sb.tilt)
    (g,) = torch.autograd.grad(sd.sum(), pt)
    assert torch.isfinite(g).all()
    # central differences away from the special points (the distance is smooth there almost
    # surely; kinks are measure zero): each primitive's own gradient
    h = 1e-6
    for i in range(len(world)):
        (gi,) = torch.autograd.grad(primitive_signed_distance(
            pt, sb.boxes, sb.kind, sb.tilt)[len(special):, i].sum(), pt)
        x = torch.from_numpy(p[len(special):])
        fd = torch.stack([
            (_sd(world, x + h * e)[:, i] - _sd(world, x - h * e)[:, i]) / (2 * h)
            for e in torch.eye(3, dtype=torch.float64)], -1)
        torch.testing.assert_close(gi[len(special):], fd, rtol=0, atol=FD_ATOL)


def test_all_pairs_distance_equals_the_differentiable_one():
    world = small_world()
    sb = scene_boxes([world, default_scene(), world.rotated(0.8)])
    rng = np.random.default_rng(23)
    p = torch.from_numpy(rng.uniform(-0.8, 0.8, (3, 50, 4, 3)))
    ref = primitive_signed_distance(p, sb.boxes[:, None, None], sb.kind[:, None, None],
                                    sb.tilt[:, None, None])
    got = primitive_signed_distance_all_pairs(p, sb.boxes, sb.kind, sb.tilt)
    assert (ref < 0).any() and (ref > 0).any()
    torch.testing.assert_close(got, ref, rtol=0, atol=F64_ATOL)


# -- the collision model --------------------------------------------------------------------------
def test_spheres_never_miss_an_fcl_collision_on_a_tilted_world(robot, collision):
    """200 seeded configurations: sphere-free implies FCL-free on tilted boxes and cylinders."""
    worlds = [small_world(), small_world().rotated(1.3)]
    q = uniform_q(robot, (2, 100), 24)
    rep = check_conservative(collision, worlds, q)
    assert rep.n == 200
    assert rep.fcl_collisions >= 20  # the sample exercises collisions
    assert rep.missed == 0


def test_broad_phase_is_exact_on_a_world(robot, collision):
    """The pruned hinge equals the dense one from every pair's signed distance."""
    world = small_world()
    sb = scene_boxes(world)
    q = torch.from_numpy(uniform_q(robot, (300,), 25))
    for margin in (0.0, 0.05, 0.3):
        sd = collision.signed_distance(q, sb)
        dense = torch.where(torch.isfinite(sd), torch.relu(margin - sd), 0.0).sum((-1, -2))
        got = collision.collision_cost(q, sb, margin=margin)
        assert (got > 0).sum() >= 20
        torch.testing.assert_close(got, dense, rtol=0, atol=1e-12)  # the same hinges, summed
        # in another order
    cost, grad = collision.cost_and_grad(q, sb, margin=0.05)
    assert torch.isfinite(grad).all() and (grad.abs().sum(-1) > 0).sum() >= 20
    torch.testing.assert_close(cost, collision.collision_cost(q, sb, margin=0.05), rtol=0,
                               atol=0)


def test_support_is_not_checked_against_link1(collision):
    sd = collision.signed_distance(torch.zeros(7, dtype=torch.float64), scene_boxes(small_world()))
    on_link1 = torch.tensor([n == "panda_link1" for n in collision.links])
    assert torch.isinf(sd[on_link1, -1]).all() and torch.isfinite(sd[~on_link1, -1]).all()


# -- bit-identity of the tabletop through its World -----------------------------------------------
def test_tabletop_scene_and_its_world_give_identical_results(robot, collision):
    rng = np.random.default_rng(26)
    scenes = [default_scene(), random_scene(rng, n_motif=3).rotated(0.4)]
    worlds = [as_world(s) for s in scenes]
    q = torch.from_numpy(uniform_q(robot, (2, 8), 27))
    a, b = scene_boxes(scenes), scene_boxes(worlds)
    assert a.kind is None and b.kind is None
    assert all(torch.equal(x, y) for x, y in zip(a[:3], b[:3], strict=True))
    for m in (0.0, 0.02):
        for x, y in zip(collision.cost_and_grad(q, a, margin=m),
                        collision.cost_and_grad(q, b, margin=m), strict=True):
            assert torch.equal(x, y)
    assert torch.equal(collision.signed_distance(q, a), collision.signed_distance(q, b))
    pa, pb = packed_canonical_boxes(scenes, q[:, 0]), packed_canonical_boxes(worlds, q[:, 0])
    assert pa.shape[-1] == PACKED_COLUMNS and torch.equal(pa, pb)
    feats = WaypointFeatures()
    qc = q[:, None, :5].clone()
    qc[..., 0] -= q[:, None, :1, 0]
    assert torch.equal(feats(qc, pa), feats(qc, pb))
    # the older 9-column rows give the same features
    assert torch.equal(feats(qc, pa[..., :9]), feats(qc, pa))
    for s, w, qs in zip(scenes, worlds, q[:, 0].numpy(), strict=True):
        assert np.array_equal(canonical_map(s, qs), canonical_map(w, qs))


# -- features, packing, map -----------------------------------------------------------------------
def test_packed_rows_round_trip():
    world = small_world()
    sb = scene_boxes([world, default_scene()])
    packed = pack_boxes(sb)
    assert packed.shape == (2, max(len(world), len(as_world(default_scene()))), PACKED_COLUMNS)
    back = unpack_boxes(packed)
    for x, y in zip(back, sb, strict=True):
        assert torch.equal(x, y)
    canon = canonical_boxes(sb, torch.tensor([0.3, -1.0], dtype=torch.float64))
    assert torch.equal(canon.tilt, sb.tilt) and torch.equal(canon.kind, sb.kind)
    plain = unpack_boxes(pack_boxes(scene_boxes([default_scene()])))
    assert plain.kind is None and plain.tilt is None
    with pytest.raises(ValueError, match="columns"):
        unpack_boxes(packed[..., :12])


def test_features_on_a_world_are_finite_and_turn_with_it(robot):
    """The features of the canonical world are those of the world turned with q1 (float64:
    the canonical primitives agree to rounding)."""
    world = small_world()
    feats = WaypointFeatures()
    q = torch.from_numpy(uniform_q(robot, (1, 6), 28))
    qc = q[:, None].clone()
    qc[..., 0] -= q[:, None, :1, 0]
    f0 = feats(qc, packed_canonical_boxes([world], q[:, 0]))
    assert f0.shape == (1, 1, feats.channels, 6) and torch.isfinite(f0).all()
    assert (f0[:, :, : 2 * feats.groups] < 1).any()  # some link is near a primitive
    alpha = 0.9
    q_moved = q.clone()
    q_moved[..., 0] += alpha
    f1 = feats(qc, packed_canonical_boxes([world.rotated(alpha)], q_moved[:, 0]))
    torch.testing.assert_close(f1, f0, rtol=0, atol=1e-9)  # tanh of distances turned twice:
    # a few ulp, through the gradient channels' second derivative


def test_canonical_map_of_a_world_is_point_in_primitive():
    world = small_world()
    q = np.array([0.4, 0, 0, -1.5, 0, 1.5, 0])
    heights = (0.05, 0.15, 0.3, 0.45)
    m = canonical_map(world, q, heights=heights)
    grid = canonical_grid()
    c, s = math.cos(q[0]), math.sin(q[0])
    # grid points in the world frame (canonical x is turned by +q1), against the SDF
    gx, gy = c * grid[..., 0] - s * grid[..., 1], s * grid[..., 0] + c * grid[..., 1]
    obstacles = world.subset(~world.support)
    for k, h in enumerate(heights):
        p = np.stack([gx, gy, np.full_like(gx, h)], -1).reshape(-1, 3)
        sd = _sd(obstacles, torch.from_numpy(p)).numpy()
        expected = (sd.min(1) <= 0).reshape(grid.shape[:2])
        near = (np.abs(sd).min(1) < 1e-9).reshape(grid.shape[:2])  # cells on a face
        assert m[k].sum() > 0
        assert np.array_equal(m[k][~near] > 0, expected[~near])
    moved = canonical_map(world.rotated(2.0), np.array([2.4, 0, 0, -1.5, 0, 1.5, 0]),
                          heights=heights)
    assert np.array_equal(moved, m)


# -- scene items and refinement -------------------------------------------------------------------
def test_scene_items_read_tabletop_and_world_dicts():
    world = small_world()
    text = json.dumps(world.to_dict(), sort_keys=True)
    got = _tabletop_scene(text)
    assert isinstance(got, World)
    assert np.array_equal(got.tilt, world.tilt) and np.array_equal(got.position, world.position)
    assert isinstance(_tabletop_scene(json.dumps(default_scene().to_dict())), TabletopScene)
    assert isinstance(scene_from_dict(default_scene().world.to_dict()), World)
    with pytest.raises(ValueError, match="format"):
        scene_from_dict({"format": "other/1"})


def test_refinement_runs_on_a_world(robot, collision):
    """Candidates through configurations that hit the world: refinement lowers their hinge."""
    world = small_world()
    boxes = scene_boxes([world])
    pool = torch.from_numpy(uniform_q(robot, (1, 300), 29))
    hit = collision.collision_cost(pool, boxes, margin=0.0)[0] > 0
    free, bad = pool[0, ~hit], pool[0, hit]
    assert len(free) >= 4 and len(bad) >= 2
    t = torch.linspace(0, 1, 5, dtype=torch.float64)[:, None]
    halves = []
    for k in range(2):  # start -> colliding middle -> goal, linear in joint space
        a, m, b = free[2 * k], bad[k], free[2 * k + 1]
        halves.append(torch.cat([(1 - t) * a + t * m, ((1 - t) * m + t * b)[1:]]))
    q = torch.stack(halves)[None]  # (1, 2, 9, 7)
    before = collision.collision_cost(q, boxes, margin=0.02).sum(-1)
    r = refine_joint(q, [world], iterations=15, collision=collision)
    assert torch.equal(r.trajectories[..., [0, -1], :], q[..., [0, -1], :])
    lo, hi = collision.kinematics.lower, collision.kinematics.upper
    assert ((r.trajectories >= lo) & (r.trajectories <= hi)).all()
    after = collision.collision_cost(r.trajectories, boxes, margin=0.02).sum(-1)
    assert (before > 0).all() and (after < before).all()


def test_planner_reading_features_is_equivariant_on_a_world():
    """A (random, seeded) network that reads the world at every waypoint: plans move with the
    world turned about the base axis (the float64 / float32 tolerances of equivariance_arm)."""
    with torch.random.fork_rng():  # FrankaNet draws its initial weights from torch's generator
        torch.manual_seed(0)
        net = FrankaNet(dof=7, waypoint_features=waypoint_feature_channels(), n_waypoints=8,
                        base_width=8, map_resolution=16)
    planner = FlowPlanner(JointSpace(map_resolution=16, waypoint_features=True), net,
                          FlowSettings(), name="world-features")
    for dtype in (torch.float64, torch.float32):
        r = check(planner, scene=equivariance_world(), dtype=dtype, alphas=(0.3, 2.5),
                  candidates=2, steps=2)
        assert r.maps_equal and r.passed, r
