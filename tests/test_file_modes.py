"""Exported planner files get the same permissions as every other file bf writes (issue 13: the
atomic writer's temporary file was created 0600 and kept that mode)."""

import stat

import pytest

torch = pytest.importorskip("torch")

from bflightning.planners.checkpoint import _atomic_save  # noqa: E402


def test_atomic_save_uses_the_normal_file_mode(tmp_path):
    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    _atomic_save({"a": torch.zeros(2)}, tmp_path / "planner.pt")
    mode = stat.S_IMODE((tmp_path / "planner.pt").stat().st_mode)
    assert mode == stat.S_IMODE(plain.stat().st_mode)
    assert mode & stat.S_IRGRP and mode & stat.S_IROTH  # readable by others, not 0600
    assert [p.name for p in tmp_path.iterdir() if p.suffix == ".tmp"] == []
