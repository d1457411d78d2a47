"""The MPD-style diffusion baseline: schedule, DDIM against a closed-form oracle, in-painting,
cost guidance, training, checkpoints and configs."""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from make_modules import build_planar

from bflightning.planners import DiffusionPlanner, DiffusionSettings
from bflightning.planners.diffusion import alphas_cumprod, ddim_timesteps, guide
from bflightning.spaces import PlanarSpace, collision_cost, inpaint, smoothness_cost
from bflightning.training import DiffusionModule, PlannerDataModule
from bflightning.twins import canon
from bfref.scene import Scene2D

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "fixtures" / "data" / "pointmass2d-tiny"
SCENE = Scene2D([[0.0, 0.0, 0.3]], np.zeros((0, 5)))


@pytest.mark.parametrize("schedule", ["cosine", "linear"])
def test_schedule_is_decreasing_in_unit_interval(schedule):
    abar = alphas_cumprod(100, schedule)
    assert abar.shape == (100,)
    assert torch.all(abar > 0) and torch.all(abar < 1)
    assert torch.all(torch.diff(abar) < 0)


def test_schedule_rejects_unknown():
    with pytest.raises(ValueError, match="beta_schedule"):
        alphas_cumprod(10, "quadratic")


@given(T=st.integers(1, 200), data=st.data())
@settings(max_examples=30, deadline=None)
def test_ddim_timesteps_run_from_last_to_first(T, data):
    steps = data.draw(st.integers(1, T))
    ks = ddim_timesteps(T, steps)
    assert len(ks) == steps and ks[0] == T - 1 and ks[-1] == (0 if steps > 1 else T - 1)
    assert all(a > b for a, b in zip(ks, ks[1:], strict=False))


class _Code(NamedTuple):
    raw: torch.Tensor
    embedding: torch.Tensor | None
    features: torch.Tensor | None


class OracleNet(torch.nn.Module):
    """The exact noise of a known clean trajectory ``x0``:
    ``(x - sqrt(abar_k) x0) / sqrt(1 - abar_k)``.

    DDIM (eta = 0) with this oracle lands on ``x0`` exactly, whatever the sub-sequence: an
    independent closed form for the sampler's bookkeeping (indices, ``t = (k + 1) / T``, the
    final ``abar = 1`` step, in-painting, decanonicalization)."""

    def __init__(self, x0_canon, abar):
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(1, dtype=torch.float64))
        self.x0, self.abar, self.n_waypoints = x0_canon, abar, x0_canon.shape[-2]

    def encode_map(self, m):
        return _Code(m, None, None)

    def field(self, x, t, d, code, null):
        T = self.abar.shape[0]
        k = int(round(float(t) * T)) - 1
        a = self.abar[k]
        x0 = self.x0.expand(x.shape[0], *self.x0.shape[1:])
        return (x - torch.sqrt(a) * x0) / torch.sqrt(1 - a)


def _oracle_planner(net, **settings):
    """A DiffusionPlanner on an oracle network: T = 50 cosine steps, no cost guidance."""
    kw = {"diffusion_steps": 50, "guidance": None, **settings}
    return DiffusionPlanner(PlanarSpace(map_resolution=16), net, DiffusionSettings(**kw))


@pytest.mark.parametrize("steps", [1, 5, 15])
@pytest.mark.parametrize("omega", [None, 1.5])
def test_ddim_with_oracle_recovers_the_clean_trajectory(steps, omega):
    start = torch.tensor([[-0.7, -0.6]], dtype=torch.float64)
    goal = torch.tensor([[0.6, 0.7]], dtype=torch.float64)
    d = float(torch.linalg.vector_norm(goal - start))
    N, K = 16, 3
    g = torch.Generator().manual_seed(3)
    s = torch.linspace(0, 1, N, dtype=torch.float64)
    x0 = torch.stack([d * s, 0.3 * torch.sin(np.pi * s)], -1)[None, None].expand(1, K, N, 2).clone()
    x0[:, 1, :, 1] *= -1.0
    abar = alphas_cumprod(50, "cosine")
    eps = torch.randn(1, K, N, 2, generator=g, dtype=torch.float64)
    out = _oracle_planner(OracleNet(x0, abar), steps=steps, omega=omega).plan(
        start, goal, [SCENE], eps
    )
    torch.testing.assert_close(out, canon.decanonicalize(x0, start, goal), atol=1e-9, rtol=0)
    torch.testing.assert_close(out[0, :, 0], start.expand(K, 2), atol=1e-12, rtol=0)
    torch.testing.assert_close(out[0, :, -1], goal.expand(K, 2), atol=1e-12, rtol=0)


