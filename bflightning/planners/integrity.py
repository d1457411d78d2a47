"""A planner file's seal: the sha256 of its own content, stored inside it and checked on load.

:func:`digest` hashes every entry of a planner file's dict except ``"integrity"``, in a
canonical order: mappings by sorted key, sequences in order, tensors as their dtype, shape and
raw bytes, every other value as its JSON text. :func:`seal` adds ``{"integrity": {"sha256":
...}}``; :func:`verify` recomputes it and refuses a file whose content differs (one flipped bit
in a weight, a zeroed tensor, an edited setting). :func:`check_archive` refuses, before
``torch.load`` reads it, a zip whose entries repeat a name or leave the archive's one root
folder (a duplicate entry is read as whichever copy the reader meets first).

Examples
--------
>>> import torch
>>> ck = seal({"format": "x", "state_dict": {"w": torch.ones(2)}})
>>> verify(ck, "f.pt")
True
>>> ck["state_dict"]["w"][0] = 2.0
>>> verify(ck, "f.pt")
Traceback (most recent call last):
...
ValueError: f.pt is damaged: its content does not match the sha256 sealed inside it
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from pathlib import Path

import torch

__all__ = ["SEAL_KEY", "digest", "seal", "verify", "check_archive", "check_manifest"]

SEAL_KEY = "integrity"


def _feed(h, obj) -> None:
    if isinstance(obj, dict):
        h.update(b"{")
        for k in sorted(obj, key=lambda k: (type(k).__name__, str(k))):
            h.update(json.dumps(str(k)).encode() + b":" + type(k).__name__.encode() + b"=")
            _feed(h, obj[k])
        h.update(b"}")
    elif isinstance(obj, (list, tuple)):
        h.update(b"[" if isinstance(obj, list) else b"(")
        for v in obj:
            _feed(h, v)
            h.update(b",")
        h.update(b"]")
    elif isinstance(obj, torch.Tensor):
        t = obj.detach().cpu().contiguous()
        h.update(f"T{str(t.dtype)}{tuple(t.shape)}:".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    else:
        try:
            text = json.dumps(obj, allow_nan=True)
        except TypeError:
            raise ValueError(f"a planner file holds a value of type {type(obj).__name__}, "
                             "which it cannot seal") from None
        h.update(f"{type(obj).__name__}:{text};".encode())


def digest(ck: dict) -> str:
    """The sha256 (hex) of every entry of ``ck`` but :data:`SEAL_KEY` (module docstring)."""
    h = hashlib.sha256()
    _feed(h, {k: v for k, v in ck.items() if k != SEAL_KEY})
    return h.hexdigest()


def seal(ck: dict) -> dict:
    """``ck`` with its seal ``{"integrity": {"sha256": digest(ck)}}`` (a new dict)."""
    out = {k: v for k, v in ck.items() if k != SEAL_KEY}
    out[SEAL_KEY] = {"sha256": digest(out)}
    return out


def verify(ck: dict, path) -> bool:
    """True when ``ck`` carries a seal that matches its content, False when it carries none;
    a one-line ValueError naming ``path`` when the seal is malformed or does not match."""
    if SEAL_KEY not in ck:
        return False
    s = ck[SEAL_KEY]
    if not (isinstance(s, dict) and set(s) == {"sha256"} and isinstance(s["sha256"], str)):
        raise ValueError(f"{path} is damaged: its integrity entry is malformed")
    if digest(ck) != s["sha256"]:
        raise ValueError(f"{path} is damaged: its content does not match the sha256 sealed "
                         "inside it")
    return True


def check_archive(path) -> None:
    """Refuse (one-line ValueError) a zip-format torch file with a repeated entry name, an
    entry outside its one root folder, or an absolute or ``..`` name; other files pass (torch's
    own reader judges them)."""
    path = Path(path)
    if not zipfile.is_zipfile(path):
        return
    try:
        with zipfile.ZipFile(path) as z:
            names = [i.filename for i in z.infolist()]
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise ValueError(f"{path} is damaged: not a readable archive ({exc})") from None
    seen = set()
    roots = set()
    for n in names:
        if n in seen:
            raise ValueError(f"{path} is damaged: archive entry {n[:80]!r} appears twice")
        seen.add(n)
        parts = n.split("/")
        if n.startswith("/") or ".." in parts or "\\" in n or len(parts) < 2:
            raise ValueError(f"{path} is damaged: archive entry {n[:80]!r} is outside the archive")
        roots.add(parts[0])
    if len(roots) > 1:
        raise ValueError(f"{path} is damaged: archive entries under {len(roots)} root folders "
                         f"({', '.join(sorted(roots)[:3])})")


def check_manifest(path) -> None:
    """When ``<stem>.manifest.json`` lies beside ``path`` and names it (``file``), its ``sha256``
    must be the file's: one-line ValueError otherwise."""
    path = Path(path)
    mpath = path.with_suffix(".manifest.json")
    if not mpath.is_file():
        return
    try:
        m = json.loads(mpath.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        raise ValueError(f"{mpath}: the manifest beside {path.name} is not valid JSON") from None
    if not isinstance(m, dict) or m.get("file") != path.name or "sha256" not in m:
        return
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    if h.hexdigest() != m["sha256"]:
        raise ValueError(f"{path} is damaged: its sha256 differs from the one in {mpath.name}")
