"""The shipped arm planner (fixtures/checkpoints/franka-long.pt, the arm's second long run and
its two continuations, docs/franka.md "The long run, continued"): what its manifest says it is, and
the README's arm command as a new user runs it: smooth plans with the task's exact ends."""

import hashlib
import json
from pathlib import Path

import numpy as np

from bflightning.planners import load
from bfref.metrics import second_difference
from cli.main import main

ROOT = Path(__file__).resolve().parents[1]
ARM = ROOT / "fixtures" / "checkpoints" / "franka-long.pt"
#: measured on this file, 2026-12-22: RAW_VALID of 16 candidates of the README's task
#: (--start A --goal C, the README's seed 0, 2 Euler steps, no refinement) valid as sampled
#: (seeds 1, 2, 3 solve the IK to other A and C poses: 13, 13 and 9 of 16; the file before the
#: second continuation had 16, 11, 10, 6)
RAW_VALID = 16
#: an upper bound on the valid candidates' mean second difference (rad, norm over the joints):
#: the six sine modes of the output make it structural, not a draw (measured 0.0047 on this
#: task; the medium experts 0.0015; the old franka-small.pt 0.33), so float rounding on another
#: CPU cannot cross it
SMOOTH_BOUND = 0.02


def test_manifest_says_what_the_file_is():
    manifest = json.loads(ARM.with_suffix(".manifest.json").read_text())
    data = ARM.read_bytes()
    assert manifest["sha256"] == hashlib.sha256(data).hexdigest()
    assert manifest["bytes"] == len(data) and manifest["dtype_stored"] == "float16"
    info = manifest["info"]
    assert info["config"] == "configs/franka-long-continue2.yaml" and info["weights"] == "net_ema"
    # the first 11,250 steps: configs/franka-long.yaml (32d2ebe), configs/franka-long-continue.yaml
    assert "b9ffdd4" in info["continued_from"] and "32d2ebe" in info["continued_from"]
    assert info["train_cpu_s"] >= 3 * 3600  # the three CPU hours, in all
    assert "franka-medium" in info["trained_on"]
    p = load(ARM)
    assert p.space.kind == "joint" and p.net.output_modes == 6 and p.net.waypoint_features
    assert p.settings.prior_correlation == "smooth" and p.settings.prior_length == 0.2
    assert p.settings.steps == 2  # chosen on the held-out A tasks (docs/franka.md)


def test_readme_arm_command_plans_smooth_motions(tmp_path, capsys):
    main(["plan", "--checkpoint", str(ARM), "--start", "A", "--goal", "C", "--refine", "0",
          "--candidates", "16", "--seed", "0", "--frames", "3", "--width", "48", "--height",
          "32", "--out", str(tmp_path), "--json"])
    got = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert got["steps"] == 2 and got["candidates"] == 16 and got["success"]
    with np.load(tmp_path / "candidates.npz", allow_pickle=False) as z:
        x, valid, start, goal = z["trajectories"], z["valid"], z["start"], z["goal"]
    assert int(valid.sum()) >= RAW_VALID - 2  # float32 rounding may flip a border case
    np.testing.assert_array_equal(x[:, 0], np.broadcast_to(start, (16, 7)))
    np.testing.assert_array_equal(x[:, -1], np.broadcast_to(goal, (16, 7)))
    assert float(second_difference(x[valid]).mean()) < SMOOTH_BOUND
    assert (tmp_path / "plan.gif").stat().st_size > 0
