"""Compatibility with main b70044d (issue 10, requirement 7): the README's ``bf plan`` demo,
``bf evaluate`` on the tiny fixtures and ``bf check-equivariance`` give the same numbers, digit
for digit (expected values: fixtures/compat/b70044d.json, written by
fixtures/compat/make_expected.py from b70044d's outputs; wall times are not compared).

Plans and evaluation rows are compared exactly (``==`` on floats, SHA-256 of the candidates'
float64 bytes). Equivariance max errors are round-off measurements (1e-15 .. 1e-6): a change of
float operation order may move them without any change of behaviour, so they are compared with
``rtol=1e-6`` and an absolute floor of 1e-15 (the pass/fail flags exactly); they are currently
identical to b70044d's.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest

from cli.main import main

ROOT = Path(__file__).resolve().parents[1]
EXPECTED = json.loads((ROOT / "fixtures" / "compat" / "b70044d.json").read_text())
CKPT = ROOT / "fixtures" / "checkpoints"
EVAL_2D = [str(CKPT / "pointmass2d-small.pt"), f"mpd={CKPT / 'table2d' / 'mpd.pt'}",
           str(CKPT / "table2d" / "flowmp.pt")]


@pytest.fixture(autouse=True)
def _one_thread(monkeypatch):
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)  # the baseline ran with OMP_NUM_THREADS=1
    yield
    torch.set_num_threads(n)


def _clean(obj):
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items() if k not in ("time_s", "time_ms_median")}
    if isinstance(obj, list):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _json_out(capsys):
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def _sha(a) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def test_bf_plan_demo_is_digit_for_digit(tmp_path, capsys):
    main(["plan", "--scene", str(ROOT / "fixtures" / "scenes" / "demo.json"), "--start",
          "-0.85,-0.85", "--goal", "0.85,0.8", "--out", str(tmp_path), "--json"])
    got = _clean(_json_out(capsys))
    want = EXPECTED["plan"]
    assert got.pop("method") == "bridgeflow"
    got.pop("planner")
    assert got == want["result"]
    with np.load(tmp_path / "candidates.npz", allow_pickle=False) as z:
        x, valid = z["trajectories"], z["valid"]
    assert [list(x.shape), str(x.dtype)] == [want["trajectories"]["shape"],
                                             want["trajectories"]["dtype"]]
    assert _sha(x) == want["trajectories"]["sha256"]
    assert _sha(valid) == want["valid"]["sha256"]


@pytest.mark.parametrize("spec", EVAL_2D, ids=["bridgeflow", "mpd", "flowmp"])
def test_bf_evaluate_2d_is_digit_for_digit(spec, capsys):
    main(["evaluate", "--checkpoint", spec, "--split", "train,unseen,se2", "--steps", "2,5",
          "--json", "--quiet"])
    rows = _clean(_json_out(capsys))
    # the baseline ran the three checkpoints in one command; each method's rows depend only on
    # its own checkpoint (the noise is keyed by seed and task)
    want = [r for r in EXPECTED["evaluate"] if r["method"] == rows[0]["method"]]
    assert rows == want


def test_bf_evaluate_franka_is_digit_for_digit(capsys):
    main(["evaluate", "--checkpoint", str(CKPT / "franka-small.pt"), "--data",
          str(ROOT / "fixtures" / "data" / "franka-tiny"), "--json"])
    assert _clean(_json_out(capsys)) == EXPECTED["evaluate_franka"]


#: rows of `bf check-equivariance` that b70044d did not have
NEW_EQUIVARIANCE_CHECKS = {"refine"}


@pytest.mark.parametrize("key,args", [
    ("check_equivariance", []),
    ("check_equivariance_checkpoint", ["--checkpoint", str(CKPT / "pointmass2d-small.pt")]),
], ids=["random", "checkpoint"])
def test_bf_check_equivariance_matches(key, args, capsys):
    main(["check-equivariance", "--json", *args])
    got, want = _json_out(capsys), EXPECTED[key]
    assert got["passed"] is want["passed"] is True
    # checks added since b70044d (plan + refine under SE(2)) are extra rows; every old row is
    # still there, in the same order, with the same numbers
    old_names = {c["name"] for c in want["checks"]}
    assert {c["name"] for c in got["checks"]} - old_names == NEW_EQUIVARIANCE_CHECKS
    got_old = [c for c in got["checks"] if c["name"] in old_names]
    assert [(c["name"], c["dtype"], c["tolerance"]) for c in got_old] == [
        (c["name"], c["dtype"], c["tolerance"]) for c in want["checks"]]
    np.testing.assert_allclose([c["max_error"] for c in got_old],
                               [c["max_error"] for c in want["checks"]], rtol=1e-6, atol=1e-15)
