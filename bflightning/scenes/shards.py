"""The on-disk dataset format shared by every robot: shards, manifest, atomic writes, the lock.

A dataset is a directory::

    manifest.json            format, generator config and its sha256, seeds, counts, shards
    shard-00000.npz          one scene and all its tasks (robot-specific arrays)
    ...

A shard is an uncompressed ``.npz`` of plain arrays (no pickles; read with
``allow_pickle=False``) written with fixed zip timestamps, so the same arrays give the same
bytes. Every file is written atomically: to a temp file ``.NAME.tmp-PID`` in the same directory,
flushed and fsynced, then renamed over ``NAME``. While ``bf generate`` writes into a directory it
holds an exclusive ``flock`` on ``.bf-generate.lock`` there (the file holds its pid); the kernel
drops the lock when the process dies, so a lock left by a killed run is simply taken over.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import io
import os
import re
import zipfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from numpy.lib import format as npformat

from bflightning.scenes.config import read_json

__all__ = [
    "MANIFEST",
    "LOCK",
    "shard_name",
    "write_npz",
    "atomic_write",
    "file_sha256",
    "read_shard",
    "read_manifest",
    "read_dataset",
    "malformed",
    "remove_stale_temp_files",
    "prepare_output_dir",
    "OutputLock",
]

MANIFEST = "manifest.json"
LOCK = ".bf-generate.lock"


def shard_name(index: int) -> str:
    """``shard-00042.npz`` for shard (scene) ``index``."""
    return f"shard-{int(index):05d}.npz"


def atomic_write(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file in the same directory, fsync, rename)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_npz(path, arrays: dict) -> str:
    """Write ``arrays`` as an uncompressed ``.npz`` with fixed zip timestamps, atomically.

    Parameters
    ----------
    path : str or Path of the shard
    arrays : dict of str -> array-like (no object arrays: ``allow_pickle=False``)

    Returns
    -------
    str, the sha256 of the bytes written
    """
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for key in sorted(arrays):
            arr = np.asarray(arrays[key])
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            with zf.open(info, "w", force_zip64=True) as f:
                npformat.write_array(f, arr, allow_pickle=False)
    data = buf.getvalue()
    atomic_write(path, data)
    return hashlib.sha256(data).hexdigest()


def file_sha256(path) -> str:
    """The sha256 hex digest of a regular file's bytes, read in 1 MiB blocks (a FIFO or device
    in a dataset directory is a one-line ``ValueError``, never a read that blocks)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"dataset shard {path} is not a regular file")
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def read_shard(path, *, expect_sha: str | None = None) -> dict:
    """All arrays of one shard, with one-line ``ValueError`` naming the file when it is missing,
    does not match ``expect_sha`` (the manifest's sha256) or cannot be read as a plain ``.npz``.

    Parameters
    ----------
    path : str or Path of the shard
    expect_sha : str or None, the sha256 the file must have

    Returns
    -------
    dict of str -> np.ndarray
    """
    path = Path(path)
    if not path.exists():
        raise ValueError(f"dataset shard {path.name} is missing from {path.parent}")
    if not path.is_file():
        raise ValueError(f"dataset shard {path} is not a file")
    if expect_sha is not None and file_sha256(path) != expect_sha:
        raise ValueError(
            f"dataset shard {path.name} is corrupt: its sha256 does not match the manifest"
        )
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception as exc:  # BadZipFile, ValueError (pickled arrays), EOFError, OSError ...
        raise ValueError(
            f"dataset shard {path.name} cannot be read: {type(exc).__name__}: {exc}"
        ) from None


