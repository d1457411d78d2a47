"""The 4-fold-symmetric tabletop scene: set symmetry, collision symmetry under q1 + 90 degrees,
canonical maps invariant under turning the whole task, IK tasks."""

import numpy as np
import pytest

from bflightning.franka.collision import FrankaCollisionChecker
from bflightning.franka.ik import IKSolver, sample_task
from bflightning.franka.robot import load_panda
from bflightning.franka.scene import (
    REGIONS,
    TabletopScene,
    canonical_map,
    default_scene,
    random_scene,
    same_box_set,
)
from bfref import joint


@pytest.fixture(scope="module")
def scene():
    return default_scene()


@pytest.fixture(scope="module")
def checker(scene):
    return FrankaCollisionChecker(scene)


@pytest.fixture(scope="module")
def task(scene, checker):
    return sample_task(scene, "A", "C", np.random.default_rng(0), checker=checker)


@pytest.mark.parametrize("seed", [None, 0, 1])
def test_quarter_turn_maps_the_obstacle_set_onto_itself(seed):
    s = default_scene() if seed is None else random_scene(np.random.default_rng(seed))
    for k in (1, 2, 3):
        assert same_box_set(s.quarter_turned(k).obstacles, s.obstacles)
        assert same_box_set(s.rotated(k * np.pi / 2).obstacles, s.obstacles, atol=1e-12)
    assert not same_box_set(s.rotated(0.3).obstacles, s.obstacles, atol=1e-6)
    for a, b in zip(REGIONS, REGIONS[1:] + REGIONS[:1], strict=False):
        np.testing.assert_array_equal(s.quarter_turned(1).region_centre(a), s.region_centre(b))


def test_collision_is_invariant_under_q1_plus_quarter_turn(scene, checker):
    robot = load_panda()
    q = np.random.default_rng(7).uniform(*robot.limits, (300, 7))
    q[:, 0] = np.random.default_rng(8).uniform(
        robot.limits.lower[0], robot.limits.upper[0] - np.pi / 2, 300
    )
    q90 = joint.shift_q1(q, np.pi / 2)
    assert robot.within_limits(q).all() and robot.within_limits(q90).all()
    a, b = checker.in_collision(q), checker.in_collision(q90)
    assert 0.1 < a.mean() < 0.9
    np.testing.assert_array_equal(a, b)
    # the symmetry is the scene's: a scene without it breaks the equality
    lone = FrankaCollisionChecker(TabletopScene(scene.obstacles[:2]))
    assert np.any(lone.in_collision(q) != lone.in_collision(q90))


def test_canonical_map_is_invariant_when_the_whole_task_turns(scene, task):
    m = canonical_map(scene, task.q_start)
    assert m.shape == (4, 64, 64) and 0 < m.sum() < m.size
    for k in (1, 2, 3):  # quarter turns, exact cosines
        mk = canonical_map(scene.quarter_turned(k), joint.shift_q1(task.q_start, k * np.pi / 2))
        np.testing.assert_array_equal(mk, m)
    for alpha in (0.1234, -2.0, 1.0):
        ma = canonical_map(scene.rotated(alpha), joint.shift_q1(task.q_start, alpha))
        np.testing.assert_array_equal(ma, m)
    # and it does depend on q1_start (the map is not trivially constant)
    assert np.any(canonical_map(scene, joint.shift_q1(task.q_start, 0.3)) != m)


def test_canonical_map_oracle_point_membership(scene):
    """Cells marked occupied hold a canonical point inside some turned box (independent check
    by turning the cell centre to the world instead of the boxes to the canonical frame)."""
    q_start = np.array([0.6, 0, 0, -2, 0, 2, 0.8])
    m = canonical_map(scene, q_start, resolution=32, heights=(0.1,))
    h = 1.6 / 32
    c = (np.arange(32) + 0.5) * h - 0.8
    X, Y = np.meshgrid(c, c, indexing="xy")
    pw = joint.points_to_world(np.stack([X, Y, np.full_like(X, 0.1)], -1), q_start[0])
    inside = np.zeros(X.shape, bool)
    for cx, cy, cz, hx, hy, hz, yaw in scene.obstacles:
        dx, dy = pw[..., 0] - cx, pw[..., 1] - cy
        u = np.cos(yaw) * dx + np.sin(yaw) * dy
        v = -np.sin(yaw) * dx + np.cos(yaw) * dy
        inside |= (np.abs(u) <= hx) & (np.abs(v) <= hy) & (abs(0.1 - cz) <= hz)
    np.testing.assert_array_equal(m[0].astype(bool), inside)


def test_tasks_are_valid_and_reach_their_regions(scene, checker, task):
    robot = load_panda()
    for q, p, region in ((task.q_start, task.p_start, "A"), (task.q_goal, task.p_goal, "C")):
        assert robot.within_limits(q)
        assert not checker.in_collision(q[None])[0]
        T = robot.ee_pose(q[None])[0]
        np.testing.assert_allclose(T[:3, 3], p, atol=1e-3)
        np.testing.assert_allclose(T[:3, 2], [0, 0, -1], atol=1e-2)  # gripper down
        c = scene.region_centre(region)
        assert np.max(np.abs(p[:2] - c)) <= scene.region_half * np.sqrt(2) + 1e-12


def test_ik_success_rate_on_all_regions(scene, checker):
    solver = IKSolver(checker.robot)
    rng = np.random.default_rng(4)
    ok = 0
    for region in REGIONS:
        for _ in range(5):
            task = sample_task(
                scene,
                region,
                REGIONS[(REGIONS.index(region) + 1) % 4],
                rng,
                checker=checker,
                solver=solver,
                max_targets=1,
            )
            ok += task is not None
    assert ok == 20


def test_unreachable_target_and_bad_regions_raise():
    far = TabletopScene(np.zeros((0, 7)), region_radius=2.0)
    with pytest.raises(ValueError, match="unreachable IK target"):
        sample_task(
            far, "A", "B", np.random.default_rng(0), max_targets=2, solver=IKSolver(restarts=2)
        )
    with pytest.raises(ValueError, match="unknown region"):
        default_scene().region_centre("E")
    with pytest.raises(ValueError, match="both 'A'"):
        sample_task(default_scene(), "A", "A", np.random.default_rng(0))


def test_scene_round_trips_through_a_dict(scene):
    back = TabletopScene.from_dict(scene.to_dict())
    np.testing.assert_array_equal(back.obstacles, scene.obstacles)
    with pytest.raises(ValueError, match="unknown Franka scene keys"):
        TabletopScene.from_dict({"obstacles": [], "walls": 1})


def test_same_box_set_oracle():
    a = np.array([[0.1, 0.2, 0.3, 0.05, 0.02, 0.1, 0.3], [0.5, 0.0, 0.1, 0.04, 0.04, 0.1, 0.0]])
    b = a[::-1].copy()
    b[1, 6] += np.pi / 2  # a quarter turn of its yaw swaps half sizes ...
    b[1, 3], b[1, 4] = a[0, 4], a[0, 3]
    assert same_box_set(a, b)
    b[0, 6] -= np.pi  # ... and a half turn is the same box
    assert same_box_set(a, b)
    c = b.copy()
    c[1, 3], c[1, 4] = c[1, 4], c[1, 3]  # not swapped: a different box
    assert not same_box_set(a, c)
    assert not same_box_set(a, a[:1])
