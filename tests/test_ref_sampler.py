"""Euler sampler against closed forms."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bfref import sampler


@given(steps=st.sampled_from([1, 2, 4, 8, 16]), c=st.integers(-64, 64))
def test_constant_field_bit_exact_dyadic(steps, c):
    # x0, c dyadic and steps a power of two: every Euler update is exact in float64
    x0 = np.array([[0.25, -1.5], [3.0, 0.125]])
    x1 = sampler.euler(lambda x, t: np.full_like(x, c / 4), x0, steps)
    assert np.array_equal(x1, x0 + c / 4)


@given(steps=st.integers(1, 50), seed=st.integers(0, 2**32 - 1))
def test_constant_field_exact(steps, seed):
    rng = np.random.default_rng(seed)
    x0, c = rng.standard_normal((2, 3, 5, 2))
    np.testing.assert_allclose(sampler.euler(lambda x, t: c, x0, steps), x0 + c,
                               rtol=1e-12, atol=1e-12)


@settings(max_examples=30)
@given(steps=st.integers(1, 40), a=st.floats(-3, 3), seed=st.integers(0, 2**32 - 1))
def test_linear_field_closed_form(steps, a, seed):
    # dx/dt = a x: the Euler recursion has the closed form (1 + a/S)^S x0, and it converges to
    # e^a x0
    x0 = np.random.default_rng(seed).standard_normal((4, 2))
    x1 = sampler.euler(lambda x, t: a * x, x0, steps)
    np.testing.assert_allclose(x1, (1 + a / steps) ** steps * x0, rtol=1e-10, atol=1e-12)


def test_linear_field_converges_to_ode_solution():
    x0 = np.array([[1.0, -2.0]])
    errs = [np.abs(sampler.euler(lambda x, t: -x, x0, s) - np.exp(-1) * x0).max()
            for s in (10, 20, 40)]
    assert errs[0] > errs[1] > errs[2]
    np.testing.assert_allclose(errs[0] / errs[1], 2.0, rtol=0.1)  # first-order method


def test_time_dependent_field_and_path():
    # dx/dt = t: Euler with t_k = k/S gives sum_k (k/S)(1/S) = (S - 1) / (2 S)
    S = 5
    path = sampler.euler(lambda x, t: np.full_like(x, t), np.zeros((1, 1)), S, return_path=True)
    assert path.shape == (S + 1, 1, 1)
    np.testing.assert_allclose(path[-1, 0, 0], (S - 1) / (2 * S), rtol=1e-14)
    seen = []
    sampler.euler(lambda x, t: seen.append(t) or x * 0, np.zeros((1, 1)), 4)
    assert seen == [0.0, 0.25, 0.5, 0.75] and all(type(t) is float for t in seen)


def test_plan_with_zero_field_returns_prior():
    eps = np.random.default_rng(0).standard_normal((3, 10, 2))
    s, g = np.array([0.5, 0.5]), np.array([-0.5, 0.2])
    x = sampler.plan(lambda x, t, gc, m: np.zeros_like(x), s, g, eps, sigma=0.3, steps=3)
    from bfref import canon, prior

    want = canon.decanonicalize(prior.bridge_from_noise([0, 0], canon.goal_canon(s, g), eps, 0.3),
                                s, g)
    np.testing.assert_allclose(x, want, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(x[:, 0], np.broadcast_to(s, (3, 2)), atol=1e-15)
    np.testing.assert_allclose(x[:, -1], np.broadcast_to(g, (3, 2)), atol=1e-15)


def test_plan_cfg_calls_both_branches_and_pins():
    from bfref.scene import Scene2D

    calls = []

    def field(x, t, gc, m):
        calls.append(m is None)
        return np.ones_like(x) * (0.0 if m is None else 1.0)

    sc = Scene2D(np.zeros((0, 3)), np.zeros((0, 5)))
    eps = np.zeros((2, 5, 2))
    x = sampler.plan(field, [0.0, 0.0], [1.0, 0.0], eps, sigma=0.1, steps=2, omega=2.0, scene=sc,
                     pin_endpoints=True, map_resolution=8)
    assert sorted(calls) == [False, False, True, True]
    # guided velocity = 0 + 2 (1 - 0) = 2 per axis over t in [0, 1]; pinned ends stay put
    inner = np.array([0.25, 0.5, 0.75])[:, None] * [1, 0] + 2.0
    np.testing.assert_allclose(x[:, 1:-1], np.broadcast_to(inner, (2, 3, 2)))
    np.testing.assert_array_equal(x[:, 0], [[0.0, 0.0]] * 2)
    np.testing.assert_array_equal(x[:, -1], [[1.0, 0.0]] * 2)


def test_plan_omega_without_scene_is_an_error():
    with pytest.raises(ValueError, match="omega"):
        sampler.plan(lambda *a: 0, [0, 0], [1, 0], np.zeros((1, 4, 2)), sigma=0.1, steps=1,
                     omega=1.0)


def test_plan_gaussian_prior_inpaints_endpoints():
    eps = np.random.default_rng(0).standard_normal((3, 10, 2))
    s, g = np.array([0.5, 0.5]), np.array([-0.5, 0.2])
    field = lambda x, t, gc, m: np.ones_like(x)  # noqa: E731
    x = sampler.plan(field, s, g, eps, sigma=0.3, steps=2, prior="gaussian", pin_endpoints=True)
    np.testing.assert_allclose(x[:, 0], np.broadcast_to(s, (3, 2)), atol=1e-15)
    np.testing.assert_allclose(x[:, -1], np.broadcast_to(g, (3, 2)), atol=1e-15)
    # interior waypoints start at eps (canonical frame) and move by the integrated field
    xc = sampler.plan(field, s, g, eps, sigma=0.3, steps=2, prior="gaussian", frame="canon")
    np.testing.assert_allclose(xc[:, 1:-1], eps[:, 1:-1] + 1.0, atol=1e-14)
    with pytest.raises(ValueError, match="prior must be"):
        sampler.plan(field, s, g, eps, sigma=0.3, steps=2, prior="uniform")
