"""The average-velocity (MeanFlow-style) objective, issue 23 items 1, 2 and 5: the spec against
independent ODE oracles, the torch twins in float64, the network's step-length input, the jvp
target against finite differences, training on both robots, the planner file, the equivariance
check and the bench."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from hypothesis import given, settings
from hypothesis import strategies as st
from make_modules import build_planar, tiny_planar_data
from scipy.integrate import solve_ivp
from tolerances import F64

import bflightning.twins.flow
import bflightning.twins.sampler
import bfref.flow
from bflightning import planners
from bflightning.nets import FrankaNet, PlannerNet
from bflightning.planners import FlowSettings
from bflightning.training import FlowMatchingModule
from bflightning.twins.scene import grid_sample_border
from bfref import fields, sampler
from bfref.scene import Scene2D
from cli.commands.fit import run_cli
from cli.main import main

ROOT = Path(__file__).resolve().parents[1]
NET = dict(base_width=8, map_features=4, map_width=8, cond_dim=16)
LONG = ROOT / "fixtures" / "checkpoints" / "pointmass2d-long.pt"

#: solve_ivp (DOP853) at rtol = atol = 1e-12 against RK4 quadrature with 256 substeps of a smooth
#: field of Lipschitz constant ~1 over t in [0, 1]: RK4's error is ~(1/256)^4 ~ 2e-10 times the
#: field's fifth derivative (O(1) for the tanh MLP), DOP853's ~1e-12; measured ~1e-12
ODE_ORACLE = 1e-8
#: central finite difference with step 1e-5 in float64 of a smooth network: truncation
#: ~1e-10 x the third derivative (~1e2-1e4 for a random net with time frequencies up to 100),
#: rounding ~1e-16 / 1e-5 x |u| ~ 1e-10; measured ~1e-7 relative
FD_JVP_RTOL = 1e-5


def _ivp(v, x0, t0=0.0, t1=1.0):
    """The oracle: SciPy's DOP853 of dx/dt = v(x, t) from t0 to t1."""
    shape = x0.shape
    sol = solve_ivp(lambda t, y: v(y.reshape(shape), t).ravel(), (t0, t1), x0.ravel(),
                    method="DOP853", rtol=1e-12, atol=1e-12)
    return sol.y[:, -1].reshape(shape)


def _mlp_field(seed=0):
    """bfref's random MLP field (nonlinear, time-dependent, reading the waypoint index) as
    ``v(x, t)``, on its null-map branch: smooth, so the ODE oracles keep their order (a
    bilinear read of an occupancy map has kinks, where RK4 and DOP853 lose it)."""
    f = fields.random_mlp_field(np.random.default_rng(seed), scale=1.0)
    goal = np.array([1.5, 0.0])
    return lambda x, t: f(x, t, goal, None)


# -- the spec ------------------------------------------------------------------------------------
@settings(max_examples=10, deadline=None)
@given(a=st.floats(-2, 2), steps=st.integers(1, 4), p=st.sampled_from([1.0, 0.65, 0.5]),
       seed=st.integers(0, 2**32 - 1))
def test_exact_average_velocity_of_a_linear_field_plans_the_ode_solution(a, steps, p, seed):
    # v = a x: u(x, t, h) = (e^{a h} - 1) / h x in closed form; any number of steps on any
    # grid lands on the ODE solution e^a x0, computed independently by solve_ivp
    x0 = np.random.default_rng(seed).standard_normal((3, 8, 2))

    def u(x, t, h):
        return np.expm1(a * h) / h * x

    x1 = sampler.average_euler(u, x0, steps, time_power=p)
    np.testing.assert_allclose(x1, _ivp(lambda x, t: a * x, x0), rtol=ODE_ORACLE,
                               atol=ODE_ORACLE)