def read_manifest(directory, fmt: str, *, need_sha: bool = True) -> dict:
    """The manifest of a dataset directory, checked enough that loaders can trust its layout.

    Parameters
    ----------
    directory : str or Path, the dataset directory
    fmt : str, the format string the manifest must declare (e.g. ``bridgeflow-franka/1``)
    need_sha : bool, default True: every shard entry must carry a ``sha256`` string

    Returns
    -------
    dict with at least ``format``, ``config`` (a dict) and ``shards`` (a non-empty list of dicts,
    each with a plain file name ``file``)

    Raises
    ------
    ValueError
        one line naming the manifest and what is wrong with it (missing, a file given instead
        of a directory, not JSON, another format, a key missing or of the wrong type).
    """
    directory = Path(directory)
    mpath = directory / MANIFEST
    if directory.exists() and not directory.is_dir():
        raise ValueError(f"dataset path {directory} is a file, not a directory with {MANIFEST}")
    manifest = read_json(mpath, "dataset manifest")  # regular file, size, depth, duplicates
    if not isinstance(manifest, dict) or manifest.get("format") != fmt:
        raise ValueError(f"{mpath} is not a {fmt} manifest")
    if not isinstance(manifest.get("config"), dict):
        raise ValueError(f"dataset manifest {mpath}: 'config' is missing or not a mapping")
    if "shards" not in manifest:
        raise ValueError(f"dataset manifest {mpath}: 'shards' is missing")
    shards = manifest["shards"]
    if not isinstance(shards, list):
        raise ValueError(
            f"dataset manifest {mpath}: 'shards' must be a list, got {type(shards).__name__}"
        )
    if not shards:
        raise ValueError(f"dataset manifest {mpath} lists no shards")
    for i, entry in enumerate(shards):
        if not isinstance(entry, dict):
            raise ValueError(f"dataset manifest {mpath}: shards[{i}] is not a mapping")
        name = entry.get("file")
        if not isinstance(name, str) or not name or Path(name).name != name:
            raise ValueError(
                f"dataset manifest {mpath}: shards[{i}] has no plain file name 'file' "
                f"(got {name!r})"
            )
        if need_sha and not isinstance(entry.get("sha256"), str):
            raise ValueError(f"dataset manifest {mpath}: shards[{i}] ({name}) has no 'sha256'")
    return manifest


def read_dataset(directory, fmt: str, *, verify: bool = True) -> tuple[dict, list]:
    """The manifest of a dataset directory and every shard it lists, in order.

    Parameters
    ----------
    directory : str or Path, the dataset directory
    fmt : str, the format string the manifest must declare
    verify : bool, default True: check each shard's sha256 against the manifest

    Returns
    -------
    manifest : dict, checked by :func:`read_manifest`
    shards : list of ``(entry, arrays)``, the manifest entry and :func:`read_shard`'s arrays

    Raises
    ------
    ValueError
        one line naming the file when the manifest or a shard is missing, corrupt or unreadable
    """
    directory = Path(directory)
    manifest = read_manifest(directory, fmt, need_sha=verify)
    out = []
    for entry in manifest["shards"]:
        sha = entry["sha256"] if verify else None
        out.append((entry, read_shard(directory / entry["file"], expect_sha=sha)))
    return manifest, out


@contextmanager
def malformed(name: str):
    """Turn a ``KeyError``, ``TypeError`` or ``ValueError`` raised while reading shard ``name``'s
    arrays into the one-line ``ValueError`` "dataset shard NAME is malformed: ..."."""
    try:
        yield
    except KeyError as exc:
        raise ValueError(f"dataset shard {name} is malformed: no {exc}") from None
    except (TypeError, ValueError) as exc:
        raise ValueError(f"dataset shard {name} is malformed: {exc}") from None