def test_inpaint_sets_endpoints_exactly_and_keeps_interior():
    x = torch.randn(2, 3, 8, 2, dtype=torch.float64)
    d = torch.tensor([1.25, 2.5], dtype=torch.float64)
    z = torch.zeros_like(d)
    y = inpaint(x, torch.stack([z, z], -1), torch.stack([d, z], -1))
    assert torch.equal(y[:, :, 0], torch.zeros(2, 3, 2, dtype=torch.float64))
    assert torch.equal(y[:, :, -1, 0], d[:, None].expand(2, 3))
    assert torch.equal(y[:, :, -1, 1], torch.zeros(2, 3, dtype=torch.float64))
    assert torch.equal(y[:, :, 1:-1], x[:, :, 1:-1])


def test_costs_zero_when_clear_and_positive_in_collision():
    free = torch.tensor([[[[0.6, 0.6], [0.7, 0.6]]]], dtype=torch.float64)
    hit = torch.tensor([[[[0.0, 0.0], [0.1, 0.0]]]], dtype=torch.float64)
    assert collision_cost(free, [SCENE]).item() == 0.0
    # inside the circle of radius 0.3: sd = -0.3 and -0.2; hinge at margin + clearance = 0.03
    np.testing.assert_allclose(
        collision_cost(hit, [SCENE]).item(), (0.03 + 0.3) + (0.03 + 0.2), rtol=1e-12
    )
    np.testing.assert_allclose(smoothness_cost(hit).item(), 0.01, rtol=1e-12)


def test_guidance_lowers_the_collision_cost_keeps_endpoints_and_clips_steps():
    start = torch.tensor([[-0.8, 0.05]], dtype=torch.float64)
    goal = torch.tensor([[0.8, 0.05]], dtype=torch.float64)
    d = 1.6
    s = torch.linspace(0, 1, 32, dtype=torch.float64)
    x = torch.stack([d * s, torch.zeros_like(s)], -1)[None, None]  # straight through the circle
    kw = dict(lr=1.0, max_step=0.01)

    def cost(x):
        return collision_cost(canon.decanonicalize(x, start, goal), [SCENE])

    y = guide(x, cost, guide_steps=5, **kw)
    before = collision_cost(canon.decanonicalize(x, start, goal), [SCENE]).item()
    after = collision_cost(canon.decanonicalize(y, start, goal), [SCENE]).item()
    assert after < before
    assert torch.equal(y[..., 0, :], x[..., 0, :]) and torch.equal(y[..., -1, :], x[..., -1, :])
    one = guide(x, cost, guide_steps=1, **kw)
    assert torch.linalg.vector_norm(one - x, dim=-1).max().item() <= 0.01 + 1e-12


def _tiny_module(**kw):
    return build_planar(
        DiffusionModule,
        base_width=8,
        multipliers=(1, 2),
        map_width=8,
        map_features=4,
        cond_dim=16,
        map_resolution=16,
        diffusion_steps=20,
        val_steps=5,
        val_candidates=4,
        ema_decay=0.9,
        warmup_steps=2,
        **kw,
    )


