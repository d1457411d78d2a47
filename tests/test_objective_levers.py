"""The objective levers of FlowMatchingModule (issue 11, item 3): the clean-trajectory prediction
and its planner, the flow-time laws and the collision hinge loss; each default is today's
objective."""

from pathlib import Path

import numpy as np
import pytest
import torch
from make_modules import build_joint, build_planar, tiny_planar_data

import bfref.flow
from bflightning import planners
from bflightning.planners import FlowSettings
from bflightning.training import FlowMatchingModule
from bflightning.training.flow import SAMPLER_TIMES, sample_flow_time
from bflightning.training.spaces import Framed, PlanarSpace
from bflightning.twins import flow
from bfref.scene import Scene2D

ROOT = Path(__file__).resolve().parents[1]
NET = dict(base_width=8, map_features=4, map_width=8, cond_dim=16)


@pytest.fixture(scope="module")
def dm():
    return tiny_planar_data(tasks_per_batch=4, trajectories_per_task=6, batches_per_epoch=2,
                            val_train_tasks=2, val_unseen_tasks=2)


@pytest.fixture(scope="module")
def batch(dm):
    return next(iter(dm.train_dataloader()))


def _gen(seed=0):
    return torch.Generator().manual_seed(seed)


# -- defaults ------------------------------------------------------------------------------------
def test_defaults_reproduce_todays_loss(batch):
    plain = build_planar(FlowMatchingModule, **NET)
    explicit = build_planar(FlowMatchingModule, prediction="velocity", time_sampling="uniform",
                            collision_weight=0.0, **NET)
    a, b = plain.loss(batch, _gen(3)), explicit.loss(batch, _gen(3))
    assert a["loss"].item() == b["loss"].item()
    assert "collision_loss" not in a and a["flow_loss"].item() == a["loss"].item()
    # today's formula, recomputed from the same draws: mean((v_theta(x_t, t) - u_t)^2)
    fb = plain.flow_batch(batch, _gen(3))
    v = plain.space.field(plain.net, fb["xt"], fb["t"], fb["framed"], fb["maps"], fb["null_mask"])
    assert torch.mean((v - fb["ut"]) ** 2).item() == a["loss"].item()


def test_uniform_time_is_todays_draw():
    g1, g2 = _gen(7), _gen(7)
    t = sample_flow_time(5, 3, "uniform", generator=g1)
    torch.testing.assert_close(t, torch.rand(5, 3, generator=g2), rtol=0, atol=0)
    # and the generator is left where today's draw leaves it
    torch.testing.assert_close(torch.rand(4, generator=g1), torch.rand(4, generator=g2),
                               rtol=0, atol=0)


def test_default_settings_and_old_files():
    s = FlowSettings()
    assert s.prediction == "velocity" and s.x1_t_min == 0.05
    d = s.to_dict()
    del d["prediction"], d["x1_t_min"]  # a file written before the lever
    assert FlowSettings.from_dict(d) == s
    for bad, msg in [({"prediction": "eps"}, "prediction must be one of"),
                     ({"x1_t_min": 0.0}, "x1_t_min must be > 0"),
                     ({"x1_t_min": 1.5}, "x1_t_min must lie in")]:
        with pytest.raises(ValueError, match=msg) as e:
            s.replace(**bad)
        assert "\n" not in str(e.value)


@pytest.mark.parametrize("kw, msg", [
    (dict(prediction="noise"), "prediction must be one of"),
    (dict(x1_t_min=0.0), "x1_t_min must lie in"),
    (dict(time_sampling="beta"), "time_sampling must be one of"),
    (dict(time_sampling="logit_normal", time_s=0.0), "time_s > 0"),
    (dict(time_mix=1.5), "time_mix must lie in"),
    (dict(time_jitter=0.5), "time_jitter must lie in"),
    (dict(collision_weight=-1.0), "collision_weight must be"),
    (dict(collision_weight=1.0, map_channels=("occupancy",)), "needs the 'sdf' map channel"),
])
def test_bad_lever_values(kw, msg):
    with pytest.raises(ValueError, match=msg):
        build_planar(FlowMatchingModule, **NET, **kw)


def test_joint_space_collision_loss_needs_the_batch_scenes():
    # the arm's hinge reads the sphere model against the batch's scenes
    # (tests/test_franka_features.py trains with it); a batch without them is refused
    m = build_joint(FlowMatchingModule, base_width=8, map_width=8, cond_dim=16,
                    n_waypoints=16, collision_weight=0.5)
    x = torch.zeros(1, 2, 16, 7)
    framed = m.space.frame(torch.zeros(1, 2, 16, 7, dtype=torch.float64),
                           torch.zeros(1, 7, dtype=torch.float64),
                           torch.full((1, 7), 0.1, dtype=torch.float64))
    with pytest.raises(ValueError, match="needs the batch's scenes"):
        m.space.collision_loss(x, framed, None)