def gather_shards(directory, parts: list, keys, check, read_scene) -> tuple[list, dict]:
    """The one shard loop of every robot's ``load_dataset``: each shard's scene and per-task
    arrays, in shard order, concatenated over the shards.

    Parameters
    ----------
    directory : the dataset directory (for messages)
    parts : list of ``(entry, arrays)``, :func:`read_dataset`'s shards
    keys : names of the per-task arrays to gather (each with the shard's ``T`` tasks first)
    check : ``check(g, entry, arrays, T)``, raises ``ValueError`` when shard ``g``'s arrays do
        not agree (its message is prefixed with the shard's name)
    read_scene : ``read_scene(arrays) -> scene``, the shard's scene

    Returns
    -------
    scenes : list, one per shard
    arrays : dict of the concatenated ``keys`` plus ``"scene_index"`` ``(T_all,)`` int64 (the
        shard of each task); a one-line ``ValueError`` when the shards disagree on the shape of
        their ``trajectories`` ``(K, N, d)``
    """
    scenes, out = [], {k: [] for k in ("scene_index", *keys)}
    for g, (entry, z) in enumerate(parts):
        with malformed(entry["file"]):
            T = z["task_id"].shape[0]
            check(g, entry, z, T)
            scenes.append(read_scene(z))
            for k in keys:
                out[k].append(z[k])
        out["scene_index"].append(np.full(T, g, dtype=np.int64))
    shapes = {t.shape[1:] for t in out.get("trajectories", [])}
    if len(shapes) > 1:
        raise ValueError(f"dataset shards in {directory} disagree on (K, N, d): {sorted(shapes)}")
    return scenes, {k: np.concatenate(v) for k, v in out.items()}

#: the temp files :func:`atomic_write` makes for a dataset's files, by exact name: ``.NAME.tmp-PID``
#: where NAME is a shard (:func:`shard_name`) or the manifest; nothing else in the directory (a
#: user's ``.notes.tmp-draft``) matches
STALE_TEMP = re.compile(r"\.(shard-\d{5,}\.npz|" + re.escape(MANIFEST) + r")\.tmp-\d+")


def remove_stale_temp_files(directory) -> int:
    """Delete the temp files of :data:`STALE_TEMP` left by a killed run; returns how many. Call
    only while holding the directory's :class:`OutputLock`."""
    n = 0
    for stale in Path(directory).glob(".*.tmp-*"):
        if STALE_TEMP.fullmatch(stale.name) and stale.is_file() and not stale.is_symlink():
            stale.unlink()
            n += 1
    return n


def prepare_output_dir(out) -> Path:
    """Create ``out`` (and its parents) and check it is a writable directory, before any work.

    Raises a one-line ``ValueError`` naming the path when it is a file, lies below a file, or
    cannot be created or written (read-only, permission denied).
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"output directory {out} is a file")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):  # a parent is a file
        raise ValueError(f"cannot create output directory {out}: a parent is a file") from None
    except OSError as exc:
        raise ValueError(f"cannot create output directory {out}: {exc.strerror}") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise ValueError(f"output directory {out} is not writable")
    return out


class OutputLock:
    """An exclusive lock on a dataset directory while a generator writes into it.

    ``flock`` on ``DIR/.bf-generate.lock``, which holds the holder's pid. A second holder gets a
    one-line ``ValueError`` naming the pid; a lock file left by a dead process carries no
    ``flock`` and is taken over. Use as a context manager; the lock file is removed on release.
    """

    def __init__(self, directory):
        self.path = Path(directory) / LOCK
        self._fd: int | None = None

    def __enter__(self) -> OutputLock:
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def acquire(self) -> None:
        """Take the lock or raise a one-line ``ValueError`` naming the running holder."""
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise ValueError(f"cannot create lock file {self.path}: {exc.strerror}") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                holder = os.read(fd, 64).decode(errors="replace").strip() or "unknown"
                os.close(fd)
                if exc.errno not in (errno.EWOULDBLOCK, errno.EACCES):
                    raise ValueError(f"cannot lock {self.path}: {exc.strerror}") from None
                raise ValueError(
                    f"output directory {self.path.parent} is in use by another bf generate "
                    f"(pid {holder}, lock {self.path})"
                ) from None
            try:  # the file may have been removed by a releasing holder between open and flock
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd

    def release(self) -> None:
        """Remove the lock file and drop the lock (idempotent)."""
        if self._fd is None:
            return
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass
        os.close(self._fd)
        self._fd = None
