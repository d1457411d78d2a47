"""``bf bench`` with the guided flow, the time to a first valid plan against the expert pipeline
and the refine hook (issue 12, item 6; no timing is asserted)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "fixtures" / "data" / "pointmass2d-tiny"
SMALL_NET = {"base_width": 8, "multipliers": (1, 2), "map_width": 8, "map_features": 4,
             "cond_dim": 16, "map_resolution": 16}


@pytest.fixture(scope="module")
def tasks():
    from bflightning.evaluation import make_tasks
    from bflightning.scenes.planar.data import load_dataset

    return make_tasks(load_dataset(TINY), "train", tasks=2, seed=0)


def test_guided_rows_first_valid_and_the_refine_hook(tasks):
    from bflightning.evaluation.bench import BenchConfig, bench, default_planners, markdown_bench
    from bflightning.planners import FLOW_GUIDANCE

    planners, weights = default_planners(net_kwargs=SMALL_NET, guidance=FLOW_GUIDANCE)
    assert [p.name for p in planners] == ["bridgeflow", "bridgeflow+guide", "flowmp", "mpd",
                                          "mpd-prior"]
    assert planners[1].settings.cost_guidance == FLOW_GUIDANCE
    assert planners[1].net is planners[0].net
    assert planners[0].settings.cost_guidance is None
    planners = [p for p in planners if p.method == "flow"]
    calls = []

    def refine(x, start, goal, scenes):
        assert x.shape[0] == 1 and start.shape == (1, 2) and len(scenes) == 1
        calls.append(x.shape)
        return x

    cfg = BenchConfig(candidates=4, tasks=2, repeats=2, flow_steps=(2,), first_valid=True)
    res = bench(planners, tasks, cfg, progress=False, refine=refine)
    rows = {r["method"]: r for r in res["rows"]}
    assert list(rows) == ["bridgeflow", "bridgeflow+guide", "flowmp", "rrt-connect", "expert"]
    assert len(calls) == 3 * 2 * 2  # every plan of every round went through the hook
    for name in ("bridgeflow", "bridgeflow+guide", "flowmp"):
        r = rows[name]
        assert r["refine"] is True and r["refine_s"] >= 0 and r["rank_s"] > 0
        assert 0 <= r["found"] <= r["calls"] == 4
        assert (r["first_valid_s"] is None) == (r["found"] == 0)
    g = rows["bridgeflow+guide"]
    assert g["ratio_to_base"] == pytest.approx(g["median_s"] / rows["bridgeflow"]["median_s"])
    e = rows["expert"]
    assert e["calls"] == 4 and 0 <= e["found"] <= 4 and e["refine"] is False
    text = markdown_bench(res, weights)
    assert "| First valid (ms) |" in text.splitlines()[0]
    assert "RRT-Connect + shortcut + B-spline" in text and "of base" in text


def test_bf_bench_guidance_and_refine_flags(capsys, tmp_path):
    from bflightning import planners
    from bflightning.nets import PlannerNet
    from bflightning.planners import FlowSettings, make_planner
    from bflightning.spaces import PlanarSpace
    from cli.main import main

    torch.set_num_threads(1)
    net = PlannerNet(**SMALL_NET).eval()
    p = make_planner(PlanarSpace(map_resolution=16), net, FlowSettings(),
                     net_kwargs={**SMALL_NET, "multipliers": [1, 2]})
    ckpt = planners.save(p, tmp_path / "bf.pt")
    main(["bench", "--checkpoint", f"bridgeflow={ckpt}", "--data", str(TINY), "--tasks", "1",
          "--repeats", "1", "--candidates", "2", "--flow-steps", "2", "--diffusion-steps", "5",
          "--guidance", "--refine", "3", "--json", "--quiet"])
    res = json.loads(capsys.readouterr().out)
    methods = [r["method"] for r in res["rows"]]
    assert methods == ["bridgeflow", "bridgeflow+guide", "flowmp", "mpd", "mpd-prior",
                       "rrt-connect", "expert"]
    planned = [r for r in res["rows"] if r["steps"] is not None]
    assert all(r["refine"] is True and r["refine_s"] > 0 for r in planned)
    assert res["rows"][-1]["refine"] is False  # the expert pipeline is not refined
    assert res["weights"]["bridgeflow+guide"] == res["weights"]["bridgeflow"]