# -- every option trains -------------------------------------------------------------------------
@pytest.mark.parametrize("kw", [
    dict(prediction="x1"),
    dict(prediction="x1", pin_endpoints=True, x1_t_min=0.2),
    dict(time_sampling="logit_normal", time_mu=-0.5, time_s=0.8),
    dict(time_sampling="sampler", time_mix=0.7),
    dict(collision_weight=1.0),
    dict(collision_weight=1.0, prediction="x1", pin_endpoints=True, p_drop=0.5),
])
def test_each_option_gives_a_finite_loss_with_gradients(batch, kw):
    m = build_planar(FlowMatchingModule, **NET, **kw)
    out = m.loss(batch, _gen(1))
    assert torch.isfinite(out["loss"])
    out["loss"].backward()
    grads = [p.grad for p in m.net.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    assert sum(float(g.abs().sum()) for g in grads) > 0
    if kw.get("collision_weight", 0) > 0:
        c = out["collision_loss"]
        assert torch.isfinite(c) and c >= 0
        torch.testing.assert_close(out["loss"].detach(),
                                   out["flow_loss"] + kw["collision_weight"] * c)


def test_time_sampling_changes_only_t(batch):
    ref = build_planar(FlowMatchingModule, **NET).flow_batch(batch, _gen(2))
    ln = build_planar(FlowMatchingModule, time_sampling="logit_normal", **NET).flow_batch(
        batch, _gen(2))
    torch.testing.assert_close(ln["ut"], ref["ut"], rtol=0, atol=0)  # draws before t unchanged
    assert not torch.equal(ln["t"], ref["t"])


# -- time laws -----------------------------------------------------------------------------------
def test_logit_normal_statistics():
    t = sample_flow_time(200, 100, "logit_normal", mu=0.5, s=0.7, generator=_gen(0))
    assert t.shape == (200, 100) and bool(((t > 0) & (t < 1)).all())
    z = torch.logit(t.double())
    assert abs(z.mean().item() - 0.5) < 0.02 and abs(z.std().item() - 0.7) < 0.02


def test_sampler_law_support_and_weights():
    mix, jitter = 0.6, 0.02
    t = sample_flow_time(400, 100, "sampler", mix=mix, jitter=jitter, generator=_gen(0)).double()
    assert bool(((t >= 0) & (t <= 1)).all())
    points = torch.tensor(sorted(set(SAMPLER_TIMES)), dtype=t.dtype)
    near = ((t[..., None] >= points) & (t[..., None] < points + jitter))  # (..., 6)
    # P(near a point) = mix + (1 - mix) * 6 * jitter; P(near 0) = mix * 2 / 7 + (1 - mix) * jitter
    assert abs(near.any(-1).double().mean().item() - (mix + (1 - mix) * 6 * jitter)) < 0.01
    assert abs(near[..., 0].double().mean().item() - (mix * 2 / 7 + (1 - mix) * jitter)) < 0.01
    assert abs(near[..., 2].double().mean().item() - (mix / 7 + (1 - mix) * jitter)) < 0.01


def test_sampler_law_without_mix_is_uniform_shaped():
    t = sample_flow_time(200, 100, "sampler", mix=0.0, generator=_gen(0))
    hist = torch.histc(t, bins=10, min=0.0, max=1.0) / t.numel()
    assert (hist - 0.1).abs().max() < 0.01


# -- x1 prediction and its planner ---------------------------------------------------------------
def test_velocity_from_x1_twin_and_floor():
    rng = np.random.default_rng(0)
    x1, xt = rng.normal(size=(3, 4, 5, 2)), rng.normal(size=(3, 4, 5, 2))
    t = rng.uniform(size=(3, 4))
    t[0, 0] = 0.99  # under the floor
    ref = bfref.flow.velocity_from_x1(x1, xt, t, 0.05)
    got = flow.velocity_from_x1(torch.from_numpy(x1), torch.from_numpy(xt), torch.from_numpy(t))
    np.testing.assert_allclose(got.numpy(), ref, rtol=0, atol=1e-15)
    np.testing.assert_allclose(ref[0, 0], (x1[0, 0] - xt[0, 0]) / 0.05)
    np.testing.assert_allclose(ref[1, 2], (x1[1, 2] - xt[1, 2]) / (1 - t[1, 2]))
    # the straight path's own x1 gives its velocity back
    x0 = rng.normal(size=(5, 2))
    xs = bfref.flow.interpolate(x0, x1[0, 1], 0.3)
    np.testing.assert_allclose(bfref.flow.velocity_from_x1(x1[0, 1], xs, 0.3), x1[0, 1] - x0,
                               atol=1e-12)


def test_x1_planner_round_trips_and_integrates_the_implied_velocity(tmp_path, dm):
    m = build_planar(FlowMatchingModule, prediction="x1", x1_t_min=0.1, ema_decay=0.0, **NET)
    planner = m.planner()
    assert planner.settings.prediction == "x1" and planner.settings.x1_t_min == 0.1
    loaded = planners.load(planners.save(planner, tmp_path / "x1.pt"))
    assert loaded.settings == planner.settings
    vb = next(iter(dm.val_dataloader()))
    task = loaded.space.task(vb["start"], vb["goal"], vb["scenes"], vb["maps"])
    B = len(vb["scenes"])
    x = torch.randn(B, 3, 64, 2, generator=_gen(5), dtype=torch.float64)
    s = loaded.settings
    raw = loaded.space.condition(loaded.net, task, s.omega, encode_map_once=s.encode_map_once)
    field = loaded.velocity(task)  # pin_endpoints: ends zero
    with torch.no_grad():
        for t, denom in [(0.4, 0.6), (0.95, 0.1)]:
            v, x1_hat = field(x, t), raw(x, t)
            torch.testing.assert_close(v[..., 1:-1, :], ((x1_hat - x) / denom)[..., 1:-1, :],
                                       rtol=1e-12, atol=1e-12)
            assert float(v[..., 0, :].abs().max()) == 0.0
        # and the velocity planner of the same weights integrates the raw output
        vel = loaded.with_settings(prediction="velocity", pin_endpoints=False).velocity(task)
        torch.testing.assert_close(vel(x, 0.4), raw(x, 0.4), rtol=0, atol=0)
        plans = loaded.plan(vb["start"], vb["goal"], vb["scenes"],
                            torch.randn(B, 2, 64, 2, generator=_gen(6)), 2)
    assert torch.isfinite(plans).all()


# -- collision hinge -----------------------------------------------------------------------------
def _hinge_setup(start, goal):
    space = PlanarSpace(reflect=False)
    scene = Scene2D([[0.0, 0.0, 0.2]], np.zeros((0, 5)))
    start = torch.tensor([start], dtype=torch.float64)
    goal = torch.tensor([goal], dtype=torch.float64)
    task = space.planner_space.task(start, goal, [scene])
    s = torch.linspace(0, 1, 16, dtype=torch.float64)[:, None]
    x_world = ((1 - s) * start + s * goal)[None, None]  # (1, 1, 16, 2) straight line
    x_net = space.planner_space.to_net(x_world, task).clone().requires_grad_(True)
    framed = Framed(x_net.detach(), task.start_net, task.goal_net, task.frame[2])
    return space, x_net, framed, task.maps


def test_hinge_is_zero_far_from_obstacles():
    space, x, framed, maps = _hinge_setup([-0.7, -0.6], [-0.7, 0.6])
    c = space.collision_loss(x, framed, maps, clearance=0.02)
    assert c.shape == (1, 1) and c.item() == 0.0


def test_hinge_is_positive_and_pushes_out_of_an_obstacle():
    space, x, framed, maps = _hinge_setup([-0.6, 0.05], [0.6, 0.05])
    c = space.collision_loss(x, framed, maps, clearance=0.02)
    # oracle: the scene's exact signed distance at the world waypoints (the map is bilinear)
    x_world = space.planner_space.to_world(x.detach(), space.planner_space.task(
        torch.tensor([[-0.6, 0.05]]), torch.tensor([[0.6, 0.05]])))
    sd = Scene2D([[0.0, 0.0, 0.2]], np.zeros((0, 5))).signed_distance(x_world[0, 0].numpy())
    exact = np.mean(np.maximum(0.01 + 0.02 - sd, 0.0) ** 2)
    assert exact > 1e-3  # the middle waypoints sit up to 0.15 inside the circle
    np.testing.assert_allclose(c.item(), exact, rtol=0.1)
    (g,) = torch.autograd.grad(c.sum(), x)
    assert torch.isfinite(g).all() and float(g.abs().sum()) > 0
    # a small descent step moves the trajectory out: the hinge falls
    c2 = space.collision_loss(x.detach() - 0.05 * g / g.abs().max(), framed, maps)
    assert c2.item() < c.item()
    # without clearance the hinge is smaller (fewer, shallower violations)
    assert space.collision_loss(x, framed, maps, clearance=0.0).item() < c.item()