def test_training_fits_validates_and_checkpoints_round_trip(tmp_path):
    from lightning.pytorch import Trainer

    from bflightning import planners

    torch.set_num_threads(1)
    m = _tiny_module()
    assert "sigma" not in m.hparams and "diffusion_steps" in m.hparams
    dm = build_planar(
        PlannerDataModule,
        path=str(TINY),
        tasks_per_batch=2,
        trajectories_per_task=4,
        batches_per_epoch=2,
        val_train_tasks=1,
        val_unseen_tasks=1,
        map_resolution=16,
    )
    tr = Trainer(
        accelerator="cpu",
        max_steps=2,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        num_sanity_val_steps=0,
        default_root_dir=str(tmp_path),
    )
    before = [p.detach().clone() for p in m.net.parameters()]
    tr.fit(m, dm)
    assert any(not torch.equal(a, b) for a, b in zip(before, m.net.parameters(), strict=True))
    metrics = tr.validate(m, dm, verbose=False)[0]
    assert 0.0 <= metrics["val/valid_rate"] <= 1.0
    assert 0.0 <= metrics["val/unseen/valid_rate"] <= 1.0
    ckpt = tmp_path / "mpd.ckpt"
    tr.save_checkpoint(ckpt)
    p = planners.load(ckpt)
    assert isinstance(p, DiffusionPlanner) and p.name == "mpd" and p.settings.diffusion_steps == 20
    for a, b in zip(p.net.state_dict().values(), m.planner_net.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    planners.save(m.planner(), tmp_path / "planner.pt")
    q = planners.load(tmp_path / "planner.pt")
    assert isinstance(q, DiffusionPlanner) and q.settings.guidance is not None
    assert q.settings == p.settings == m.planner().settings
    assert planners.load(ckpt, name="x").name == "x"


def test_mpd_prior_has_no_guidance():
    p = _tiny_module(cost_guidance=False).planner()
    assert p.settings.guidance is None and p.name == "mpd-prior"


def test_bad_settings_are_one_line_errors():
    with pytest.raises(ValueError, match="beta_schedule"):
        _tiny_module(beta_schedule="square")
    with pytest.raises(ValueError, match="val_steps must lie in"):
        DiffusionModule(diffusion_steps=10, val_steps=15)


@pytest.mark.parametrize("name", ["mpd", "mpd-prior"])
def test_diffusion_configs_parse(name, capsys):
    import yaml

    from cli.commands.fit import run_cli as bf_fit

    cfg = str(ROOT / "configs" / "baselines" / f"{name}.yaml")
    bf_fit(["--config", cfg, "--print_config"])  # bf fit: DiffusionModule by model.class_path
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed["model"]["class_path"] == "bflightning.training.DiffusionModule"
    assert printed["model"]["init_args"]["cost_guidance"] is (name == "mpd")
    space = printed["model"]["init_args"]["space"]  # the frame: one key, the data reads it
    assert space["class_path"] == "bflightning.training.PlanarSpace"
    assert space["init_args"]["canonicalize"] is False and "canonicalize" not in printed["data"]


FLOW_CONFIGS = sorted(
    p.name for p in (ROOT / "configs" / "baselines").glob("*.yaml")
    if not p.name.startswith(("mpd", "franka"))  # diffusion: above; Franka: tests/test_franka*
)


@pytest.mark.parametrize("name", FLOW_CONFIGS)
def test_flow_baseline_configs_parse_with_bf_fit(name, capsys):
    import yaml

    from cli.commands.fit import run_cli

    run_cli(["--config", str(ROOT / "configs" / "baselines" / name), "--print_config"])
    printed = yaml.safe_load(capsys.readouterr().out)
    wanted = yaml.safe_load((ROOT / "configs" / "baselines" / name).read_text())["model"]
    assert printed["model"]["class_path"] == wanted["class_path"]
    for k, v in wanted["init_args"].items():
        if k == "space":
            assert printed["model"]["init_args"][k]["class_path"] == v["class_path"], name
            for kk, vv in v["init_args"].items():
                assert printed["model"]["init_args"][k]["init_args"][kk] == vv, (name, kk)
        else:
            assert printed["model"]["init_args"][k] == v, (name, k)


class _NoisyOracle(OracleNet):
    """The oracle's noise plus a small error, as a trained network's would have."""

    def __init__(self, x0_canon, abar, err):
        super().__init__(x0_canon, abar)
        self.err = err

    def field(self, x, t, d, code, null):
        return super().field(x, t, d, code, null) + self.err


@pytest.mark.parametrize("steps", [5, 15])
def test_clip_denoised_keeps_a_small_noise_error_small(steps):
    """abar[T-1] = 2.4e-7: without the clip of x0_hat the first DDIM step multiplies a noise error
    of 0.05 by ~200-800 in the state (an oracle recovers later; a network, far off its training
    distribution, would not); with the clip the first state stays near the error-free one."""
    start = torch.tensor([[-0.7, -0.6]], dtype=torch.float64)
    goal = torch.tensor([[0.6, 0.7]], dtype=torch.float64)
    d = float(torch.linalg.vector_norm(goal - start))
    N, K = 16, 4
    s = torch.linspace(0, 1, N, dtype=torch.float64)
    x0 = torch.stack([d * s, 0.3 * torch.sin(np.pi * s)], -1)[None, None].expand(1, K, N, 2).clone()
    abar = alphas_cumprod(100, "cosine")
    g = torch.Generator().manual_seed(0)
    eps = torch.randn(1, K, N, 2, generator=g, dtype=torch.float64)
    err = 0.05 * torch.randn(1, K, N, 2, generator=g, dtype=torch.float64)
    out = {}
    for clip in (True, False):
        kw = dict(diffusion_steps=100, steps=steps, clip_x0=clip)
        exact = _oracle_planner(OracleNet(x0, abar), **kw).path(start, goal, [SCENE], eps)
        noisy = _oracle_planner(_NoisyOracle(x0, abar, err), **kw).path(start, goal, [SCENE], eps)
        out[clip] = float((noisy[1] - exact[1]).abs().max())
    # with the clip the first state is off by at most sqrt(abar_prev) x the window (3): 1.14 at
    # 5 steps, 0.33 at 15; without it by ~100x more
    assert out[True] < 1.2 and out[False] > 20 * out[True], out
    x = torch.tensor([[[[-3.0, 2.0], [0.5, -0.1], [9.0, -9.0]]]], dtype=torch.float64)
    task = PlanarSpace().task(torch.tensor([[0.0, 0.0]]), torch.tensor([[1.0, 0.0]]))
    c = PlanarSpace().clip_x0(x, task)
    assert c.tolist() == [[[[-1.0, 1.5], [0.5, -0.1], [2.0, -1.5]]]]
