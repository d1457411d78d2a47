"""``bf bench`` with an arm planner file: latency rows for every K and step count, the time to a
first valid plan (plan + refine + check) and the joint-space expert pipeline's, in one run (no
timing is asserted: speed targets are reported, never tested)."""

import json
from pathlib import Path

import pytest

from cli.main import main

ROOT = Path(__file__).resolve().parents[1]
ARM = ROOT / "fixtures" / "checkpoints" / "franka-small.pt"
TINY = ["--tasks", "1", "--repeats", "1", "--candidates", "2,3", "--flow-steps", "2,3",
        "--refine", "1", "--batches", "1,2", "--first-k", "2", "--quiet", "--json"]


@pytest.fixture(scope="module")
def result():
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        main(["bench", "--checkpoint", str(ARM), *TINY])
    return json.loads(buf.getvalue().strip().splitlines()[-1])


def test_latency_rows_for_every_k_and_step_count(result):
    lat = [r for r in result["rows"] if "stage" not in r]
    assert sorted((r["candidates"], r["steps"]) for r in lat) == [(2, 2), (2, 3), (3, 2), (3, 3)]
    assert all(r["method"] == "bridgeflow" and r["median_s"] > 0 and r["calls"] == 1 for r in lat)
    assert result["base"] == [2, 2]
    base = next(r for r in lat if (r["candidates"], r["steps"]) == (2, 2))
    assert base["ratio_to_base"] == 1.0
    assert result["robot"] == "panda" and result["threads"] == 1 and result["tasks"] == 1


def test_first_valid_rows_and_the_expert_in_the_same_run(result):
    fv = [r for r in result["rows"] if r.get("stage") == "first valid"]
    ours = [r for r in fv if r["method"] != "expert"]
    assert [r["candidates"] for r in ours] == [2, 3]
    assert all(r["method"] == "bridgeflow+refine" and r["steps"] == 2 and r["refine"] == 1
               for r in ours)
    for r in ours:
        assert r["refine_s"] > 0 and r["check_s"] > 0 and 0 <= r["found"] <= r["calls"] == 1
        if r["found"]:
            assert r["first_valid_s"] >= r["plan_s"]
    (expert,) = [r for r in fv if r["method"] == "expert"]
    assert expert["calls"] == 1 and expert["ratio_to_expert"] == 1.0


def test_anytime_table_and_tasks_per_second(result):
    """Any-time BridgeFlow (k0 = 2 up to K = 3), the expert and RRT-Connect alone in one table;
    the tasks-per-second rows at every B."""
    any_, expert, rrt = result["first_valid_table"]
    assert any_["method"] == "bridgeflow (any-time)" and (any_["k0"], any_["k_max"]) == (2, 3)
    assert any_["calls"] == 1 and 1 <= any_["sampled"] <= 3 and any_["checked"] <= 6
    assert expert["method"] == "expert" and rrt["method"] == "rrt-connect"
    assert [r["batch"] for r in result["throughput"]] == [1, 2]
    assert result["throughput"][0]["ratio_to_b1"] == 1.0


def test_markdown_table_names_both_stages(capsys):
    main(["bench", "--checkpoint", f"bridgeflow={ARM}", "--tasks", "1", "--repeats", "1",
          "--candidates", "2", "--flow-steps", "2", "--refine", "0", "--no-rrt", "--quiet"])
    out = capsys.readouterr().out
    assert "Time to a first valid plan" in out and "expert (RRT-Connect" not in out
    assert "| bridgeflow | 2 | 2 |" in out


@pytest.mark.parametrize("args, names", [
    (["--checkpoint", str(ARM), "--checkpoint", f"flowmp={ARM}"], ["exactly one planner"]),
    (["--candidates", "16,40", "--tasks", "1", "--repeats", "1"], ["--candidates", "16,40"]),
    (["--checkpoint", "absent.pt"], ["--checkpoint", "absent.pt"]),
])
def test_bad_arm_bench_input_is_one_line(args, names, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["bench", *args, "--quiet"])
    assert exc.value.code == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("bf: error:") and all(n in line for n in names), line
