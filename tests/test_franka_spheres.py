"""Torch FK of the Panda, the sphere model's coverage and conservativeness against FCL, and the
joint-space hinge collision cost (values, zeros, gradients, batching)."""

import hashlib
import json

import numpy as np
import pytest
import torch

from bflightning.franka.collision import COLLISION_LINKS, FrankaCollisionChecker, link_meshes
from bflightning.franka.kinematics import PandaKinematics, joint_limits, project_to_limits
from bflightning.franka.robot import LINKS, load_panda, pybullet_link_frames
from bflightning.franka.scene import TabletopScene, default_scene, random_scene
from bflightning.franka.sphere_fit import (
    DEFAULT_PAD,
    covering_radii,
    fit_link_spheres,
    hull_halfspaces,
    sample_in_hull,
)
from bflightning.franka.spheres import (
    SPHERES_PATH,
    SphereCollision,
    SphereModel,
    box_signed_distance,
    box_signed_distance_all_pairs,
    check_conservative,
    load_sphere_model,
    scene_boxes,
)

#: pybullet keeps link orientations as float32 quaternions: its frames agree with float64 FK to
#: about 6e-7 (tests/test_franka_robot.py measures it), never 1e-9
PYBULLET_ATOL = 2e-6
#: float64 torch FK vs NumPy FK: the same products in a different order, entries <= ~1.2 m
F64_FK = 1e-12
#: float32 FK: 12 chained 3x3 products of entries <= 1 plus translations <= 1.2 m; measured
#: 3.1e-7 against float64 on 1,000 configurations
F32_FK = 2e-6
READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


@pytest.fixture(scope="module")
def robot():
    return load_panda()


@pytest.fixture(scope="module")
def collision():
    return SphereCollision()


@pytest.fixture(scope="module")
def scenes():
    return [default_scene()] + [random_scene(np.random.default_rng([7, i])) for i in range(4)]


def uniform_q(robot, shape, seed):
    return np.random.default_rng(seed).uniform(*robot.limits, tuple(shape) + (7,))


# -- kinematics -----------------------------------------------------------------------------------
def test_fk_float64_matches_numpy_fk_and_pybullet(robot):
    q = uniform_q(robot, (200,), 0)
    mine = PandaKinematics(robot).fk(torch.from_numpy(q)).numpy()
    np.testing.assert_allclose(mine, robot.fk(q), rtol=0, atol=F64_FK)
    np.testing.assert_allclose(
        mine[:40], pybullet_link_frames(q[:40]), rtol=0, atol=PYBULLET_ATOL
    )


def test_fk_float32_and_batch_shapes(robot):
    q = uniform_q(robot, (3, 4, 5), 1)
    kin32 = PandaKinematics(robot, dtype=torch.float32)
    out = kin32.fk(torch.from_numpy(q))
    assert out.dtype == torch.float32 and tuple(out.shape) == (3, 4, 5, len(LINKS), 4, 4)
    ref = robot.fk(q.reshape(-1, 7)).reshape(3, 4, 5, len(LINKS), 4, 4)
    np.testing.assert_allclose(out.double().numpy(), ref, rtol=0, atol=F32_FK)


def test_fk_jacobian_matches_the_geometric_jacobian(robot):
    """Independent oracle: for revolute joint k with world axis z_k through o_k, the end
    effector's linear velocity per unit joint speed is z_k x (p_ee - o_k)."""
    kin = PandaKinematics(robot)
    q = torch.from_numpy(uniform_q(robot, (5,), 2))
    for b in range(5):
        J = torch.autograd.functional.jacobian(kin.ee_position, q[b]).numpy()  # (3, 7)
        poses = kin.link_poses(q[b])
        p = poses.t[LINKS.index("panda_grasptarget")].numpy()
        for k in range(7):  # joint k turns the frame of LINKS[k + 1] about its z axis
            z = poses.R[k + 1, :, 2].numpy()
            o = poses.t[k + 1].numpy()
            np.testing.assert_allclose(J[:, k], np.cross(z, p - o), rtol=0, atol=1e-12)