@pytest.mark.parametrize("steps", [1, 2])
def test_average_velocity_makes_few_steps_equal_the_ode_solution(steps):
    # a nonlinear, time-dependent field: its average velocity by RK4 quadrature
    # (bfref.sampler.average_velocity) gives a 1- or 2-step plan equal to solve_ivp's solution,
    # while Euler in as many steps misses it
    v = _mlp_field(1)
    x0 = np.random.default_rng(0).standard_normal((2, 16, 2)) * 0.5 + [0.75, 0.0]
    oracle = _ivp(v, x0)
    u = lambda x, t, h: sampler.average_velocity(v, x, t, h, substeps=256)  # noqa: E731
    x1 = sampler.average_euler(u, x0, steps, time_power=0.65)
    np.testing.assert_allclose(x1, oracle, rtol=ODE_ORACLE, atol=ODE_ORACLE)
    assert np.abs(sampler.euler(v, x0, steps, time_power=0.65) - oracle).max() > 1e-3


def test_average_euler_with_the_instantaneous_field_is_euler_bit_for_bit():
    v = _mlp_field(2)
    x0 = np.random.default_rng(3).standard_normal((2, 16, 2))
    for p in (1.0, 0.65):
        a = sampler.average_euler(lambda x, t, h: v(x, t), x0, 3, time_power=p,
                                  return_path=True)
        assert np.array_equal(a, sampler.euler(v, x0, 3, time_power=p, return_path=True))
    assert np.array_equal(sampler.average_velocity(v, x0, 0.3, 0.0), v(x0, 0.3))


def test_identity_u_equals_v_plus_h_total_derivative():
    # Eq. (18)-(19) on the quadrature's u: d/dt u(x_t, t, T - t) along the ODE path with the end
    # T fixed, by a central difference of the path (x_{t +- d} from solve_ivp, independent)
    v = _mlp_field(4)
    x = np.random.default_rng(5).standard_normal((1, 16, 2)) * 0.5
    t, T, d = 0.2, 0.9, 1e-4
    u = lambda y, s: sampler.average_velocity(v, y, s, T - s, substeps=256)  # noqa: E731
    x_plus, x_minus = _ivp(v, x, t, t + d), _ivp(v, x, t, t - d)
    dudt = (u(x_plus, t + d) - u(x_minus, t - d)) / (2 * d)
    target = bfref.flow.average_velocity_target(v(x, t), dudt, T - t)
    # the difference quotient's error ~ d^2 u''' ~ 1e-8, quadrature ~1e-10
    np.testing.assert_allclose(target, u(x, t), rtol=1e-6, atol=1e-6)


def test_target_is_v_at_zero_interval_bit_for_bit():
    rng = np.random.default_rng(0)
    v, dudt = rng.standard_normal((2, 4, 8, 2))
    assert np.array_equal(bfref.flow.average_velocity_target(v, dudt, 0.0), v)
    h = rng.uniform(0, 1, 4)
    np.testing.assert_allclose(bfref.flow.average_velocity_target(v, dudt, h),
                               v + h[:, None, None] * dudt, rtol=0, atol=0)


# -- the torch twins in float64 ------------------------------------------------------------------
def test_twins_match_the_spec_in_float64():
    rng = np.random.default_rng(7)
    v, dudt = rng.standard_normal((2, 3, 8, 2))
    h = rng.uniform(0, 1, 3)
    np.testing.assert_allclose(
        bflightning.twins.flow.average_velocity_target(torch.as_tensor(v), torch.as_tensor(dudt),
                                                 torch.as_tensor(h)).numpy(),
        bfref.flow.average_velocity_target(v, dudt, h), rtol=F64, atol=F64)
    f = _mlp_field(8)
    x0 = rng.standard_normal((2, 16, 2))

    def ft(x, t):
        return torch.as_tensor(f(x.numpy(), t))

    def u_ref(x, t, h):
        return sampler.average_velocity(f, x, t, h, substeps=8)

    def u_twin(x, t, h):
        return bflightning.twins.sampler.average_velocity(ft, x, t, h, substeps=8)

    np.testing.assert_allclose(
        bflightning.twins.sampler.average_euler(u_twin, torch.as_tensor(x0), 2, time_power=0.65,
                                          return_path=True).numpy(),
        sampler.average_euler(u_ref, x0, 2, time_power=0.65, return_path=True),
        rtol=F64, atol=F64)


