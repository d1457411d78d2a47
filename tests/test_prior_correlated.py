"""Correlated bridge priors ("walk", "smooth"): exact ends, the per-waypoint variance of Eq. (1)
from the factor itself (not Monte Carlo), the pinned walk's covariance against the Brownian
bridge's closed form, torch/bfref parity, SE(2) equivariance of the sample map, and the planner /
training-module option (saved in the planner file, old files load with the default)."""

from pathlib import Path

import numpy as np
import pytest
import torch
from make_modules import build_planar, tiny_planar_data

import bfref.prior
from bflightning import planners
from bflightning.planners import FlowSettings
from bflightning.planners.flow import prior_from_noise
from bflightning.training import FlowMatchingModule
from bflightning.twins import prior as tprior

ROOT = Path(__file__).resolve().parents[1]
NET = dict(base_width=8, map_features=4, map_width=8, cond_dim=16)
CORRELATED = ("walk", "smooth")
SIZES = (2, 3, 8, 64, 129)


def _rot(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


@pytest.mark.parametrize("correlation", bfref.prior.CORRELATIONS)
@pytest.mark.parametrize("n", SIZES)
def test_factor_rows_have_the_bridge_variance(correlation, n):
    L = bfref.prior.bridge_noise_factor(n, correlation, 0.1)
    gamma = bfref.prior.bridge_gamma(n)
    assert L.shape == (n, n) and not L.flags.writeable
    np.testing.assert_allclose((L @ L.T).diagonal(), gamma * (1.0 - gamma), rtol=0, atol=1e-12)
    assert np.all(L[0] == 0.0) and np.all(L[-1] == 0.0)


@pytest.mark.parametrize("n", SIZES)
def test_walk_covariance_is_the_brownian_bridge_kernel(n):
    # independent oracle: Cov(B_s, B_t) = min(s, t) - s t for the Brownian bridge on [0, 1]
    g = bfref.prior.bridge_gamma(n)
    L = bfref.prior.bridge_noise_factor(n, "walk")
    np.testing.assert_allclose(L @ L.T, np.minimum.outer(g, g) - np.outer(g, g), rtol=0,
                               atol=1e-12)


@pytest.mark.parametrize("length", [0.05, 0.1, 0.3])
def test_smooth_covariance_is_the_squared_exponential_bridge(length):
    n = 64
    g = bfref.prior.bridge_gamma(n)
    s = np.sqrt(g * (1.0 - g))
    R = np.exp(-np.subtract.outer(g, g) ** 2 / (2.0 * length**2))
    L = bfref.prior.bridge_noise_factor(n, "smooth", length)
    # equal up to the Cholesky jitter (1e-8 on the unit diagonal)
    np.testing.assert_allclose(L @ L.T, s[:, None] * R * s[None, :], rtol=0, atol=1e-6)
    # neighbours are correlated: smooth samples, unlike Eq. (1)'s
    rho = (L @ L.T)[31, 32] / (s[31] * s[32])
    assert rho > 0.95


def test_default_is_equation_1_bit_for_bit():
    rng = np.random.default_rng(3)
    s, g, eps = rng.standard_normal(2), rng.standard_normal(2), rng.standard_normal((5, 16, 2))
    old = bfref.prior.bridge_mean(s, g, 16) + bfref.prior.bridge_std(16, 0.4)[:, None] * eps
    assert np.array_equal(bfref.prior.bridge_from_noise(s, g, eps, 0.4), old)
    assert np.array_equal(bfref.prior.bridge_from_noise(s, g, eps, 0.4, "independent", 0.3), old)
    te = torch.tensor(eps)
    t_old = tprior.bridge_mean(torch.tensor(s), torch.tensor(g), 16) + tprior.bridge_std(
        16, 0.4)[:, None] * te
    assert torch.equal(tprior.bridge_from_noise(torch.tensor(s), torch.tensor(g), te, 0.4), t_old)


@pytest.mark.parametrize("correlation", CORRELATED)
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_ends_are_exact(correlation, dtype):
    rng = np.random.default_rng(1)
    s, g = rng.standard_normal((4, 1, 2)) * 3, rng.standard_normal((4, 1, 2)) * 3
    eps = rng.standard_normal((4, 7, 33, 2)) * 5
    x = bfref.prior.bridge_from_noise(s, g, eps, 0.7, correlation, 0.2)
    assert np.array_equal(x[..., 0, :], np.broadcast_to(s, x[..., 0, :].shape))
    assert np.array_equal(x[..., -1, :], np.broadcast_to(g, x[..., -1, :].shape))
    ts, tg = torch.tensor(s, dtype=dtype), torch.tensor(g, dtype=dtype)
    xt = tprior.bridge_from_noise(ts, tg, torch.tensor(eps, dtype=dtype), 0.7, correlation, 0.2)
    assert torch.equal(xt[..., 0, :], ts.expand_as(xt[..., 0, :]))
    assert torch.equal(xt[..., -1, :], tg.expand_as(xt[..., -1, :]))


@pytest.mark.parametrize("correlation", bfref.prior.CORRELATIONS)
def test_torch_twin_matches_reference(correlation):
    rng = np.random.default_rng(2)
    s, g, eps = rng.standard_normal((3, 1, 2)), rng.standard_normal((3, 1, 2)), \
        rng.standard_normal((3, 5, 64, 2))
    want = bfref.prior.bridge_from_noise(s, g, eps, 0.5, correlation, 0.15)
    got = tprior.bridge_from_noise(torch.tensor(s), torch.tensor(g), torch.tensor(eps), 0.5,
                                   correlation, 0.15)
    np.testing.assert_allclose(got.numpy(), want, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tprior.bridge_noise_factor(64, correlation, 0.15).numpy(),
                               bfref.prior.bridge_noise_factor(64, correlation, 0.15), rtol=0,
                               atol=1e-12)
    got32 = tprior.bridge_from_noise(torch.tensor(s, dtype=torch.float32), torch.tensor(g),
                                     torch.tensor(eps, dtype=torch.float32), 0.5, correlation,
                                     0.15)
    assert got32.dtype == torch.float32
    np.testing.assert_allclose(got32.numpy(), want, rtol=0, atol=1e-5)
    a = bfref.prior.sample_bridge(s[0, 0], g[0, 0], 16, 0.5, np.random.default_rng(0), size=4,
                                  correlation=correlation)
    assert a.shape == (4, 16, 2)
    b = tprior.sample_bridge(torch.tensor(s[0, 0]), torch.tensor(g[0, 0]), 16, 0.5,
                             torch.Generator().manual_seed(0), size=4, correlation=correlation)
    assert b.shape == (4, 16, 2) and torch.isfinite(b).all()


@pytest.mark.parametrize("correlation", bfref.prior.CORRELATIONS)
def test_sample_map_is_se2_equivariant(correlation):
    rng = np.random.default_rng(4)
    s, g, eps = rng.standard_normal(2), rng.standard_normal(2), rng.standard_normal((6, 48, 2))
    R, t = _rot(1.234), np.array([0.7, -2.1])
    x = bfref.prior.bridge_from_noise(s, g, eps, 0.5, correlation)
    moved = bfref.prior.bridge_from_noise(R @ s + t, R @ g + t, eps @ R.T, 0.5, correlation)
    np.testing.assert_allclose(moved, x @ R.T + t, rtol=0, atol=1e-12)
    tx = tprior.bridge_from_noise(torch.tensor(R @ s + t), torch.tensor(R @ g + t),
                                  torch.tensor(eps @ R.T), 0.5, correlation)
    np.testing.assert_allclose(tx.numpy(), x @ R.T + t, rtol=0, atol=1e-12)
    # a quarter turn (no translation) commutes bit for bit
    Q = np.array([[0.0, -1.0], [1.0, 0.0]])
    q = bfref.prior.bridge_from_noise(Q @ s, Q @ g, eps @ Q.T, 0.5, correlation)
    assert np.array_equal(q, x @ Q.T)


@pytest.mark.parametrize("call, msg", [
    (lambda: bfref.prior.bridge_noise_factor(8, "ar1"), "correlation must be one of"),
    (lambda: bfref.prior.bridge_noise_factor(8, "smooth", 0.0), "length must be"),
    (lambda: bfref.prior.bridge_noise_factor(8, "smooth", 0.1, jitter=-1.0), "jitter must be"),
    (lambda: bfref.prior.bridge_from_noise([0, 0], [1, 0], np.zeros((8, 2)), 0.1, "x"),
     "correlation must be one of"),
    (lambda: tprior.bridge_from_noise(torch.zeros(2), torch.ones(2), torch.zeros(8, 2), 0.1,
                                      "walk", float("nan")), "length must be"),
    (lambda: bfref.prior.bridge_from_noise([0, 0], [1, 0], np.zeros((8, 2)), -0.1, "walk"),
     "sigma must be"),
])
def test_bad_input_is_a_one_line_error(call, msg):
    with pytest.raises(ValueError, match=msg) as e:
        call()
    assert "\n" not in str(e.value)


# -- planner settings and the training module ------------------------------------------------
def test_settings_round_trip_and_old_dicts_load_with_the_default():
    st = FlowSettings(prior_correlation="smooth", prior_length=0.25)
    d = st.to_dict()
    assert d["prior_correlation"] == "smooth" and d["prior_length"] == 0.25
    assert FlowSettings.from_dict(d) == st
    old = {k: v for k, v in d.items() if k not in ("prior_correlation", "prior_length")}
    assert FlowSettings.from_dict(old) == FlowSettings()
    assert FlowSettings.from_dict(old).prior_correlation == "independent"


@pytest.mark.parametrize("kw, msg", [
    ({"prior_correlation": "ar1"}, "prior_correlation must be one of"),
    ({"prior_length": 0.0}, "prior_length must be >"),
    ({"prior_length": "x"}, "prior_length must be a finite number"),
    ({"prior": "gaussian", "prior_correlation": "walk"}, "'independent' with the gaussian"),
])
def test_bad_settings_are_one_line_errors(kw, msg):
    with pytest.raises(ValueError, match=msg) as e:
        FlowSettings(**kw)
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match=msg.replace(" >", "")):
        FlowSettings().replace(**kw)


