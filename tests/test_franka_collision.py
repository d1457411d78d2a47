"""FCL collision checking of the Panda, cross-checked against pybullet's own detection."""

from itertools import combinations

import numpy as np
import pytest

from bflightning.franka.collision import (
    ADJACENT_PAIRS,
    COLLISION_LINKS,
    SELF_COLLISION_PAIRS,
    UNCHECKED_PAIRS,
    FrankaCollisionChecker,
    PybulletOracle,
)
from bflightning.franka.robot import load_panda
from bflightning.franka.scene import TabletopScene, default_scene

READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


@pytest.fixture(scope="module")
def scene():
    return default_scene()


@pytest.fixture(scope="module")
def checker(scene):
    return FrankaCollisionChecker(scene)


def test_every_link_pair_is_classified_once():
    classified = list(SELF_COLLISION_PAIRS) + list(UNCHECKED_PAIRS) + list(ADJACENT_PAIRS)
    assert len(classified) == len(set(classified))
    assert set(classified) == set(combinations(COLLISION_LINKS, 2))


def test_agrees_with_pybullet_on_random_configurations(scene, checker):
    """Uniform configurations in the limits (about a third collide). pybullet inflates each hull
    by its 1 mm collision margin; the oracle removes it. Disagreements must be near contact."""
    robot = load_panda()
    q = np.random.default_rng(11).uniform(*robot.limits, (300, 7))
    mine = checker.in_collision(q)
    oracle = PybulletOracle(scene)
    d = oracle.distance(q)
    oracle.close()
    theirs = d < 0
    assert 0.15 < mine.mean() < 0.85  # the sample exercises both outcomes
    disagree = mine != theirs
    assert disagree.mean() <= 0.01
    assert np.all(np.abs(d[disagree]) < 1e-3)


def test_ready_pose_is_free_and_table_contact_is_found(checker):
    assert not checker.in_collision(READY[None])[0]
    assert checker.is_valid(READY)
    down = READY.copy()
    down[1] = 1.6  # shoulder forward and down: the arm goes into the table
    down[3] = -0.1
    assert checker.in_collision(down[None])[0]
    assert checker.scene_distance(down[None])[0] <= 0


def test_self_collision_of_a_folded_wrist():
    robot = load_panda()
    ch = FrankaCollisionChecker(None)
    q = np.random.default_rng(3).uniform(*robot.limits, (400, 7))
    hits = [ch.self_collision_pairs(x) for x in q]
    assert any(hits)  # random configurations do self-collide
    flags = ch.in_collision(q)
    np.testing.assert_array_equal(flags, [bool(h) for h in hits])
    free = FrankaCollisionChecker(None, self_collision=False)
    assert not free.in_collision(q).any()  # no scene, no self-check: nothing collides


def test_margin_is_monotone_and_matches_the_distance(scene, checker):
    robot = load_panda()
    q = np.random.default_rng(5).uniform(*robot.limits, (150, 7))
    wide = FrankaCollisionChecker(scene, margin=0.05, self_collision=False)
    narrow = FrankaCollisionChecker(scene, self_collision=False)
    a, b = narrow.in_collision(q), wide.in_collision(q)
    assert np.all(b >= a) and b.sum() > a.sum()
    d = checker.scene_distance(q)
    sure = np.abs(d - 0.05) > 1e-6
    np.testing.assert_array_equal(b[sure], (d < 0.05)[sure])


def test_obstacle_on_the_base_is_rejected():
    with pytest.raises(ValueError, match="overlaps the robot's base"):
        FrankaCollisionChecker(TabletopScene(np.array([[0.0, 0.0, 0.05, 0.05, 0.05, 0.05, 0.0]])))
    with pytest.raises(ValueError, match="margin"):
        FrankaCollisionChecker(None, margin=-1.0)
    with pytest.raises(ValueError, match="7 joint values"):
        FrankaCollisionChecker(None).in_collision(np.zeros((2, 6)))