def test_torch_plan_twin_matches_bfref_plan_with_an_average_field():
    torch.manual_seed(0)
    net = PlannerNet(n_waypoints=16, base_width=8, multipliers=(1, 2), map_resolution=32,
                     map_features=4, map_width=8, cond_dim=16, interval_cond=True).double()
    with torch.no_grad():  # a non-zero step-length embedding, so the interval matters
        net.interval_embed[-1].weight.normal_(0, 0.5)
    scene = Scene2D.load(ROOT / "fixtures" / "scenes" / "demo.json")
    s, g = np.array([-0.8, -0.6]), np.array([0.9, 0.7])
    eps = np.random.default_rng(0).standard_normal((1, 3, 16, 2))
    kw = dict(sigma=0.3, steps=2, omega=1.5, time_power=0.65, average_velocity=True)
    from bflightning.evaluation.equivariance import bfref_map_fn
    map_fn = bfref_map_fn(("occupancy", "sdf"), resolution=32)
    null = np.zeros((2, 32, 32))  # a stand-in: the null branch ignores the map
    twins_sampler = bflightning.twins.sampler
    ref = sampler.plan(twins_sampler.bfref_field_from_torch(net.field, dtype=torch.float64,
                                                            null_map=null),
                       s, g, eps[0], scene=scene, map_fn=map_fn, **kw)
    twin = twins_sampler.plan(net.field, torch.as_tensor(s)[None], torch.as_tensor(g)[None],
                              torch.as_tensor(eps), scenes=[scene], map_resolution=32,
                              dtype=torch.float64, **kw)
    np.testing.assert_allclose(twin[0].numpy(), ref, rtol=0, atol=1e-9)  # F64 plan, map reads
    plain = sampler.plan(bflightning.twins.sampler.bfref_field_from_torch(net.field,
                                                                    dtype=torch.float64,
                                                                    null_map=null),
                         s, g, eps[0], scene=scene, map_fn=map_fn,
                         **{**kw, "average_velocity": False})
    assert np.abs(plain - ref).max() > 1e-3  # the interval reached the network


# -- the forward-differentiable map read ---------------------------------------------------------
def test_grid_sample_border_is_grid_sample_and_has_a_jvp():
    g = torch.Generator().manual_seed(0)
    m = torch.randn(2, 3, 8, 8, generator=g, dtype=torch.float64, requires_grad=True)
    grid = (torch.rand(2, 4, 5, 2, generator=g, dtype=torch.float64) * 2.4 - 1.2)
    grid.requires_grad_(True)

    def ref(a, b):
        return F.grid_sample(a, b, mode="bilinear", padding_mode="border", align_corners=False)

    a, b = grid_sample_border(m, grid), ref(m, grid)
    assert torch.equal(a, b)
    w = torch.randn(a.shape, generator=g, dtype=torch.float64)
    for x, y in zip(torch.autograd.grad((a * w).sum(), (m, grid)),
                    torch.autograd.grad((b * w).sum(), (m, grid)), strict=True):
        assert torch.equal(x, y)
    dm, dg = torch.randn_like(m), torch.randn_like(grid)
    _, tan = torch.func.jvp(grid_sample_border, (m.detach(), grid.detach()), (dm, dg))
    e = 1e-6
    fd = (ref(m.detach() + e * dm, grid.detach() + e * dg)
          - ref(m.detach() - e * dm, grid.detach() - e * dg)) / (2 * e)
    torch.testing.assert_close(tan, fd, rtol=FD_JVP_RTOL, atol=FD_JVP_RTOL)


