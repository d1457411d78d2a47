"""bflightning.twins.refine and bflightning.twins.scene.signed_distance_and_gradient against bfref:
float64
parity (tight), float32 parity (tests/tolerances.py), batching over tasks with scenes of different
sizes, exact endpoints, and SE(2) equivariance pathwise (quarter turns bit-exact, quarter turns
with dyadic translations, continuous motions)."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tolerances import F32_REFINE, F64, F64_EQUIVARIANCE

from bflightning.twins import refine as trefine
from bflightning.twins import scene as tscene
from bfref import canon
from bfref import refine as rrefine
from bfref.scene import Scene2D
from bfref.se2 import SE2
from bfref.testing import random_se2

pytestmark = pytest.mark.usefixtures("one_torch_thread_module")


SCENE = Scene2D(
    [[0.1, 0.2, 0.15], [-0.5, -0.3, 0.1], [0.55, -0.4, 0.12], [0.2, 0.3, 0.1]],
    [[-0.2, 0.55, 0.1, 0.05, 0.3], [0.4, 0.3, 0.06, 0.12, -0.7], [-0.3, 0.0, 0.08, 0.08, 1.0]],
)
SMALL = Scene2D([[0.0, 0.05, 0.2]], np.zeros((0, 5)))
# every coordinate dyadic, so a quarter turn (half sizes swapped) moves the scene exactly
DYADIC = Scene2D(
    [[0.125, 0.25, 0.15625], [-0.5, -0.3125, 0.09375], [0.5625, -0.375, 0.125]],
    [[-0.1875, 0.5625, 0.09375, 0.046875, 0.3], [0.375, 0.3125, 0.0625, 0.125, -0.7]],
)
S, G = np.array([-0.8, -0.6]), np.array([0.75, 0.6])


def candidates(n=24, k=5, seed=0, start=S, goal=G):
    s = np.linspace(0.0, 1.0, n)[:, None]
    base = (1 - s) * start + s * goal
    rng = np.random.default_rng(seed)
    return base[None] + np.sin(np.pi * s)[None] * rng.normal(0.0, 0.15, size=(k, 1, 2))


def exact_quarter_turn(sc: Scene2D, Q: SE2) -> Scene2D:
    """``sc`` turned by a quarter turn without rounding: a box of angle a turned by 90 degrees is
    the box of angle a with its half sizes swapped."""
    odd = abs(Q.sin) == 1.0

    def move(rows):
        out = np.array(rows, dtype=np.float64).reshape(-1, rows.shape[-1])
        out[:, :2] = Q.apply(out[:, :2])
        if out.shape[1] == 5 and odd:
            out[:, [2, 3]] = out[:, [3, 2]]
        return out

    return Scene2D(move(sc.circles), move(sc.boxes), move(sc.workspace[None])[0])


# -- signed distance and gradient ------------------------------------------------------------------
@pytest.mark.parametrize("dtype,atol", [(torch.float64, F64), (torch.float32, 1e-5)])
def test_signed_distance_and_gradient_matches_bfref(dtype, atol):
    p = np.random.default_rng(0).uniform(-1.2, 1.2, size=(3, 400, 2))
    want = SCENE.signed_distance_and_gradient(p)
    got = tscene.signed_distance_and_gradient(SCENE, torch.as_tensor(p).to(dtype))
    assert got.distance.dtype == dtype and got.gradient.shape == (3, 400, 2)
    np.testing.assert_allclose(got.distance.double().numpy(), want.distance, atol=atol)
    # the gradient is the nearest term's: equal except where rounding breaks a tie differently
    same = (np.abs(got.gradient.double().numpy() - want.gradient).max(axis=-1) < 1e-3)
    assert same.mean() > 0.99
    np.testing.assert_allclose(got.gradient.double().numpy()[same], want.gradient[same],
                               atol=atol * 10)


def test_padding_scenes_of_different_sizes_changes_nothing():
    p = torch.as_tensor(np.random.default_rng(1).uniform(-1, 1, size=(2, 300, 2)))
    empty = Scene2D(np.zeros((0, 3)), np.zeros((0, 5)))
    geometry = tscene.pad_scenes([SCENE, SMALL, empty], torch.float64, None)
    for b, sc in enumerate([SCENE, SMALL, empty]):
        sd, grad = tscene.padded_signed_distance(geometry.select(torch.tensor([b, b])), p)
        one = tscene.signed_distance_and_gradient(sc, p)
        assert torch.equal(sd, one.distance) and torch.equal(grad, one.gradient)
        np.testing.assert_allclose(sd.numpy(), sc.signed_distance(p.numpy()), atol=F64)


# -- refine: parity with bfref ---------------------------------------------------------------------
@pytest.mark.parametrize("penalty", ["sum", "nearest"])
def test_refine_cost_matches_bfref_in_float64(penalty):
    x = np.stack([candidates(seed=1), candidates(seed=2)])
    got = trefine.refine_cost(torch.as_tensor(x), [SCENE, SMALL], clearance=0.04, segment_points=2,
                              penalty=penalty)
    for b, sc in enumerate([SCENE, SMALL]):
        want = rrefine.refine_cost(x[b], sc, clearance=0.04, segment_points=2, penalty=penalty)
        np.testing.assert_allclose(got.cost[b].numpy(), want.cost, rtol=F64, atol=F64)
        np.testing.assert_allclose(got.gradient[b].numpy(), want.gradient, atol=F64)


@pytest.mark.parametrize(
    "kw",
    [
        {},
        {"segment_points": 1, "iterations": 25},
        {"segment_points": 2, "checks_per_segment": 3, "damping": 0.1, "clearance": 0.05},
        {"max_step": 0.01, "smooth_weight": 0.0},
        {"patience": None, "iterations": 40},
        {"patience": 1, "min_progress": 0.01},
        {"penalty": "nearest"},
        {"penalty": "nearest", "segment_points": 2, "checks_per_segment": 3},
    ],
)
def test_refine_matches_bfref_in_float64(kw):
    x = np.stack([candidates(k=6, seed=3), candidates(k=6, seed=4)])
    got = trefine.refine(torch.as_tensor(x), [SCENE, SMALL], **kw)
    assert got.trajectories.dtype == torch.float64
    for b, sc in enumerate([SCENE, SMALL]):
        want = rrefine.refine(x[b], sc, **kw)
        np.testing.assert_array_equal(got.valid[b].numpy(), want.valid)
        np.testing.assert_array_equal(got.iterations[b].numpy(), want.iterations)
        np.testing.assert_allclose(got.trajectories[b].numpy(), want.trajectories, atol=1e-11)
        np.testing.assert_allclose(got.cost[b].numpy(), want.cost, rtol=1e-9, atol=1e-12)
    assert bool(got.valid.any()) and bool((got.iterations > 0).any())


def test_refine_matches_bfref_in_float32():
    x = candidates(k=8, seed=5)
    want = rrefine.refine(x, SCENE, iterations=10)
    got = trefine.refine(torch.as_tensor(x[None]).float(), [SCENE], iterations=10)
    assert got.trajectories.dtype == torch.float32
    same = got.iterations[0].numpy() == want.iterations
    assert same.mean() >= 0.75  # a candidate may pass the check one step apart in float32
    np.testing.assert_allclose(got.trajectories[0].double().numpy()[same],
                               want.trajectories[same], atol=F32_REFINE)


def test_endpoints_are_bit_exact_in_both_dtypes():
    x = torch.as_tensor(np.stack([candidates(seed=6), candidates(seed=7)]))
    for dtype in (torch.float64, torch.float32):
        xd = x.to(dtype)
        out = trefine.refine(xd, [SCENE, SCENE], iterations=20)
        assert torch.equal(out.trajectories[:, :, [0, -1]], xd[:, :, [0, -1]])
        assert bool((out.iterations > 0).any())
    assert not bool((out.trajectories == x.float()).all())


def test_bad_input_raises():
    x = torch.as_tensor(candidates(k=2))[None]
    with pytest.raises(ValueError, match="one scene per task"):
        trefine.refine(x, [SCENE, SCENE])
    with pytest.raises(ValueError, match=r"\(B, K, N, 2\)"):
        trefine.refine(x[0], [SCENE])
    with pytest.raises(ValueError, match="max_step"):
        trefine.refine(x, [SCENE], max_step=-1.0)
    with pytest.raises(ValueError, match="patience"):
        trefine.refine(x, [SCENE], patience=-1)
    with pytest.raises(ValueError, match="Scene2D"):
        trefine.refine(x, ["scene.json"])


# -- refine: SE(2) ---------------------------------------------------------------------------------
def _refine_world(sc, x, dtype, **kw):
    return trefine.refine(torch.as_tensor(x)[None].to(dtype), [sc], **kw)


@pytest.mark.parametrize("k", [1, 2, 3])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_quarter_turn_bit_exact(k, dtype):
    """A quarter turn about the origin permutes and negates coordinates exactly, and every
    quantity of the step (distances, gradients, M^{-1}, the trust region) commutes with that bit
    for bit: the refined candidates are the exact quarter turns of the originals."""
    x = candidates(k=6, seed=8)
    Q = SE2.quarter_turn(k)
    a = _refine_world(DYADIC, x, dtype, iterations=12)
    b = _refine_world(exact_quarter_turn(DYADIC, Q), Q.apply(x), dtype, iterations=12)
    assert bool((a.iterations > 0).any())
    assert torch.equal(a.valid, b.valid) and torch.equal(a.iterations, b.iterations)
    turned = torch.as_tensor(Q.apply(a.trajectories.double().numpy())).to(dtype)
    assert torch.equal(b.trajectories, turned)


@settings(max_examples=6, deadline=None)
@given(k=st.integers(0, 3), d=st.tuples(st.integers(-40, 40), st.integers(-40, 40)))
def test_quarter_turn_with_dyadic_translation(k, d):
    """With a translation the sum ``R p + d`` rounds, so paths agree to rounding, not bit for bit;
    every decision (validity, steps taken) is the same."""
    x = candidates(k=6, seed=9)
    Q = SE2.quarter_turn(k, np.array(d) / 4)
    a = _refine_world(DYADIC, x, torch.float64, iterations=12)
    b = _refine_world(exact_quarter_turn(DYADIC, Q), Q.apply(x), torch.float64, iterations=12)
    assert torch.equal(a.valid, b.valid) and torch.equal(a.iterations, b.iterations)
    np.testing.assert_allclose(b.trajectories[0].numpy(), Q.apply(a.trajectories[0].numpy()),
                               atol=F64_EQUIVARIANCE)
    np.testing.assert_allclose(b.cost.numpy(), a.cost.numpy(), rtol=1e-9, atol=1e-12)


def test_continuous_motions_batched():
    """Several moved copies of one task in one batch: each refined copy is the moved
    refinement (candidates given in the canonical frame, decanonicalized per task)."""
    rng = np.random.default_rng(11)
    x_canon = canon.canonicalize(candidates(k=6, seed=10), S, G)
    motions = [random_se2(rng, max_translation=10.0) for _ in range(3)]
    scenes = [SCENE] + [SCENE.transformed(T.theta, T.translation) for T in motions]
    ends = [(S, G)] + [(T.apply(S), T.apply(G)) for T in motions]
    x = np.stack([canon.decanonicalize(x_canon, s, g) for s, g in ends])
    out = trefine.refine(torch.as_tensor(x), scenes, iterations=15)
    assert bool((out.iterations[0] > 0).any())
    for i, T in enumerate(motions, start=1):
        assert torch.equal(out.valid[i], out.valid[0])
        assert torch.equal(out.iterations[i], out.iterations[0])
        np.testing.assert_allclose(out.trajectories[i].numpy(),
                                   T.apply(out.trajectories[0].numpy()), atol=F64_EQUIVARIANCE)


@pytest.mark.parametrize("penalty", ["nearest", "sum"])
def test_per_segment_obstacle_lists_change_nothing(monkeypatch, penalty):
    """The exact culling of bflightning.twins.refine: lists rebuilt every iteration, every 8, or
    never
    culled (a reach beyond the workspace lists every obstacle) give the same bits with the
    nearest obstacle's hinge; with the sum, lists of other lengths only add exact zeros, which
    changes the summation order (rounding), never a decision."""
    x = torch.as_tensor(np.stack([candidates(k=6, seed=12), candidates(k=6, seed=13)]))
    runs = []
    for every in (1, 8, 10**6):
        monkeypatch.setattr(trefine, "REFRESH_EVERY", every)
        runs.append(trefine.refine(x, [SCENE, SMALL], iterations=25, penalty=penalty))
    assert bool((runs[0].iterations > 3).any())
    for other in runs[1:]:
        assert torch.equal(runs[0].valid, other.valid)
        assert torch.equal(runs[0].iterations, other.iterations)
        for a, b in zip(runs[0], other, strict=True):
            if penalty == "nearest":
                assert torch.equal(a, b)
            else:
                np.testing.assert_allclose(a.double().numpy(), b.double().numpy(), atol=1e-12)


# -- per-term distances (the "sum" penalty) --------------------------------------------------------
@pytest.mark.parametrize("dtype,atol", [(torch.float64, F64), (torch.float32, 1e-5)])
def test_term_distances_match_bfref_and_their_minimum_is_the_scene_distance(dtype, atol):
    p = np.random.default_rng(14).uniform(-1.2, 1.2, size=(2, 300, 2))
    want = SCENE.term_distances_and_gradients(p)
    assert want.distance.shape == (2, 300, 1 + 4 + 3)
    np.testing.assert_array_equal(want.distance.min(axis=-1), SCENE.signed_distance(p))
    got = tscene.term_distances_and_gradients(SCENE, torch.as_tensor(p).to(dtype))
    np.testing.assert_allclose(got.distance.double().numpy(), want.distance, atol=atol)
    np.testing.assert_allclose(got.gradient.double().numpy(), want.gradient, atol=atol * 10)


def test_sum_penalty_pushes_out_of_a_seam_where_the_nearest_one_stalls():
    """Two overlapping circles; a point in their seam, off the line of centres: the nearest
    obstacle's push points across the seam (into the other circle), the summed pushes point out
    of the union (away from the line of centres)."""
    seam = Scene2D([[-0.1, 0.0, 0.15], [0.1, 0.0, 0.15]], np.zeros((0, 5)))
    p = np.array([[0.0, 0.05]])
    terms = seam.term_distances_and_gradients(p)
    r = np.maximum(0.06 - terms.distance, 0.0)
    push = (r[..., None] * terms.gradient).sum(axis=-2)[0]
    nearest = seam.signed_distance_and_gradient(p).gradient[0]
    assert abs(nearest[0]) > 0.8  # across the seam
    assert push[1] > 0 and abs(push[0]) < 1e-12  # out of the union, perpendicular to the seam
