"""`bf benchmark` on a tiny MoveIt problem set written by the test: the expert pipeline runs,
problems with invalid ends are counted and named (not dropped), a rerun resumes, bad inputs are
one line and exit 2."""

import json
from pathlib import Path

import pytest
from moveit_problems import READY, hand_blocker, simple_world, write_problem

from cli.main import main

ROOT = Path(__file__).resolve().parents[1]
ARM = ROOT / "fixtures" / "checkpoints" / "franka-small.pt"


@pytest.fixture(scope="module")
def problems(tmp_path_factory):
    """family ``shelf``: two good problems; family ``table``: one good, one whose start is in
    collision (a sphere on the hand at the ready pose)."""
    root = tmp_path_factory.mktemp("problems")
    write_problem(root / "shelf", 1)
    write_problem(root / "shelf", 2, goal=READY + [-0.3, 0.1, 0.0, 0.1, 0.0, 0.0, 0.0])
    write_problem(root / "table", 1)
    write_problem(root / "table", 2, world=simple_world([hand_blocker()]),
                  goal=READY + [1.5, 0.1, 0.0, 0.1, 0.0, 0.0, 0.0])
    return root


def _run(capsys, *args):
    main(["benchmark", "--quiet", "--json", *args])
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def _row(summary, family, planner="expert"):
    (row,) = [r for r in summary["rows"] if r["family"] == family and r["planner"] == planner]
    return row


def test_expert_benchmark_counts_names_and_resumes(problems, tmp_path, capsys):
    out = tmp_path / "bench"
    s = _run(capsys, "--problems", str(problems), "--planners", "expert", "--out", str(out))
    assert s["problems"] == 4 and s["solved"] == 4 and s["resumed"] == 0
    shelf, table, every = _row(s, "shelf"), _row(s, "table"), _row(s, "all")
    assert (shelf["problems"], shelf["ends_valid"], shelf["success"], shelf["found"]) == \
        (2, 2, 2, 2)
    assert (table["problems"], table["ends_valid"], table["success"]) == (2, 1, 1)
    assert table["ends_invalid"] == [{
        "problem": "table/0002",
        "ends": ["start: panda_link7 touches blocker, panda_hand touches blocker"]}]
    assert every["problems"] == 4 and every["ends_valid"] == 3 and every["success"] == 3
    assert every["first_valid_median_s"] > 0 and every["first_valid_p95_s"] >= \
        every["first_valid_median_s"]
    assert every["path_length"] > 0.3 and every["second_difference"] >= 0
    rec = json.loads((out / "results" / "shelf" / "0001.expert.json").read_text())
    assert rec["finger"] == {"requested": 0.065, "used": 0.04, "note": rec["finger"]["note"]}
    assert "0.065" in rec["finger"]["note"]
    table_md = (out / "table.md").read_text()
    assert "table/0002: start: panda_link7 touches blocker" in table_md
    assert "| shelf | expert | 2 | 2 | 2/2 |" in table_md
    results = json.loads((out / "results.json").read_text())
    assert len(results["records"]) == 4
    # a rerun solves nothing again and gives the same table
    s2 = _run(capsys, "--problems", str(problems), "--planners", "expert", "--out", str(out))
    assert s2["resumed"] == 4 and s2["solved"] == 0
    assert (out / "table.md").read_text() == table_md
    # an interrupted run: one record gone, only it is solved again
    (out / "results" / "shelf" / "0002.expert.json").unlink()
    s3 = _run(capsys, "--problems", str(problems), "--planners", "expert", "--out", str(out))
    assert s3["resumed"] == 3 and s3["solved"] == 1
    assert _row(s3, "shelf")["success"] == 2


def test_per_family_limit_and_people_table(problems, tmp_path, capsys):
    out = tmp_path / "bench"
    main(["benchmark", "--quiet", "--problems", str(problems), "--planners", "expert", "--out",
          str(out), "--problems-per-family", "1"])
    text = capsys.readouterr().out
    assert text.startswith("| family | planner | problems |")
    assert "| all | expert | 2 | 2 | 2/2 |" in text
    assert "invalid ends" not in text


