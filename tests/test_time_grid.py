"""The Euler time grid ``t_k = (k / steps) ** time_power`` (bfref spec, torch twin, planner
setting, bf plan / bf evaluate options). ``time_power = 1`` must stay Eq. (7) bit for bit."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from bflightning import planners
from bflightning.planners import FlowSettings
from bflightning.twins import sampler as tsampler
from bfref import fields
from bfref import sampler as rsampler
from bfref.scene import Scene2D

ROOT = Path(__file__).resolve().parents[1]
CKPT = ROOT / "fixtures" / "checkpoints"
DEMO = Scene2D.load(ROOT / "fixtures" / "scenes" / "demo.json")


def _uniform_euler(field, x, steps):
    """Eq. (7) as written before the grid existed."""
    for k in range(steps):
        x = x + (1.0 / steps) * field(x, k / steps)
    return x


@pytest.mark.parametrize("steps", [1, 2, 3, 5, 7])
def test_power_one_is_the_uniform_grid_bit_for_bit(steps):
    rng = np.random.default_rng(0)
    x0 = rng.standard_normal((3, 8, 2))

    def field(x, t):
        return np.sin(3.0 * x) * (1.0 + t)

    np.testing.assert_array_equal(rsampler.euler(field, x0, steps),
                                  _uniform_euler(field, x0, steps))
    ts, dts = rsampler.euler_grid(steps)
    assert ts == [k / steps for k in range(steps)] and dts == [1.0 / steps] * steps
    assert tsampler.euler_grid(steps) == (ts, dts)


@pytest.mark.parametrize("p", [0.3, 0.5, 0.8, 1.7])
def test_grid_is_increasing_from_0_to_1_and_twins_agree(p):
    t = rsampler.euler_times(4, p)
    assert t[0] == 0.0 and t[-1] == 1.0 and np.all(np.diff(t) > 0)
    np.testing.assert_allclose(t, (np.arange(5) / 4) ** p, rtol=1e-15, atol=0)
    np.testing.assert_array_equal(tsampler.euler_times(4, p).numpy(), t)
    ts, dts = rsampler.euler_grid(4, p)
    assert ts == t[:-1].tolist() and np.isclose(sum(dts), 1.0, rtol=0, atol=1e-15)


@pytest.mark.parametrize("p", [0.4, 1.0, 2.5])
def test_any_grid_lands_exactly_on_a_straight_path_target(p):
    """The conditional field toward a fixed x1, (x1 - x) / (1 - t), is integrated exactly on any
    grid: the last step lands on x1 (the first moves to x0 + t_1 (x1 - x0) and so on)."""
    rng = np.random.default_rng(1)
    x0, x1 = rng.standard_normal((2, 4, 6, 2))
    path = rsampler.euler(lambda x, t: (x1 - x) / (1.0 - t), x0, 3, time_power=p,
                          return_path=True)
    t = rsampler.euler_times(3, p)
    for k in range(4):
        np.testing.assert_allclose(path[k], x0 + t[k] * (x1 - x0), rtol=0, atol=1e-12)


def test_torch_twin_matches_bfref_on_a_non_uniform_grid():
    rng = np.random.default_rng(2)
    x0 = rng.standard_normal((2, 8, 2))
    a = rsampler.euler(lambda x, t: np.cos(x) * t - x, x0, 4, time_power=0.6, return_path=True)
    b = tsampler.euler(lambda x, t: torch.cos(x) * t - x, torch.as_tensor(x0), 4, time_power=0.6,
                       return_path=True)
    np.testing.assert_allclose(b.numpy(), a, rtol=0, atol=1e-15)


@pytest.mark.parametrize("bad", [0, 0.0, -1.0, float("nan"), float("inf"), True, "0.5"])
def test_bad_time_power_is_a_one_line_error_naming_it(bad):
    for f in (lambda: rsampler.euler_times(2, bad), lambda: tsampler.euler_times(2, bad),
              lambda: rsampler.euler(lambda x, t: x, np.zeros((2, 2)), 2, time_power=bad)):
        with pytest.raises(ValueError, match="time_power") as e:
            f()
        assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="time_power"):
        FlowSettings(time_power=bad)


def test_reference_plan_takes_the_grid():
    eps = np.random.default_rng(3).standard_normal((4, 16, 2))
    kw = dict(sigma=0.1, steps=2, scene=DEMO)
    start, goal = np.array([-0.85, -0.85]), np.array([0.85, 0.8])
    x1 = rsampler.plan(fields.repulsion_field(), start, goal, eps, **kw)
    assert np.array_equal(x1, rsampler.plan(fields.repulsion_field(), start, goal, eps,
                                            time_power=1.0, **kw))
    xp = rsampler.plan(fields.repulsion_field(), start, goal, eps, time_power=0.5, **kw)
    assert not np.allclose(xp, x1)
    np.testing.assert_allclose(xp[:, 0], np.broadcast_to(start, (4, 2)), rtol=0, atol=1e-12)
    np.testing.assert_allclose(xp[:, -1], np.broadcast_to(goal, (4, 2)), rtol=0, atol=1e-12)


def _task():
    start = torch.tensor([[-0.85, -0.85]], dtype=torch.float64)
    goal = torch.tensor([[0.85, 0.8]], dtype=torch.float64)
    eps = torch.randn(1, 3, 64, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    return start, goal, eps


def test_planner_setting_changes_the_plan_and_keeps_ends_and_equivariance():
    from bflightning.twins.scene import transform_scene
    from bfref.se2 import SE2

    p = planners.load(CKPT / "pointmass2d-small.pt", dtype=torch.float64)
    assert p.settings.time_power == 1.0  # files without the key: the uniform grid
    start, goal, eps = _task()
    x = p.plan(start, goal, [DEMO], eps, 2)
    assert torch.equal(x, p.with_settings(time_power=1.0).plan(start, goal, [DEMO], eps, 2))
    q = p.with_settings(time_power=0.5)
    y = q.plan(start, goal, [DEMO], eps, 2)
    assert (y - x).abs().max() > 1e-3
    np.testing.assert_allclose(y[0, :, 0].numpy(), start.expand(3, 2).numpy(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(y[0, :, -1].numpy(), goal.expand(3, 2).numpy(), rtol=0, atol=1e-12)
    T = SE2.from_angle(-1.1, [0.2, 0.4])
    z = q.plan(torch.as_tensor(T.apply(start.numpy())), torch.as_tensor(T.apply(goal.numpy())),
               [transform_scene(DEMO, T)], eps, 2)
    np.testing.assert_allclose(z[0].numpy(), T.apply(y[0].numpy()), rtol=0, atol=1e-9)
    # the path's states sit on the grid's times: path[1] is x0 + t_1 v(x0, 0)
    path = q.path(start, goal, [DEMO], eps, 2, frame="net")
    assert path.shape[0] == 3 and torch.allclose(path[-1], q.sample(q.space.task(
        start, goal, [DEMO]), eps, 2), rtol=0, atol=1e-12)


def test_cost_guidance_follows_the_grid(monkeypatch):
    """guide_from is compared with the steps' end times on the grid: 2 steps at power 0.5 end at
    0.707 and 1, so guide_from 0.6 guides both steps; at power 1 (0.5, 1) only the last."""
    from bflightning.spaces import PlanarSpace

    calls = []
    guide = PlanarSpace.guide

    def counting(self, *a, **k):
        calls.append(1)
        return guide(self, *a, **k)

    monkeypatch.setattr(PlanarSpace, "guide", counting)
    p = planners.load(CKPT / "pointmass2d-small.pt", dtype=torch.float64)
    start, goal, eps = _task()
    g = p.with_guidance(guide_from=0.6, time_power=0.5)
    g.plan(start, goal, [DEMO], eps, 2)
    assert len(calls) == 2
    calls.clear()
    g.with_settings(time_power=1.0).plan(start, goal, [DEMO], eps, 2)
    assert len(calls) == 1


def test_bf_plan_and_evaluate_take_time_power(tmp_path, capsys):
    from cli.main import main

    args = ["plan", "--scene", str(ROOT / "fixtures" / "scenes" / "demo.json"), "--start",
            "-0.85,-0.85", "--goal", "0.85,0.8", "--out", str(tmp_path), "--candidates", "4",
            "--json", "--refine", "0", "--steps", "2"]
    main(args + ["--time-power", "0.5"])
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["time_power"] == 0.5 and res["steps"] == 2
    main(args + ["--reference"])
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["time_power"] == 1.0 and res["method"] == "reference"
    for bad in ("0", "-0.5", "nan"):
        with pytest.raises(SystemExit) as e:
            main(args + ["--time-power", bad])
        err = capsys.readouterr().err
        assert e.value.code == 2 and "--time-power" in err and err.count("\n") == 1
    with pytest.raises(SystemExit) as e:
        main(args + ["--time-power", "0.5", "--checkpoint", str(CKPT / "table2d" / "mpd.pt")])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "--time-power" in err and "diffusion" in err
    with pytest.raises(SystemExit) as e:
        main(["evaluate", "--checkpoint", f"mpd={CKPT / 'table2d' / 'mpd.pt'}", "--data",
              str(ROOT / "fixtures" / "data" / "pointmass2d-tiny"), "--time-power", "0.5",
              "--quiet"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "--time-power" in err and err.count("\n") == 1


def test_export_script_stores_setting_overrides(tmp_path):
    import subprocess
    import sys

    script = ROOT / "fixtures" / "checkpoints" / "export_checkpoint.py"
    dst = tmp_path / "p.pt"
    r = subprocess.run([sys.executable, str(script), str(CKPT / "pointmass2d-small.pt"), str(dst),
                        "--set", "omega=2", "--set", "time_power=0.65"],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    s = planners.load(dst).settings
    assert (s.omega, s.time_power) == (2.0, 0.65)
    manifest = json.loads(dst.with_suffix(".manifest.json").read_text())
    assert manifest["settings"]["omega"] == 2.0 and manifest["settings"]["time_power"] == 0.65
    r = subprocess.run([sys.executable, str(script), str(CKPT / "pointmass2d-small.pt"), str(dst),
                        "--set", "time_power=0"], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2 and "time_power" in r.stderr.splitlines()[-1]


# -- the guidance weight per step count (FlowSettings.step_omega) ------------------------------
def test_step_omega_round_trips_and_rejects_bad_pairs():
    s = FlowSettings(omega=2.0, step_omega=[[2, 1.25]])
    assert s.step_omega == ((2, 1.25),) and s.omega_at(2) == 1.25 and s.omega_at(5) == 2.0
    assert FlowSettings.from_dict(json.loads(json.dumps(s.to_dict()))) == s
    assert FlowSettings().step_omega == () and FlowSettings.from_dict({}).omega_at(2) == 1.0
    for bad in ([[2, 1.0], [2, 1.5]], [[0, 1.0]], [[2]], [2, 1.0], "2:1.25", [[2, float("nan")]]):
        with pytest.raises(ValueError, match="step_omega") as e:
            FlowSettings(step_omega=bad)
        assert "\n" not in str(e.value)


def test_an_explicit_omega_clears_step_omega():
    s = FlowSettings(omega=2.0, step_omega=((2, 1.25),))
    assert s.replace(omega=3.0).step_omega == () and s.replace(omega=3.0).omega_at(2) == 3.0
    assert s.replace(omega=3.0, step_omega=((5, 1.0),)).omega_at(5) == 1.0
    assert s.replace(time_power=0.5).step_omega == ((2, 1.25),)


def test_planner_plans_each_step_count_at_its_weight():
    p = planners.load(CKPT / "pointmass2d-small.pt", dtype=torch.float64)
    q = p.with_settings(omega=2.0, step_omega=((2, 1.25),))
    start, goal, eps = _task()
    for steps, w in ((2, 1.25), (3, 2.0)):
        want = p.with_settings(omega=w).plan(start, goal, [DEMO], eps, steps)
        assert torch.equal(q.plan(start, goal, [DEMO], eps, steps), want)
        path = q.path(start, goal, [DEMO], eps, steps)
        assert torch.equal(path[-1], want)


def test_bf_plan_reports_the_weight_it_used(tmp_path, capsys):
    from cli.main import main

    src = tmp_path / "p.pt"
    planners.save(planners.load(CKPT / "pointmass2d-small.pt").with_settings(
        omega=2.0, step_omega=((2, 1.25),)), src)
    args = ["plan", "--scene", str(ROOT / "fixtures" / "scenes" / "demo.json"), "--start",
            "-0.85,-0.85", "--goal", "0.85,0.8", "--out", str(tmp_path), "--candidates", "2",
            "--json", "--refine", "0", "--checkpoint", str(src)]
    for extra, w in ((["--steps", "2"], 1.25), (["--steps", "3"], 2.0),
                     (["--steps", "2", "--omega", "3"], 3.0)):
        main(args + extra)
        assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["omega"] == w
