"""The arm's evaluation rows: smoothness metrics, the experts' row, the in-distribution split
as a property of the dataset (never of ``--seed``), ``--tasks`` and progress."""

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from make_modules import build_joint

from bflightning.evaluation.franka import evaluate_table, split_source, task_sets
from bflightning.franka.metrics import smoothness
from bflightning.franka.robot import load_panda
from bflightning.planners import load, save
from bflightning.training import PlannerDataModule
from bflightning.training.callbacks import validation_record
from bfref.metrics import jerk, second_difference
from cli.main import main

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "fixtures" / "data" / "franka-tiny"
CKPT = ROOT / "fixtures" / "checkpoints" / "franka-small.pt"


@pytest.fixture(scope="module")
def heldout_data(tmp_path_factory):
    """The tiny fixture with task 1 (A->C) stored as split "heldout" (shard and manifest
    sha256 rewritten), as a generator with heldout_tasks_per_pair writes it."""
    out = tmp_path_factory.mktemp("heldout") / "franka-tiny-heldout"
    shutil.copytree(TINY, out)
    shard = out / "shard-00000.npz"
    with np.load(shard) as z:
        arrays = {k: z[k] for k in z.files}
    split = arrays["split"].astype("<U7")  # room for "heldout"
    split[1] = "heldout"
    arrays["split"] = split
    np.savez(shard, **arrays)
    m = json.loads((out / "manifest.json").read_text())
    m["shards"][0]["sha256"] = hashlib.sha256(shard.read_bytes()).hexdigest()
    (out / "manifest.json").write_text(json.dumps(m))
    return out


def test_second_difference_and_jerk_oracles():
    t = np.linspace(0, 1, 9)[:, None]
    line = (1 - t) * np.zeros(7) + t * np.arange(7.0)
    np.testing.assert_allclose(second_difference(line), 0, atol=1e-14)  # rounding of linspace
    zig = np.zeros((5, 7))
    zig[1::2, 2] = 0.1  # 0, .1, 0, .1, 0 in joint 3: |2nd difference| = 0.2 everywhere
    np.testing.assert_allclose(second_difference(zig), 0.2, rtol=1e-12)
    np.testing.assert_allclose(jerk(zig), 0.4, rtol=1e-12)  # |.1 - .3 + 0 - 0| ... = 0.4
    assert np.isnan(second_difference(zig[:2])) and np.isnan(jerk(zig[:3]))


def test_end_effector_length_of_a_joint1_sweep_is_its_circle():
    """Only joint 1 moves: the end effector runs on a circle about the base axis; the polyline
    through N waypoints has length (N - 1) * 2 r sin(d / 2), d the step (an independent
    closed form; float64 FK, 1e-12)."""
    robot = load_panda()
    q0 = np.array([0.0, 0.3, 0.0, -1.8, 0.0, 2.0, 0.8])
    N, d = 11, 0.1
    x = np.repeat(q0[None], N, axis=0)
    x[:, 0] = np.arange(N) * d
    r = np.linalg.norm(robot.ee_position(q0)[:2])
    sm = smoothness(x[None], robot, expert_length=0.5)
    np.testing.assert_allclose(sm.ee_path_length, (N - 1) * 2 * r * np.sin(d / 2), rtol=1e-12)
    np.testing.assert_allclose(sm.length_ratio, (N - 1) * d / 0.5, rtol=1e-12)
    assert sm.second_difference < 1e-15 and sm.n == 1
    empty = smoothness(np.zeros((0, N, 7)), robot, expert_length=1.0)
    assert empty.n == 0 and np.isnan(empty.length_ratio)


