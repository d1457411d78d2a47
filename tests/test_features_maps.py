"""The signed distance's gradient as map channels ("sdf_dx", "sdf_dy"): bfref against its torch
twin, against central differences of the "sdf" channel, exact SE(2) equivariance of the planes,
and the reflection augmentation of the training space (the mirror negates "sdf_dy")."""

import numpy as np
import pytest
import torch

from bflightning.training import PlanarSpace
from bflightning.training.spaces import Framed
from bflightning.twins import scene
from bfref.scene import Scene2D
from bfref.se2 import SE2

GRAD_CHANNELS = ("occupancy", "sdf", "sdf_dx", "sdf_dy")
SCENE = Scene2D(
    [[0.1, 0.2, 0.15], [-0.5, -0.3, 0.1], [0.55, -0.4, 0.12]],
    [[-0.2, 0.55, 0.1, 0.05, 0.3], [0.4, 0.3, 0.06, 0.12, -0.7]],
)
# every coordinate dyadic, so a quarter turn with a dyadic translation moves it exactly
DYADIC_SCENE = Scene2D(
    [[0.125, 0.25, 0.15625], [-0.5, -0.3125, 0.09375], [0.5625, -0.375, 0.125]],
    [[-0.1875, 0.5625, 0.09375, 0.046875, 0.3], [0.375, 0.3125, 0.0625, 0.125, -0.7]],
)
S, G = np.array([-0.8, -0.7]), np.array([0.75, 0.6])


def grad_map(sc, s, g, **kw):
    return scene.canonical_map(sc, torch.as_tensor(s), torch.as_tensor(g), channels=GRAD_CHANNELS,
                               **kw).numpy()


def test_torch_twin_matches_bfref():
    ref = SCENE.canonical_sdf_gradient(S, G)
    twin = scene.canonical_sdf_gradient(SCENE, torch.as_tensor(S), torch.as_tensor(G)).numpy()
    assert ref.shape == twin.shape == (64, 64, 2)
    # canonical-frame evaluation vs bfref's rotated world-frame gradient: rounding only
    np.testing.assert_allclose(twin, ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.hypot(ref[..., 0], ref[..., 1]), 1.0, atol=1e-12)  # unit


def test_default_channels_unchanged_and_new_planes_follow():
    m = grad_map(SCENE, S, G)
    default = scene.canonical_map(SCENE, torch.as_tensor(S), torch.as_tensor(G)).numpy()
    assert default.shape == (2, 64, 64)
    np.testing.assert_array_equal(m[:2], default)  # today's planes, bit for bit
    ref = SCENE.canonical_sdf_gradient(S, G)
    np.testing.assert_allclose(m[2], ref[..., 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(m[3], ref[..., 1], rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="channels"):
        scene.canonical_map(SCENE, torch.as_tensor(S), torch.as_tensor(G), channels=("sdf_dz",))


def test_gradient_planes_match_central_differences_of_the_sdf_plane():
    # an independent oracle: the sdf plane's central differences, on cells where the distance is
    # smooth (the analytic gradient at the 4 neighbours within 0.05 of the cell's: off medial
    # axes, obstacle boundaries of boxes and circle centres). There the difference is second
    # order, h^2 |sd'''| / 6 with h = 3/64, measured at most 0.009 on this scene: tolerance 0.01.
    m = grad_map(SCENE, S, G)
    sdf, g = m[1], m[2:]
    h = 3.0 / 64
    c = g[:, 1:-1, 1:-1]
    nbrs = (g[:, 1:-1, 2:], g[:, 1:-1, :-2], g[:, 2:, 1:-1], g[:, :-2, 1:-1])
    smooth = np.max([np.abs(n - c).max(0) for n in nbrs], axis=0) < 0.05
    assert smooth.mean() > 0.6  # the check covers most of the map
    dx = (sdf[1:-1, 2:] - sdf[1:-1, :-2]) / (2 * h)  # columns = canonical x
    dy = (sdf[2:, 1:-1] - sdf[:-2, 1:-1]) / (2 * h)  # rows = canonical y
    np.testing.assert_allclose(c[0][smooth], dx[smooth], rtol=0, atol=0.01)
    np.testing.assert_allclose(c[1][smooth], dy[smooth], rtol=0, atol=0.01)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_quarter_turn_gives_bit_identical_planes(k):
    Q = SE2.quarter_turn(k, np.array([0.375, -1.25]))
    sc = DYADIC_SCENE
    moved = sc.transformed(Q.theta, np.asarray(Q.translation))  # exact for a quarter turn
    s, g = np.array([-0.75, -0.625]), np.array([0.6875, 0.5])
    np.testing.assert_array_equal(grad_map(moved, Q.apply(s), Q.apply(g)), grad_map(sc, s, g))


def test_continuous_se2_planes_agree_to_rounding():
    rng = np.random.default_rng(3)
    for _ in range(3):
        T = SE2.from_angle(rng.uniform(-np.pi, np.pi), rng.uniform(-10, 10, 2))
        moved = SCENE.transformed(T.theta, T.translation)
        a, b = grad_map(SCENE, S, G), grad_map(moved, T.apply(S), T.apply(G))
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-9)


def test_reflection_augmentation_negates_sdf_dy():
    # oracle: the canonical map of the scene mirrored across the frame's x-axis (start at the
    # origin, goal on the x-axis: canonical frame = world frame) is the row-flipped map with the
    # gradient's y-component negated
    space = PlanarSpace(map_channels=GRAD_CHANNELS, reflect=True)
    s, g = np.array([0.0, 0.0]), np.array([0.8, 0.0])
    c = SCENE.circles * [1.0, -1.0, 1.0]
    b = SCENE.boxes.copy()
    b[:, 1], b[:, 4] = -b[:, 1], -b[:, 4]
    ws = SCENE.workspace.copy()
    ws[1], ws[4] = -ws[1], -ws[4]
    mirrored = grad_map(Scene2D(c, b, ws), s, g)
    maps = torch.as_tensor(np.stack([grad_map(SCENE, s, g)] * 8))
    x1 = torch.zeros(8, 1, 4, 2, dtype=torch.float64)
    ends = torch.zeros(8, 2, dtype=torch.float64)
    framed = Framed(x1, ends, ends, torch.ones(8, dtype=torch.float64))
    gen = torch.Generator().manual_seed(0)
    _, out = space.augment(framed, maps, generator=gen)
    flipped = [bool(torch.any(out[i] != maps[i])) for i in range(8)]
    assert any(flipped) and not all(flipped)
    for i in range(8):
        want = mirrored if flipped[i] else maps[i].numpy()
        np.testing.assert_allclose(out[i].numpy(), want, rtol=0, atol=1e-12)
