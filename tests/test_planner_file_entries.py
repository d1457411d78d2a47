"""Planner files are checked entry by entry on load (issue 24, item 5): a crafted or damaged
entry (a list or ``None`` where a mapping goes, a setting of the wrong type, weights stored as
integers) is one line naming the file and the entry, never a traceback or a garbage planner."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from bflightning import planners
from bflightning.planners.integrity import SEAL_KEY
from cli.main import main

ROOT = Path(__file__).resolve().parents[1]
CKPT = ROOT / "fixtures" / "checkpoints"
SRC = CKPT / "table2d-recipe" / "bridgeflow-s0.pt"  # version 2


def _unsealed(path) -> dict:
    """A shipped file's dict without its seal: a crafted file that carries none reaches the
    entry checks (a sealed one is refused as damaged first, tests/test_planner_integrity.py)."""
    ck = torch.load(path, weights_only=True)
    ck.pop(SEAL_KEY)
    return ck


def _ck():
    return _unsealed(SRC)


def _truncated(ck):
    k = next(k for k, v in ck["state_dict"].items() if v.is_floating_point())
    ck["state_dict"][k] = ck["state_dict"][k].to(torch.int32)
    return ck, "weight", k


#: (id, change of the file, words of the error line)
CASES = [
    ("settings-list", lambda ck: {**ck, "settings": [1, 2]}, ["'settings'", "mapping", "list"]),
    ("settings-none", lambda ck: {**ck, "settings": None}, ["'settings'", "mapping", "NoneType"]),
    ("net-list", lambda ck: {**ck, "net": ["a"]}, ["'net'", "mapping"]),
    ("net-none", lambda ck: {**ck, "net": None}, ["'net'", "mapping"]),
    ("space-str", lambda ck: {**ck, "space": "planar"}, ["'space'", "mapping"]),
    ("state-list", lambda ck: {**ck, "state_dict": [torch.zeros(1)]}, ["'state_dict'"]),
    ("state-value", lambda ck: {**ck, "state_dict": {**ck["state_dict"], "x": 3}},
     ["'state_dict'", "tensors", "int"]),
    ("name-int", lambda ck: {**ck, "name": 7}, ["'name'", "string"]),
    ("info-list", lambda ck: {**ck, "info": [1]}, ["'info'", "mapping"]),
    ("sigma-str", lambda ck: {**ck, "settings": {**ck["settings"], "sigma": "wide"}},
     ["'settings'"]),
    ("net-unknown-arg", lambda ck: {**ck, "net": {**ck["net"], "depth": 3}}, ["'net'"]),
    ("int32-weights", lambda ck: _truncated(ck)[0], ["weight", "int32", "float32 or float16"]),
]


@pytest.mark.parametrize("name, change, words", CASES, ids=[c[0] for c in CASES])
def test_a_bad_entry_is_one_line_naming_it(tmp_path, name, change, words):
    path = tmp_path / f"{name}.pt"
    torch.save(change(_ck()), path)
    with pytest.raises(ValueError) as e:
        planners.load(path)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg, msg
    for w in words:
        assert w in msg, (w, msg)


@pytest.mark.parametrize("src, key, value", [
    ("pointmass2d-small.pt", "planner", None), ("pointmass2d-small.pt", "planner", [1]),
    ("pointmass2d-small.pt", "net", None), ("franka-small.pt", "net_kwargs", None),
    ("franka-small.pt", "planner", {"method": "flow"}),
], ids=["v1-planner-none", "v1-planner-list", "v1-net-none", "franka-net-none",
        "franka-planner-incomplete"])
def test_older_formats_name_the_entry_too(tmp_path, src, key, value):
    path = tmp_path / "old.pt"
    torch.save({**_unsealed(CKPT / src), key: value}, path)
    with pytest.raises(ValueError) as e:
        planners.load(path)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg and repr(key) in msg, msg


def test_through_bf_plan(tmp_path, capsys):
    path = tmp_path / "bad.pt"
    torch.save({**_ck(), "settings": None}, path)
    with pytest.raises(SystemExit) as e:
        main(["plan", "--checkpoint", str(path), "--scene",
              str(ROOT / "fixtures" / "scenes" / "demo.json"), "--start", "-0.85,-0.85",
              "--goal", "0.85,0.8", "--out", str(tmp_path / "out")])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bf: error: ") and "'settings'" in err[0], err
    assert not (tmp_path / "out" / "candidates.npz").exists()


def test_the_shipped_files_still_load():
    for path in sorted(CKPT.rglob("*.pt")):
        planners.load(path)
