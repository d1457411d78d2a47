"""`bf check-equivariance` covers the Franka planner (q1 shift of the whole pipeline)."""

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from cli.main import bf

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "fixtures" / "checkpoints" / "franka-small.pt"


@pytest.mark.parametrize("franka_ckpt", [None, SHIPPED])
def test_franka_rows_are_reported_and_pass(franka_ckpt):
    args = ["check-equivariance", "--transforms", "1", "--reference-tasks", "0", "--json"]
    if franka_ckpt is not None:
        args += ["--franka-checkpoint", str(franka_ckpt)]
    r = CliRunner().invoke(bf, args)
    assert r.exit_code == 0, r.output
    rows = [c for c in json.loads(r.output)["checks"] if c["name"].startswith("franka")]
    assert {(c["name"], c["dtype"]) for c in rows} == {
        (n, d) for n in ("franka_plan_q1", "franka_map", "franka_world_plan_q1", "franka_world_map")
        for d in ("float64", "float32")}
    for c in rows:
        assert c["max_error"] <= c["tolerance"], c


def test_no_franka_leaves_them_out():
    r = CliRunner().invoke(bf, ["check-equivariance", "--transforms", "1", "--reference-tasks", "0",
                                "--no-franka", "--json"])
    assert r.exit_code == 0, r.output
    assert not [c for c in json.loads(r.output)["checks"] if c["name"].startswith("franka")]
