"""Joint-space metrics: experts are valid, limit violations and collisions are not."""

from pathlib import Path

import numpy as np
import pytest

from bflightning.franka.collision import FrankaCollisionChecker
from bflightning.franka.metrics import evaluate, failing_points
from bflightning.franka.render import straight_line
from bflightning.scenes.franka.data import load_dataset
from bfref import joint
from bfref.metrics import summarize

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def data():
    return load_dataset(ROOT / "fixtures/data/franka-tiny")


@pytest.fixture(scope="module")
def checker(data):
    return FrankaCollisionChecker(data.scenes[0], margin=0.01)


def test_experts_are_valid(data, checker):
    res = [
        evaluate(data.trajectories[t], checker, start=data.starts[t], goal=data.goals[t])
        for t in range(len(data.task_id))
    ]
    s = summarize(res)
    assert s.success_rate == 1.0 and s.valid_rate == 1.0 and s.collision_intensity == 0.0
    # path length in radians equals an independent sum of segment norms
    x = data.trajectories[0].astype(np.float64)
    np.testing.assert_allclose(
        res[0].path_length,
        np.mean(
            [sum(np.linalg.norm(b - a) for a, b in zip(k[:-1], k[1:], strict=False)) for k in x]
        ),
        rtol=1e-12,
    )


def test_joint_limit_violation_is_invalid(data, checker):
    x = data.trajectories[0].astype(np.float64).copy()
    x[1, 30, 3] = 0.3  # joint 4 above its upper limit 0: one waypoint of candidate 1
    m = evaluate(x, checker)
    np.testing.assert_array_equal(m.valid, [True, False, True, True])
    assert m.collision_intensity > 0


def test_a_straight_line_through_the_table_is_invalid(data, checker):
    down = np.array([0.0, 1.6, 0.0, -0.1, 0.0, 1.571, 0.785])
    x = straight_line(data.starts[0], down, 64)[None]
    m = evaluate(x, checker)
    assert not m.success and m.n_valid == 0
    assert failing_points(checker, down)


def test_endpoints_and_symmetry(data, checker):
    t = 0
    x = data.trajectories[t].astype(np.float64)
    assert evaluate(x, checker, goal=data.starts[t]).n_valid == 0  # wrong goal
    # the scene is 4-fold symmetric: a candidate set shifted by -90 deg in q1 (within limits)
    # has the same validity as the original
    shifted = joint.shift_q1(x, -np.pi / 2)
    assert checker.robot.within_limits(shifted).all()
    np.testing.assert_array_equal(evaluate(shifted, checker).valid, evaluate(x, checker).valid)


def test_bad_shapes_raise(checker):
    with pytest.raises(ValueError, match=r"\(K, N, 7\)"):
        evaluate(np.zeros((2, 5, 6)), checker)
