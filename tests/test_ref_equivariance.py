"""Exact SE(2) equivariance of canonicalization, prior, canonical maps and the whole plan."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bfref import canon, fields, prior, sampler, se2
from bfref.scene import Scene2D
from bfref.se2 import SE2
from bfref.testing import assert_se2_equivariant

SCENE = Scene2D([[0.1, 0.2, 0.15], [-0.5, -0.3, 0.1], [0.55, -0.4, 0.12]],
                [[-0.2, 0.55, 0.1, 0.05, 0.3], [0.4, 0.3, 0.06, 0.12, -0.7]])

transforms = st.builds(lambda th, tx, ty: SE2.from_angle(th, [tx, ty]),
                       st.floats(-np.pi, np.pi), st.floats(-10, 10), st.floats(-10, 10))
dyadic = st.integers(-256, 256).map(lambda k: k / 256)


def moved(T: SE2, scene=SCENE):
    return scene.transformed(T.theta, T.translation)


@settings(max_examples=50)
@given(T=transforms, seed=st.integers(0, 2**32 - 1))
def test_canonical_coordinates_invariant(T, seed):
    rng = np.random.default_rng(seed)
    s, g = rng.uniform(-1, 1, (2, 2))
    x = rng.uniform(-1, 1, (7, 2))
    np.testing.assert_allclose(canon.canonicalize(T.apply(x), T.apply(s), T.apply(g)),
                               canon.canonicalize(x, s, g), atol=1e-12)
    np.testing.assert_allclose(canon.decanonicalize(canon.canonicalize(x, s, g), s, g), x, atol=1e-14)
    v = rng.standard_normal((7, 2))
    np.testing.assert_allclose(canon.velocity_to_world(v, T.apply(s), T.apply(g)),
                               T.rotate(canon.velocity_to_world(v, s, g)), atol=1e-13)
    np.testing.assert_allclose(canon.velocity_to_canon(canon.velocity_to_world(v, s, g), s, g), v,
                               atol=1e-14)
    np.testing.assert_allclose(canon.heading(s, g), np.arctan2(*(g - s)[::-1]), atol=1e-15)


@settings(max_examples=50)
@given(T=transforms, seed=st.integers(0, 2**32 - 1))
def test_prior_equivariant(T, seed):
    rng = np.random.default_rng(seed)
    s, g = rng.uniform(-1, 1, (2, 2))
    eps = rng.standard_normal((4, 12, 2))
    # Proposition 1: T(x0(eps)) = x0 of the moved task with rotated noise R eps
    np.testing.assert_allclose(prior.bridge_from_noise(T.apply(s), T.apply(g), T.rotate(eps), 0.4),
                               T.apply(prior.bridge_from_noise(s, g, eps, 0.4)), atol=1e-12)


@settings(max_examples=15, deadline=None)
@given(T=transforms, seed=st.integers(0, 2**32 - 1))
def test_canonical_occupancy_identical_under_se2(T, seed):
    rng = np.random.default_rng(seed)
    s, g = rng.uniform(-0.9, 0.9, (2, 2))
    if np.hypot(*(g - s)) < 0.3:
        g = -s
    m = SCENE.canonical_occupancy(s, g)
    m_moved = moved(T).canonical_occupancy(T.apply(s), T.apply(g))
    assert m.shape == (64, 64) and m.dtype == bool and 0 < m.mean() < 1
    np.testing.assert_array_equal(m_moved, m)
    np.testing.assert_allclose(moved(T).canonical_signed_distance(T.apply(s), T.apply(g)),
                               SCENE.canonical_signed_distance(s, g), atol=1e-12)


def test_canonical_map_is_sampled_in_the_task_frame():
    # Goal straight up from the start: canonical +x is world +y, canonical +y is world -x.
    s, g = np.array([0.0, -0.5]), np.array([0.0, 0.5])
    sc = Scene2D([[-0.5, 0.0, 0.1]], np.zeros((0, 5)))  # a circle to the left of the path
    m = sc.canonical_occupancy(s, g, size=2.0, resolution=40)
    grid = canon.decanonicalize(__import__("bfref").scene.canonical_grid(s, g, size=2.0, resolution=40), s, g)
    np.testing.assert_array_equal(m, sc.occupied(grid))
    # the circle lies at canonical (0.5, +0.5): upper half of the map, middle columns
    r, c = np.argwhere(m & (np.abs(grid[..., 0]) < 0.99) & (np.abs(grid[..., 1]) < 0.99)).mean(axis=0)
    assert r > 20 and 15 < c < 25


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), omega=st.sampled_from([None, 1.0, 2.5]))
def test_plan_equivariant_continuous(seed, omega):
    rng = np.random.default_rng(seed)
    f = fields.random_mlp_field(np.random.default_rng(seed + 1))
    eps = rng.standard_normal((5, 16, 2))
    s, g = np.array([-0.8, -0.7]), np.array([0.75, 0.6])

    def plan_fn(sc, start, goal):
        return sampler.plan(f, start, goal, eps, sigma=0.3, steps=3, omega=omega, scene=sc)

    err = assert_se2_equivariant(plan_fn, SCENE, s, g, transforms=4, rng=rng, atol=1e-9)
    assert err < 1e-9


def test_field_really_reads_the_map():
    # otherwise the equivariance test above would not exercise the map path
    f = fields.random_mlp_field(np.random.default_rng(0))
    eps = np.random.default_rng(1).standard_normal((2, 16, 2))
    s, g = np.array([-0.8, -0.7]), np.array([0.75, 0.6])
    a = sampler.plan(f, s, g, eps, sigma=0.3, steps=3, scene=SCENE)
    b = sampler.plan(f, s, g, eps, sigma=0.3, steps=3, scene=Scene2D(np.zeros((0, 3)), np.zeros((0, 5))))
    assert np.abs(a - b).max() > 1e-3


@pytest.mark.parametrize("k", [1, 2, 3])
@settings(max_examples=10, deadline=None)
@given(s=st.tuples(dyadic, dyadic), g=st.tuples(dyadic, dyadic), seed=st.integers(0, 2**32 - 1),
       d=st.tuples(st.integers(-8, 8), st.integers(-8, 8)))
def test_quarter_turn_bit_exact(k, s, g, seed, d):
    s, g = np.array(s), np.array(g)
    if np.hypot(*(g - s)) < 0.25:
        g = np.array([0.75, 0.5]) if np.hypot(*(s - [0.75, 0.5])) > 0.5 else np.array([-0.75, -0.5])
    T = SE2.quarter_turn(k, np.array(d) / 4)
    x = np.random.default_rng(seed).integers(-256, 257, (3, 8, 2)) / 256  # dyadic points
    Ts, Tg = T.apply(s), T.apply(g)
    # canonical inputs are bit-identical ...
    assert np.array_equal(canon.canonicalize(T.apply(x), Ts, Tg), canon.canonicalize(x, s, g))
    assert np.array_equal(canon.goal_canon(Ts, Tg), canon.goal_canon(s, g))
    sc_moved = SCENE.transformed(T.theta, T.translation)
    assert np.array_equal(sc_moved.canonical_occupancy(Ts, Tg), SCENE.canonical_occupancy(s, g))
    # ... so the canonical plan is bit-identical, and the world plan is its exact quarter turn
    f = fields.random_mlp_field(np.random.default_rng(seed))
    eps = np.random.default_rng(seed + 7).standard_normal((2, 16, 2))
    kw = dict(sigma=0.3, steps=2, omega=1.5)
    a = sampler.plan(f, s, g, eps, scene=SCENE, **kw)
    b = sampler.plan(f, Ts, Tg, eps, scene=sc_moved, **kw)
    a_canon = sampler.plan(f, s, g, eps, scene=SCENE, frame="canon", **kw)
    b_canon = sampler.plan(f, Ts, Tg, eps, scene=sc_moved, frame="canon", **kw)
    assert np.array_equal(b_canon, a_canon)
    T0 = SE2.quarter_turn(k)
    c = sampler.plan(f, T0.apply(s), T0.apply(g), eps, scene=SCENE.transformed(T0.theta, [0, 0]), **kw)
    assert np.array_equal(c, T0.apply(a))
    # with a translation the world output is rounded once more ((R x + s) + d vs R x + (s + d)):
    # equal up to a few rounding errors of the largest coordinate
    want = T.apply(a)
    np.testing.assert_allclose(b, want, rtol=0, atol=4 * np.finfo(float).eps * np.abs(want).max())


def test_se2_helpers_compose_and_invert():
    rng = np.random.default_rng(0)
    A = SE2.from_angle(0.3, [1.0, -2.0])
    B = SE2.from_angle(-1.1, [0.5, 4.0])
    p = rng.standard_normal((6, 2))
    np.testing.assert_allclose((A @ B).apply(p), A.apply(B.apply(p)), atol=1e-13)
    np.testing.assert_allclose(A.inverse().apply(A.apply(p)), p, atol=1e-13)
    np.testing.assert_allclose(se2.apply(0.3, [1.0, -2.0], p), A.apply(p), atol=1e-15)
    np.testing.assert_allclose(se2.rotation(0.3) @ p[0], se2.rotate(0.3, p[0]), atol=1e-15)
    Q = SE2.quarter_turn(1)
    assert np.array_equal(Q.apply([[1.0, 2.0]]), [[-2.0, 1.0]])
