"""`--refine N` in `bf plan` and `bf evaluate`: refined candidates as their own method
(`<method>+refine`), the planner's own rows and metrics unchanged, endpoints exact, bad values."""

import json
from pathlib import Path

import numpy as np
import pytest

from bfref import metrics
from bfref.scene import Scene2D
from cli.main import main

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "fixtures" / "scenes" / "demo.json"
TINY = ROOT / "fixtures" / "data" / "pointmass2d-tiny"
SHIPPED = ROOT / "fixtures" / "checkpoints" / "pointmass2d-small.pt"
TASK = ["--start", "-0.85,-0.85", "--goal", "0.85,0.8"]


def _plan(args, out, capsys):
    main(["plan", "--scene", str(DEMO), *TASK, "--out", str(out), "--json", "--candidates", "8",
          "--checkpoint", str(SHIPPED), "--steps", "2", *args])
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_bf_plan_refine_is_its_own_method_and_keeps_the_planners_metrics(tmp_path, capsys):
    raw = _plan(["--refine", "0"], tmp_path / "raw", capsys)
    ref = _plan(["--refine", "30"], tmp_path / "ref", capsys)
    assert raw["method"] == "bridgeflow" and "before_refine" not in raw
    assert ref["method"] == "bridgeflow+refine" and ref["refine"] == 30
    assert ref["before_refine"] == {**{k: raw[k] for k in ("success", "valid_rate",
                                                           "collision_intensity")},
                                    "n_valid": round(raw["valid_rate"] * 8)}
    assert ref["valid_rate"] > raw["valid_rate"]
    with np.load(tmp_path / "ref" / "candidates.npz", allow_pickle=False) as z:
        x, valid, start, goal = z["trajectories"], z["valid"], z["start"], z["goal"]
    with np.load(tmp_path / "raw" / "candidates.npz", allow_pickle=False) as z:
        x_raw = z["trajectories"]
    # refinement never writes the end waypoints: they are the planner's, bit for bit (ranking
    # reorders the candidates, so compare them sorted)
    for end in (0, -1):
        assert np.array_equal(np.sort(x[:, end], axis=0), np.sort(x_raw[:, end], axis=0))
    np.testing.assert_allclose(x[:, -1], np.broadcast_to(goal, (8, 2)), atol=1e-12)
    m = metrics.evaluate(x, Scene2D.load(DEMO), start=start, goal=goal)
    np.testing.assert_array_equal(m.valid, valid)
    assert ref["valid_rate"] == m.valid_rate and ref["n_valid"] == m.n_valid


def test_bf_plan_refines_by_default_and_says_so(tmp_path, capsys):
    """No --refine: 30 iterations, the same plan as --refine 30; the summary line gives both
    counts; candidates.npz holds the sampled candidates row for row alongside."""
    dflt = _plan([], tmp_path / "default", capsys)
    ref = _plan(["--refine", "30"], tmp_path / "ref", capsys)
    dflt.pop("planner"), ref.pop("planner")
    assert dflt == ref and dflt["refine"] == 30
    with (np.load(tmp_path / "default" / "candidates.npz", allow_pickle=False) as a,
          np.load(tmp_path / "ref" / "candidates.npz", allow_pickle=False) as b):
        assert sorted(a.files) == sorted(b.files) and int(a["refine"]) == 30
        for k in a.files:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
        np.testing.assert_array_equal(a["sampled_trajectories"][:, [0, -1]],
                                      a["trajectories"][:, [0, -1]])
        n, n0 = int(a["valid"].sum()), int(a["sampled_valid"].sum())
    main(["plan", "--scene", str(DEMO), *TASK, "--out", str(tmp_path / "text"), "--candidates",
          "8", "--checkpoint", str(SHIPPED), "--steps", "2"])
    line = capsys.readouterr().out.splitlines()[0]
    assert line.startswith("BridgeFlow (pointmass2d-small.pt) + refine: ")
    assert f"valid {n}/8 after refine (up to 30 iterations; {n0}/8 as sampled)" in line, line
    main(["plan", "--scene", str(DEMO), *TASK, "--out", str(tmp_path / "raw"), "--candidates",
          "8", "--checkpoint", str(SHIPPED), "--steps", "2", "--refine", "0"])
    line = capsys.readouterr().out.splitlines()[0]
    assert f"valid {n0}/8 (rate " in line and "refine" not in line, line


def test_bf_evaluate_refine_rows_are_separate(capsys):
    base = ["evaluate", "--checkpoint", str(SHIPPED), "--data", str(TINY), "--split", "unseen",
            "--steps", "2", "--candidates", "6", "--tasks", "2", "--quiet", "--json"]
    main(base)
    plain = json.loads(capsys.readouterr().out)
    main([*base, "--refine", "20"])
    rows = json.loads(capsys.readouterr().out)
    assert [r["method"] for r in rows] == ["bridgeflow", "bridgeflow+refine"]
    drop = ("time_s",)
    assert {k: v for k, v in rows[0].items() if k not in drop} == {
        k: v for k, v in plain[0].items() if k not in drop
    }
    assert rows[1]["valid_rate"] > rows[0]["valid_rate"]
    assert rows[1]["time_s"] > 0 and rows[1]["tasks"] == 2


@pytest.mark.parametrize("command", ["plan", "evaluate"])
def test_bad_refine_value_is_one_line_error(command, tmp_path, capsys):
    args = (["plan", "--scene", str(DEMO), *TASK, "--out", str(tmp_path)] if command == "plan"
            else ["evaluate", "--checkpoint", str(SHIPPED), "--data", str(TINY)])
    with pytest.raises(SystemExit) as exc:
        main([*args, "--refine", "-1"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bf: error:") and "--refine" in err[0]
