"""`bf plan` small reliability fixes of issue 13: an absolute start-equals-goal tolerance (the
one bfref uses), no `nan` in the printed metrics, strict JSON in plan.json."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "fixtures" / "scenes" / "demo.json"


def bf(*args, cwd):
    exe = Path(sys.executable).with_name("bf")
    cmd = [str(exe)] if exe.is_file() else [sys.executable, "-m", "cli.main"]
    return subprocess.run([*cmd, *args], cwd=cwd, capture_output=True, text=True, timeout=300)


def _strict_json(text):
    def refuse(name):
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def test_undefined_metrics_print_as_n_a(tmp_path):
    # one candidate: diversity needs two valid ones; the reference planner's only candidate
    # from this task is not valid, so the mean length is undefined too
    r = bf("plan", "--scene", str(DEMO), "--start", "-0.85,-0.85", "--goal", "0.85,0.8",
           "--reference", "--candidates", "1", "--waypoints", "16", "--out", "o", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    line = r.stdout.splitlines()[0]
    assert "diversity n/a (fewer than 2 valid)" in line and "nan" not in line.lower(), line
    res = _strict_json((tmp_path / "o" / "plan.json").read_text())
    assert res["diversity"] is None and res["candidates"] == 1


@pytest.mark.parametrize("scene, start, goal", [
    (None, "0.85,0.8", "0.85,0.800008"),  # 8e-6 apart: refused by the relative np.allclose
    ({"circles": [], "boxes": [], "workspace": [100.0, 100.0, 1.0, 1.0, 0.0]},
     "100.1,100.1", "100.1005,100.1"),  # 5e-4 apart around (100, 100)
])
def test_close_but_distinct_tasks_are_planned(tmp_path, scene, start, goal):
    path = DEMO
    if scene is not None:
        path = tmp_path / "far.json"
        path.write_text(json.dumps(scene))
    r = bf("plan", "--scene", str(path), "--start", start, "--goal", goal, "--reference",
           "--candidates", "2", "--waypoints", "8", "--out", "o", "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert _strict_json(r.stdout.splitlines()[-1])["candidates"] == 2


def test_start_equals_goal_below_bfref_min_distance(tmp_path):
    r = bf("plan", "--scene", str(DEMO), "--start", "0.85,0.8", "--goal", "0.85,0.8000005",
           "--reference", "--out", "o", cwd=tmp_path)
    assert r.returncode == 2
    assert r.stderr.startswith("bf: error: start equals goal (0.85, 0.8)")
    assert len(r.stderr.splitlines()) == 1 and not (tmp_path / "o").exists()
