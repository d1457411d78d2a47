"""NaN, negative, None and non-integer arguments to bfref's public functions raise a ValueError
naming the argument, instead of a silent wrong result or a TypeError (issue 13, items 2 and 3)."""

import numpy as np
import pytest

from bfref import fields, metrics, prior, sampler, testing
from bfref.scene import Scene2D
from bfref.se2 import SE2

SCENE = Scene2D([[0.0, 0.0, 0.3]], np.zeros((0, 5)))
FIELD = lambda x, t, g, m: np.zeros_like(x)  # noqa: E731
STEPS = "steps must be an integer"
EPS = np.zeros((2, 8, 2))
START, GOAL = np.array([-0.8, 0.0]), np.array([0.8, 0.0])
# (3, 16, 2): straight lines through the circle
LINE = np.linspace(START, GOAL, 16)[None].repeat(3, axis=0)


def test_straight_line_through_an_obstacle_is_invalid():
    # the case the guards protect: with margin NaN or -1 this line was scored valid on b70044d
    m = metrics.evaluate(LINE, SCENE, start=START, goal=GOAL)
    assert m.n_valid == 0 and not m.success


@pytest.mark.parametrize("call, match", [
    (lambda: metrics.evaluate(LINE, SCENE, margin=np.nan), "margin must be a finite number >= 0"),
    (lambda: metrics.evaluate(LINE, SCENE, margin=-1.0), "margin must be a finite number >= 0"),
    (lambda: metrics.evaluate(LINE, SCENE, margin=-0.5), "margin .* got -0.5"),
    (lambda: metrics.evaluate(LINE, SCENE, margin=np.inf), "margin"),
    (lambda: metrics.evaluate(LINE, SCENE, margin=None), "margin .* got None"),
    (lambda: metrics.evaluate(LINE, SCENE, margin="0.01"), "margin"),
    (lambda: metrics.evaluate(LINE, SCENE, checks_per_segment=2.5), "checks_per_segment"),
    (lambda: metrics.evaluate(LINE, SCENE, start=START, endpoint_tolerance=np.nan),
     "endpoint_tolerance"),
    (lambda: metrics.evaluate(LINE, SCENE, start=START, endpoint_tolerance=-1), "endpoint_tol"),
    (lambda: metrics.evaluate(LINE[:0], SCENE), r"K, N >= 1"),
    (lambda: metrics.evaluate(LINE, None), "scene must be a Scene2D"),
    (lambda: metrics.dense_points(LINE, np.nan), "checks_per_segment"),
    (lambda: SCENE.occupied(LINE, margin=np.nan), "margin must be a finite number"),
    (lambda: SCENE.canonical_occupancy(START, GOAL, margin=np.nan), "margin"),
    (lambda: sampler.plan(FIELD, START, GOAL, EPS, sigma=0.1, steps=None), STEPS),
    (lambda: sampler.plan(FIELD, START, GOAL, EPS, sigma=0.1, steps="3"), STEPS),
    (lambda: sampler.plan(FIELD, START, GOAL, EPS, sigma=None, steps=2), "sigma must be a finite"),
    (lambda: sampler.euler(lambda x, t: x, np.zeros((3, 2)), None), STEPS),
    (lambda: prior.bridge_mean(START, GOAL, None), r"n \(number of waypoints\)"),
    (lambda: fields.repulsion_field(clearance=np.nan), "clearance"),
    (lambda: fields.repulsion_field(clearance=-0.1), "clearance"),
    (lambda: fields.repulsion_field(map_size=np.nan), "map_size"),
    (lambda: fields.repulsion_field(gain=-1.0), "gain"),
    (lambda: fields.random_mlp_field(np.random.default_rng(0), hidden=-1), "hidden"),
    (lambda: testing.random_se2(np.random.default_rng(0), max_translation=np.nan), "max_transl"),
    (lambda: testing.assert_se2_equivariant(lambda s, a, b: LINE, SCENE, START, GOAL, transforms=0),
     "transforms must be an integer >= 1"),
    (lambda: testing.assert_se2_equivariant(lambda s, a, b: LINE, SCENE, START, GOAL, atol=np.nan),
     "atol"),
    (lambda: testing.assert_matches_reference(np.ones, np.zeros, 2, rtol=np.nan), "rtol"),
    (lambda: SE2.quarter_turn(1.5), "k must be an integer"),
    (lambda: SE2.quarter_turn(None), "k must be an integer"),
])
def test_bad_argument_raises_named_value_error(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_defaults_and_edge_values_still_accepted():
    assert metrics.evaluate(LINE, SCENE, margin=0.0).n_valid == 0
    assert metrics.evaluate(LINE, SCENE, margin=np.float32(0.01), checks_per_segment=np.int64(0),
                            endpoint_tolerance=0).n_valid == 0
    x = sampler.plan(FIELD, START, GOAL, EPS, sigma=0, steps=np.int64(2))
    np.testing.assert_array_equal(x[:, 0], np.broadcast_to(START, (2, 2)))
    assert sampler.plan(FIELD, START, GOAL, EPS, sigma=0.1, steps=3.0).shape == EPS.shape