def test_joint_limits_come_from_the_robot_and_projection_clamps(robot):
    lo, hi = joint_limits(robot)
    np.testing.assert_array_equal(lo.numpy(), robot.limits.lower)
    np.testing.assert_array_equal(hi.numpy(), robot.limits.upper)
    q = torch.from_numpy(np.random.default_rng(3).uniform(-5, 5, (100, 7)))
    p = project_to_limits(q, lo, hi)
    assert bool(robot.within_limits(p.numpy()).all())
    inside = (q >= lo) & (q <= hi)
    assert torch.equal(p[inside], q[inside])  # untouched bit for bit
    assert torch.equal(project_to_limits(p, lo, hi), p)
    q32 = project_to_limits(q.float(), lo, hi)
    assert q32.dtype == torch.float32
    with pytest.raises(ValueError, match="lower <= upper"):
        project_to_limits(q, hi, lo)


# -- the fit --------------------------------------------------------------------------------------
def test_covering_radii_are_exact_for_one_and_two_centres():
    rng = np.random.default_rng(4)
    v = rng.normal(size=(40, 3)) * [0.05, 0.03, 0.1]
    hs = hull_halfspaces(v)
    c = v.mean(axis=0, keepdims=True)
    r = covering_radii(c, hs, pad=0.0)
    np.testing.assert_allclose(r, [np.max(np.linalg.norm(v - c, axis=1))], rtol=1e-12)
    # two centres: brute force over dense hull samples assigned to the nearer centre
    c2 = np.array([[0.0, 0.0, -0.03], [0.0, 0.0, 0.04]]) + c
    r2 = covering_radii(c2, hs, pad=0.0)
    p = np.vstack([v, sample_in_hull(v, 20000, rng)])
    d = np.linalg.norm(p[:, None] - c2[None], axis=-1)
    nearest = np.argmin(d, axis=1)
    for i in range(2):
        far = d[nearest == i, i].max()
        assert far <= r2[i] + 1e-12
        assert far >= r2[i] - 5e-3  # sampled points come close to the exact corner
    with pytest.raises(ValueError, match="inside the hull"):
        covering_radii(c + 1.0, hs)


def test_shipped_spheres_cover_every_link_hull(robot):
    model = load_sphere_model()
    assert set(model.links) == set(COLLISION_LINKS)
    meshes = link_meshes(robot, hull=True)
    rng = np.random.default_rng(5)
    for name in COLLISION_LINKS:
        v = meshes[name][0]
        idx = [i for i, n in enumerate(model.links) if n == name]
        c, r = model.centres[idx], model.radii[idx]
        p = np.vstack([v, sample_in_hull(v, 5000, rng)])
        slack = np.min(np.linalg.norm(p[:, None] - c[None], axis=-1) - r, axis=1)
        assert slack.max() <= -0.9 * DEFAULT_PAD, name  # every point inside some sphere


def test_shipped_model_matches_its_manifest(robot):
    manifest = json.loads(SPHERES_PATH.with_name("panda_spheres.manifest.json").read_text())
    assert hashlib.sha256(SPHERES_PATH.read_bytes()).hexdigest() == manifest["sha256"]
    model = load_sphere_model()
    assert len(model) == manifest["spheres_total"]
    assert model.counts() == manifest["counts"]
    for c in robot.collisions:  # the meshes it was fitted to are the ones loaded now
        digest = hashlib.sha256(c.mesh.read_bytes()).hexdigest()
        assert digest == manifest["meshes"][c.link]["sha256"], c.link
    again = SphereModel.from_dict(model.to_dict())
    assert again.links == model.links
    np.testing.assert_array_equal(again.centres, model.centres)
    np.testing.assert_array_equal(again.radii, model.radii)


def test_shipped_model_is_reproduced_by_its_recipe(robot):
    """Refit one link (the left finger, the fastest) with the manifest's seed and options."""
    manifest = json.loads(SPHERES_PATH.with_name("panda_spheres.manifest.json").read_text())
    name = "panda_leftfinger"
    i = COLLISION_LINKS.index(name)
    rng = np.random.default_rng([manifest["seed"], i])
    v = link_meshes(robot, hull=True)[name][0]
    fit = fit_link_spheres(
        v, manifest["counts"][name], rng, pad=manifest["pad_m"], **manifest["fit_options"]
    )
    model = load_sphere_model()
    idx = [j for j, n in enumerate(model.links) if n == name]
    np.testing.assert_allclose(fit.centres, model.centres[idx], rtol=0, atol=1e-12)
    np.testing.assert_allclose(fit.radii, model.radii[idx], rtol=0, atol=1e-12)


