"""`bf plan` with an arm planner file (the shipped franka-small.pt): outputs, ranking, exact ends,
regions by IK (deterministic), the bundled tabletop scene. Bad input: tests/test_bad_inputs.py."""

import json
from pathlib import Path

import numpy as np
import pytest

from bflightning.franka.ik import sample_task
from bflightning.franka.robot import load_panda
from bflightning.franka.scene import TabletopScene, default_scene
from cli.main import main

ROOT = Path(__file__).resolve().parents[1]
ARM = ROOT / "fixtures" / "checkpoints" / "franka-small.pt"
SCENE = ROOT / "fixtures" / "scenes" / "franka" / "tabletop.json"
#: small and fast: 3 candidates, 2 Euler steps, 3 frames of 48 x 32 pixels
SMALL = ["--candidates", "3", "--steps", "2", "--frames", "3", "--width", "48", "--height", "32",
         "--json"]


def _plan(out, *args):
    main(["plan", "--checkpoint", str(ARM), "--out", str(out), *SMALL, *args])


def _result(capsys):
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def regions_plan(tmp_path_factory):
    """``--start A --goal C`` with 2 refinement iterations, run once for several tests."""
    out = tmp_path_factory.mktemp("arm_plan")
    _plan(out, "--start", "A", "--goal", "C", "--refine", "2", "--seed", "3")
    return out


def test_bundled_scene_is_written_by_its_script():
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_franka_scene",
                                                  ROOT / "fixtures" / "make_franka_scene.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert SCENE.read_text() == mod.scene_text()
    scene = TabletopScene.from_dict(json.loads(SCENE.read_text()))
    np.testing.assert_array_equal(scene.obstacles, default_scene().obstacles)


def test_regions_plan_writes_ranked_candidates_with_exact_ends(regions_plan):
    with np.load(regions_plan / "candidates.npz", allow_pickle=False) as z:
        x, valid, start, goal = z["trajectories"], z["valid"], z["start"], z["goal"]
        xs, vs = z["sampled_trajectories"], z["sampled_valid"]
        assert int(z["refine"]) == 2
        assert (str(z["start_region"]), str(z["goal_region"])) == ("A", "C")
    assert x.shape == (3, 64, 7) and xs.shape == (3, 64, 7) and x.dtype == np.float64
    assert valid.dtype == bool and vs.shape == (3,)
    assert list(valid) == sorted(valid, reverse=True)  # valid first
    lengths = np.linalg.norm(np.diff(x, axis=1), axis=-1).sum(-1)
    for group in (valid, ~valid):  # then shortest first
        assert np.all(np.diff(lengths[group]) >= 0)
    for traj in (x, xs):  # the ends are the task's, bit for bit
        np.testing.assert_array_equal(traj[:, 0], np.broadcast_to(start, (3, 7)))
        np.testing.assert_array_equal(traj[:, -1], np.broadcast_to(goal, (3, 7)))
    lo, hi = load_panda().limits
    assert np.all((x >= lo) & (x <= hi))  # refined candidates are projected onto the limits
    # --start A --goal C --seed 3 is the IK of sample_task with default_rng(3)
    task = sample_task(default_scene(), "A", "C", np.random.default_rng(3))
    np.testing.assert_array_equal(start, task.q_start)
    np.testing.assert_array_equal(goal, task.q_goal)


def test_regions_plan_writes_metrics_and_pictures(regions_plan):
    res = json.loads((regions_plan / "plan.json").read_text())
    assert res["method"] == "bridgeflow+refine" and res["robot"] == "panda"
    assert res["steps"] == 2 and res["candidates"] == 3 and res["waypoints"] == 64
    assert (res["start_region"], res["goal_region"]) == ("A", "C")
    assert res["scene"] == str(SCENE)
    assert set(res["before_refine"]) >= {"valid_rate", "n_valid", "second_difference"}
    assert set(res["best"]) == {"valid", "path_length", "second_difference", "ee_travel"}
    from PIL import Image

    png = Image.open(regions_plan / "plan.png")
    assert png.format == "PNG" and png.size == (3 * 48, 32)  # 3 frames in one row of 3
    gif = Image.open(regions_plan / "plan.gif")
    assert gif.format == "GIF" and gif.n_frames == 3 and gif.size == (48, 32)
    assert [p.name for p in regions_plan.iterdir() if p.name.startswith(".")] == []  # no temp


def test_joint_vectors_and_raw_samples(tmp_path, capsys):
    task = sample_task(default_scene(), "B", "D", np.random.default_rng(0))
    s, g = (",".join(repr(float(v)) for v in q) for q in (task.q_start, task.q_goal))
    _plan(tmp_path, "--start", s, "--goal", g, "--refine", "0", "--scene", str(SCENE))
    res = _result(capsys)
    assert res["method"] == "bridgeflow" and "before_refine" not in res
    assert res["start_region"] is None and res["start"] == task.q_start.tolist()
    with np.load(tmp_path / "candidates.npz", allow_pickle=False) as z:
        assert "sampled_trajectories" not in z and "start_region" not in z
        x = z["trajectories"]
    np.testing.assert_array_equal(x[:, 0], np.broadcast_to(task.q_start, (3, 7)))
    np.testing.assert_array_equal(x[:, -1], np.broadcast_to(task.q_goal, (3, 7)))
    # the same command again gives the same candidates (seeded noise)
    first = x
    _plan(tmp_path, "--start", s, "--goal", g, "--refine", "0", "--scene", str(SCENE))
    capsys.readouterr()
    with np.load(tmp_path / "candidates.npz", allow_pickle=False) as z:
        np.testing.assert_array_equal(z["trajectories"], first)
