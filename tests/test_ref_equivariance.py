"""Exact SE(2) equivariance of canonicalization, prior, canonical maps and the whole plan.

What holds bit for bit (quarter turns, dyadic coordinates):

- canonical coordinates and the canonical goal of a quarter-turned task, with or without a dyadic
  translation (the frame's cosine and sine are permuted and negated exactly);
- the canonical signed distance, occupancy map and hence the canonical and world plans of a
  quarter turn about the origin (``Scene2D.transformed`` applies quarter turns exactly, so every
  number the moved scene computes is a permuted or negated copy of the original's);
- with a translation as well, the moved scene's obstacle centres and the map's world points are
  rounded once more, so the canonical signed distance agrees to a few ulp only, and a map cell can
  differ only where its centre lies within that rounding of an obstacle boundary; when the maps
  agree (every example tried so far), the canonical plans are bit-identical.
"""

import numpy as np
import pytest
from hypothesis import event, example, given, settings
from hypothesis import strategies as st

from bfref import canon, fields, prior, sampler, se2
from bfref.scene import Scene2D, canonical_grid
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
    np.testing.assert_allclose(canon.decanonicalize(canon.canonicalize(x, s, g), s, g), x,
                               atol=1e-14)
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
    sd = SCENE.canonical_signed_distance(s, g)
    np.testing.assert_allclose(moved(T).canonical_signed_distance(T.apply(s), T.apply(g)), sd,
                               atol=1e-12)
    # a cell can only flip where its centre is within rounding of a boundary
    np.testing.assert_array_equal(m_moved[np.abs(sd) > 1e-12], m[np.abs(sd) > 1e-12])
    event(f"maps identical: {np.array_equal(m_moved, m)}")


def test_canonical_map_is_sampled_in_the_task_frame():
    # Goal straight up from the start: canonical +x is world +y, canonical +y is world -x.
    s, g = np.array([0.0, -0.5]), np.array([0.0, 0.5])
    sc = Scene2D([[-0.5, 0.0, 0.1]], np.zeros((0, 5)))  # a circle to the left of the path
    m = sc.canonical_occupancy(s, g, size=2.0, resolution=40)
    grid = canon.decanonicalize(canonical_grid(s, g, size=2.0, resolution=40), s, g)
    np.testing.assert_array_equal(m, sc.occupied(grid))
    # the circle lies at canonical (0.5, +0.5): upper half of the map, middle columns
    inner = (np.abs(grid[..., 0]) < 0.99) & (np.abs(grid[..., 1]) < 0.99)
    r, c = np.argwhere(m & inner).mean(axis=0)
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
    empty = Scene2D(np.zeros((0, 3)), np.zeros((0, 5)))
    b = sampler.plan(f, s, g, eps, sigma=0.3, steps=3, scene=empty)
    assert np.abs(a - b).max() > 1e-3


#: hypothesis's find on b70044d: pi as a float rotated the scene with sin = 1.2e-16, and two cells
#: centred exactly on the workspace boundary (signed distance 0) flipped
FOUND_K2 = dict(s=(0.0, 0.0), g=(0.0, 92 / 256), seed=0, d=(0, 0))


@pytest.mark.parametrize("k", [1, 2, 3])
@settings(max_examples=10, deadline=None)
@given(s=st.tuples(dyadic, dyadic), g=st.tuples(dyadic, dyadic), seed=st.integers(0, 2**32 - 1),
       d=st.tuples(st.integers(-8, 8), st.integers(-8, 8)))
