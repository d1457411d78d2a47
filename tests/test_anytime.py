"""Any-time planning (plan_first_valid, bf plan --first-valid) and many tasks per forward
(bf plan --tasks): the all-K mode is today's bf plan, the early exit's bound, one-line errors."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from bflightning.evaluation.first_valid import planar_stages
from bflightning.planners import load
from bflightning.planners.anytime import plan_first_valid, round_sizes, worst_case
from bfref import metrics
from cli.inputs import load_scene_2d
from cli.main import main

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "fixtures" / "scenes" / "demo.json"
CKPT = ROOT / "fixtures" / "checkpoints" / "pointmass2d-small.pt"
START, GOAL = np.array([-0.85, -0.85]), np.array([0.85, 0.8])
K = 8


@pytest.fixture(scope="module")
def setup():
    planner = load(CKPT)
    scene = load_scene_2d(DEMO)
    eps = np.random.default_rng(0).standard_normal((K, planner.n_waypoints, 2))
    return planner, scene, eps


def test_round_sizes_double_up_to_k_max():
    assert round_sizes(4, 40) == [4, 4, 8, 16, 8]
    assert round_sizes(4, 4) == [4]
    assert round_sizes(8, 3) == [3]
    assert sum(round_sizes(3, 100)) == 100
    with pytest.raises(ValueError):
        round_sizes(0, 4)


def test_all_k_is_bf_plan(setup, tmp_path, capsys):
    """Asked for every candidate (no early exit) the record holds bf plan's arrays, bit for bit
    (bf plan ranks them: valid first, then shortest)."""
    planner, scene, eps = setup
    main(["plan", "--scene", str(DEMO), "--start", "-0.85,-0.85", "--goal", "0.85,0.8",
          "--checkpoint", str(CKPT), "--candidates", str(K), "--out", str(tmp_path), "--json"])
    capsys.readouterr()
    saved = np.load(tmp_path / "candidates.npz")
    rec = plan_first_valid(planner, START, GOAL, scene, eps, *planar_stages(scene, START, GOAL),
                           early_exit=False)
    order = np.lexsort((metrics.path_length(rec.candidates), ~rec.valid))
    np.testing.assert_array_equal(rec.candidates[order], saved["trajectories"])
    np.testing.assert_array_equal(rec.valid[order], saved["valid"])
    np.testing.assert_array_equal(rec.sampled_candidates[order], saved["sampled_trajectories"])
    np.testing.assert_array_equal(rec.sampled_valid[order], saved["sampled_valid"])
    assert (rec.sampled, rec.refined, rec.checked, rec.forwards) == (K, K, 2 * K, 1)


def test_early_exit_stops_at_the_first_valid(setup):
    """A check that accepts only candidate 5: the second round (rows 4..7) finds it as sampled;
    it is the all-K plan's row 5 (same noise row; float tolerance for the smaller batch)."""
    planner, scene, eps = setup
    full = np.asarray(planner.plan(torch.as_tensor(START[None]), torch.as_tensor(GOAL[None]),
                                   [scene], torch.as_tensor(eps[None]))[0])
    calls = []

    def check(x):
        calls.append(len(x))
        return np.array([np.allclose(q, full[5], atol=1e-9) for q in x])

    rec = plan_first_valid(planner, START, GOAL, scene, eps, check, lambda x: x + 1.0, k0=4)
    assert (rec.index, rec.stage, rec.sampled, rec.forwards) == (5, "sampled", 8, 2)
    assert (rec.refined, rec.checked) == (4, 10)  # round 1: 4 checked, 4 refined and checked
    assert all(n == 1 for n in calls)  # one by one
    np.testing.assert_allclose(rec.trajectory, full[5], atol=1e-9)


def test_worst_case_is_bounded_and_reported(setup):
    planner, scene, eps = setup
    rec = plan_first_valid(planner, START, GOAL, scene, eps, lambda x: np.zeros(len(x), bool),
                           lambda x: x, k0=2)
    bound = worst_case(2, K)
    assert not rec.found and rec.index is None and rec.stage is None
    assert {k: getattr(rec, k) for k in bound} == bound == {"sampled": 8, "refined": 8,
                                                            "checked": 16, "forwards": 3}
    assert rec.time_s >= rec.plan_s + rec.refine_s + rec.check_s > 0


def test_bf_plan_first_valid_writes_the_one_plan(tmp_path, capsys):
    main(["plan", "--scene", str(DEMO), "--start", "-0.85,-0.85", "--goal", "0.85,0.8",
          "--checkpoint", str(CKPT), "--candidates", str(K), "--first-valid", "--out",
          str(tmp_path), "--json"])
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    fv = res["first_valid"]
    saved = np.load(tmp_path / "candidates.npz")
    assert res["success"] == fv["found"]
    assert fv["k0"] == 4 and fv["k_max"] == K and 1 <= fv["sampled"] <= K
    assert saved["trajectories"].shape == ((1,) if fv["found"] else (0,)) + (64, 2)
    assert (tmp_path / "plan.png").is_file()