def test_heldout_tasks_fix_the_in_distribution_set(heldout_data):
    for seed in (0, 1, 7):  # the split seed does not move it, nor does the subset seed
        assert task_sets(heldout_data, seed=seed, subset_seed=seed)["in-dist"] == [1]
    assert task_sets(heldout_data, seen=True)["seen"] == [0, 2]
    assert split_source(heldout_data) == "the dataset's heldout tasks"
    # training never trains on them and validates on them, whatever its seed
    for seed in (0, 3):
        dm = build_joint(PlannerDataModule, path=str(heldout_data), val_train_tasks=6,
                         val_unseen_tasks=0, seed=seed)
        dm.setup()
        assert dm.train_idx.tolist() == [0, 2] and dm.val_train_idx.tolist() == [1]
        rec = validation_record(dm)
        assert rec["val_train_task_ids"] == [int(dm.data.task_id[1])] and rec["dataset_heldout"]
        assert rec["config_sha256"] == dm.data.manifest["config_sha256"]


def test_older_datasets_use_the_recorded_split_then_a_fixed_seed(tmp_path):
    # no heldout tasks, no record: the configs' draw, whatever the evaluation seed
    base = task_sets(TINY)
    assert all(task_sets(TINY, subset_seed=s)["in-dist"] == base["in-dist"] for s in (1, 5))
    assert "split seed 0" in split_source(TINY)
    # a planner file recording the run's held-out tasks fixes them
    p = load(CKPT)
    ids = [int(t) for t in np.load(TINY / "shard-00000.npz")["task_id"][[2]]]
    sha = json.loads((TINY / "manifest.json").read_text())["config_sha256"]
    rec = {"seed": 4, "val_train_tasks": 1, "val_train_task_ids": ids, "config_sha256": sha}
    q = load(save(p, tmp_path / "rec.pt", info={"validation": rec}))
    assert task_sets(TINY, planners=[q], seen=True) == {"in-dist": [2], "unseen": [3, 4, 5],
                                                       "seen": [0, 1]}
    assert "recorded held-out tasks (split seed 4" in split_source(TINY, planners=[q])
    # a record of another dataset is not used
    other = load(save(p, tmp_path / "other.pt",
                      info={"validation": {**rec, "config_sha256": "0" * 64}}))
    assert task_sets(TINY, planners=[other]) == base


def test_rows_carry_smoothness_and_the_experts_row():
    table = evaluate_table([("bf", CKPT, [2])], TINY, candidates=4, n_boot=20,
                           sets={"unseen": [3, 4, 5]}, experts=True)
    ex, bf = table
    assert (ex["method"], ex["steps"], bf["method"]) == ("expert", 0, "bf")
    assert ex["valid_rate"] == 1.0 and ex["collision_intensity"] == 0.0
    # the experts' length ratio is a median over experts of length / their mean: near 1
    assert 0.8 < ex["length_ratio"] < 1.2 and ex["second_difference"] < 0.01
    for k in ("path_length", "diversity", "length_ratio", "ee_path_length",
              "second_difference", "jerk", "collision_intensity"):
        assert k in bf


def test_bf_evaluate_franka_tasks_progress_and_json(capsys):
    args = ["evaluate", "--checkpoint", f"bridgeflow={CKPT}", "--data", str(TINY), "--split",
            "train,unseen", "--steps", "2", "--candidates", "2", "--bootstrap", "20", "--json",
            "--tasks", "1"]
    torch.set_num_threads(1)
    main(args)
    cap = capsys.readouterr()
    rows = json.loads(cap.out)
    assert "franka evaluate" in cap.err  # the tqdm bar on stderr
    assert [(r["method"], r["split"], r["tasks"]) for r in rows] == [
        ("expert", "train", 1), ("expert", "unseen", 1),
        ("bridgeflow", "train", 1), ("bridgeflow", "unseen", 1)]
    for r in rows:
        for k in ("valid_rate", "success_rate", "collision_intensity", "path_length",
                  "diversity", "length_ratio", "ee_path_length", "second_difference", "jerk"):
            assert k in r
    assert "split seed 0" in rows[0]["in_dist"]
    with pytest.raises(SystemExit) as exc:
        main(args[:-2] + ["--tasks", "0"])
    assert exc.value.code == 2 and "--tasks" in capsys.readouterr().err