@example(**FOUND_K2)
@example(s=(0.0, 0.0), g=(0.0, 92 / 256), seed=0, d=(3, -5))
def test_quarter_turn_bit_exact(k, s, g, seed, d):
    s, g = np.array(s), np.array(g)
    if np.hypot(*(g - s)) < 0.25:
        g = np.array([0.75, 0.5]) if np.hypot(*(s - [0.75, 0.5])) > 0.5 else np.array([-0.75, -0.5])
    T = SE2.quarter_turn(k, np.array(d) / 4)
    T0 = SE2.quarter_turn(k)
    assert T.quarter == k and se2.quarter_turns(T.theta) == k
    x = np.random.default_rng(seed).integers(-256, 257, (3, 8, 2)) / 256  # dyadic points
    Ts, Tg = T.apply(s), T.apply(g)
    # canonical inputs are bit-identical, with the translation too ...
    assert np.array_equal(canon.canonicalize(T.apply(x), Ts, Tg), canon.canonicalize(x, s, g))
    assert np.array_equal(canon.goal_canon(Ts, Tg), canon.goal_canon(s, g))
    # ... the canonical map of a quarter turn about the origin is bit-identical ...
    sc0 = moved(T0)
    sd = SCENE.canonical_signed_distance(s, g)
    assert np.array_equal(sc0.canonical_signed_distance(T0.apply(s), T0.apply(g)), sd)
    assert np.array_equal(sc0.canonical_occupancy(T0.apply(s), T0.apply(g)),
                          SCENE.canonical_occupancy(s, g))
    # ... and with a translation it differs at most where a cell centre is within rounding of a
    # boundary (SCENE's coordinates are not dyadic, so the moved scene is rounded)
    sc_moved = moved(T)
    sd_moved = sc_moved.canonical_signed_distance(Ts, Tg)
    np.testing.assert_allclose(sd_moved, sd, rtol=0, atol=1e-14)
    same_map = np.array_equal(sd_moved < 0, sd < 0)
    assert same_map or np.all(np.abs(sd[(sd_moved < 0) != (sd < 0)]) < 1e-14)
    event(f"translated map identical: {same_map}")
    # the canonical plan is bit-identical, and the world plan of T0 is the exact quarter turn
    f = fields.random_mlp_field(np.random.default_rng(seed))
    eps = np.random.default_rng(seed + 7).standard_normal((2, 16, 2))
    kw = dict(sigma=0.3, steps=2, omega=1.5)
    a = sampler.plan(f, s, g, eps, scene=SCENE, **kw)
    a_canon = sampler.plan(f, s, g, eps, scene=SCENE, frame="canon", **kw)
    c = sampler.plan(f, T0.apply(s), T0.apply(g), eps, scene=sc0, **kw)
    c_canon = sampler.plan(f, T0.apply(s), T0.apply(g), eps, scene=sc0, frame="canon", **kw)
    assert np.array_equal(c_canon, a_canon)
    assert np.array_equal(c, T0.apply(a))
    if same_map:
        b = sampler.plan(f, Ts, Tg, eps, scene=sc_moved, **kw)
        b_canon = sampler.plan(f, Ts, Tg, eps, scene=sc_moved, frame="canon", **kw)
        assert np.array_equal(b_canon, a_canon)
        # the world output is rounded once more ((R x + s) + d vs R x + (s + d)): equal up to a
        # few rounding errors of the largest coordinate
        want = T.apply(a)
        atol = 4 * np.finfo(float).eps * np.abs(want).max()
        np.testing.assert_allclose(b, want, rtol=0, atol=atol)


def test_found_half_turn_example_is_bit_exact():
    """Regression: k=2, s=(0, 0), g=(0, 92/256), d=(0, 0) failed on b70044d (2 map cells on the
    workspace boundary flipped because the scene was turned by the float pi)."""
    s, g = np.array(FOUND_K2["s"]), np.array(FOUND_K2["g"])
    T = SE2.quarter_turn(2)
    m = SCENE.canonical_occupancy(s, g)
    sd = SCENE.canonical_signed_distance(s, g)
    assert np.sum(sd == 0.0) >= 2  # the example's point: cell centres exactly on a boundary
    turned = SCENE.transformed(T.theta, T.translation)
    assert np.array_equal(turned.canonical_signed_distance(T.apply(s), T.apply(g)), sd)
    assert np.array_equal(turned.canonical_occupancy(T.apply(s), T.apply(g)), m)
    # the angle np.pi itself is the same exact half turn
    assert SCENE.transformed(np.pi, [0.0, 0.0]) == turned


def test_quarter_turn_angles_are_exact():
    assert [se2.quarter_turns(a) for a in (0.0, np.pi / 2, np.pi, -np.pi / 2, -np.pi, 2 * np.pi,
                                           1.5 * np.pi, 1.0, np.pi / 2 + 1e-15)] == [
        0, 1, 2, 3, 2, 0, 3, None, None]
    np.testing.assert_array_equal(se2.rotation(np.pi), [[-1.0, 0.0], [0.0, -1.0]])
    np.testing.assert_array_equal(se2.rotate([np.pi / 2, 0.3], [[1.0, 2.0], [1.0, 0.0]]),
                                  [[-2.0, 1.0], [np.cos(0.3), np.sin(0.3)]])
    for k in range(-5, 6):
        Q = SE2.quarter_turn(k)
        assert Q.quarter == k % 4 and SE2.from_angle(Q.theta) == Q
        assert (Q @ SE2.quarter_turn(1)).quarter == (k + 1) % 4 and Q.inverse().quarter == -k % 4
    assert SE2.from_angle(0.3).quarter is None
    # a box turned by a quarter turn keeps its angle and swaps its half sizes (the same box)
    sc = Scene2D(np.zeros((0, 3)), [[0.25, 0.5, 0.1, 0.2, 0.3]])
    np.testing.assert_array_equal(sc.transformed(np.pi / 2, [1.0, 0.0]).boxes,
                                  [[0.5, 0.25, 0.2, 0.1, 0.3]])
    with pytest.raises(ValueError, match="k must be an integer"):
        SE2.quarter_turn(1.5)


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