def test_bf_plan_tasks_one_forward_one_folder_each(tmp_path, capsys):
    """Every task of the file in one batched forward; each folder holds what bf plan writes for
    that task alone (float tolerance: the batch of B tasks against a batch of one)."""
    tasks = [{"start": [-0.85, -0.85], "goal": [0.85, 0.8]},
             {"start": [0.8, -0.8], "goal": [-0.8, 0.85]}]
    path = tmp_path / "tasks.json"
    path.write_text(json.dumps(tasks))
    main(["plan", "--scene", str(DEMO), "--tasks", str(path), "--checkpoint", str(CKPT),
          "--candidates", "4", "--out", str(tmp_path / "many"), "--json"])
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert len(res) == 2
    for i, t in enumerate(tasks):
        one = tmp_path / f"one-{i}"
        main(["plan", "--scene", str(DEMO), "--start", ",".join(map(str, t["start"])), "--goal",
              ",".join(map(str, t["goal"])), "--checkpoint", str(CKPT), "--candidates", "4",
              "--out", str(one), "--json"])
        a = np.load(tmp_path / "many" / f"task-{i:03d}" / "candidates.npz")
        b = np.load(one / "candidates.npz")
        np.testing.assert_allclose(a["sampled_trajectories"], b["sampled_trajectories"],
                                   atol=1e-6)  # float32 network, batch of 2 against 1
    capsys.readouterr()


@pytest.mark.parametrize("content, msg", [
    ("not json", "not JSON"),
    ("[]", "non-empty JSON list"),
    ('[{"start": [0, 0]}]', 'exactly "start" and "goal"'),
    ('[{"start": [0, 0, 1], "goal": [0.5, 0.5]}]', "task 0 start must be 2 numbers"),
    ('[{"start": [-0.85, -0.85], "goal": [0.85, 0.8]}, {"start": [9, 9], "goal": [0, 0]}]',
     "task 1"),
])
def test_bad_tasks_file_is_one_line_error(content, msg, tmp_path, capsys):
    path = tmp_path / "tasks.json"
    path.write_text(content)
    with pytest.raises(SystemExit) as e:
        main(["plan", "--scene", str(DEMO), "--tasks", str(path), "--checkpoint", str(CKPT),
              "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and err[0].startswith("bf: error: ")
    assert msg in err[0]


def test_tasks_with_start_is_refused(tmp_path, capsys):
    path = tmp_path / "tasks.json"
    path.write_text('[{"start": [-0.85, -0.85], "goal": [0.85, 0.8]}]')
    with pytest.raises(SystemExit) as e:
        main(["plan", "--scene", str(DEMO), "--tasks", str(path), "--start", "0,0",
              "--checkpoint", str(CKPT), "--out", str(tmp_path / "o")])
    assert e.value.code == 2 and "drop --start" in capsys.readouterr().err


def test_arm_all_k_is_bf_plan_and_first_valid_writes_one_plan(tmp_path, capsys):
    """The arm: every candidate (no early exit) gives bf plan's arrays bit for bit; with
    --first-valid the files hold the one plan and plan.json what it took."""
    from bflightning.evaluation.first_valid import arm_stages
    from bflightning.franka.collision import FrankaCollisionChecker
    from bflightning.franka.metrics import path_length
    from cli.commands.plan_arm import load_scene

    arm = ROOT / "fixtures" / "checkpoints" / "franka-small.pt"
    view = ["--frames", "2", "--width", "64", "--height", "48", "--candidates", "4"]
    main(["plan", "--checkpoint", str(arm), "--start", "A", "--goal", "C", "--out",
          str(tmp_path / "all"), "--json", *view])
    main(["plan", "--checkpoint", str(arm), "--start", "A", "--goal", "C", "--out",
          str(tmp_path / "fv"), "--json", "--first-valid", "--first-k", "2", *view])
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    saved = np.load(tmp_path / "all" / "candidates.npz")
    planner = load(arm)
    scene, _ = load_scene(None)
    checker = FrankaCollisionChecker(scene, margin=0.0)
    q_start, q_goal = saved["start"], saved["goal"]
    eps = np.random.default_rng(0).standard_normal((4, planner.n_waypoints, 7))
    rec = plan_first_valid(planner, q_start, q_goal, scene, eps,
                           *arm_stages(scene, checker, q_start, q_goal), early_exit=False)
    order = np.lexsort((path_length(rec.candidates), ~rec.valid))
    np.testing.assert_array_equal(rec.candidates[order], saved["trajectories"])
    np.testing.assert_array_equal(rec.sampled_candidates[order], saved["sampled_trajectories"])
    fv = res["first_valid"]
    assert (fv["k0"], fv["k_max"]) == (2, 4) and res["success"] == fv["found"]
    one = np.load(tmp_path / "fv" / "candidates.npz")
    assert one["trajectories"].shape == ((1,) if fv["found"] else (0,)) + (planner.n_waypoints, 7)
    assert str(one["start_region"]) == "A" and (tmp_path / "fv" / "plan.gif").is_file()