def test_load_sphere_model_errors(tmp_path):
    with pytest.raises(ValueError, match="no sphere model"):
        load_sphere_model(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="bad.json"):
        load_sphere_model(bad)
    bad.write_text(json.dumps({"format": "other"}))
    with pytest.raises(ValueError, match="format"):
        load_sphere_model(bad)


# -- distances and conservativeness ---------------------------------------------------------------
def test_box_signed_distance_matches_fcl_outside_and_depth_inside():
    import fcl

    rng = np.random.default_rng(6)
    box = np.array([0.1, -0.2, 0.3, 0.05, 0.1, 0.2, 0.7])
    c, s = np.cos(box[6]), np.sin(box[6])
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    fbox = fcl.CollisionObject(fcl.Box(*(2 * box[3:6])), fcl.Transform(R, box[:3]))
    p = box[:3] + rng.uniform(-0.25, 0.25, (400, 3))
    sd = box_signed_distance(torch.from_numpy(p), torch.from_numpy(box)[None]).numpy()[:, 0]
    for i in np.flatnonzero(sd > 1e-3):
        pt = fcl.CollisionObject(fcl.Sphere(1e-9), fcl.Transform(p[i]))
        d = fcl.distance(pt, fbox, fcl.DistanceRequest(), fcl.DistanceResult())
        np.testing.assert_allclose(sd[i], d, rtol=0, atol=1e-7)
    local = (p - box[:3]) @ R  # rows: R^T (p - c)
    inside = np.all(np.abs(local) < box[3:6], axis=1)
    assert inside.sum() >= 5
    depth = np.min(box[3:6] - np.abs(local[inside]), axis=1)
    np.testing.assert_allclose(sd[inside], -depth, rtol=0, atol=1e-15)

def test_all_pairs_distance_equals_the_differentiable_one():
    """box_signed_distance_all_pairs (the features' argmin) against box_signed_distance, per task
    with its own boxes, inside and outside, yawed and not, float64 and float32."""
    rng = np.random.default_rng(11)
    T, M, S, nb = 3, 40, 5, 6
    boxes = np.concatenate([rng.uniform(-0.5, 0.5, (T, nb, 3)), rng.uniform(0.02, 0.3, (T, nb, 3)),
                            rng.uniform(-np.pi, np.pi, (T, nb, 1))], -1)
    boxes[0, 0, 6] = 0.0
    p = rng.uniform(-0.8, 0.8, (T, M, S, 3))
    p[:, 0, 0] = boxes[:, 0, :3]  # a point at a box's centre: deepest inside
    for dtype, atol in ((torch.float64, 1e-12), (torch.float32, 2e-6)):
        # atol: the turn is applied as R p - R t instead of R (p - t), a few ulp of coordinates
        # below 1.3 m (6e-8 per ulp in float32, 1e-16 in float64)
        pt, bt = torch.from_numpy(p).to(dtype), torch.from_numpy(boxes).to(dtype)
        ref = box_signed_distance(pt, bt[:, None, None])
        got = box_signed_distance_all_pairs(pt, bt)
        assert got.shape == (T, M, S, nb) and got.dtype == dtype
        assert (ref < 0).any() and (ref > 0).any()
        torch.testing.assert_close(got, ref, rtol=0, atol=atol)
    with pytest.raises(ValueError, match="expected"):
        box_signed_distance_all_pairs(pt[:2], bt)



def test_spheres_never_miss_an_fcl_collision(robot, collision, scenes):
    """500 seeded configurations (100 per scene): sphere-free implies FCL-free. The full run on
    10,000 is ``python benchmarks/bench_franka_spheres.py``."""
    q = uniform_q(robot, (len(scenes), 100), 8)
    rep = check_conservative(collision, scenes, q)
    assert rep.n == 500
    assert rep.fcl_collisions >= 50  # the sample exercises collisions
    assert rep.missed == 0
    assert rep.false_alarm_rate < 0.10  # 3.5% (276 of 7,793 free) on the 10,000


