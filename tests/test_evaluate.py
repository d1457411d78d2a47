"""``bf evaluate`` and bflightning.evaluation: splits, SE(2) transforms, metrics bookkeeping,
bootstrap intervals, ranking, the table, the JSON rows and Fig. 3."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st
from make_modules import build_planar

from bflightning.evaluation import (
    ROW_KEYS,
    EvalTasks,
    bootstrap_ci,
    evaluate_planner,
    make_tasks,
    markdown_table,
    rank_candidates,
    task_noise,
)
from bflightning.scenes.planar.data import load_dataset
from bflightning.training import DiffusionModule, FlowMatchingModule
from bflightning.twins.scene import transform_scene
from bfref import metrics
from bfref.se2 import SE2

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "fixtures" / "data" / "pointmass2d-tiny"


@pytest.fixture(scope="module")
def data():
    return load_dataset(TINY)


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    from bflightning import planners

    m = build_planar(
        FlowMatchingModule,
        base_width=8,
        multipliers=(1, 2),
        map_width=8,
        map_features=4,
        cond_dim=16,
        map_resolution=16,
        ema_decay=0.0,
    )
    return planners.save(
        m.planner(), tmp_path_factory.mktemp("ckpt") / "tiny.pt", info={"note": "random init"}
    )


# -- statistics and ranking -----------------------------------------------------------------------
def test_bootstrap_interval_brackets_the_mean_and_is_seeded():
    v = np.r_[np.zeros(30), np.ones(70)]
    lo, hi = bootstrap_ci(v, rng=np.random.default_rng(1))
    assert lo < 0.7 < hi and 0.5 < lo and hi < 0.85
    assert (lo, hi) == bootstrap_ci(v, rng=np.random.default_rng(1))
    assert bootstrap_ci([0.5] * 9, rng=np.random.default_rng(0)) == (0.5, 0.5)
    assert all(np.isnan(bootstrap_ci([np.nan], rng=np.random.default_rng(0))))
    with pytest.raises(ValueError, match="level"):
        bootstrap_ci(v, rng=np.random.default_rng(0), level=1.0)


def test_bootstrap_interval_narrows_with_more_tasks():
    rng = np.random.default_rng(0)
    small = np.diff(bootstrap_ci(rng.random(20) < 0.5, rng=np.random.default_rng(2)))[0]
    large = np.diff(bootstrap_ci(rng.random(2000) < 0.5, rng=np.random.default_rng(2)))[0]
    assert large < small / 4


@given(K=st.integers(1, 12), seed=st.integers(0, 2**16))
@settings(max_examples=40, deadline=None)
def test_ranking_puts_valid_first_then_shorter(K, seed):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(K, 5, 2))
    valid = rng.random(K) < 0.5
    order = rank_candidates(x, valid)
    assert sorted(order.tolist()) == list(range(K))
    v, length = valid[order], metrics.path_length(x[order])
    assert np.all(v[:-1] >= v[1:])
    for group in (True, False):
        g = length[v == group]
        assert np.all(g[:-1] <= g[1:])


# -- tasks ----------------------------------------------------------------------------------------
@given(theta=st.floats(-np.pi, np.pi), tx=st.floats(-3, 3), ty=st.floats(-3, 3))
@settings(max_examples=25, deadline=None)
def test_moved_scene_has_the_moved_signed_distance(data, theta, tx, ty):
    T = SE2.from_angle(theta, (tx, ty))
    scene = data.scenes[0]
    p = np.random.default_rng(0).uniform(-1.2, 1.2, size=(200, 2))
    np.testing.assert_allclose(
        transform_scene(scene, T).signed_distance(T.apply(p)), scene.signed_distance(p), atol=1e-12
    )


def test_splits_draw_from_the_right_scenes(data):
    split = np.asarray(data.scene_split)
    tr, un = make_tasks(data, "train"), make_tasks(data, "unseen")
    assert set(split[tr.scene_index]) == {"train"} and set(split[un.scene_index]) == {"unseen"}
    assert len(tr.starts) == int(np.sum(split[data.scene_index] == "train"))
    sub = make_tasks(data, "train", tasks=5, seed=3)
    assert (
        len(sub.starts) == 5
        and sub.starts.tolist() == make_tasks(data, "train", tasks=5, seed=3).starts.tolist()
    )
    with pytest.raises(ValueError, match="split"):
        make_tasks(data, "test")


def test_se2_split_moves_scene_and_task_together(data):
    tr = make_tasks(data, "train")
    se = make_tasks(data, "se2", tasks=3 * len(tr.starts), seed=4, max_translation=2.0)
    assert len(se.starts) == 3 * len(tr.starts)
    assert not np.any(
        np.all(np.isclose(se.starts[:, None], data.starts[None]), axis=-1)
    )  # all moved
    for sc, s, g, i in zip(se.scenes, se.starts, se.goals, se.scene_index, strict=True):
        base = data.scenes[int(i)]
        # the task keeps its clearance and its length under the motion
        assert (
            sc.signed_distance(s) >= metrics.DEFAULT_MARGIN
            and sc.signed_distance(g) >= metrics.DEFAULT_MARGIN
        )
        assert any(
            np.isclose(
                np.linalg.norm(g - s), np.linalg.norm(data.goals[j] - data.starts[j]), atol=1e-12
            )
            for j in np.flatnonzero(data.scene_index == i)
        )
        assert base is not sc


def test_se2_split_is_the_train_split_moved(data):
    tr = make_tasks(data, "train", tasks=7, seed=5)
    se = make_tasks(data, "se2", tasks=7, seed=5)
    assert se.scene_index.tolist() == tr.scene_index.tolist()
    np.testing.assert_allclose(
        np.linalg.norm(se.goals - se.starts, axis=1),
        np.linalg.norm(tr.goals - tr.starts, axis=1),
        atol=1e-12,
    )
    assert not np.allclose(se.starts, tr.starts)


def test_task_noise_is_a_function_of_seed_and_task():
    assert torch.equal(task_noise(0, 3, 4, 8), task_noise(0, 3, 4, 8))
    assert not torch.equal(task_noise(0, 3, 4, 8), task_noise(0, 4, 4, 8))
    assert not torch.equal(task_noise(0, 3, 4, 8), task_noise(1, 3, 4, 8))


# -- evaluation bookkeeping -----------------------------------------------------------------------
class ExpertPlanner:
    """Returns the dataset's expert trajectories (valid by construction) or their straight lines."""

    def __init__(self, data, straight=False):
        self.data, self.straight, self.name, self.n_waypoints = data, straight, "expert", 64

    def plan(self, start, goal, scenes, eps, steps):
        s, g = start[0].numpy(), goal[0].numpy()
        i = int(
            np.flatnonzero(
                np.all(self.data.starts == s, axis=1) & np.all(self.data.goals == g, axis=1)
            )[0]
        )
        x = np.asarray(self.data.trajectories[i], dtype=np.float64)
        if self.straight:
            w = np.linspace(0, 1, x.shape[1])[None, :, None]
            x = np.broadcast_to((1 - w) * s + w * g, x.shape).copy()
        return torch.as_tensor(x)[None]