def _error(capsys, *args) -> str:
    with pytest.raises(SystemExit) as exc:
        main(["benchmark", "--quiet", *args])
    assert exc.value.code == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    return captured.err


def test_bad_inputs_are_one_line(problems, tmp_path, capsys):
    lone = tmp_path / "lone"
    scene, req = write_problem(lone / "fam", 3)
    req.unlink()
    out = tmp_path / "o"
    assert _error(capsys, "--problems", str(lone), "--planners", "expert", "--out", str(out)) == (
        f"bf: error: --problems {req}: missing request for {scene}\n")
    assert not out.exists()
    assert _error(capsys, "--problems", str(problems), "--planners", "expert,rrt", "--out",
                  str(out)) == ("bf: error: --planners expert,rrt: unknown planner 'rrt'; "
                                "planners are bridgeflow, expert\n")
    inside = problems / "shelf"
    assert _error(capsys, "--problems", str(problems), "--planners", "expert", "--out",
                  str(inside)) == (
        f"bf: error: --out {inside}: is or overlaps the input --problems {problems}; write the "
        "results elsewhere\n")
    empty = tmp_path / "empty"
    empty.mkdir()
    assert _error(capsys, "--problems", str(empty), "--planners", "expert", "--out", str(out)) == (
        f"bf: error: --problems {empty}: no family folder with sceneNNNN.yaml and "
        "requestNNNN.yaml\n")


def test_resume_refuses_other_settings(problems, tmp_path, capsys):
    out = tmp_path / "bench"
    _run(capsys, "--problems", str(problems), "--planners", "expert", "--out", str(out),
         "--problems-per-family", "1")
    err = _error(capsys, "--problems", str(problems), "--planners", "expert", "--out", str(out),
                 "--problems-per-family", "1", "--seed", "3")
    record = out / "results" / "shelf" / "0001.expert.json"
    assert err == (f"bf: error: --out {out}: {record}: solved with other settings (seed differ); "
                   "resume with the same settings or use another output directory\n")


def test_a_bad_problem_file_is_refused_before_any_work(tmp_path, capsys):
    root = tmp_path / "problems"
    write_problem(root / "fam", 1)
    scene, _ = write_problem(root / "fam", 2)
    scene.write_text(scene.read_text().replace("type: box", "type: cone"))
    out = tmp_path / "out"
    err = _error(capsys, "--problems", str(root), "--planners", "expert", "--out", str(out))
    assert err == (f"bf: error: {scene}: world.collision_objects[0].primitives[0].type: must be "
                   "box, cylinder or sphere, got 'cone'\n")
    assert not (out / "results").exists()


def test_bridgeflow_and_expert(problems, tmp_path, capsys):
    out = tmp_path / "bench"
    s = _run(capsys, "--problems", str(problems), "--checkpoint", str(ARM), "--out", str(out),
             "--candidates", "2", "--refine", "2", "--problems-per-family", "1")
    bf = _row(s, "all", "bridgeflow")
    assert bf["problems"] == 2 and bf["ends_valid"] == 2
    assert bf["valid_rate_sampled"] is not None
    assert _row(s, "all", "expert")["success"] == 2


def test_pybullet_agreement_is_counted_over_the_refined_candidates(problems, tmp_path, capsys):
    """``--pybullet``: pybullet's own Panda judges BridgeFlow's K refined candidates; the
    summary gives the agreement with the project's verdict (a rate in [0, 1] over K per
    problem), and the table names it."""
    out = tmp_path / "pb"
    s = _run(capsys, "--problems", str(problems), "--checkpoint", str(ARM), "--out", str(out),
             "--planners", "bridgeflow", "--candidates", "3", "--refine", "1",
             "--problems-per-family", "1", "--pybullet")
    row = _row(s, "all", "bridgeflow")
    assert 0.0 <= row["pybullet_agreement"] <= 1.0
    rec = json.loads(next((out / "results").rglob("*.bridgeflow.json")).read_text())
    assert rec["pybullet_checked"] == 3 and 0 <= rec["pybullet_agree"] <= 3
    assert "pybullet's own Panda" in (out / "table.md").read_text()
