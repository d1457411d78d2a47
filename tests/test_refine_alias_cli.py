"""`bf evaluate --repair N`: a deprecated alias of `--refine N` (one-line notice on stderr, the
same rows), and a clear error when both are given with different values."""

import json
from pathlib import Path

import pytest

from cli.main import main

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "fixtures" / "data" / "pointmass2d-tiny"
SHIPPED = ROOT / "fixtures" / "checkpoints" / "pointmass2d-small.pt"
BASE = ["evaluate", "--checkpoint", str(SHIPPED), "--data", str(TINY), "--split", "unseen",
        "--steps", "2", "--candidates", "4", "--tasks", "2", "--quiet", "--json"]


def test_repair_is_refine_with_a_notice(capsys):
    main([*BASE, "--refine", "10"])
    want = json.loads(capsys.readouterr().out)
    main([*BASE, "--repair", "10"])
    cap = capsys.readouterr()
    got = json.loads(cap.out)
    assert [r["method"] for r in got] == ["bridgeflow", "bridgeflow+refine"]
    drop = ("time_s",)
    assert [{k: v for k, v in r.items() if k not in drop} for r in got] == [
        {k: v for k, v in r.items() if k not in drop} for r in want]
    err = cap.err.strip().splitlines()
    assert len(err) == 1 and "--repair is replaced by --refine" in err[0]


def test_repair_and_refine_disagreeing_is_one_line_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main([*BASE, "--repair", "5", "--refine", "10"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bf: error:") and "--repair" in err[0]