def test_expert_trajectories_score_full_marks(data):
    tasks = make_tasks(data, "unseen")
    rows = evaluate_planner(
        ExpertPlanner(data), tasks, steps=[1], candidates=8, progress=False, n_boot=50
    )
    (r,) = rows
    assert set(ROW_KEYS) <= set(r) and r["split"] == "unseen" and r["steps"] == 1
    assert (
        r["success_rate"] == 100.0 and r["valid_rate"] == 100.0 and r["collision_intensity"] == 0.0
    )
    ref = np.mean(
        [
            metrics.path_length(data.trajectories[i].astype(np.float64)).mean()
            for i in np.flatnonzero(np.asarray(data.scene_split)[data.scene_index] == "unseen")
        ]
    )
    np.testing.assert_allclose(r["path_length"], ref, rtol=1e-12)
    assert r["tasks"] == len(tasks.starts) and r["time_s"] >= 0


def test_rates_match_bfref_metrics_task_by_task(data):
    tasks = make_tasks(data, "train", tasks=6, seed=1)
    planner = ExpertPlanner(data, straight=True)
    (r,) = evaluate_planner(planner, tasks, steps=[2], candidates=8, progress=False, n_boot=200)
    per = [
        metrics.evaluate(
            planner.plan(
                torch.as_tensor(tasks.starts[i : i + 1]),
                torch.as_tensor(tasks.goals[i : i + 1]),
                None,
                None,
                2,
            )[0].numpy(),
            tasks.scenes[i],
            start=tasks.starts[i],
            goal=tasks.goals[i],
        )
        for i in range(6)
    ]
    np.testing.assert_allclose(
        r["success_rate"], 100 * np.mean([m.success for m in per]), rtol=1e-12
    )
    np.testing.assert_allclose(
        r["collision_intensity"], np.mean([m.collision_intensity for m in per]), rtol=1e-12
    )
    lo, hi = r["collision_intensity_ci"]
    assert lo <= r["collision_intensity"] <= hi


