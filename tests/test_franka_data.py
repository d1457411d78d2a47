"""The joint-space expert pipeline and the committed tiny Franka fixture."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from bflightning.franka.collision import FrankaCollisionChecker
from bflightning.scenes.franka.data import (
    generate_dataset,
    load_config,
    load_dataset,
    validate_config,
)
from bflightning.scenes.franka.experts import motion_points, trajectory_free
from bfref import joint

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "fixtures/data/franka-tiny"


@pytest.fixture(scope="module")
def data():
    return load_dataset(TINY)


def test_fixture_contract(data):
    T, K, N, d = data.trajectories.shape
    assert (K, N, d) == (4, 64, 7) and T == 6
    np.testing.assert_array_equal(
        data.trajectories[:, :, 0],
        np.broadcast_to(data.starts[:, None].astype(np.float32), (T, K, 7)),
    )
    np.testing.assert_array_equal(
        data.trajectories[:, :, -1],
        np.broadcast_to(data.goals[:, None].astype(np.float32), (T, K, 7)),
    )
    np.testing.assert_array_equal(data.starts.astype(np.float32).astype(np.float64), data.starts)
    train = data.split == "train"
    assert np.all(data.start_region[train] == "A") and not np.any(data.start_region[~train] == "A")
    assert len(np.unique(data.task_id)) == T


def test_fixture_trajectories_pass_an_independent_dense_recheck(data):
    """Every expert is valid at a finer resolution than the generator's (0.02 rad)."""
    checker = FrankaCollisionChecker(data.scenes[0], margin=data.manifest["config"]["margin"])
    for t in range(len(data.task_id)):
        for k in range(data.trajectories.shape[1]):
            assert trajectory_free(checker, data.trajectories[t, k], resolution=0.01)


def test_eval_tasks_are_quarter_turns_of_training_tasks_in_the_canonical_frame(data):
    """The symmetric scene makes an eval task (e.g. B->C) a training-like task (A->B) after the
    q1 shift: both canonical starts have q1 = 0 and canonical goals turn by +90 deg per region
    step, the same for both."""
    for t in range(len(data.task_id)):
        g = joint.goal_canon(data.starts[t], data.goals[t])
        step = (ord(data.goal_region[t]) - ord(data.start_region[t])) % 4
        assert joint.canonicalize(data.starts[t][None], data.starts[t])[0, 0] == 0.0
        # the goal's canonical q1 is about step * 90 deg (IK targets are random in the region)
        d = (g[0] + np.pi) % (2 * np.pi) - np.pi
        assert abs(abs(d) - min(step, 4 - step) * np.pi / 2) < 0.6, (t, g[0], step)


def test_generation_is_reproducible(tmp_path):
    """Regenerating the fixture's config gives byte-identical shards."""
    cfg = load_config(ROOT / "configs/data/franka-tiny.yaml")
    cfg["eval_pairs"] = ["BC"]
    cfg["train_pairs"] = ["AB"]
    cfg["experts_per_task"] = 2
    generate_dataset(cfg, tmp_path / "a")
    generate_dataset(cfg, tmp_path / "b")
    a, b = (
        hashlib.sha256((tmp_path / s / "shard-00000.npz").read_bytes()).hexdigest() for s in "ab"
    )
    assert a == b
    ds = load_dataset(tmp_path / "a")
    manifest = json.loads((TINY / "manifest.json").read_text())
    assert manifest["config"]["experts_per_task"] == 4 and ds.trajectories.shape[1] == 2
    # same seeds: the first expert of the A->B task matches the committed fixture's
    np.testing.assert_array_equal(ds.starts[0], load_dataset(TINY).starts[0])


def test_motion_points_spacing_and_ends():
    a, b = np.zeros(7), np.array([0.1, -0.35, 0, 0, 0, 0, 0.2])
    p = motion_points(a, b, 0.05, ends=True)
    np.testing.assert_array_equal(p[0], a)
    np.testing.assert_array_equal(p[-1], b)
    assert np.max(np.abs(np.diff(p, axis=0))) <= 0.05 + 1e-15


def test_planning_from_a_colliding_or_out_of_limit_start_raises(data):
    from bflightning.scenes.franka.experts import rrt_connect

    checker = FrankaCollisionChecker(data.scenes[0])
    into_table = np.array([0.0, 1.6, 0.0, -0.1, 0.0, 1.571, 0.785])
    with pytest.raises(ValueError, match="start configuration .* is in collision"):
        rrt_connect(checker, into_table, data.goals[0], 1)
    beyond = data.starts[0].copy()
    beyond[3] = 0.5
    with pytest.raises(ValueError, match="start: joint 4"):
        rrt_connect(checker, beyond, data.goals[0], 1)
    with pytest.raises(ValueError, match="7 joint values"):
        rrt_connect(checker, data.starts[0][:6], data.goals[0], 1)


def test_bad_configs_raise_one_line_errors():
    with pytest.raises(ValueError, match="unknown config key"):
        validate_config({"scenez": 1})
    with pytest.raises(ValueError, match="train_pairs: must all start in region A"):
        validate_config({"train_pairs": ["BC"]})
    with pytest.raises(ValueError, match="eval_pairs: must not start in region A"):
        validate_config({"eval_pairs": ["AB"]})
    with pytest.raises(ValueError, match="dataset manifest not found"):
        load_dataset(ROOT / "no-such-dir")


def test_cli_franka_generate_and_resume(tmp_path, capsys):
    from cli.main import main

    cfg = tmp_path / "c.yaml"
    cfg.write_text("name: t\nscenes: 1\ntrain_pairs: [AD]\neval_pairs: [DC]\nexperts_per_task: 1\n")
    out = tmp_path / "d"
    main(["franka-generate", "--config", str(cfg), "--out", str(out), "--json", "--no-progress"])
    first = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert first["tasks"] == 2 and first["trajectories"] == 2
    main(["franka-generate", "--config", str(cfg), "--out", str(out), "--json", "--no-progress"])
    again = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert again["tasks"] == 0  # resumed: the shard was kept
    assert load_dataset(out).trajectories.shape == (2, 1, 64, 7)


def test_cli_franka_generate_bad_config(tmp_path, capsys):
    from cli.main import main

    cfg = tmp_path / "c.yaml"
    cfg.write_text("train_pairs: [BC]\n")
    with pytest.raises(SystemExit) as exc:
        main(["franka-generate", "--config", str(cfg), "--out", str(tmp_path / "d")])
    assert exc.value.code == 2
    assert f"{cfg}: train_pairs: must all start in region A" in capsys.readouterr().err
