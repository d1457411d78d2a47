"""The ``refine`` rows of ``bf check-equivariance`` (bflightning.evaluation.refine_check): present
in both
dtypes and within tolerance on the shipped planner, and a refinement that is not SE(2)-equivariant
(a world-frame offset) is caught."""

import json
from pathlib import Path

import pytest

from bflightning.evaluation import refine_check
from bflightning.planners import load
from bfref.scene import Scene2D
from cli.main import main

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "fixtures" / "checkpoints" / "pointmass2d-small.pt"
DEMO = ROOT / "fixtures" / "scenes" / "demo.json"


pytestmark = pytest.mark.usefixtures("one_torch_thread_module")


def test_refine_rows_pass_on_the_shipped_planner():
    rows = refine_check.refine_checks(load(SHIPPED), [Scene2D.load(DEMO)], transforms=3,
                                      candidates=4, iterations=15, seed=1)
    assert [(r.name, r.dtype) for r in rows] == [("refine", "float64"), ("refine", "float32")]
    assert rows[0].max_error <= 1e-9 and rows[1].passed


def test_a_world_frame_offset_is_caught(monkeypatch):
    real = refine_check.refine

    def offset(x, scenes, **kw):
        out = real(x, scenes, **kw)
        return out._replace(trajectories=out.trajectories + 0.2)

    monkeypatch.setattr(refine_check, "refine", offset)
    rows = refine_check.refine_checks(load(SHIPPED), [Scene2D.load(DEMO)], transforms=3,
                                      candidates=2, iterations=5, seed=2)
    assert not any(r.passed for r in rows)


def test_cli_reports_refine_rows(capsys):
    try:
        main(["check-equivariance", "--transforms", "1", "--candidates", "1", "--steps", "1",
              "--reference-tasks", "0", "--no-franka", "--json"])
    except SystemExit as exc:
        assert exc.code == 0
    report = json.loads(capsys.readouterr().out)
    got = {(c["dtype"]): c for c in report["checks"] if c["name"] == "refine"}
    assert set(got) == {"float64", "float32"} and report["passed"]
