"""Outputs are written atomically (issue 24, item 6): an error while writing (a full disk, a
kill) leaves the previous file as it was and no temp file; a finished write leaves only the
output. ``bf plan``'s candidates.npz, plan.json and plan.png go through :func:`atomic_output`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cli.atomic import atomic_output
from cli.main import main

ROOT = Path(__file__).resolve().parents[1]


def test_an_error_while_writing_keeps_the_previous_file(tmp_path):
    out = tmp_path / "candidates.npz"
    out.write_bytes(b"the last good file")
    with pytest.raises(OSError, match="No space left"):
        with atomic_output(out) as f:
            f.write(b"half of a")
            raise OSError(28, "No space left on device")
    assert out.read_bytes() == b"the last good file"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["candidates.npz"]
    with atomic_output(out) as f:
        f.write(b"new")
    assert out.read_bytes() == b"new" and len(list(tmp_path.iterdir())) == 1


def test_bf_plan_writes_whole_files_and_nothing_else(tmp_path, capsys):
    (tmp_path / ".notes.tmp-draft").write_text("mine")
    main(["plan", "--scene", str(ROOT / "fixtures" / "scenes" / "demo.json"), "--start",
          "-0.85,-0.85", "--goal", "0.85,0.8", "--candidates", "4", "--refine", "0", "--out",
          str(tmp_path)])
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        ".notes.tmp-draft", "candidates.npz", "plan.json", "plan.png"]
    with np.load(tmp_path / "candidates.npz", allow_pickle=False) as z:
        assert z["trajectories"].shape[0] == 4
    assert (tmp_path / "plan.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
