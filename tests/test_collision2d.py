"""FCL checker vs the analytic bfref occupancy, and the FCL-backed path checks."""

from pathlib import Path

import numpy as np
import pytest

from bflightning.planar.collision2d import FCLChecker2D
from bflightning.scenes.planar.data import load_dataset
from bfref.metrics import dense_points
from bfref.scene import Scene2D

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures/data/pointmass2d-tiny"


def _near_boundary_points(scene: Scene2D, margin: float, rng, n: int) -> np.ndarray:
    """Points at distance ``margin + delta`` outside an obstacle's edge or the workspace wall,
    ``|delta|`` log-uniform in [1e-10, 1e-2] with a random sign."""
    out = []
    delta = lambda: rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(-10, -2)  # noqa: E731
    for _ in range(n):
        kind = rng.integers(3)
        if kind == 0 and len(scene.circles):
            cx, cy, r = scene.circles[rng.integers(len(scene.circles))]
            a = rng.uniform(0, 2 * np.pi)
            d = r + margin + delta()
            out.append([cx + d * np.cos(a), cy + d * np.sin(a)])
        elif kind == 1 and len(scene.boxes):
            cx, cy, hw, hh, ang = scene.boxes[rng.integers(len(scene.boxes))]
            side = rng.integers(4)
            if side < 2:  # +-x face, local y along the face (corners rounded by the margin)
                local = [(1 - 2 * side) * (hw + margin + delta()), rng.uniform(-hh, hh)]
            else:
                local = [rng.uniform(-hw, hw), (5 - 2 * side) * (hh + margin + delta())]
            c, s = np.cos(ang), np.sin(ang)
            out.append([cx + c * local[0] - s * local[1], cy + s * local[0] + c * local[1]])
        else:  # workspace wall, from the inside
            cx, cy, hw, hh, ang = scene.workspace
            t = rng.uniform(-1, 1)
            side = rng.integers(4)
            e = hw - margin + delta()
            local = [[e, t * hh], [-e, t * hh], [t * hw, e], [t * hw, -e]][side]
            c, s = np.cos(ang), np.sin(ang)
            out.append([cx + c * local[0] - s * local[1], cy + s * local[0] + c * local[1]])
    return np.array(out)


def _scenes():
    scenes = load_dataset(FIXTURE).scenes
    moved = scenes[0].transformed(0.7, [0.3, -2.0])  # rotated, moved workspace
    return scenes + [moved]


@pytest.mark.parametrize("margin", [0.01, 0.05])
def test_fcl_agrees_with_analytic_occupancy(margin):
    rng = np.random.default_rng([3, int(margin * 1000)])
    checked = disagreements_away = 0
    for scene in _scenes():
        cx, cy, hw, hh, _ = scene.workspace
        r = 1.3 * np.hypot(hw, hh)
        uniform = rng.uniform(-r, r, size=(3000, 2)) + [cx, cy]
        pts = np.concatenate([uniform, _near_boundary_points(scene, margin, rng, 1500)])
        fcl_occ = FCLChecker2D(scene, margin).occupied(pts)
        sd = scene.signed_distance(pts)
        away = np.abs(sd - margin) > 1e-9
        disagreements_away += int(np.sum(fcl_occ[away] != (sd[away] < margin)))
        checked += int(away.sum())
        # near-boundary points really probe the boundary: many within 1e-6 of it
        assert np.sum(np.abs(sd[3000:] - margin) < 1e-6) > 100
    assert checked > 20000
    assert disagreements_away == 0


def test_far_outside_points_are_occupied():
    scene = Scene2D(np.zeros((0, 3)), np.zeros((0, 5)))
    chk = FCLChecker2D(scene, 0.01)
    pts = np.array([[0.0, 0.0], [1e6, 0.0], [0.0, -5e3], [2.0, 2.0], [0.0, 0.989], [0.0, 0.991]])
    np.testing.assert_array_equal(chk.occupied(pts), [False, True, True, True, False, True])
    np.testing.assert_array_equal(chk.occupied(pts), scene.occupied(pts, 0.01))


def test_is_free_returns_python_bool():
    chk = FCLChecker2D(Scene2D([[0.0, 0.0, 0.2]], np.zeros((0, 5))), 0.01)
    assert type(chk.is_free(0.5, 0.5)) is bool and chk.is_free(0.5, 0.5)
    assert type(chk.is_free(0.0, 0.0)) is bool and not chk.is_free(0.0, 0.0)


def test_trajectories_free_matches_dense_analytic_check():
    scene = load_dataset(FIXTURE).scenes[1]
    rng = np.random.default_rng(5)
    x = np.cumsum(rng.normal(scale=0.03, size=(40, 16, 2)), axis=1) + rng.uniform(
        -0.8, 0.8, (40, 1, 2)
    )
    got = FCLChecker2D(scene, 0.01).trajectories_free(x, 4)
    sd = scene.signed_distance(dense_points(x, 4))
    expect = ~(sd < 0.01).any(axis=1)
    assert not (np.abs(sd - 0.01) < 1e-9).any()
    np.testing.assert_array_equal(got, expect)
    assert 0 < got.sum() < len(got)  # the test sees both outcomes


@pytest.mark.parametrize("margin", [0.0, -0.1, float("nan")])
def test_bad_margin(margin):
    with pytest.raises(ValueError, match="margin"):
        FCLChecker2D(Scene2D(np.zeros((0, 3)), np.zeros((0, 5))), margin)


def test_segment_free_agrees_with_dense_analytic_sampling():
    """Swept-disc (capsule) query vs the analytic signed distance at 1001 points per segment;
    segments whose sampled clearance is within 1e-4 of the margin are left out (sampling error
    and FCL's GJK tolerance)."""
    rng = np.random.default_rng(11)
    compared = 0
    for scene in _scenes()[:4] + [_scenes()[-1]]:
        chk = FCLChecker2D(scene, 0.01)
        cx, cy = scene.workspace[:2]
        a = rng.uniform(-1, 1, (250, 2)) + [cx, cy]
        b = a + rng.normal(scale=0.15, size=(250, 2))
        got = np.array([chk.segment_free(p, q) for p, q in zip(a, b, strict=True)])
        sd = scene.signed_distance(dense_points(np.stack([a, b], 1), 999)).min(axis=1)
        keep = np.abs(sd - 0.01) > 1e-4
        np.testing.assert_array_equal(got[keep], sd[keep] >= 0.01)
        compared += int(keep.sum())
        assert 0 < got.sum() < len(got)
    assert compared > 1200
    # a zero-length motion is a point query
    chk = FCLChecker2D(Scene2D([[0.0, 0.0, 0.2]], np.zeros((0, 5))), 0.01)
    assert chk.segment_free([0.5, 0.5], [0.5, 0.5]) and not chk.segment_free([0.1, 0.0], [0.1, 0.0])
    assert not chk.segment_free([-0.5, 0.0], [0.5, 0.0]) and chk.segment_free(
        [-0.5, 0.3], [0.5, 0.3]
    )
