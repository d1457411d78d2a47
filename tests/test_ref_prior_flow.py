"""Brownian-bridge prior and straight flow path (bfref.prior, bfref.flow)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bfref import flow, prior

coords = st.floats(-100, 100, allow_nan=False, allow_infinity=False)


@given(n=st.integers(2, 70), d=st.integers(1, 7), sigma=st.floats(0, 10),
       seed=st.integers(0, 2**32 - 1), s=st.lists(coords, min_size=7, max_size=7),
       g=st.lists(coords, min_size=7, max_size=7))
def test_bridge_endpoints_bit_exact(n, d, sigma, seed, s, g):
    start, goal = np.array(s[:d]), np.array(g[:d])
    x0 = prior.sample_bridge(start, goal, n, sigma, np.random.default_rng(seed), size=(3,))
    assert x0.shape == (3, n, d)
    assert np.array_equal(x0[:, 0], np.broadcast_to(start, (3, d)))
    assert np.array_equal(x0[:, -1], np.broadcast_to(goal, (3, d)))
    std = prior.bridge_std(n, sigma)
    assert std[0] == 0.0 and std[-1] == 0.0


def test_bridge_variance_profile_monte_carlo():
    n, sigma, M = 17, 0.7, 200_000
    rng = np.random.default_rng(12345)
    x0 = prior.sample_bridge(np.array([0.3, -1.0]), np.array([2.0, 1.5]), n, sigma, rng, size=M)
    gamma = np.arange(n) / (n - 1)
    want_var = sigma**2 * gamma * (1 - gamma)
    # independent check: per-waypoint sample variance against sigma^2 gamma (1 - gamma);
    # the standard error of a variance estimate is var * sqrt(2 / M) ~ 0.3% of var
    got_var = x0.var(axis=0)
    np.testing.assert_allclose(got_var, np.stack([want_var, want_var], -1), rtol=0.02, atol=1e-15)
    mean = x0.mean(axis=0)
    lin = (1 - gamma)[:, None] * np.array([0.3, -1.0]) + gamma[:, None] * np.array([2.0, 1.5])
    np.testing.assert_allclose(mean, lin, atol=5 * sigma / 2 / np.sqrt(M))


def test_bridge_from_noise_matches_mean_plus_scaled_noise():
    rng = np.random.default_rng(1)
    eps = rng.standard_normal((5, 9, 2))
    s, g = np.array([1.0, 2.0]), np.array([-3.0, 0.5])
    x0 = prior.bridge_from_noise(s, g, eps, 0.4)
    i = np.arange(9)[:, None]
    # second computation: waypoint by waypoint from the paper's formula
    want = s + (g - s) * i / 8 + 0.4 * np.sqrt(i / 8 * (1 - i / 8)) * eps
    np.testing.assert_allclose(x0, want, rtol=1e-13, atol=1e-13)


def test_sample_gaussian_shape_and_moments():
    x = prior.sample_gaussian(8, 3, np.random.default_rng(0), size=20000)
    assert x.shape == (20000, 8, 3)
    np.testing.assert_allclose(x.mean(), 0.0, atol=0.01)
    np.testing.assert_allclose(x.var(), 1.0, rtol=0.01)


@given(seed=st.integers(0, 2**32 - 1), b=st.integers(1, 5))
def test_interpolate_hits_endpoints_bit_exact(seed, b):
    rng = np.random.default_rng(seed)
    x0, x1 = rng.standard_normal((2, b, 6, 2)) * 10
    assert np.array_equal(flow.interpolate(x0, x1, 1.0), x1)
    assert np.array_equal(flow.interpolate(x0, x1, 0.0), x0)
    assert np.array_equal(flow.interpolate(x0, x1, np.ones(b)), x1)
    t = rng.uniform(size=b)
    xt = flow.interpolate(x0, x1, t)
    np.testing.assert_allclose(xt[0], x0[0] + t[0] * (x1[0] - x0[0]), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(flow.target_velocity(x0, x1), x1 - x0)


@settings(max_examples=20)
@given(seed=st.integers(0, 2**32 - 1))
def test_path_moves_at_target_velocity(seed):
    rng = np.random.default_rng(seed)
    x0, x1 = rng.standard_normal((2, 3, 5, 2))
    t, h = rng.uniform(0.1, 0.8), 1e-3
    fd = (flow.interpolate(x0, x1, t + h) - flow.interpolate(x0, x1, t)) / h
    np.testing.assert_allclose(fd, flow.target_velocity(x0, x1), rtol=1e-8, atol=1e-8)


def test_interpolate_rejects_bad_t():
    x = np.zeros((4, 3, 2))
    with pytest.raises(ValueError, match="t must lie in"):
        flow.interpolate(x, x, 1.5)
    with pytest.raises(ValueError, match="leading batch shape"):
        flow.interpolate(x, x, np.zeros(3))
