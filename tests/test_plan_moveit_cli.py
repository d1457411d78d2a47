"""`bf plan --checkpoint CK --scene sceneNNNN.yaml --request requestNNNN.yaml`: a MoveIt
problem written by the test is planned with the files the tabletop writes; the fingers follow
the request (clamped, noted); bad requests and ends in collision are one line, exit 2."""

import json
import types
from pathlib import Path

import numpy as np
import pytest
from moveit_problems import NEAR_GOAL, READY, hand_blocker, simple_world, write_problem

from bflightning.scenes.franka.moveit import moveit_request, write_yaml
from cli.main import main

ROOT = Path(__file__).resolve().parents[1]
ARM = ROOT / "fixtures" / "checkpoints" / "franka-small.pt"
SMALL = ["--candidates", "4", "--steps", "2", "--frames", "3", "--width", "48", "--height",
         "32", "--json"]


def _plan(scene, req, out, *args):
    main(["plan", "--checkpoint", str(ARM), "--scene", str(scene), "--request", str(req),
          "--out", str(out), *SMALL, *args])


def _stub_planning(monkeypatch):
    """The network's and the refinement's World support lands in a parallel change: stand in
    for both with straight lines (valid here) and lines through an out-of-limits waypoint
    (invalid), so the command's own plumbing (ends, checker, ranking, files) is what is tested.
    """
    import cli.planning
    from bflightning.franka import refine

    def plan_with_checkpoint(path, scene, start, goal, eps, *, planner, **kw):
        K, N, _ = eps.shape
        s = np.linspace(0.0, 1.0, N)[:, None]
        x = np.repeat(((1 - s) * start + s * goal)[None], K, axis=0)
        x[1::2, N // 2, 0] = 10.0  # odd rows leave joint 1's limits
        used = {"steps": 2, "sigma": 0.3, "omega": 1.0, "time_power": 1.0}
        return x, planner, used

    def refine_joint(x, scenes, iterations=30, **kw):
        assert len(scenes) == 1 and type(scenes[0]).__name__ == "World"
        return types.SimpleNamespace(trajectories=x)

    monkeypatch.setattr(cli.planning, "plan_with_checkpoint", plan_with_checkpoint)
    monkeypatch.setattr(refine, "refine_joint", refine_joint)


def test_moveit_problem_writes_the_tabletop_files(tmp_path, capsys, monkeypatch):
    _stub_planning(monkeypatch)
    scene, req = write_problem(tmp_path / "in", 1)
    out = tmp_path / "out"
    _plan(scene, req, out)
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for name in ("candidates.npz", "plan.json", "plan.png", "plan.gif"):
        assert (out / name).stat().st_size > 0
    with np.load(out / "candidates.npz") as z:
        assert z["trajectories"].shape == (4, 64, 7)
        assert z["valid"].tolist() == [True, True, False, False]  # valid first
        assert z["sampled_trajectories"].shape == (4, 64, 7)
        assert z["sampled_valid"].tolist() == [True, True, False, False]
        np.testing.assert_array_equal(z["start"], READY)
        np.testing.assert_array_equal(z["goal"], NEAR_GOAL)
    assert result["request"] == str(req) and result["scene"] == str(scene)
    assert result["refine"] == 30 and result["n_valid"] == 2
    assert result["finger"]["requested"] == 0.065 and result["finger"]["used"] == 0.04
    assert result["note"] == ("the request opens the fingers to 0.065 m; the URDF allows "
                              "[0, 0.04], so 0.04 m is used")
    assert json.loads((out / "plan.json").read_text()) == result


def test_fingers_inside_the_range_have_no_note(tmp_path, capsys, monkeypatch):
    _stub_planning(monkeypatch)
    scene, req = write_problem(tmp_path / "in", 1, finger=0.02)
    _plan(scene, req, tmp_path / "out")
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["finger"] == {"requested": 0.02, "used": 0.02, "note": None}
    assert "note" not in result


def test_moveit_problem_with_the_real_planner(tmp_path, capsys):
    scene, req = write_problem(tmp_path / "in", 1)
    out = tmp_path / "out"
    _plan(scene, req, out, "--refine", "2")
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    with np.load(out / "candidates.npz") as z:
        assert z["trajectories"].shape == (4, 64, 7)
        assert not (z["valid"][1:] & ~z["valid"][:-1]).any()  # valid first
    assert result["candidates"] == 4


def _error(capsys, *args) -> str:
    with pytest.raises(SystemExit) as exc:
        main(["plan", "--checkpoint", str(ARM), *SMALL, *args])
    assert exc.value.code == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    return captured.err


def test_bad_requests_are_one_line(tmp_path, capsys):
    scene, req = write_problem(tmp_path / "in", 1)
    out = tmp_path / "out"
    missing = tmp_path / "in" / "request0009.yaml"
    assert _error(capsys, "--scene", str(scene), "--request", str(missing), "--out", str(out)) \
        == f"bf: error: --request {missing}: file not found\n"
    # a goal of another kind than joint constraints
    d = moveit_request(READY, NEAR_GOAL, finger=0.065)
    d["goal_constraints"][0]["position_constraints"] = [{"link_name": "panda_hand"}]
    pose = tmp_path / "in" / "request0002.yaml"
    write_yaml(pose, d)
    assert _error(capsys, "--scene", str(scene), "--request", str(pose), "--out", str(out)) == (
        f"bf: error: {pose}: goal_constraints[0].position_constraints: only joint goals "
        "(joint_constraints) are planned\n")
    assert _error(capsys, "--request", str(req), "--out", str(out)) == (
        f"bf: error: --request {req} needs --scene: its MoveIt planning scene "
        "(sceneNNNN.yaml)\n")
    assert _error(capsys, "--scene", str(scene), "--request", str(req), "--start", "A",
                  "--out", str(out)) == (
        f"bf: error: --request {req} gives the start and goal: drop --start\n")
    assert not out.exists()


def test_ends_in_collision_or_outside_the_limits(tmp_path, capsys):
    blocked = simple_world([hand_blocker()])
    far = READY + np.array([1.5, 0.1, 0.0, 0.1, 0.0, 0.0, 0.0])
    scene, req = write_problem(tmp_path / "a", 1, world=blocked, goal=far)
    out = tmp_path / "out"
    assert _error(capsys, "--scene", str(scene), "--request", str(req), "--out", str(out)) == (
        f"bf: error: --request {req}: start: panda_link7 touches blocker, panda_hand touches "
        f"blocker (scene {scene}, margin 0 m)\n")
    scene, req = write_problem(tmp_path / "b", 1, world=blocked, start=far, goal=READY)
    assert _error(capsys, "--scene", str(scene), "--request", str(req), "--out", str(out)) == (
        f"bf: error: --request {req}: goal: panda_link7 touches blocker, panda_hand touches "
        f"blocker (scene {scene}, margin 0 m)\n")
    bent = READY.copy()
    bent[3] = 0.5  # joint 4's upper limit is 0
    scene, req = write_problem(tmp_path / "c", 1, goal=bent)
    assert _error(capsys, "--scene", str(scene), "--request", str(req), "--out", str(out)) == (
        f"bf: error: --request {req}: goal: joint 4 = 0.5000 rad is outside its limits "
        f"[-3.1416, 0.0000] (scene {scene}, margin 0 m)\n")
    assert not out.exists()
