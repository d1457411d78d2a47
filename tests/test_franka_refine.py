"""Joint-space refinement (bflightning.franka.refine): end waypoints bit-exact, interior inside
the joint limits, sphere-free candidates are FCL-free, the collision cost falls, and the Franka
`bf evaluate --refine` rows."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from bflightning.franka.collision import FrankaCollisionChecker
from bflightning.franka.kinematics import joint_limits
from bflightning.franka.metrics import evaluate, failing_points
from bflightning.franka.refine import refine_joint
from bflightning.planners import load
from bflightning.scenes.franka.data import load_dataset
from cli.main import main

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "fixtures" / "data" / "franka-tiny"
CKPT = ROOT / "fixtures" / "checkpoints" / "franka-small.pt"


@pytest.fixture(scope="module")
def task():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    d = load_dataset(DATA)
    planner = load(CKPT)
    i = int(np.flatnonzero(d.split == "eval")[0])
    scene = d.scenes[int(d.scene_index[i])]
    maps = planner.space.maps([scene], d.starts[i : i + 1])
    g = torch.Generator().manual_seed(3)
    eps = torch.randn(1, 6, planner.n_waypoints, 7, generator=g, dtype=torch.float64)
    x = planner.plan(torch.from_numpy(d.starts[i][None]), torch.from_numpy(d.goals[i][None]),
                     None, eps, 2, maps=maps)
    yield d, i, scene, x
    torch.set_num_threads(n)


def test_refine_joint_fixes_candidates_and_keeps_ends_and_limits(task):
    d, i, scene, x = task
    out = refine_joint(x, [scene], iterations=20)
    q = out.trajectories
    assert torch.equal(q[:, :, [0, -1]], x[:, :, [0, -1]])
    lo, hi = joint_limits()
    assert bool(((q[..., 1:-1, :] >= lo) & (q[..., 1:-1, :] <= hi)).all())
    checker = FrankaCollisionChecker(scene, margin=0.0)
    before = evaluate(x[0].numpy(), checker, start=d.starts[i], goal=d.goals[i])
    after = evaluate(q[0].numpy(), checker, start=d.starts[i], goal=d.goals[i])
    assert after.valid_rate > before.valid_rate
    # the sphere model is conservative: a sphere-free candidate passes FCL at the same points
    for k in np.flatnonzero(out.sphere_free[0].numpy()):
        assert not failing_points(checker, q[0, k].numpy()).any()
    assert bool((out.iterations > 0).any())


def test_refine_joint_bad_input(task):
    _, _, scene, x = task
    with pytest.raises(ValueError, match="one scene per task"):
        refine_joint(x, [scene, scene])
    with pytest.raises(ValueError, match=r"\(B, K, N, 7\)"):
        refine_joint(x[0], [scene])


def test_bf_evaluate_franka_refine_rows(capsys):
    main(["evaluate", "--checkpoint", str(CKPT), "--data", str(DATA), "--split", "unseen",
          "--steps", "2", "--candidates", "4", "--refine", "10", "--json"])
    rows = json.loads(capsys.readouterr().out)
    assert [r["method"] for r in rows] == ["expert", "bridgeflow", "bridgeflow+refine"]
    assert rows[2]["valid_rate"] >= rows[1]["valid_rate"] and rows[2]["time_s"] > 0
    assert rows[2]["second_difference"] is not None  # the refined rows carry smoothness too
