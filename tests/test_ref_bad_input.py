"""Bad input gives a ValueError that names the problem."""

import numpy as np
import pytest

from bfref import canon, cfg, coupling, flow, metrics, prior, sampler
from bfref.scene import Scene2D

FIELD = lambda x, t, g, m: np.zeros_like(x)  # noqa: E731
EPS = np.zeros((2, 8, 2))


@pytest.mark.parametrize("call, match", [
    (lambda: canon.heading([0.3, 0.3], [0.3, 0.3]), "min_distance"),
    (lambda: canon.canonicalize([[0, 0]], [0.0, 0.0], [1e-9, 0.0]), "min_distance"),
    (lambda: sampler.plan(FIELD, [0.5, 0.5], [0.5, 0.5], EPS, sigma=0.1, steps=2), "min_distance"),
    (lambda: canon.canonicalize([[np.nan, 0]], [0.0, 0.0], [1.0, 0.0]), "points contains NaN"),
    (lambda: canon.heading([0.0, np.inf], [1.0, 0.0]), "start contains NaN or inf"),
    (lambda: sampler.plan(FIELD, [0, 0], [1, np.nan], EPS, sigma=0.1, steps=2),
     "goal contains NaN"),
    (lambda: sampler.plan(FIELD, [0, 0], [1, 0], EPS * np.nan, sigma=0.1, steps=2),
     "eps contains NaN"),
    (lambda: canon.canonicalize([[0, 0, 0]], [0.0, 0.0], [1.0, 0.0]), "last dimension of size 2"),
    (lambda: canon.heading([0.0, 0.0, 0.0], [1.0, 0.0]), "start must have a last dimension"),
    (lambda: canon.canonicalize(np.zeros((3, 4, 2)), np.zeros((2, 2)), np.ones((2, 2))),
     "task batch shape"),
    (lambda: prior.bridge_mean([0.0, 0.0], [1.0, 0.0, 2.0], 5), "same shape"),
    (lambda: prior.bridge_std(1, 0.1), "n .*>= 2"),
    (lambda: prior.bridge_std(5, -0.1), "sigma must be"),
    (lambda: prior.bridge_from_noise([0, 0], [1, 0], EPS, -1.0), "sigma must be"),
    (lambda: prior.bridge_from_noise([0, 0], [1, 0], np.zeros((8, 3)), 0.1), "state dimension"),
    (lambda: sampler.euler(lambda x, t: x, np.zeros((3, 2)), 0), "steps must be an integer >= 1"),
    (lambda: sampler.plan(FIELD, [0, 0], [1, 0], EPS, sigma=0.1, steps=0), "steps must be"),
    (lambda: sampler.plan(FIELD, [0, 0], [1, 0], EPS, sigma=-0.1, steps=2), "sigma must be"),
    (lambda: sampler.plan(FIELD, [0, 0], [1, 0], EPS, sigma=0.1, steps=2, frame="polar"), "frame"),
    (lambda: sampler.euler(lambda x, t: x[:1], np.zeros((3, 2)), 2), "field returned shape"),
    (lambda: flow.interpolate(np.zeros((2, 3, 2)), np.zeros((2, 4, 2)), 0.5), "same shape"),
    (lambda: coupling.ot_permutation(np.zeros((3, 2)), np.zeros((4, 2))), "same shape"),
    (lambda: coupling.context_ot_permutation(np.zeros((3, 2)), np.zeros((3, 2)), [0, 1]),
     "context must"),
    (lambda: cfg.guided_velocity(np.zeros(3), np.zeros(2), 1.0), "same shape"),
    (lambda: metrics.evaluate(np.zeros((8, 2)), Scene2D(np.zeros((0, 3)), np.zeros((0, 5)))),
     r"\(K, N, 2\)"),
])
def test_bad_input_raises_named_value_error(call, match):
    with pytest.raises(ValueError, match=match):
        call()