def test_repair_rows_are_separate_and_never_worse_on_a_crossing(data):
    tasks = make_tasks(data, "train", tasks=4, seed=2)
    planner = ExpertPlanner(data, straight=True)  # straight lines: many cross obstacles
    rows = evaluate_planner(
        planner, tasks, steps=[1], candidates=8, progress=False, n_boot=20, repair_steps=10
    )
    pure, fixed = rows
    assert pure["method"] == "expert" and fixed["method"] == "expert+repair"
    (again,) = evaluate_planner(planner, tasks, steps=[1], candidates=8, progress=False, n_boot=20)
    assert again["collision_intensity"] == pure["collision_intensity"]  # pure rows unchanged
    assert fixed["collision_intensity"] < pure["collision_intensity"]
    assert fixed["time_s"] >= 0


def test_markdown_table_has_one_line_per_row():
    rows = [
        {
            "method": "m",
            "steps": s,
            "split": "train",
            "success_rate": 50.0,
            "valid_rate": 12.5,
            "collision_intensity": 3.0,
            "path_length": float("nan"),
            "diversity": 0.1,
            "time_s": 0.01,
            "success_rate_ci": [40.0, 60.0],
            "valid_rate_ci": [10.0, 15.0],
            "collision_intensity_ci": [2, 4],
            "tasks": 10,
        }
        for s in (2, 5)
    ]
    lines = markdown_table(rows).splitlines()
    assert (
        len(lines) == 4 and "SR (%)" in lines[0] and "| m | 5 | train | 50 [40, 60] |" in lines[3]
    )
    assert "n/a" in lines[2]


# -- the command ----------------------------------------------------------------------------------
def test_bf_evaluate_json_on_the_tiny_tier(tiny_checkpoint, tmp_path):
    from cli.main import bf

    fig = tmp_path / "fig3.png"
    res = CliRunner().invoke(
        bf,
        [
            "evaluate",
            "--checkpoint",
            f"tiny={tiny_checkpoint}",
            "--data",
            str(TINY),
            "--split",
            "train,unseen,se2",
            "--steps",
            "2,3",
            "--candidates",
            "4",
            "--tasks",
            "2",
            "--bootstrap",
            "50",
            "--json",
            "--quiet",
            "--figure",
            str(fig),
        ],
    )
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout)
    assert [(r["split"], r["steps"]) for r in rows] == [
        (s, k) for s in ("train", "unseen", "se2") for k in (2, 3)
    ]
    for r in rows:
        assert set(ROW_KEYS) <= set(r) and r["method"] == "tiny" and r["tasks"] == 2
        assert 0 <= r["valid_rate"] <= 100 and 0 <= r["success_rate"] <= 100
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bf_evaluate_table_and_errors(tiny_checkpoint, capsys):
    from cli.main import main

    main(
        [
            "evaluate",
            "--checkpoint",
            str(tiny_checkpoint),
            "--data",
            str(TINY),
            "--steps",
            "2",
            "--candidates",
            "2",
            "--tasks",
            "1",
            "--quiet",
        ]
    )
    out = capsys.readouterr().out
    assert out.splitlines()[0].startswith("| Method | Steps | Split | SR (%)")
    assert "| bridgeflow | 2 | train |" in out
    for args, msg in (
        (["--checkpoint", str(tiny_checkpoint), "--split", "test"], "bf: error: --split"),
        (["--checkpoint", "/nonexistent.pt"], "bf: error: checkpoint not found"),
    ):
        with pytest.raises(SystemExit) as exc:
            main(["evaluate", "--data", str(TINY), *args])
        assert exc.value.code == 2
        assert msg in capsys.readouterr().err


def test_evaltasks_fields():
    assert EvalTasks._fields == ("scenes", "starts", "goals", "scene_index", "split")