# -- the network's step length -------------------------------------------------------------------
@pytest.mark.parametrize("cls, kw", [
    (PlannerNet, dict(n_waypoints=16, multipliers=(1, 2), map_resolution=32, base_width=8,
                      map_features=4, map_width=8, cond_dim=16)),
    (FrankaNet, dict(dof=7, n_waypoints=16, multipliers=(1, 2), base_width=8, map_width=8,
                     cond_dim=16)),
])
def test_interval_embedding_starts_at_zero_and_leaves_other_weights_alone(cls, kw):
    torch.manual_seed(3)
    plain = cls(**kw)
    torch.manual_seed(3)
    mean = cls(**kw, interval_cond=True)
    sp, sm = plain.state_dict(), mean.state_dict()
    assert set(sm) - set(sp) == {k for k in sm if k.startswith("interval_embed.")} != set()
    assert all(torch.equal(sp[k], sm[k]) for k in sp)
    B, K = 2, 3
    x = torch.randn(B, K, 16, plain.state_dim)
    if cls is PlannerNet:
        args = (torch.full((B,), 1.2), torch.rand(B, 2, 32, 32))
    else:
        args = (torch.zeros(B, 7), torch.randn(B, 7), plain.encode_map(torch.rand(B, 4, 32, 32)))
    with torch.no_grad():
        v = plain.field(x, 0.3, *args)
        for h in (None, 0.0, 0.5, torch.rand(B, K)):
            assert torch.equal(mean.field(x, 0.3, *args, interval=h), v)
        with pytest.raises(ValueError, match="takes no step length"):
            plain.field(x, 0.3, *args, interval=0.5)


# -- the objective -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def batch():
    dm = tiny_planar_data(tasks_per_batch=3, trajectories_per_task=4, batches_per_epoch=2,
                          val_train_tasks=2, val_unseen_tasks=2)
    return next(iter(dm.train_dataloader()))


def test_the_default_objective_is_unchanged(batch):
    a = build_planar(FlowMatchingModule, **NET)
    b = build_planar(FlowMatchingModule, objective="flow", **NET)
    assert a.loss(batch, torch.Generator().manual_seed(1))["loss"].item() == \
        b.loss(batch, torch.Generator().manual_seed(1))["loss"].item()
    assert "interval_cond" not in a.net_kwargs() and a.net.interval_embed is None
    assert "average_velocity" not in a.planner_settings().to_dict()


def test_jvp_target_equals_a_finite_difference_total_derivative(batch):
    m = build_planar(FlowMatchingModule, objective="meanflow", **NET)
    with torch.no_grad():
        m.net.interval_embed[-1].weight.normal_(0, 0.5)
    m.net.double()
    fb = m.flow_batch(batch, torch.Generator().manual_seed(0))
    fb = {k: (v.double() if torch.is_tensor(v) and v.is_floating_point() else v)
          for k, v in fb.items()}
    fb["framed"] = type(fb["framed"])(*(None if a is None else a.double() for a in fb["framed"]))
    g = torch.Generator().manual_seed(1)
    t = torch.rand(fb["t"].shape, generator=g, dtype=torch.float64) * 0.5
    h = torch.rand(t.shape, generator=g, dtype=torch.float64) * 0.4
    fb["xt"] = bflightning.twins.flow.interpolate(fb["x0"], fb["framed"].x1, t)
    v = fb["ut"]
    u, target = m.mean_target(fb, t, h, v)
    assert not target.requires_grad and u.requires_grad

    def field(x, tt, hh):
        with torch.no_grad():
            return m.space.field(m.net, x, tt, fb["framed"], fb["maps"], fb["null_mask"],
                                 interval=hh)

    torch.testing.assert_close(u.detach(), field(fb["xt"], t, h), rtol=0, atol=0)
    d = 1e-5  # along the path with the end t + h fixed: (x + d v, t + d, h - d)
    fd = (field(fb["xt"] + d * v, t + d, h - d) - field(fb["xt"] - d * v, t - d, h + d)) / (2 * d)
    torch.testing.assert_close((target - v) / h[..., None, None], fd, rtol=FD_JVP_RTOL,
                               atol=FD_JVP_RTOL * float(fd.abs().max()))


