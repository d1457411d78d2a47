"""``bf check-equivariance``: passes on a random network, ``--json`` parses, bad input is one
line, failing checks are named."""

import json
from pathlib import Path

import pytest
import torch
from make_modules import build_planar

from bflightning.training import FlowMatchingModule
from cli.main import main


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    # tiny tensors: on the shared 2-core machine two OpenMP threads spin against other jobs and
    # were measured 10-25x slower than one (e.g. 21 s vs 0.8 s for one small equivariance check)
    n = torch.get_num_threads()
    yield
    assert torch.get_num_threads() == n  # the command restores the thread count


FAST = ["--transforms", "1", "--candidates", "1", "--steps", "1", "--reference-tasks", "1"]


def run(args, capsys):
    code = 0
    try:
        main(["check-equivariance", *args])
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def test_passes_on_a_random_network_and_json_parses(capsys):
    code, out, err = run([*FAST, "--json"], capsys)
    assert code == 0, err
    report = json.loads(out)
    assert report["passed"] is True
    assert {(c["name"], c["dtype"]) for c in report["checks"]} >= {
        ("canonical_map", "float64"),
        ("velocity_guided", "float32"),
        ("plan_guided", "float64"),
        ("torch_vs_bfref", "float32"),
    }
    for c in report["checks"]:
        assert set(c) == {"name", "dtype", "max_error", "tolerance"}
        assert 0 <= c["max_error"] <= c["tolerance"]


def test_table_output_names_every_check(capsys):
    code, out, _ = run([*FAST, "--scenes", "fixtures/scenes/demo.json", "--seed", "3"], capsys)
    assert code == 0
    for name in ("canonical_map", "velocity_unguided", "plan_guided", "torch_vs_bfref"):
        assert name in out


@pytest.mark.parametrize(
    "args,msg",
    [
        (["--scenes", "no/such/scene.json"], "scene file not found"),
        (["--checkpoint", "no/such.ckpt"], ""),
    ],
)
def test_bad_input_is_a_one_line_error(args, msg, capsys):
    code, out, err = run([*FAST, *args], capsys)
    assert code == 2 and err.startswith("bf: error:") and msg in err
    assert len(err.strip().splitlines()) == 1


def test_passes_on_a_saved_checkpoint(tmp_path, capsys):
    import torch

    from bflightning import planners

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(5)
        module = build_planar(
            FlowMatchingModule,
            n_waypoints=16,
            base_width=8,
            map_width=8,
            map_features=4,
            cond_dim=16,
            map_channels=("sdf",),
            map_resolution=32,
        )
    path = planners.save(module.planner(), tmp_path / "planner.pt")
    code, out, err = run([*FAST, "--checkpoint", str(path), "--json"], capsys)
    assert code == 0, err
    assert json.loads(out)["passed"] is True


def test_exits_non_zero_naming_each_failing_check(monkeypatch, capsys):
    from bflightning.evaluation import equivariance

    monkeypatch.setitem(equivariance.TOLERANCES, ("plan_guided", "float64"), -1.0)
    monkeypatch.setitem(equivariance.TOLERANCES, ("velocity_unguided", "float32"), -1.0)
    code, out, err = run([*FAST, "--json"], capsys)
    assert code == 1
    assert json.loads(out)["passed"] is False
    assert "check failed: plan_guided (float64)" in err
    assert "check failed: velocity_unguided (float32)" in err
    assert err.count("check failed") == 2


SHIPPED = Path(__file__).resolve().parents[1] / "fixtures" / "checkpoints" / "pointmass2d-small.pt"


@pytest.mark.skipif(not SHIPPED.exists(), reason="no shipped checkpoint yet")
def test_passes_on_the_shipped_checkpoint(capsys):
    code, out, err = run([*FAST, "--checkpoint", str(SHIPPED), "--json"], capsys)
    assert code == 0, err
    assert json.loads(out)["passed"] is True


@pytest.mark.parametrize("name", ["pointmass2d-long.pt", "pointmass2d-reflow.pt"])
def test_passes_on_the_shipped_walk_prior_planners(name, capsys):
    """The default and the reflow planner sample a pinned-random-walk prior on the 0.65 grid.
    The check plans both sides with Eq. (1)'s noise on the planner's grid, so torch and bfref
    agree (before, torch kept the walk prior and bfref did not: errors of order 1)."""
    ckpt = Path(__file__).resolve().parents[1] / "fixtures" / "checkpoints" / name
    code, out, err = run(["--checkpoint", str(ckpt), "--no-franka", "--transforms", "2",
                          "--candidates", "2", "--steps", "2", "--reference-tasks", "2",
                          "--json"], capsys)
    assert code == 0, err
    checks = {(c["name"], c["dtype"]): c["max_error"] for c in json.loads(out)["checks"]}
    assert checks[("torch_vs_bfref", "float64")] <= 1e-9