def test_bf_evaluate_unguided_mpd_prior_from_one_checkpoint(tmp_path, capsys):
    from bflightning import planners
    from cli.main import main

    torch.manual_seed(0)
    module = build_planar(DiffusionModule, base_width=8, map_features=4, map_width=8, cond_dim=16,
                    canonicalize=False, ema_decay=0.0)
    path = planners.save(module.planner(), tmp_path / "mpd.pt")
    common = ["evaluate", "--data", str(TINY), "--steps", "2", "--candidates", "3", "--tasks", "2",
              "--split", "train", "--bootstrap", "20", "--quiet"]
    main(common + ["--checkpoint", f"mpd={path}", "--checkpoint", f"mpd-prior={path}",
                   "--unguided", "mpd-prior", "--json"])
    rows = {r["method"]: r for r in json.loads(capsys.readouterr().out)}
    assert set(rows) == {"mpd", "mpd-prior"}
    # the same weights and noise: only the cost guidance differs, and it moves the waypoints
    guided = planners.load(path)
    plain = guided.with_settings(guidance=None)
    assert plain.settings.guidance is None and guided.settings.guidance is not None
    data = load_dataset(TINY)
    sc = data.scenes[0]
    start = torch.tensor([[-0.8, -0.8]], dtype=torch.float64)
    goal = torch.tensor([[0.8, 0.8]], dtype=torch.float64)
    eps = torch.randn(1, 3, 64, 2, generator=torch.Generator().manual_seed(0))
    a, b = guided.plan(start, goal, [sc], eps, 2), plain.plan(start, goal, [sc], eps, 2)
    assert (a - b).abs().max() > 1e-4
    flow = planners.FlowPlanner(guided.space, guided.net, planners.FlowSettings())
    with pytest.raises(ValueError, match="unknown FlowSettings key"):  # a flow has no guidance
        flow.with_settings(guidance=None)
    with pytest.raises(SystemExit) as exc:
        main(common + ["--checkpoint", f"mpd={path}", "--unguided", "nope"])
    assert exc.value.code == 2 and "--unguided nope" in capsys.readouterr().err


def test_bf_evaluate_franka_rows_on_the_tiny_fixture(capsys):
    """A Franka dataset switches bf evaluate to the joint-space rows
    (bflightning.evaluation.franka)."""
    from cli.main import main

    ck = ROOT / "fixtures" / "checkpoints" / "franka-small.pt"
    data = ROOT / "fixtures" / "data" / "franka-tiny"
    main(["evaluate", "--checkpoint", f"bridgeflow={ck}", "--data", str(data),
          "--split", "train,unseen", "--steps", "2", "--candidates", "2", "--bootstrap", "20",
          "--json", "--quiet"])
    rows = json.loads(capsys.readouterr().out)
    assert [(r["method"], r["steps"], r["split"]) for r in rows] == [
        ("expert", 0, "train"), ("expert", 0, "unseen"),  # the experts' row comes first
        ("bridgeflow", 2, "train"), ("bridgeflow", 2, "unseen")]
    rows = [r for r in rows if r["method"] != "expert"]
    for r in rows:
        assert 0 <= r["valid_rate"] <= 100 and r["tasks"] >= 1 and r["time_s"] > 0
        lo, hi = r["valid_rate_ci"]
        assert lo <= r["valid_rate"] <= hi
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "--checkpoint", str(ck), "--data", str(data), "--split", "se2"])
    assert exc.value.code == 2 and "Franka dataset" in capsys.readouterr().err


def test_bf_evaluate_franka_applies_omega_and_time_power(capsys, monkeypatch, tmp_path):
    """--omega, --time-power and --sigma reach the Franka planners (they used to be dropped there
    silently); options the Franka rows cannot honour are one-line errors."""
    from bflightning.evaluation import franka
    from cli.main import main

    seen = []
    table = franka.evaluate_table

    def spy(planners, *a, **k):
        seen.extend(p for _, p, _ in planners)
        return table(planners, *a, **k)

    monkeypatch.setattr(franka, "evaluate_table", spy)
    ck = ROOT / "fixtures" / "checkpoints" / "franka-small.pt"
    data = ROOT / "fixtures" / "data" / "franka-tiny"
    common = ["evaluate", "--checkpoint", f"bridgeflow={ck}", "--data", str(data), "--split",
              "train", "--steps", "2", "--candidates", "2", "--bootstrap", "20", "--json",
              "--quiet"]
    main(common + ["--omega", "1.5", "--time-power", "0.65", "--sigma", "0.2"])
    capsys.readouterr()
    assert (seen[0].settings.omega, seen[0].settings.time_power,
            seen[0].settings.sigma) == (1.5, 0.65, 0.2)
    for extra, flag in ((["--unguided", "x"], "--unguided"),):
        with pytest.raises(SystemExit) as exc:
            main(common + extra)
        err = capsys.readouterr().err
        assert exc.value.code == 2 and flag in err and err.count("\n") == 1
    # an arm diffusion planner alone: the flow settings are refused, not dropped
    from make_modules import build_joint

    from bflightning.planners import save
    from bflightning.training import DiffusionModule

    mpd = save(build_joint(DiffusionModule, base_width=8, map_width=4, cond_dim=16,
                           diffusion_steps=10, val_steps=2).planner(), tmp_path / "mpd.pt")
    for flag in ("--sigma", "--time-power"):
        with pytest.raises(SystemExit) as exc:
            main([*common[:1], "--checkpoint", f"mpd={mpd}", *common[3:], flag, "0.2"])
        err = capsys.readouterr().err
        assert exc.value.code == 2 and flag in err and err.count("\n") == 1