def test_meanflow_loss_trains_and_folds_guidance(batch):
    m = build_planar(FlowMatchingModule, objective="meanflow", mean_fraction=1.0,
                     mean_omega=2.0, p_drop=0.5, **NET)
    out = m.loss(batch, torch.Generator().manual_seed(0))
    out["loss"].backward()
    assert torch.isfinite(out["loss"]) and out["mean_interval"] > 0
    assert all(p.grad is not None for p in m.net.interval_embed.parameters())
    assert m.planner_settings().average_velocity and m.net_kwargs()["interval_cond"] is True


@pytest.mark.parametrize("kw, msg", [
    (dict(objective="mean"), "objective must be one of"),
    (dict(objective="meanflow", mean_fraction=1.5), "mean_fraction must lie in"),
    (dict(mean_omega=2.0), "mean_omega needs objective 'meanflow'"),
    (dict(objective="meanflow", prediction="x1"), "needs prediction 'velocity'"),
])
def test_bad_options_are_one_line_errors(kw, msg):
    with pytest.raises(ValueError, match=msg) as e:
        build_planar(FlowMatchingModule, **NET, **kw)
    assert "\n" not in str(e.value)


def test_settings_round_trip_and_refusals():
    s = FlowSettings(average_velocity=True)
    assert FlowSettings.from_dict(s.to_dict()) == s and s.to_dict()["average_velocity"] is True
    assert FlowSettings.from_dict(FlowSettings().to_dict()) == FlowSettings()
    for bad, msg in [({"prediction": "x1"}, "needs prediction 'velocity'"),
                     ({"cost_guidance": {}}, "does not take cost_guidance"),
                     ({"average_velocity": 1}, "must be true or false")]:
        with pytest.raises(ValueError, match=msg):
            s.replace(**bad)


