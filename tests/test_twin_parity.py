"""Numerical parity of every torch twin with bfref: float64 to ``F64`` (1e-12), then float32 to the
tolerances of tests/tolerances.py. Hypothesis draws shapes and seeds; no global seeds."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tolerances import (
    F32_COST_RTOL,
    F32_ELEMENTWISE,
    F32_MAP_READ,
    F32_PLAN,
    F32_TORCH_VS_BFREF,
    F64,
)

import bfref
from bflightning.evaluation.equivariance import TinyField, bfref_map_fn
from bflightning.twins import canon, cfg, coupling, flow, prior, sampler, scene, se2
from bfref.scene import Scene2D
from bfref.testing import assert_matches_reference

pytestmark = pytest.mark.usefixtures("one_torch_thread_module")


seeds = st.integers(0, 2**32 - 1)
batch = st.lists(st.integers(1, 3), min_size=0, max_size=2).map(tuple)
DTYPES = [(torch.float64, F64), (torch.float32, F32_ELEMENTWISE)]

SCENE = Scene2D(
    [[0.1, 0.2, 0.15], [-0.5, -0.3, 0.1], [0.55, -0.4, 0.12]],
    [[-0.2, 0.55, 0.1, 0.05, 0.3], [0.4, 0.3, 0.06, 0.12, -0.7]],
)


def T(a, dtype=torch.float64):
    return torch.as_tensor(np.asarray(a, dtype=np.float64)).to(dtype)


def close(got, want, tol, rtol=0.0):
    np.testing.assert_allclose(
        bfref.testing.to_numpy(got).astype(np.float64), np.asarray(want), atol=tol, rtol=rtol
    )


def task(rng, lead=()):
    s = rng.uniform(-1, 1, lead + (2,))
    g = s + rng.choice([-1, 1], lead + (2,)) * rng.uniform(0.2, 1.0, lead + (2,))
    return s, g


# -- se2 -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("dtype,tol", DTYPES)
@given(seed=seeds, lead=batch)
def test_se2(dtype, tol, seed, lead):
    rng = np.random.default_rng(seed)
    th = rng.uniform(-np.pi, np.pi, lead)
    p = rng.uniform(-10, 10, lead + (2,))
    tr = rng.uniform(-10, 10, (2,))
    close(se2.rotation(T(th, dtype)), bfref.se2.rotation(th), tol)
    close(se2.rotate(T(th, dtype), T(p, dtype)), bfref.se2.rotate(th, p), tol * 10)
    close(se2.apply(T(th, dtype), T(tr, dtype), T(p, dtype)), bfref.se2.apply(th, tr, p), tol * 10)
    A = bfref.se2.SE2.from_angle(float(rng.uniform(-3, 3)), tr)
    At = se2.SE2.from_bfref(A)
    close(At.apply(T(p, dtype)), A.apply(p), tol * 10)
    close(At.rotate(T(p, dtype)), A.rotate(p), tol * 10)
    B = bfref.se2.SE2.quarter_turn(int(rng.integers(4)), -tr)
    C = (At @ se2.SE2.from_bfref(B)).inverse()
    assert C.to_bfref() == (A @ B).inverse()  # same float arithmetic on Python floats
    assert se2.SE2.quarter_turn(3).to_bfref() == bfref.se2.SE2.quarter_turn(3)


# -- canon -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("dtype,tol", DTYPES)
@given(seed=seeds, lead=batch, m=st.lists(st.integers(1, 4), min_size=0, max_size=2).map(tuple))
def test_canon(dtype, tol, seed, lead, m):
    rng = np.random.default_rng(seed)
    s, g = task(rng, lead)
    p = rng.uniform(-5, 5, lead + m + (2,))
    ts, tg, tp = T(s, dtype), T(g, dtype), T(p, dtype)
    assert_matches_reference(
        lambda *a: canon.frame(ts, tg), bfref.canon.frame, s, g, atol=tol, rtol=0
    )
    close(canon.heading(ts, tg), bfref.canon.heading(s, g), tol)
    close(canon.goal_canon(ts, tg), bfref.canon.goal_canon(s, g), tol)
    for fn in ("canonicalize", "decanonicalize", "velocity_to_world", "velocity_to_canon"):
        close(getattr(canon, fn)(tp, ts, tg), getattr(bfref.canon, fn)(p, s, g), tol * 10)
    got = canon.canonicalize(tp, ts, tg)
    assert got.dtype == dtype and got.shape == tp.shape


def test_canon_bad_input_is_a_one_line_value_error():
    with pytest.raises(ValueError, match="closer than min_distance"):
        canon.frame(T([0.5, 0.5]), T([0.5, 0.5 + 1e-9]))
    with pytest.raises(ValueError, match="NaN"):
        canon.canonicalize(T([[np.nan, 0.0]]), T([0.0, 0.0]), T([1.0, 0.0]))
    with pytest.raises(ValueError, match="task batch shape"):
        canon.canonicalize(T(np.zeros((3, 2))), T(np.zeros((2, 2))), T(np.ones((2, 2))))


# -- prior -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("dtype,tol", DTYPES)
@given(seed=seeds, n=st.integers(2, 70), d=st.integers(1, 4), sigma=st.floats(0, 5), lead=batch)
def test_prior(dtype, tol, seed, n, d, sigma, lead):
    rng = np.random.default_rng(seed)
    s, g = rng.uniform(-10, 10, (2,) + lead + (d,))
    eps = rng.standard_normal(lead + (n, d))
    close(prior.bridge_gamma(n, dtype=dtype), bfref.prior.bridge_gamma(n), tol)
    close(
        prior.bridge_std(n, sigma, dtype=dtype), bfref.prior.bridge_std(n, sigma), tol * (1 + sigma)
    )
    close(
        prior.bridge_mean(T(s, dtype), T(g, dtype), n), bfref.prior.bridge_mean(s, g, n), tol * 10
    )
    x0 = prior.bridge_from_noise(T(s, dtype), T(g, dtype), T(eps, dtype), sigma)
    close(x0, bfref.prior.bridge_from_noise(s, g, eps, sigma), tol * 10 * (1 + sigma))
    # the bridge's endpoints are the task's, bit for bit, in every dtype
    assert x0.dtype == dtype
    assert torch.equal(x0[..., 0, :], T(s, dtype)) and torch.equal(x0[..., -1, :], T(g, dtype))


@given(seed=seeds, n=st.integers(2, 40), sigma=st.floats(0, 3))
def test_sample_bridge_draws_from_its_generator(seed, n, sigma):
    s, g = T([0.3, -1.0]), T([2.0, 1.5])
    x = prior.sample_bridge(s, g, n, sigma, torch.Generator().manual_seed(seed), size=(3, 2))
    eps = torch.randn(
        (3, 2, n, 2), generator=torch.Generator().manual_seed(seed), dtype=torch.float64
    )
    assert x.shape == (3, 2, n, 2)
    assert torch.equal(x, prior.bridge_from_noise(s, g, eps, sigma))
    assert torch.equal(x[..., 0, :], s.expand(3, 2, 2)) and torch.equal(
        x[..., -1, :], g.expand(3, 2, 2)
    )
    z = prior.sample_gaussian(
        n, 3, torch.Generator().manual_seed(seed), size=4, dtype=torch.float32
    )
    assert z.shape == (4, n, 3) and z.dtype == torch.float32


def test_bridge_variance_profile_monte_carlo():
    # independent oracle: the per-waypoint sample variance against sigma^2 gamma (1 - gamma)
    n, sigma, M = 9, 0.7, 100_000
    x = prior.sample_bridge(
        T([0.0, 0.0]), T([1.0, 1.0]), n, sigma, torch.Generator().manual_seed(7), size=M
    )
    gam = np.arange(n) / (n - 1)
    want = sigma**2 * gam * (1 - gam)
    np.testing.assert_allclose(
        x.var(dim=0).numpy(), np.stack([want, want], -1), rtol=0.03, atol=1e-15
    )


# -- flow and cfg ----------------------------------------------------------------------------------
@pytest.mark.parametrize("dtype,tol", DTYPES)
@given(seed=seeds, B=st.integers(1, 5), n=st.integers(2, 20), per_sample=st.booleans())
def test_flow_and_cfg(dtype, tol, seed, B, n, per_sample):
    rng = np.random.default_rng(seed)
    x0, x1 = rng.uniform(-5, 5, (2, B, n, 2))
    t = rng.uniform(0, 1, B) if per_sample else float(rng.uniform(0, 1))
    tt = T(t, dtype) if per_sample else t
    close(
        flow.interpolate(T(x0, dtype), T(x1, dtype), tt),
        bfref.flow.interpolate(x0, x1, t),
        tol * 10,
    )
    close(
        flow.target_velocity(T(x0, dtype), T(x1, dtype)),
        bfref.flow.target_velocity(x0, x1),
        tol * 10,
    )
    # endpoints of the straight path exactly
    assert torch.equal(flow.interpolate(T(x0, dtype), T(x1, dtype), 1.0), T(x1, dtype))
    assert torch.equal(flow.interpolate(T(x0, dtype), T(x1, dtype), 0.0), T(x0, dtype))
    om = float(rng.uniform(-1, 4))
    close(
        cfg.guided_velocity(T(x0, dtype), T(x1, dtype), om),
        bfref.cfg.guided_velocity(x0, x1, om),
        tol * 50,
    )
    with pytest.raises(ValueError, match="t must lie in"):
        flow.interpolate(T(x0, dtype), T(x1, dtype), 1.5)


# -- coupling --------------------------------------------------------------------------------------
@pytest.mark.parametrize("dtype,rtol", [(torch.float64, F64), (torch.float32, F32_COST_RTOL)])
@given(seed=seeds, B=st.integers(1, 12), n=st.integers(1, 16), groups=st.integers(1, 4))
def test_coupling(dtype, rtol, seed, B, n, groups):
    rng = np.random.default_rng(seed)
    x0, x1 = rng.uniform(-3, 3, (2, B, n, 2))
    a, b = T(x0, dtype), T(x1, dtype)
    C = bfref.coupling.cost_matrix(x0, x1)
    close(coupling.cost_matrix(a, b), C, rtol * C.max(), rtol)
    perm = coupling.ot_permutation(a, b)
    assert perm.dtype == torch.int64 and sorted(perm.tolist()) == list(range(B))
    # optimal *cost* equal to the reference's (the permutation itself may break ties differently)
    ref_perm = bfref.coupling.ot_permutation(x0, x1)
    np.testing.assert_allclose(
        C[np.arange(B), perm.numpy()].sum(),
        C[np.arange(B), ref_perm].sum(),
        rtol=rtol * B,
        atol=rtol * C.max() * B,
    )
    ctx = rng.integers(0, groups, B)
    cperm = coupling.context_ot_permutation(a, b, torch.as_tensor(ctx)).numpy()
    assert np.array_equal(ctx[cperm], ctx) and sorted(cperm.tolist()) == list(range(B))
    ref_c = bfref.coupling.context_ot_permutation(x0, x1, ctx)
    np.testing.assert_allclose(
        C[np.arange(B), cperm].sum(),
        C[np.arange(B), ref_c].sum(),
        rtol=rtol * B,
        atol=rtol * C.max() * B,
    )
    np.testing.assert_allclose(
        coupling.transport_cost(a, b, perm),
        bfref.coupling.transport_cost(x0, x1, perm.numpy()),
        rtol=rtol * 10,
    )


def test_ot_permutation_against_brute_force():
    # independent oracle: every permutation of 6 samples
    from itertools import permutations

    g = torch.Generator().manual_seed(3)
    a, b = (
        torch.randn(6, 4, 2, generator=g, dtype=torch.float64),
        torch.randn(6, 4, 2, generator=g, dtype=torch.float64),
    )
    C = coupling.cost_matrix(a, b).numpy()
    best = min(sum(C[i, p[i]] for i in range(6)) for p in permutations(range(6)))
    perm = coupling.ot_permutation(a, b).numpy()
    np.testing.assert_allclose(C[np.arange(6), perm].sum(), best, rtol=1e-14)


# -- scene -----------------------------------------------------------------------------------------
@settings(max_examples=30)
@given(seed=seeds, res=st.integers(1, 24), size=st.floats(0.5, 4.0))
def test_scene_maps(seed, res, size):
    rng = np.random.default_rng(seed)
    s, g = task(rng)
    p = rng.uniform(-1.5, 1.5, (5, 3, 2))
    close(scene.signed_distance(SCENE, T(p)), SCENE.signed_distance(p), F64)
    assert torch.equal(scene.occupied(SCENE, T(p), 0.05), torch.as_tensor(SCENE.occupied(p, 0.05)))
    kw = dict(size=size, resolution=res)
    close(scene.canonical_grid(T(s), T(g), **kw), bfref.scene.canonical_grid(s, g, **kw), F64)
    sdf = SCENE.canonical_signed_distance(s, g, **kw)
    close(scene.canonical_signed_distance(SCENE, T(s), T(g), **kw), sdf, F64)
    occ = scene.canonical_occupancy(SCENE, T(s), T(g), **kw).numpy()
    clear = np.abs(sdf) > 1e-9  # a cell centre within rounding of a boundary may go either way
    assert np.array_equal(occ[clear], SCENE.canonical_occupancy(s, g, **kw)[clear])
    m = scene.canonical_map(SCENE, T(s), T(g), **kw)
    close(m, bfref_map_fn(size=size, resolution=res)(SCENE, s, g), F64 if clear.all() else 1.0)
    assert m.shape == (2, res, res) and m.dtype == torch.float64
    assert torch.equal(scene.canonical_map(SCENE, T(s), T(g), channels=("sdf",), **kw)[0], m[1])


@pytest.mark.parametrize("dtype,tol", [(torch.float64, F64), (torch.float32, F32_MAP_READ)])
@given(
    seed=seeds,
    C=st.integers(1, 3),
    H=st.integers(1, 9),
    W=st.integers(1, 9),
    B=st.integers(1, 3),
    size=st.floats(0.5, 4.0),
)
def test_sample_canonical_map(dtype, tol, seed, C, H, W, B, size):
    rng = np.random.default_rng(seed)
    maps = rng.uniform(-1, 1, (B, C, H, W))
    d = rng.uniform(0.2, 2.0, B)
    pts = rng.uniform(-3, 3, (B, 4, 5, 2))  # inside and outside the window (border padding)
    want = np.stack(
        [bfref.scene.sample_canonical_map(maps[b], pts[b], d[b], size=size) for b in range(B)]
    )
    close(
        scene.sample_canonical_map(T(maps, dtype), T(pts, dtype), T(d, dtype), size=size), want, tol
    )
    close(
        scene.sample_canonical_map(T(maps[0], dtype), T(pts[0], dtype), float(d[0]), size=size),
        want[0],
        tol,
    )
    close(
        scene.sample_canonical_map(T(maps[0, 0], dtype), T(pts[0], dtype), float(d[0]), size=size),
        want[0, 0],
        tol,
    )


# -- sampler ---------------------------------------------------------------------------------------
@given(seed=seeds, steps=st.integers(1, 6), return_path=st.booleans())
def test_euler(seed, steps, return_path):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((2, 2))
    x0 = rng.standard_normal((3, 5, 2))
    ref = bfref.sampler.euler(lambda x, t: x @ A + t, x0, steps, return_path=return_path)
    got = sampler.euler(lambda x, t: x @ T(A) + t, T(x0), steps, return_path=return_path)
    close(got, ref, F64)


def test_euler_closed_form():
    # independent oracle: dx/dt = a (constant) integrates exactly to x0 + a
    a = torch.tensor([0.25, -2.0], dtype=torch.float64)
    x = sampler.euler(lambda x, t: a.expand_as(x), torch.zeros(4, 3, 2, dtype=torch.float64), 8)
    close(x, np.broadcast_to([0.25, -2.0], (4, 3, 2)), 1e-15)


def tiny(seed):
    return TinyField(generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("omega", [None, 0.0, 2.5])
@pytest.mark.parametrize("pin", [False, True])
@settings(max_examples=4)
@given(seed=seeds, B=st.integers(1, 3), K=st.integers(1, 3), steps=st.integers(1, 3))
def test_plan_matches_bfref_plan_on_the_same_weights(omega, pin, seed, B, K, steps):
    rng = np.random.default_rng(seed)
    s, g = task(rng, (B,))
    eps = rng.standard_normal((B, K, 16, 2))
    scenes = [SCENE.transformed(float(rng.uniform(-3, 3)), rng.uniform(-1, 1, 2)) for _ in range(B)]
    kw = dict(sigma=0.3, steps=steps, omega=omega, pin_endpoints=pin)
    ref_map = bfref_map_fn()
    ref64 = None
    for dtype, tol in [(torch.float64, F64), (torch.float32, F32_TORCH_VS_BFREF)]:
        f = TinyField(generator=torch.Generator().manual_seed(seed)).to(dtype).field
        got = sampler.plan(f, T(s), T(g), T(eps), scenes=scenes, dtype=dtype, **kw)
        got_canon = sampler.plan(
            f, T(s), T(g), T(eps), scenes=scenes, dtype=dtype, frame="canon", **kw
        )
        ref_f = sampler.bfref_field_from_torch(f, dtype=dtype)
        for b in range(B):
            want = bfref.sampler.plan(
                ref_f, s[b], g[b], eps[b], scene=scenes[b], map_fn=ref_map, **kw
            )
            want_c = bfref.sampler.plan(
                ref_f, s[b], g[b], eps[b], scene=scenes[b], map_fn=ref_map, frame="canon", **kw
            )
            close(got[b], want, tol * 10)
            close(got_canon[b], want_c, tol * 10)
        assert got.dtype == torch.float64 and got.shape == (B, K, 16, 2)
        if pin:  # a pinned start stays the start, bit for bit
            assert torch.equal(got[:, :, 0], T(s)[:, None].expand(B, K, 2))
        if dtype == torch.float32:  # the float32 field moves the plan by rounding only
            close(got, ref64, F32_PLAN)
        else:
            ref64 = got


def test_plan_without_scenes_and_with_paths():
    f = tiny(0).double().field
    rng = np.random.default_rng(0)
    s, g = task(rng, (2,))
    eps = rng.standard_normal((2, 3, 16, 2))
    path = sampler.plan(
        f, T(s), T(g), T(eps), sigma=0.2, steps=3, return_path=True, dtype=torch.float64
    )
    assert path.shape == (4, 2, 3, 16, 2)
    ref_f = sampler.bfref_field_from_torch(f, dtype=torch.float64)
    for b in range(2):
        close(
            path[:, b],
            bfref.sampler.plan(ref_f, s[b], g[b], eps[b], sigma=0.2, steps=3, return_path=True),
            F64,
        )
    # the prior: the path starts at the bridge sample of each task
    close(
        path[0],
        bfref.canon.decanonicalize(
            bfref.prior.bridge_from_noise(
                np.zeros((2, 1, 2)), bfref.canon.goal_canon(s, g)[:, None], eps, 0.2
            ),
            s,
            g,
        ),
        F64,
    )


def test_plan_runs_both_cfg_branches_as_one_call_and_maps_once():
    calls, maps_made = [], []
    base = tiny(1).double()

    def field(x, t, d, m, null_mask):
        calls.append((tuple(x.shape), tuple(m.shape), null_mask.tolist()))
        return base.field(x, t, d, m, null_mask)

    def map_fn(sc, st_, gl):
        maps_made.append(1)
        return scene.canonical_map(sc, st_, gl)

    rng = np.random.default_rng(2)
    s, g = task(rng, (3,))
    eps = rng.standard_normal((3, 2, 16, 2))
    sampler.plan(
        field,
        T(s),
        T(g),
        T(eps),
        sigma=0.3,
        steps=4,
        omega=1.5,
        scenes=[SCENE] * 3,
        map_fn=map_fn,
        dtype=torch.float64,
    )
    assert len(calls) == 4 and len(maps_made) == 3  # one call per step; one map per task
    assert all(c == ((6, 2, 16, 2), (6, 2, 64, 64), [False] * 3 + [True] * 3) for c in calls)


def test_plan_bad_input():
    f = tiny(0).field
    eps = torch.zeros(1, 2, 16, 2)
    with pytest.raises(ValueError, match="closer than min_distance"):
        sampler.plan(f, T([[0.1, 0.1]]), T([[0.1, 0.1]]), eps, sigma=0.1, steps=1)
    with pytest.raises(ValueError, match="needs scenes"):
        sampler.plan(f, T([[0.1, 0.1]]), T([[0.5, 0.1]]), eps, sigma=0.1, steps=1, omega=1.0)
    with pytest.raises(ValueError, match="NaN"):
        sampler.plan(f, T([[np.nan, 0.1]]), T([[0.5, 0.1]]), eps, sigma=0.1, steps=1)
    with pytest.raises(ValueError, match=r"eps must have shape"):
        sampler.plan(f, T([[0.0, 0.1]]), T([[0.5, 0.1]]), torch.zeros(2, 16, 2), sigma=0.1, steps=1)
    with pytest.raises(ValueError, match="list of B Scene2D"):
        sampler.plan(f, T([[0.0, 0.1]]), T([[0.5, 0.1]]), eps, sigma=0.1, steps=1, scenes=SCENE)
