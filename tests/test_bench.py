"""``bf bench``: the rows, the ratios, the overhead ratio, RRT-Connect and the command (no timing
is asserted: speed targets are reported, never tested)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from make_modules import build_planar

from bflightning.training import FlowMatchingModule

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "fixtures" / "data" / "pointmass2d-tiny"
SMALL_NET = {
    "base_width": 8,
    "multipliers": (1, 2),
    "map_width": 8,
    "map_features": 4,
    "cond_dim": 16,
    "map_resolution": 16,
}


@pytest.fixture(scope="module")
def result():
    from bflightning.evaluation import make_tasks
    from bflightning.evaluation.bench import BenchConfig, bench, default_planners
    from bflightning.scenes.planar.data import load_dataset

    planners, weights = default_planners(net_kwargs=SMALL_NET)
    tasks = make_tasks(load_dataset(TINY), "train", tasks=2, seed=0)
    cfg = BenchConfig(candidates=4, tasks=2, repeats=2, flow_steps=(2, 3), diffusion_steps=(5,))
    res = bench(planners, tasks, cfg, progress=False)
    return res, weights


def test_every_method_and_step_count_has_a_row(result):
    res, weights = result
    keys = [(r["method"], r["steps"]) for r in res["rows"]]
    assert keys == [
        ("bridgeflow", 2),
        ("bridgeflow", 3),
        ("flowmp", 2),
        ("flowmp", 3),
        ("mpd", 5),
        ("mpd-prior", 5),
        ("rrt-connect", None),
    ]
    assert set(weights.values()) == {"random-init"}
    for r in res["rows"]:
        assert {"method", "steps", "median_s", "ratio_to_bridgeflow_2"} <= set(r)
        assert r["median_s"] > 0
    calls = {r["calls"] for r in res["rows"]}
    assert calls == {2 * 2}  # repeats x tasks, for every configuration


def test_ratios_are_relative_to_bridgeflow_at_two_steps(result):
    res, _ = result
    rows = {(r["method"], r["steps"]): r for r in res["rows"]}
    assert rows[("bridgeflow", 2)]["ratio_to_bridgeflow_2"] == 1.0
    ref = rows[("bridgeflow", 2)]["median_s"]
    for r in res["rows"]:
        assert r["ratio_to_bridgeflow_2"] == pytest.approx(r["median_s"] / ref, rel=1e-12)


def test_overhead_ratio_uses_the_measured_forward(result):
    res, _ = result
    rows = {(r["method"], r["steps"]): r for r in res["rows"]}
    assert set(res["overhead_ratio"]) == {"2", "3"} and res["forward_s"] > 0
    assert res["map_s"] > 0 and res["encode_s"] > 0
    for s in (2, 3):
        expect = rows[("bridgeflow", s)]["median_s"] / (s * res["forward_s"])
        assert res["overhead_ratio"][str(s)] == pytest.approx(expect, rel=1e-12)
        assert rows[("bridgeflow", s)]["overhead_ratio"] == res["overhead_ratio"][str(s)]
    assert rows[("rrt-connect", None)]["solved"] <= rows[("rrt-connect", None)]["calls"]
    assert res["threads"] == 1 and res["candidates"] == 4


def test_random_planners_share_one_architecture():
    from bflightning.evaluation.bench import default_planners

    planners, _ = default_planners(net_kwargs=SMALL_NET)
    shapes = {tuple((k, tuple(v.shape)) for k, v in p.net.state_dict().items()) for p in planners}
    assert len(shapes) == 1
    assert [p.name for p in planners] == ["bridgeflow", "flowmp", "mpd", "mpd-prior"]
    assert planners[2].settings.guidance is not None and planners[3].settings.guidance is None


def test_markdown_names_random_init(result):
    from bflightning.evaluation.bench import markdown_bench

    res, weights = result
    text = markdown_bench(res, weights)
    assert text.splitlines()[0].startswith("| Method | Steps | Median latency (ms)")
    assert "random-init: a randomly initialised network" in text and "target <= 1.15" in text


def test_bf_bench_command_on_the_tiny_tier(capsys, tmp_path):
    from bflightning import planners
    from cli.main import main

    torch.set_num_threads(1)
    m = build_planar(FlowMatchingModule, **SMALL_NET, ema_decay=0.0)
    ckpt = planners.save(m.planner(), tmp_path / "bf.pt")
    main(
        [
            "bench",
            "--checkpoint",
            f"bridgeflow={ckpt}",
            "--data",
            str(TINY),
            "--tasks",
            "1",
            "--repeats",
            "1",
            "--candidates",
            "2",
            "--flow-steps",
            "2",
            "--diffusion-steps",
            "5",
            "--no-rrt",
            "--json",
            "--quiet",
        ]
    )
    res = json.loads(capsys.readouterr().out)
    assert [r["method"] for r in res["rows"]] == ["bridgeflow", "flowmp", "mpd", "mpd-prior"]
    assert (
        res["weights"]["bridgeflow"].startswith("checkpoint ")
        and res["weights"]["mpd"] == "random-init"
    )
    assert "2" in res["overhead_ratio"]
    with pytest.raises(SystemExit) as exc:
        main(["bench", "--data", str(TINY), "--flow-steps", "3"])
    assert exc.value.code == 2 and "must include 2" in capsys.readouterr().err