# -- training on both robots, the file -----------------------------------------------------------
@pytest.mark.parametrize("config, extra", [
    ("configs/pointmass2d-tiny.yaml", []),
    ("configs/franka-tiny.yaml", []),
])
def test_fast_dev_run_with_the_meanflow_objective(config, extra, tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    cli = run_cli(["--config", config, "--trainer.fast_dev_run=true",
                   f"--trainer.default_root_dir={tmp_path}",
                   f"--trainer.logger.init_args.save_dir={tmp_path}",
                   "--model.init_args.objective=meanflow", "--model.init_args.val_steps=2",
                   *extra])
    metrics = cli.trainer.callback_metrics
    assert torch.isfinite(metrics["train/loss"])
    assert 0.0 <= float(metrics["val/valid_rate"]) <= 1.0
    assert cli.model.planner().settings.average_velocity


def test_exported_file_round_trips(tmp_path, batch):
    m = build_planar(FlowMatchingModule, objective="meanflow", n_waypoints=16,
                     multipliers=(1, 2), map_resolution=32, **NET)
    with torch.no_grad():
        m.net_ema.interval_embed[-1].weight.normal_(0, 0.5)
    p = m.planner()
    path = planners.save(p, tmp_path / "mf.pt")
    q = planners.load(path)
    assert q.settings == p.settings and q.settings.average_velocity
    assert q.net_kwargs["interval_cond"] is True
    scene = Scene2D.load(ROOT / "fixtures" / "scenes" / "demo.json")
    s, g = torch.tensor([[-0.8, -0.6]]), torch.tensor([[0.9, 0.7]])
    eps = torch.randn(1, 4, 16, 2, generator=torch.Generator().manual_seed(0))
    for steps in (1, 2):
        assert torch.equal(p.plan(s, g, [scene], eps, steps), q.plan(s, g, [scene], eps, steps))
    torch.load(path, weights_only=True)  # plain data only


def test_fine_tune_from_the_shipped_file_starts_as_the_file():
    src = planners.load(LONG)
    m = build_planar(FlowMatchingModule, objective="meanflow", init_from=str(LONG),
                     map_channels=("occupancy", "sdf", "sdf_dx", "sdf_dy"), base_width=16,
                     map_width=8, cond_dim=64, activation="silu", prior_correlation="walk")
    # the module's planner with the file's sampling settings (its CFG weights, grid, prior)
    p = m.planner().with_settings(**src.settings.to_dict())
    assert p.settings.average_velocity
    scene = Scene2D.load(ROOT / "fixtures" / "scenes" / "demo.json")
    s, g = torch.tensor([[-0.8, -0.6]]), torch.tensor([[0.9, 0.7]])
    eps = torch.randn(1, 3, 64, 2, generator=torch.Generator().manual_seed(0))
    for steps in (2, 5):  # u(x, t, h) = v(x, t) exactly while the embedding is zero
        assert torch.equal(p.plan(s, g, [scene], eps, steps), src.plan(s, g, [scene], eps, steps))


def test_check_equivariance_passes_for_a_meanflow_planner(tmp_path, capsys):
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(5)
        m = build_planar(FlowMatchingModule, objective="meanflow", n_waypoints=16,
                         base_width=8, map_width=8, map_features=4, cond_dim=16,
                         map_channels=("sdf",), map_resolution=32)
        with torch.no_grad():
            m.net_ema.interval_embed[-1].weight.normal_(0, 0.5)
    path = planners.save(m.planner(), tmp_path / "mf.pt")
    code = 0
    try:
        main(["check-equivariance", "--transforms", "2", "--candidates", "1", "--steps", "2",
              "--reference-tasks", "1", "--no-franka", "--checkpoint", str(path), "--json"])
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    assert code == 0, out.err
    report = json.loads(out.out)
    assert report["passed"] is True
    checks = {(c["name"], c["dtype"]): c["max_error"] for c in report["checks"]}
    assert checks[("plan_guided", "float64")] <= 1e-9
    assert checks[("torch_vs_bfref", "float64")] <= 1e-9


# -- bf plan and bf bench ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def meanflow_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("mf") / "meanflow.pt"
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(2)
        m = build_planar(FlowMatchingModule, objective="meanflow", val_steps=2, ema_decay=0.0,
                         n_waypoints=16, multipliers=(1, 2), map_resolution=16, **NET)
    planners.save(m.planner(), path)
    return path


@pytest.mark.parametrize("steps", [1, 2])
def test_bf_plan_with_one_or_two_average_steps(meanflow_file, steps, tmp_path, capsys):
    main(["plan", "--scene", str(ROOT / "fixtures" / "scenes" / "demo.json"), "--start",
          "-0.8,-0.6", "--goal", "0.9,0.7", "--checkpoint", str(meanflow_file), "--steps",
          str(steps), "--candidates", "4", "--waypoints", "16", "--out", str(tmp_path),
          "--json"])
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["steps"] == steps
    with np.load(tmp_path / "candidates.npz", allow_pickle=False) as z:
        x = z["trajectories"]
    assert x.shape == (4, 16, 2) and np.isfinite(x).all()


def test_bench_times_a_meanflow_file_beside_the_default_and_mpd(meanflow_file):
    # bf bench --checkpoint meanflow=PATH --flow-steps 1,2: any other name is benchmarked from
    # its file, in the same interleaved run as bridgeflow and MPD
    from bflightning.evaluation import make_tasks
    from bflightning.evaluation.bench import BenchConfig, bench, default_planners
    from bflightning.scenes.planar.data import load_dataset

    arch = dict(planners.load(meanflow_file).net_kwargs)
    del arch["interval_cond"]
    ps, weights = default_planners({"meanflow": str(meanflow_file)}, net_kwargs=arch)
    tasks = make_tasks(load_dataset(ROOT / "fixtures" / "data" / "pointmass2d-tiny"), "train",
                       tasks=1, seed=0)
    cfg = BenchConfig(candidates=2, tasks=1, repeats=1, flow_steps=(1, 2),
                      diffusion_steps=(15,), rrt=False, first_valid=False)
    res = bench(ps, tasks, cfg, progress=False)
    keys = {(r["method"], r["steps"]) for r in res["rows"]}
    assert {("meanflow", 1), ("meanflow", 2), ("bridgeflow", 2), ("mpd", 15)} <= keys
    assert weights["meanflow"] == f"checkpoint {meanflow_file}"
