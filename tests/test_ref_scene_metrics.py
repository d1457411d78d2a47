"""Scene geometry and metrics against independent computations."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bfref import metrics, se2
from bfref.scene import Scene2D, canonical_grid, sample_canonical_map

EMPTY = np.zeros((0, 3)), np.zeros((0, 5))


def box_outline(cx, cy, hw, hh, a, n=4000):
    """Dense points on a box boundary (world frame)."""
    u = np.linspace(-1, 1, n)
    local = np.concatenate([np.stack([u * hw, np.full(n, hh)], 1),
                            np.stack([u * hw, np.full(n, -hh)], 1),
                            np.stack([np.full(n, hw), u * hh], 1),
                            np.stack([np.full(n, -hw), u * hh], 1)])
    return se2.apply(a, [cx, cy], local)


@settings(max_examples=25)
@given(seed=st.integers(0, 2**32 - 1))
def test_box_signed_distance_against_dense_outline(seed):
    rng = np.random.default_rng(seed)
    box = np.array([*rng.uniform(-0.5, 0.5, 2), *rng.uniform(0.05, 0.3, 2), rng.uniform(-3, 3)])
    sc = Scene2D(np.zeros((0, 3)), box[None], workspace=[0, 0, 5, 5, 0])
    p = rng.uniform(-1, 1, (200, 2))
    outline = box_outline(*box)
    dist = np.linalg.norm(p[:, None] - outline[None], axis=-1).min(1)
    local = se2.rotate(-box[4], p - box[:2])
    inside = (np.abs(local[:, 0]) < box[2]) & (np.abs(local[:, 1]) < box[3])
    want = np.where(inside, -dist, dist)
    np.testing.assert_allclose(sc.signed_distance(p), want, atol=2e-4)  # outline spacing


def test_circle_and_workspace_signed_distance():
    sc = Scene2D([[0.5, 0.0, 0.2]], np.zeros((0, 5)))
    p = [[0.5, 0.0], [0.0, 0.0], [0.0, 0.95], [1.5, 0.0]]
    np.testing.assert_allclose(sc.signed_distance(p), [-0.2, 0.3, 0.05, -0.5])
    assert sc.occupied([0.0, 0.95], margin=0.1) and not sc.occupied([0.0, 0.95], margin=0.01)


@settings(max_examples=25)
@given(seed=st.integers(0, 2**32 - 1), theta=st.floats(-np.pi, np.pi), tx=st.floats(-10, 10),
       ty=st.floats(-10, 10))
def test_transformed_scene_moves_the_field(seed, theta, tx, ty):
    rng = np.random.default_rng(seed)
    sc = Scene2D(np.c_[rng.uniform(-1, 1, (4, 2)), rng.uniform(0.05, 0.2, 4)],
                 np.c_[rng.uniform(-1, 1, (3, 2)), rng.uniform(0.05, 0.2, (3, 2)),
                       rng.uniform(-3, 3, 3)])
    p = rng.uniform(-1.2, 1.2, (300, 2))
    moved = sc.transformed(theta, [tx, ty])
    np.testing.assert_allclose(moved.signed_distance(se2.apply(theta, [tx, ty], p)),
                               sc.signed_distance(p), atol=1e-12)


def test_scene_roundtrip_and_errors(tmp_path):
    sc = Scene2D([[0.1, 0.2, 0.1]], [[0.0, 0.0, 0.1, 0.2, 0.3]])
    sc.save(tmp_path / "s.json")
    assert Scene2D.load(tmp_path / "s.json") == sc
    (tmp_path / "bad.json").write_text(json.dumps({"circles": [], "walls": []}))
    with pytest.raises(ValueError, match="unknown scene keys"):
        Scene2D.load(tmp_path / "bad.json")
    with pytest.raises(ValueError, match="not found"):
        Scene2D.load(tmp_path / "missing.json")
    with pytest.raises(ValueError, match="circles must have shape"):
        Scene2D([[0.0, 0.0]], np.zeros((0, 5)))
    with pytest.raises(ValueError, match="radii"):
        Scene2D([[0.0, 0.0, -1.0]], np.zeros((0, 5)))


def test_canonical_grid_mirror_symmetric_and_centred():
    g = canonical_grid([0.0, 0.0], [1.0, 0.0], size=3.0, resolution=64)
    assert g.shape == (64, 64, 2)
    assert np.array_equal(g[::-1, :, 1], -g[:, :, 1])
    np.testing.assert_allclose(g[..., 0].mean(), 0.5, atol=1e-14)


def test_sample_canonical_map_reads_cell_centres_and_border():
    rng = np.random.default_rng(0)
    m = rng.standard_normal((3, 16, 16))
    g = canonical_grid([0.0, 0.0], [1.2, 0.0], size=2.0, resolution=16)
    np.testing.assert_allclose(sample_canonical_map(m, g, 1.2, size=2.0), m, atol=1e-12)
    far = sample_canonical_map(m[0], [[100.0, 100.0]], 1.2, size=2.0)
    np.testing.assert_allclose(far, [m[0, -1, -1]])


def test_metrics_simple_cases():
    sc = Scene2D([[0.0, 0.0, 0.2]], np.zeros((0, 5)))
    straight = np.linspace([-0.8, 0.5], [0.8, 0.5], 11)     # clear of the circle
    through = np.linspace([-0.8, 0.0], [0.8, 0.0], 11)      # through it
    m = metrics.evaluate(np.stack([straight, through]), sc)
    assert m.success and m.n_valid == 1 and m.valid_rate == 0.5
    np.testing.assert_array_equal(m.valid, [True, False])
    np.testing.assert_allclose(m.path_length, 1.6)
    assert np.isnan(m.diversity)
    # independent count of points in collision: dense points along `through` within r + margin
    xs = np.linspace(-0.8, 0.8, 10 * 6 + 1)
    want = 100 * (np.abs(xs) < 0.21).sum() / (2 * xs.size)
    np.testing.assert_allclose(m.collision_intensity, want)


def test_metrics_endpoint_check_and_gaps_between_waypoints():
    sc = Scene2D([[0.0, 0.0, 0.05]], np.zeros((0, 5)))
    # waypoints jump over the circle: only the in-segment checks catch it
    hop = np.array([[-0.5, 0.0], [0.5, 0.0]])
    assert metrics.evaluate(hop[None], sc, checks_per_segment=0).n_valid == 1
    assert metrics.evaluate(hop[None], sc, checks_per_segment=5).n_valid == 0
    path = np.linspace([-0.5, 0.5], [0.5, 0.5], 5)[None]
    assert metrics.evaluate(path, sc, start=[-0.5, 0.5], goal=[0.5, 0.5]).n_valid == 1
    assert metrics.evaluate(path, sc, start=[-0.5, 0.5], goal=[0.5, 0.6]).n_valid == 0


def test_diversity_equals_half_mean_pairwise_squared_distance():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((6, 9, 2))
    pair = np.mean([[((x[a] - x[b]) ** 2).sum() for b in range(6)] for a in range(6)]) / 2
    np.testing.assert_allclose(metrics.diversity(x), pair, rtol=1e-12)
    s = metrics.summarize([metrics.evaluate(x * 0.01, Scene2D(*EMPTY))] * 3)
    assert s.tasks == 3 and s.success_rate == 1.0
