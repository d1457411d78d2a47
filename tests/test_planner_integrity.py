"""Planner files are sealed: a damaged or tampered file is refused in one line, never planned.

The seal is :mod:`bflightning.planners.integrity`; the shipped files carry it
(``fixtures/checkpoints/seal_checkpoints.py``).
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from bflightning import planners
from bflightning.planners.checkpoint import _atomic_save, read_checkpoint
from bflightning.planners.integrity import SEAL_KEY, digest, seal

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted((ROOT / "fixtures" / "checkpoints").rglob("*.pt"))
ARM = ROOT / "fixtures" / "checkpoints" / "franka-long.pt"


def _raw(path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)


def _write_unsealed(ck: dict, path: Path) -> Path:
    """``ck`` written as it is (its old seal kept): what a tamperer produces."""
    _atomic_save(ck, path)
    return path


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_shipped_file_is_sealed_and_its_seal_holds(path):
    ck = _raw(path)
    assert SEAL_KEY in ck
    assert ck[SEAL_KEY]["sha256"] == digest(ck)


def test_save_seals_and_load_reads_back(tmp_path):
    planner = planners.load(ARM)
    out = planners.save(planner, tmp_path / "p.pt", half=True)
    ck = _raw(out)
    assert ck[SEAL_KEY]["sha256"] == digest(ck)
    again = planners.load(out)
    for (k, a), (_, b) in zip(planner.net.state_dict().items(),
                              again.net.state_dict().items(), strict=True):
        assert torch.equal(a, b), k


def _tampered(tmp_path, change) -> Path:
    ck = _raw(ARM)
    change(ck)
    return _write_unsealed(ck, tmp_path / "t.pt")


def _first_weight(ck):
    return next(k for k, v in ck["state_dict"].items() if v.is_floating_point() and v.numel() > 4)


@pytest.mark.parametrize("change", [
    lambda ck: ck["state_dict"][_first_weight(ck)].view(torch.int16).reshape(-1)[3].bitwise_xor_(1),
    lambda ck: ck["state_dict"][_first_weight(ck)].zero_(),
    lambda ck: ck["state_dict"][_first_weight(ck)].fill_(6e4),
    lambda ck: ck["settings"].__setitem__("omega", 3.0),
    lambda ck: ck["info"].__setitem__("note", "edited"),
], ids=["one-bit", "zeroed", "6e4", "setting", "info"])
def test_a_tampered_file_is_refused(tmp_path, change):
    path = _tampered(tmp_path, change)
    with pytest.raises(ValueError, match=r"t\.pt is damaged: its content does not match"):
        planners.load(path)


def test_a_renamed_or_extra_entry_is_refused(tmp_path):
    ck = _raw(ARM)
    ck["extra"] = 1
    with pytest.raises(ValueError, match=r"is damaged: (its content|unexpected entry)"):
        planners.load(_write_unsealed(ck, tmp_path / "x.pt"))
    ck = seal(_raw(ARM) | {"extra": 1})  # sealed, but not an entry of the format
    with pytest.raises(ValueError, match=r"is damaged: unexpected entry 'extra'"):
        planners.load(_write_unsealed(ck, tmp_path / "y.pt"))


def _rezip(src: Path, dst: Path, extra) -> Path:
    with zipfile.ZipFile(src) as z:
        items = [(i, z.read(i.filename)) for i in z.infolist()]
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as z:
        for info, data in items:
            z.writestr(info, data)
        for name, data in extra(items):
            z.writestr(name, data)
    dst.write_bytes(buf.getvalue())
    return dst


def test_duplicate_and_outside_zip_entries_are_refused(tmp_path):
    with pytest.warns(UserWarning, match="Duplicate name"):  # zipfile warns as it writes one
        dup = _rezip(ARM, tmp_path / "dup.pt",
                     lambda items: [(items[-2][0].filename, b"0" * 8)])
    with pytest.raises(ValueError, match=r"dup\.pt is damaged: archive entry .* appears twice"):
        planners.load(dup)
    out = _rezip(ARM, tmp_path / "out.pt", lambda items: [("elsewhere/x", b"1")])
    with pytest.raises(ValueError, match=r"out\.pt is damaged: archive entries under 2 root"):
        planners.load(out)


def test_a_manifest_beside_the_file_is_checked(tmp_path):
    path = tmp_path / "m.pt"
    path.write_bytes(ARM.read_bytes())
    manifest = {"file": "m.pt", "sha256": hashlib.sha256(b"other").hexdigest()}
    (tmp_path / "m.manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match=r"m\.pt is damaged: its sha256 differs from the one in "
                                         r"m\.manifest\.json"):
        planners.load(path)
    manifest["sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    (tmp_path / "m.manifest.json").write_text(json.dumps(manifest))
    planners.load(path)


def test_a_json_file_given_as_a_planner_is_named(tmp_path):
    path = tmp_path / "manifest.json"
    path.write_text('{"file": "x.pt"}')
    with pytest.raises(ValueError, match=r"manifest\.json is a JSON file .*not a planner file"):
        planners.load(path)


def test_fuzz_1000_bit_flips_with_the_manifest_beside_are_all_refused(tmp_path):
    """The shipped file as shipped, its manifest beside it: every one of 1,000 seeded single-bit
    flips is refused (the manifest's sha256 covers every byte)."""
    data = ARM.read_bytes()
    manifest = json.loads(ARM.with_suffix(".manifest.json").read_text())
    path = tmp_path / ARM.name
    path.with_suffix(".manifest.json").write_text(json.dumps(manifest))
    rng = np.random.default_rng(1224)
    refused = 0
    for _ in range(1000):
        b = bytearray(data)
        b[int(rng.integers(len(b)))] ^= 1 << int(rng.integers(8))
        path.write_bytes(bytes(b))
        with pytest.raises(ValueError, match="is damaged") as exc:
            read_checkpoint(path)
        assert "\n" not in str(exc.value)
        refused += 1
    assert refused == 1000


def test_fuzz_1000_flips_of_a_training_checkpoint_are_refused(tmp_path):
    """A Lightning-style checkpoint written by AtomicCheckpointIO (its sha256 and step beside
    it): every one of 1,000 seeded single-bit flips is refused before a resume reads it."""
    from bflightning.training.callbacks import AtomicCheckpointIO, checkpoint_step

    path = tmp_path / "last.ckpt"
    g = torch.Generator().manual_seed(0)
    AtomicCheckpointIO().save_checkpoint(
        {"global_step": 7, "state_dict": {"w": torch.randn(64, 64, generator=g)}}, path)
    assert checkpoint_step(path) == 7
    data = path.read_bytes()
    rng = np.random.default_rng(7)
    for _ in range(1000):
        b = bytearray(data)
        b[int(rng.integers(len(b)))] ^= 1 << int(rng.integers(8))
        path.write_bytes(bytes(b))
        with pytest.raises(ValueError, match=r"last\.ckpt is damaged"):
            checkpoint_step(path)


def test_nan_weights_in_an_unsealed_file_are_named(tmp_path):
    ck = _raw(ARM)
    ck.pop(SEAL_KEY)
    ck["state_dict"][_first_weight(ck)][0] = float("nan")
    path = _write_unsealed(ck, tmp_path / "nan.pt")
    with pytest.raises(ValueError, match=r"nan\.pt: weight .* holds NaN or inf"):
        planners.load(path)


def test_fuzz_1000_bit_flips_are_refused_or_read_identically(tmp_path):
    """A seeded fuzz run: one random bit flipped in the shipped arm planner, 1,000 times. Every
    outcome is a one-line refusal or a read whose content is the original's (its digest equal:
    the flip hit bytes the reader never uses, such as zip header fields)."""
    data = ARM.read_bytes()
    ref = digest(read_checkpoint(ARM))
    rng = np.random.default_rng(20261224)
    path = tmp_path / "f.pt"
    refused = identical = 0
    for _ in range(1000):
        b = bytearray(data)
        b[int(rng.integers(len(b)))] ^= 1 << int(rng.integers(8))
        path.write_bytes(bytes(b))
        try:
            ck = read_checkpoint(path)
        except ValueError as exc:
            assert "\n" not in str(exc) and str(path) in str(exc)
            refused += 1
            continue
        assert digest(ck) == ref
        identical += 1
    assert refused + identical == 1000
    assert refused > 900  # nearly every byte of the file is content the seal covers


@pytest.mark.parametrize("key, value", [("steps", 10**9), ("omega", 1e9), ("sigma", 1e6),
                                        ("steps", 1001)])
def test_settings_read_from_a_file_obey_the_options_bounds(tmp_path, key, value):
    ck = _raw(ARM)
    ck["settings"][key] = value
    path = _write_unsealed(seal(ck), tmp_path / "s.pt")
    with pytest.raises(ValueError, match=rf"s\.pt: entry 'settings' is not valid \(planner "
                                         rf"setting {key} must be at most"):
        planners.load(path)


def test_the_settings_bounds_are_the_cli_bounds():
    from bflightning.planners import settings
    from cli import limits

    assert (settings.MAX_STEPS, settings.MAX_OMEGA, settings.MAX_SIGMA) == (
        limits.MAX_STEPS, limits.MAX_OMEGA, limits.MAX_SIGMA)