def test_sphere_distance_is_a_lower_bound_of_fcl_distance(robot, collision, scenes):
    q = uniform_q(robot, (200,), 9)
    sd = collision.min_distance(torch.from_numpy(q), scene_boxes(scenes[1])).numpy()
    fcl_d = FrankaCollisionChecker(scenes[1], self_collision=False).scene_distance(q)
    clear = sd > 0
    assert clear.sum() >= 100
    assert np.all(sd[clear] <= fcl_d[clear] + 1e-7)


# -- cost -----------------------------------------------------------------------------------------
def test_cost_is_zero_exactly_when_all_spheres_are_clear(robot, collision, scenes):
    boxes = scene_boxes(scenes[0])
    q = torch.from_numpy(uniform_q(robot, (300,), 10))
    for margin in (0.0, 0.05):
        cost = collision.collision_cost(q, boxes, margin=margin)
        clear = collision.min_distance(q, boxes) >= margin
        assert 20 <= int(clear.sum()) <= 280
        assert torch.all(cost[clear] == 0.0)
        assert torch.all(cost[~clear] > 0.0)
    assert float(collision.collision_cost(torch.from_numpy(READY), boxes)) == 0.0
    with pytest.raises(ValueError, match="margin"):
        collision.collision_cost(q, boxes, margin=-1.0)


def test_broad_phase_cost_equals_the_dense_sum(robot, collision, scenes):
    """collision_cost skips pairs by bounding balls; the dense hinge over every pair agrees."""
    boxes = scene_boxes(scenes[3])
    q = torch.from_numpy(uniform_q(robot, (400,), 13))
    for margin in (0.0, 0.02, 0.2):
        dense = torch.relu(margin - collision.signed_distance(q, boxes)).sum(dim=(-2, -1))
        sparse = collision.collision_cost(q, boxes, margin=margin)
        assert float((dense > 0).float().mean()) > 0.1
        np.testing.assert_allclose(sparse.numpy(), dense.numpy(), rtol=1e-12, atol=1e-15)
        assert torch.equal(sparse == 0, dense == 0)


def test_cost_gradient_matches_finite_differences(robot, collision, scenes):
    boxes = scene_boxes(scenes[0])
    q = torch.from_numpy(uniform_q(robot, (200,), 11))
    cost, grad = collision.cost_and_grad(q, boxes, margin=0.03)
    hit = torch.nonzero(cost > 0).flatten()[:8]
    assert len(hit) == 8
    h = 1e-6
    for b in hit:
        fd = torch.empty(7, dtype=torch.float64)
        for k in range(7):
            e = torch.zeros(7, dtype=torch.float64)
            e[k] = h
            up = collision.collision_cost(q[b] + e, boxes, margin=0.03)
            down = collision.collision_cost(q[b] - e, boxes, margin=0.03)
            fd[k] = (up - down) / (2 * h)
        np.testing.assert_allclose(grad[b].numpy(), fd.numpy(), rtol=1e-5, atol=1e-7)
    clear = cost == 0
    assert torch.all(grad[clear] == 0.0)


def test_batched_cost_with_a_scene_per_task(robot, collision, scenes):
    """(B, K, N, 7) with B scenes of different box counts (padded) equals one scene at a time,
    and float32 agrees with float64."""
    three = [scenes[0], TabletopScene(np.zeros((0, 7))), scenes[2]]
    q = torch.from_numpy(uniform_q(robot, (3, 4, 6), 12))
    boxes = scene_boxes(three)
    assert tuple(boxes.boxes.shape) == (3, 9, 7)
    cost, grad = collision.cost_and_grad(q, boxes, margin=0.02)
    assert tuple(cost.shape) == (3, 4, 6) and tuple(grad.shape) == (3, 4, 6, 7)
    for i, s in enumerate(three):
        c_i, g_i = collision.cost_and_grad(q[i], scene_boxes(s), margin=0.02)
        np.testing.assert_allclose(cost[i].numpy(), c_i.numpy(), rtol=0, atol=1e-15)
        np.testing.assert_allclose(grad[i].numpy(), g_i.numpy(), rtol=0, atol=1e-15)
    assert float(cost.sum()) > 0
    col32 = SphereCollision(dtype=torch.float32)
    c32 = col32.collision_cost(q.float(), scene_boxes(three, dtype=torch.float32), margin=0.02)
    np.testing.assert_allclose(c32.double().numpy(), cost.numpy(), rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="task shape"):
        collision.collision_cost(q[:2], boxes)
