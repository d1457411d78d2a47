"""bfref.scene's analytic signed-distance gradient and bfref.refine: finite-difference oracles,
validity, endpoints, the banded metric, bad input, and SE(2) equivariance."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import solveh_banded

from bfref import canon, metrics
from bfref.refine import refine, refine_cost, smoothness_metric
from bfref.scene import Scene2D
from bfref.testing import assert_se2_equivariant

SCENE = Scene2D(
    [[0.1, 0.2, 0.15], [-0.5, -0.3, 0.1], [0.55, -0.4, 0.12], [0.2, 0.3, 0.1]],
    [[-0.2, 0.55, 0.1, 0.05, 0.3], [0.4, 0.3, 0.06, 0.12, -0.7], [-0.3, 0.0, 0.08, 0.08, 1.0]],
    [0.05, -0.02, 1.0, 0.9, 0.2],
)
S, G = np.array([-0.8, -0.6]), np.array([0.75, 0.6])


def _fd_gradient(f, p, h):
    e = np.eye(2) * h
    return np.stack([(f(p + e[k]) - f(p - e[k])) / (2 * h) for k in range(2)], axis=-1)


# -- Scene2D.signed_distance_and_gradient ----------------------------------------------------------
def test_gradient_matches_central_differences_away_from_kinks():
    rng = np.random.default_rng(0)
    p = rng.uniform(-1.1, 1.1, size=(4000, 2))
    sdg = SCENE.signed_distance_and_gradient(p)
    # an independent kink detector on the distance alone: central differences with h and h/4
    # agree to O(h^2) where the distance is smooth, and disagree at a kink (medial axes, corners
    # of the inside distance, obstacle ties, centres)
    fd = _fd_gradient(SCENE.signed_distance, p, 1e-5)
    fd4 = _fd_gradient(SCENE.signed_distance, p, 2.5e-6)
    smooth = np.abs(fd - fd4).max(axis=1) < 1e-7
    assert smooth.mean() > 0.95  # most points, inside and outside obstacles and the workspace
    assert (sdg.distance[smooth] < 0).sum() > 200  # the inside branches are exercised too
    np.testing.assert_allclose(sdg.gradient[smooth], fd[smooth], atol=1e-6)


def test_distance_is_signed_distance_bit_for_bit_and_gradient_is_a_unit_vector():
    p = np.random.default_rng(1).uniform(-1.2, 1.2, size=(7, 50, 2))
    sdg = SCENE.signed_distance_and_gradient(p)
    assert sdg.distance.shape == (7, 50) and sdg.gradient.shape == (7, 50, 2)
    assert np.array_equal(sdg.distance, SCENE.signed_distance(p))
    np.testing.assert_allclose(np.linalg.norm(sdg.gradient, axis=-1), 1.0, atol=1e-12)


def test_gradient_at_centres_and_on_an_empty_scene():
    sc = Scene2D([[0.25, 0.0, 0.2]], [[-0.5, 0.5, 0.1, 0.2, 0.0]])
    sdg = sc.signed_distance_and_gradient([[0.25, 0.0], [-0.5, 0.5]])
    np.testing.assert_array_equal(sdg.distance, [-0.2, -0.1])
    np.testing.assert_array_equal(sdg.gradient, [[1.0, 0.0], [1.0, 0.0]])
    empty = Scene2D(np.zeros((0, 3)), np.zeros((0, 5)))
    sdg = empty.signed_distance_and_gradient([[0.0, 0.9], [1.5, 0.0]])
    np.testing.assert_allclose(sdg.distance, [0.1, -0.5])
    np.testing.assert_allclose(sdg.gradient, [[0.0, -1.0], [-1.0, 0.0]], atol=1e-15)


@settings(max_examples=20, deadline=None)
@given(theta=st.floats(-np.pi, np.pi), t=st.tuples(st.floats(-5, 5), st.floats(-5, 5)))
def test_gradient_rotates_with_the_scene(theta, t):
    p = np.random.default_rng(2).uniform(-1, 1, size=(300, 2))
    moved = SCENE.transformed(theta, t)
    R = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    a = SCENE.signed_distance_and_gradient(p)
    b = moved.signed_distance_and_gradient(p @ R.T + np.asarray(t))
    np.testing.assert_allclose(b.distance, a.distance, atol=1e-12)
    same = np.abs(np.einsum("pi,ij,pj->p", b.gradient, R, a.gradient) - 1.0) < 1e-6
    assert same.mean() > 0.99  # all but ties on a medial axis, decided by rounding
    np.testing.assert_allclose(b.gradient[same], a.gradient[same] @ R.T, atol=1e-9)


# -- the objective ---------------------------------------------------------------------------------
def _line(n=24, k=3, seed=0):
    s = np.linspace(0.0, 1.0, n)[:, None]
    base = (1 - s) * S + s * G
    bump = np.sin(np.pi * s)
    rng = np.random.default_rng(seed)
    return base[None] + bump[None] * rng.normal(0.0, 0.15, size=(k, 1, 2))


def test_cost_gradient_matches_central_differences():
    x = _line(k=4, seed=3)
    out = refine_cost(x, SCENE, smooth_weight=0.7, clearance=0.05, segment_points=3)
    assert out.cost.shape == (4,) and out.gradient.shape == x.shape
    assert np.all(out.cost > 0)
    rng = np.random.default_rng(4)
    for _ in range(5):
        v = rng.standard_normal(x.shape)
        h = 1e-6
        f = lambda y: refine_cost(y, SCENE, smooth_weight=0.7, clearance=0.05,  # noqa: E731
                                  segment_points=3).cost
        fd = (f(x + h * v) - f(x - h * v)) / (2 * h)
        np.testing.assert_allclose((out.gradient * v).sum(axis=(1, 2)), fd, rtol=1e-5, atol=1e-8)


def test_smoothness_term_is_half_the_squared_second_differences():
    x = _line(k=2, seed=5)
    free = Scene2D(np.zeros((0, 3)), np.zeros((0, 5)), [0.0, 0.0, 5.0, 5.0, 0.0])
    want = 0.5 * 2.5 * (np.diff(x, n=2, axis=1) ** 2).sum(axis=(1, 2))
    np.testing.assert_allclose(refine_cost(x, free, smooth_weight=2.5).cost, want, rtol=1e-12)


def test_banded_metric_is_the_smoothness_hessian_plus_damping():
    n, w, lam = 9, 1.7, 0.3
    bands = smoothness_metric(n, w, lam)
    # the Hessian of w/2 ||D x||^2 on the interior waypoints, by differentiating the cost
    free = Scene2D(np.zeros((0, 3)), np.zeros((0, 5)), [0.0, 0.0, 50.0, 50.0, 0.0])
    H = np.zeros((n - 2, n - 2))
    for j in range(n - 2):
        e = np.zeros((1, n, 2))
        e[0, j + 1, 0] = 1.0
        H[:, j] = refine_cost(e, free, smooth_weight=w).gradient[0, 1:-1, 0]
    M = H + lam * np.eye(n - 2)
    v = np.random.default_rng(6).standard_normal((n - 2, 3))
    np.testing.assert_allclose(solveh_banded(bands, M @ v), v, atol=1e-12)


# -- refine ----------------------------------------------------------------------------------------
def test_a_line_through_obstacles_becomes_valid_with_exact_endpoints():
    x = _line(n=32, k=6, seed=7)
    before = metrics.evaluate(x, SCENE, start=S, goal=G)
    out = refine(x, SCENE, iterations=60)
    after = metrics.evaluate(out.trajectories, SCENE, start=S, goal=G)
    assert before.n_valid < 6 and after.n_valid > before.n_valid
    np.testing.assert_array_equal(out.valid, after.valid)  # bfref.metrics' validity
    assert np.array_equal(out.trajectories[:, [0, -1]], x[:, [0, -1]])
    assert np.all(out.iterations[before.valid] == 0)
    assert np.all(out.iterations[~before.valid] >= 1) and np.all(out.iterations <= 60)
    np.testing.assert_allclose(out.cost, refine_cost(out.trajectories, SCENE).cost)


def test_a_valid_candidate_is_returned_unchanged_and_invalid_ones_stop_at_the_budget():
    x = _line(n=32, k=6, seed=7)
    out = refine(x, SCENE, iterations=3)
    ok = metrics.evaluate(x, SCENE).valid
    assert np.array_equal(out.trajectories[ok], x[ok])
    assert np.all(out.iterations[~out.valid] == 3)
    zero = refine(x, SCENE, iterations=0)
    assert np.array_equal(zero.trajectories, x) and np.all(zero.iterations == 0)
    np.testing.assert_array_equal(zero.valid, ok)


def test_a_stalled_candidate_is_given_up_and_patience_none_runs_the_budget():
    # a line straight through the middle of a lone circle: the push is symmetric, the depth
    # cannot fall, so the candidate stalls; a second candidate off-centre slides out
    sc = Scene2D([[0.0, 0.0, 0.3]], np.zeros((0, 5)))
    s = np.linspace(0.0, 1.0, 33)[:, None]
    x = np.stack([(1 - s) * np.array([-0.8, 0.0]) + s * np.array([0.8, 0.0]),
                  (1 - s) * np.array([-0.8, 0.1]) + s * np.array([0.8, 0.1])])
    out = refine(x, sc, iterations=40, patience=3)
    assert not out.valid[0] and out.iterations[0] < 40
    assert out.valid[1]
    full = refine(x, sc, iterations=40, patience=None)
    assert full.iterations[0] == 40 and not full.valid[0]
    np.testing.assert_array_equal(full.trajectories[1], out.trajectories[1])


def test_validity_points_and_cost_points_may_differ():
    x = _line(n=32, k=4, seed=8)
    out = refine(x, SCENE, iterations=40, segment_points=1, checks_per_segment=7)
    m = metrics.evaluate(out.trajectories, SCENE, checks_per_segment=7)
    np.testing.assert_array_equal(out.valid, m.valid)


@pytest.mark.parametrize(
    "kw,match",
    [
        ({"iterations": -1}, "iterations"),
        ({"max_step": 0.0}, "max_step"),
        ({"clearance": -0.1}, "clearance"),
        ({"segment_points": 1.5}, "segment_points"),
        ({"smooth_weight": 0.0, "damping": 0.0}, "both be 0"),
        ({"margin": float("nan")}, "margin"),
        ({"patience": -1}, "patience"),
        ({"patience": 2.5}, "patience"),
        ({"min_progress": float("inf")}, "min_progress"),
    ],
)
def test_bad_options_raise(kw, match):
    with pytest.raises(ValueError, match=match):
        refine(_line(k=1), SCENE, **kw)


def test_bad_trajectories_raise():
    with pytest.raises(ValueError, match="trajectories"):
        refine(np.zeros((4, 2)), SCENE)
    with pytest.raises(ValueError, match="N >= 3"):
        refine(np.zeros((2, 2, 2)), SCENE)
    with pytest.raises(ValueError, match="NaN"):
        refine(np.full((1, 5, 2), np.nan), SCENE)


# -- SE(2) -----------------------------------------------------------------------------------------
def test_refine_commutes_with_rigid_motions():
    """Candidates given in the task's canonical frame and decanonicalized with the (moved) task:
    refining the moved candidates in the moved scene gives the moved refinement."""
    x_canon = canon.canonicalize(_line(n=24, k=5, seed=9), S, G)

    def plan_fn(sc, start, goal):
        return refine(canon.decanonicalize(x_canon, start, goal), sc, iterations=15).trajectories

    base = refine(canon.decanonicalize(x_canon, S, G), SCENE, iterations=15)
    assert np.any(base.iterations > 0)
    err = assert_se2_equivariant(plan_fn, SCENE, S, G, transforms=4, atol=1e-9,
                                 rng=np.random.default_rng(10))
    assert err < 1e-9
