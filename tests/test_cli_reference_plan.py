"""`bf plan` with the reference planner on the bundled demo scene."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "fixtures" / "scenes" / "demo.json"


def bf(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "cli.main", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=120)


def test_reference_plan_writes_outputs(tmp_path):
    r = bf("plan", "--scene", str(DEMO), "--start", "-0.85,-0.85", "--goal", "0.85,0.8",
           "--candidates", "8", "--out", str(tmp_path), "--json", "--reference")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert 0.0 <= res["valid_rate"] <= 1.0
    for f in ("candidates.npz", "plan.json", "plan.png"):
        assert (tmp_path / f).stat().st_size > 0
    import numpy as np

    with np.load(tmp_path / "candidates.npz", allow_pickle=False) as z:
        assert z["trajectories"].shape == (8, 64, 2)
        v = z["valid"]
        assert list(v) == sorted(v, reverse=True)  # ranked: valid first


def test_bad_task_is_one_line_error(tmp_path):
    for start, goal, msg in [("0.05,-0.05", "0.8,0.8", "inside an obstacle"),
                             ("0.9,0.9", "0.9,0.9", "start equals goal"),
                             ("3,0", "0.8,0.8", "outside the workspace")]:
        r = bf("plan", "--scene", str(DEMO), "--start", start, "--goal", goal,
               "--out", str(tmp_path), "--reference")
        assert r.returncode == 2
        assert msg in r.stderr and "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
