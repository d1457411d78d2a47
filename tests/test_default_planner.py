"""The planner ``bf plan`` uses by default (fixtures/checkpoints/pointmass2d-long.pt, issue 11's
long run): what its manifest says it is, and the README's demo as a new user runs it."""

import json
from pathlib import Path

import numpy as np

from bflightning.planners import load
from cli.commands.plan import SHIPPED_CHECKPOINT
from cli.main import main

ROOT = Path(__file__).resolve().parents[1]
DEMO_TASK = ["--scene", str(ROOT / "fixtures" / "scenes" / "demo.json"), "--start", "-0.85,-0.85",
             "--goal", "0.85,0.8"]
#: measured on this file, 2026-12-20: RAW_VALID of 40 demo candidates valid as sampled (5 Euler
#: steps, the planner's default, at its omega 2 and time_power 0.65), REFINED_VALID after bf
#: plan's default refinement
RAW_VALID, REFINED_VALID = 34, 40


def test_default_planner_is_the_long_run():
    assert SHIPPED_CHECKPOINT.name == "pointmass2d-long.pt"
    manifest = json.loads(SHIPPED_CHECKPOINT.with_suffix(".manifest.json").read_text())
    info = manifest["info"]
    assert manifest["dtype_stored"] == "float16"
    assert info["config"] == "configs/pointmass2d-long.yaml" and info["weights"] == "net_ema"
    assert info["train_cpu_s_total"] >= 7200  # the "at least 2 hours of CPU"
    p = load(SHIPPED_CHECKPOINT)
    assert p.settings.prior_correlation == "walk"
    # the sampling settings chosen on held-out tasks (docs/training.md, "Sampling levers")
    assert (p.settings.steps, p.settings.omega, p.settings.time_power) == (5, 2.0, 0.65)
    assert p.settings.step_omega == ((2, 1.25),) and p.settings.encode_map_once
    assert manifest["settings"]["step_omega"] == [[2, 1.25]]
    assert list(p.space.map_channels) == ["occupancy", "sdf", "sdf_dx", "sdf_dy"]


def test_readme_demo_with_the_default_planner(tmp_path, capsys):
    main(["plan", *DEMO_TASK, "--out", str(tmp_path), "--json"])
    got = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert got["planner"] == f"checkpoint {SHIPPED_CHECKPOINT}"
    assert got["method"] == "bridgeflow+refine" and got["candidates"] == 40
    assert got["n_valid"] >= 30  # issue 11's target for the demo
    assert got["n_valid"] >= REFINED_VALID - 2
    # float32 rounding may flip a border case
    assert got["before_refine"]["n_valid"] >= RAW_VALID - 2
    assert got["before_refine"]["n_valid"] >= 30  # the target, met by the raw samples too
    assert (got["steps"], got["omega"], got["time_power"]) == (5, 2.0, 0.65)
    with np.load(tmp_path / "candidates.npz", allow_pickle=False) as z:
        x, start, goal = z["trajectories"], z["start"], z["goal"]
    np.testing.assert_allclose(x[:, 0], np.broadcast_to(start, (40, 2)), rtol=0, atol=1e-12)
    np.testing.assert_allclose(x[:, -1], np.broadcast_to(goal, (40, 2)), rtol=0, atol=1e-12)