def test_prior_from_noise_uses_the_correlation():
    eps = torch.randn(2, 3, 16, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    s, g = torch.zeros(2, 2, dtype=torch.float64), torch.ones(2, 2, dtype=torch.float64)
    x = prior_from_noise("bridge", s, g, eps, 0.5, "walk")
    want = bfref.prior.bridge_from_noise(s.numpy()[:, None], g.numpy()[:, None], eps.numpy(), 0.5,
                                         "walk")
    np.testing.assert_allclose(x.numpy(), want, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="gaussian prior has no correlation"):
        prior_from_noise("gaussian", s, g, eps, 0.5, "walk")


@pytest.fixture(scope="module")
def dm():
    return tiny_planar_data(tasks_per_batch=3, trajectories_per_task=4, batches_per_epoch=1,
                            val_train_tasks=2, val_unseen_tasks=2)


def test_module_with_a_walk_prior_trains_and_exports_it(dm, tmp_path):
    m = build_planar(FlowMatchingModule, prior_correlation="walk", ema_decay=0.0, **NET)
    batch = next(iter(dm.train_dataloader()))
    out = m.loss(batch, generator=torch.Generator().manual_seed(0))
    assert torch.isfinite(out["loss"]) and out["loss"] > 0
    fb = m.flow_batch(batch, generator=torch.Generator().manual_seed(0))
    ind = build_planar(FlowMatchingModule, ema_decay=0.0, **NET)
    fb_ind = ind.flow_batch(batch, generator=torch.Generator().manual_seed(0))
    assert not torch.allclose(fb["ut"], fb_ind["ut"])  # another x0 from the same noise
    assert m.planner_settings().prior_correlation == "walk"

    path = planners.save(m.planner(), tmp_path / "walk.pt")
    p = planners.load(path, dtype=torch.float64)
    assert p.settings.prior_correlation == "walk" and p.settings == m.planner().settings
    vb = next(iter(dm.val_dataloader()))
    eps = torch.randn(len(vb["scenes"]), 2, 64, 2, generator=torch.Generator().manual_seed(1),
                      dtype=torch.float64)
    states = p.path(vb["start"], vb["goal"], vb["scenes"], eps, 2, frame="net")
    task = p.space.task(vb["start"], vb["goal"], vb["scenes"])
    x0 = prior_from_noise("bridge", task.start_net, task.goal_net, eps, p.settings.sigma, "walk")
    torch.testing.assert_close(states[0], x0, rtol=0, atol=1e-12)
    assert torch.isfinite(p.plan(vb["start"], vb["goal"], vb["scenes"], eps, 2)).all()


def test_module_rejects_bad_prior_options():
    for kw, msg in [({"prior_correlation": "x"}, "prior_correlation must be one of"),
                    ({"prior_length": -1.0}, "prior_length must be"),
                    ({"prior": "gaussian", "prior_correlation": "smooth"}, "gaussian prior")]:
        with pytest.raises(ValueError, match=msg):
            build_planar(FlowMatchingModule, **kw, **NET)


def test_lightning_checkpoint_carries_the_correlation(tmp_path):
    m = build_planar(FlowMatchingModule, prior_correlation="smooth", prior_length=0.2, **NET)
    ck = {"pytorch-lightning_version": "2", "hyper_parameters": dict(m.hparams),
          "state_dict": m.state_dict(), "global_step": 1}
    m.on_save_checkpoint(ck)
    torch.save(ck, tmp_path / "m.ckpt")
    p = planners.load(tmp_path / "m.ckpt")
    assert (p.settings.prior_correlation, p.settings.prior_length) == ("smooth", 0.2)