TABLE2D = ROOT / "fixtures" / "checkpoints" / "table2d"


@pytest.mark.parametrize("name, frame, method", [("bridgeflow", True, None),
                                                 ("flowmp", False, None),
                                                 ("mpd", False, "diffusion")])
def test_shipped_table_checkpoints_evaluate_without_training(name, frame, method, capsys):
    """The small-tier checkpoints of docs/results.md ship (<= 10 MB each, sha256 in a manifest) and
    bf evaluate runs on them from a clean clone."""
    import hashlib

    from cli.main import main

    path = TABLE2D / f"{name}.pt"
    data = path.read_bytes()
    assert len(data) <= 10 * 2**20
    manifest = json.loads((TABLE2D / f"{name}.manifest.json").read_text())
    assert manifest["sha256"] == hashlib.sha256(data).hexdigest()
    assert manifest["planner"].get("canonicalize", True) is frame
    assert manifest["planner"].get("method") == method
    assert manifest["info"]["global_step"] == 1000
    main(["evaluate", "--checkpoint", f"{name}={path}", "--data", str(TINY), "--split", "unseen",
          "--steps", "2", "--candidates", "2", "--tasks", "1", "--bootstrap", "10", "--json",
          "--quiet"])
    (row,) = json.loads(capsys.readouterr().out)
    assert row["method"] == name and row["tasks"] == 1 and 0 <= row["valid_rate"] <= 100


def test_bf_evaluate_sigma_is_the_planner_setting(tmp_path, capsys):
    """--sigma plans every flow checkpoint at that prior scale: the rows are those of the same
    weights stored with sigma set (export_checkpoint.py --set), except the times; it is refused
    where no checkpoint is a flow, and for a scale <= 0."""
    import subprocess
    import sys

    from cli.main import main

    ck = ROOT / "fixtures" / "checkpoints" / "pointmass2d-long.pt"
    data = ROOT / "fixtures" / "data" / "pointmass2d-tiny"
    narrow = tmp_path / "narrow.pt"
    r = subprocess.run([sys.executable, str(ROOT / "fixtures" / "checkpoints" /
                                            "export_checkpoint.py"), str(ck), str(narrow),
                        "--set", "sigma=0.25"], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    common = ["evaluate", "--data", str(data), "--split", "train,unseen", "--steps", "2",
              "--candidates", "8", "--tasks", "4", "--bootstrap", "20", "--json", "--quiet"]

    def rows(extra):
        main(common + extra)
        out = json.loads(capsys.readouterr().out)
        for row in out:
            row.pop("time_s")
        return out

    flag = rows(["--checkpoint", f"b={ck}", "--sigma", "0.25"])
    stored = rows(["--checkpoint", f"b={narrow}"])
    default = rows(["--checkpoint", f"b={ck}"])
    assert flag == stored
    assert flag != default  # the scale is used: another prior, other candidates
    mpd = ROOT / "fixtures" / "checkpoints" / "table2d" / "mpd.pt"
    for extra in (["--checkpoint", f"mpd={mpd}", "--sigma", "0.3"],
                  ["--checkpoint", f"b={ck}", "--sigma", "0"]):
        with pytest.raises(SystemExit) as e:
            main(common + extra)
        err = capsys.readouterr().err
        assert e.value.code == 2 and "--sigma" in err and err.count("\n") == 1


def test_evaluate_planner_is_one_name_for_both_robots(data):
    """``evaluate_planner`` picks the robot's scoring from ``planner.space.kind``: the planar
    rows on EvalTasks, the Panda's per-task rows on a Franka dataset path (a path or a Planner)."""
    franka = ROOT / "fixtures" / "data" / "franka-tiny"
    arm = ROOT / "fixtures" / "checkpoints" / "franka-small.pt"
    point = ROOT / "fixtures" / "checkpoints" / "pointmass2d-small.pt"
    tasks = make_tasks(data, "train", tasks=1, seed=0)
    with pytest.raises(ValueError, match="scored on EvalTasks"):
        evaluate_planner(point, str(franka))
    with pytest.raises(ValueError, match=r"an arm \(Panda\) planner is scored on an arm dataset"):
        evaluate_planner(arm, tasks)
    (row,) = evaluate_planner(arm, str(franka), task_indices=[0], candidates=2, steps=1)
    assert row["index"] == 0 and 0.0 <= row["valid_rate"] <= 1.0
