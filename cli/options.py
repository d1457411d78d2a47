"""Shared click parameter types and the output-location checks every command runs before work."""

from __future__ import annotations

import math
import os
import stat
import tempfile
from pathlib import Path

import click

from cli.limits import MAX_CANDIDATES, MAX_STEPS

__all__ = ["Point", "IntList", "FiniteFloat", "TaskEnd", "POINT", "INT_LIST", "SEED",
           "TASK_END", "STEP_LIST", "CANDIDATE_LIST", "check_output_dir", "check_output_file",
           "write_atomic", "split_checkpoint", "checkpoint_specs", "check_outputs_apart",
           "default_data", "REPO_ROOT",
           "check_regular_file"]

#: the checkout this code runs from (the bundled fixtures/ live here)
REPO_ROOT = Path(__file__).resolve().parents[1]


class Point(click.ParamType):
    """A 2D point written ``x,y`` with finite coordinates."""

    name = "x,y"

    def convert(self, value, param, ctx):
        if isinstance(value, tuple):
            return value
        try:
            parts = [float(v) for v in str(value).split(",")]
        except ValueError:
            self.fail(f"{value!r} is not a point x,y", param, ctx)
        if len(parts) != 2:
            self.fail(f"{value!r} is not a point x,y (needs two numbers)", param, ctx)
        if not all(math.isfinite(v) for v in parts):
            self.fail(f"{value!r} is not a point x,y (NaN or inf)", param, ctx)
        return tuple(parts)


class IntList(click.ParamType):
    """A non-empty comma-separated list of at most 64 integers ``>= min`` (default 1) and
    ``<= max`` (default none), e.g. ``2,3,5``."""

    name = "n[,n...]"

    def __init__(self, min: int | None = 1, max: int | None = None):  # noqa: A002 - click's names
        self.min = min
        self.max = max

    def convert(self, value, param, ctx):
        if isinstance(value, (list, tuple)):
            return list(value)
        items = str(value).split(",")
        if not str(value).strip():
            self.fail(f"{value!r} is not a comma-separated list of integers (empty)", param, ctx)
        if any(not v.strip() for v in items):
            self.fail(f"{value!r} has an empty item", param, ctx)
        try:
            out = [int(v) for v in items]
        except ValueError:
            self.fail(f"{value!r} is not a comma-separated list of integers", param, ctx)
        twice = sorted({v for v in out if out.count(v) > 1})
        if twice:
            self.fail(f"{value!r} gives {twice[0]} twice", param, ctx)
        if self.min is not None and min(out) < self.min:
            self.fail(f"{value!r}: every value must be >= {self.min}", param, ctx)
        if self.max is not None and max(out) > self.max:
            self.fail(f"{value!r}: every value must be <= {self.max}", param, ctx)
        if len(out) > 64:
            self.fail(f"{value!r}: at most 64 values", param, ctx)
        return out


class FiniteFloat(click.ParamType):
    """A finite float (no NaN, no inf), optionally ``>= min`` (``> min`` with ``min_open``) and
    ``<= max``.

    ``click.FloatRange(min=0)`` lets NaN through (``nan < 0`` is false); this type does not.
    """

    name = "float"

    def __init__(self, min: float | None = None, min_open: bool = False,  # noqa: A002
                 max: float | None = None):  # noqa: A002
        self.min = min
        self.min_open = bool(min_open)
        self.max = max

    def convert(self, value, param, ctx):
        try:
            x = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(x):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        if self.min is not None and self.min_open and x <= self.min:
            self.fail(f"{value!r} must be > {self.min:g}", param, ctx)
        if self.min is not None and x < self.min:
            self.fail(f"{value!r} is negative; it must be >= {self.min:g}"
                      if self.min == 0 else f"{value!r} must be >= {self.min:g}", param, ctx)
        if self.max is not None and x > self.max:
            self.fail(f"{value!r} is over the limit of {self.max:g}", param, ctx)
        return x


class TaskEnd(click.ParamType):
    """A task's start or goal as written: ``x,y`` (2D), ``q1,...,q7`` (the arm, radians) or a
    region name (the arm: ``A``..``D``, solved by IK). Returned as the stripped text; the command
    parses it once it knows the robot (:class:`Point` for 2D)."""

    name = "x,y|q1,...,q7|REGION"

    def convert(self, value, param, ctx):
        text = str(value).strip()
        if not text:
            self.fail("empty value (give x,y, 7 joint angles or a region)", param, ctx)
        return text


POINT = Point()
INT_LIST = IntList()
#: step counts (``--steps 2,3``, ``--flow-steps``, ``--diffusion-steps``), each <= MAX_STEPS
STEP_LIST = IntList(max=MAX_STEPS)
#: candidate counts (``bf bench --candidates 16,40``), each <= MAX_CANDIDATES
CANDIDATE_LIST = IntList(max=MAX_CANDIDATES)
TASK_END = TaskEnd()
#: a seed for numpy.random.default_rng / torch.Generator.manual_seed: an integer >= 0
SEED = click.IntRange(min=0)


def split_checkpoint(spec: str) -> tuple[str, str]:
    """``--checkpoint NAME=PATH`` or ``--checkpoint PATH`` as ``(name, path)`` (``name`` empty
    when not given); the same rule in ``bf evaluate`` and ``bf bench``: an existing file is a
    path whatever it contains, else ``NAME`` is everything before the first ``=`` when that is
    a plain name (no ``/``), so ``mpd=runs/a=b/planner.pt`` and ``runs/a=b/planner.pt`` both
    work."""
    spec = str(spec)
    if os.path.isfile(spec) or "=" not in spec:
        return "", spec
    name, _, path = spec.partition("=")
    if not name or os.sep in name or "/" in name:
        return "", spec
    return name, path


def checkpoint_specs(specs, *, default_name: str | None = None) -> list:
    """The ``--checkpoint`` values as ``[(name, path), ...]`` (:func:`split_checkpoint`; a bare
    path takes ``default_name`` when given), refusing in one line a name given twice and a file
    given twice without two names (both would be rows of the same name, or one dropped)."""
    out, names, files = [], {}, {}
    for spec in specs:
        name, path = split_checkpoint(spec)
        if not name and default_name is not None:
            name = default_name
        if name and name in names:
            raise ValueError(f"--checkpoint {spec}: the name {name!r} is given twice (also "
                             f"{names[name]}); name each file, NAME=PATH")
        key = os.path.realpath(path)
        if key in files and not (name and split_checkpoint(files[key])[0]):
            # one file under two names is two rows on purpose (e.g. mpd and mpd-prior with
            # --unguided); twice unnamed it would be the same row twice, its first with warm-up
            raise ValueError(f"--checkpoint {spec}: the same file is given twice (also "
                             f"{files[key]}); give each a NAME= to compare it with itself")
        if name:
            names[name] = spec
        files[key] = spec
        out.append((name, path))
    return out


def check_regular_file(path, option: str, max_bytes: int | None = None) -> Path:
    """Refuse, before it is opened, an input ``path`` that exists but is not a regular file (a
    directory, a FIFO that would block the read, a socket, a device) or is over ``max_bytes``;
    a missing path is left to the reader (it says what the file was for)."""
    path = Path(path)
    try:
        st = os.stat(path)
    except OSError:
        return path
    if stat.S_ISDIR(st.st_mode):
        raise ValueError(f"{option} {path}: is a directory, not a file")
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{option} {path}: not a regular file (a FIFO, socket or device)")
    if max_bytes is not None and st.st_size > max_bytes:
        raise ValueError(f"{option} {path}: {st.st_size:,} bytes, over the limit of "
                         f"{max_bytes:,} bytes")
    return path


def default_data(value: str, default: str, option: str = "--data") -> str:
    """``value`` of a dataset option, with a default written relative to the repository
    (``fixtures/data/...``) found from any working directory: the path as given when it exists
    there, else the same path under :data:`REPO_ROOT`; a one-line ``ValueError`` when the
    default is in neither place. A value the user gave is returned as it is."""
    if str(value) != default or os.path.exists(value):
        return value
    bundled = REPO_ROOT / default
    if bundled.is_dir():
        return str(bundled)
    raise ValueError(f"{option} {default} (the default): not found in {os.getcwd()} nor in "
                     f"{REPO_ROOT}; give {option} DIR")


def _nearest_existing(path: Path) -> Path:
    p = path
    while not os.path.lexists(p) and p.parent != p:
        p = p.parent
    return p


def check_output_dir(path, option: str) -> Path:
    """Refuse, before any work, an output directory that cannot be created or written.

    Creates nothing: the nearest existing ancestor of ``path`` must be a writable directory
    (checked with a temporary file that is removed at once, so read-only file systems and
    permission bits are both caught, also for root).

    Parameters
    ----------
    path : the output directory (it may not exist yet)
    option : the option's name for the message, e.g. ``"--out"``

    Returns
    -------
    Path

    Raises
    ------
    ValueError
        one line naming the option, the path and what is wrong.
    """
    path = Path(path)
    check_name_lengths(path, option, extra=PARTIAL_NAME_EXTRA)
    if os.path.lexists(path) and not path.is_dir():
        raise ValueError(f"{option} {path}: exists and is not a directory")
    _check_parent(path, path, option)
    return path


#: characters the atomic writers add to a file name (``.NAME.partial-PID``), so a name that
#: fits alone but not with them is refused before the work too
PARTIAL_NAME_EXTRA = 24
#: the longest path the system takes (Linux's PATH_MAX)
MAX_PATH_BYTES = 4096


def check_name_lengths(path, option: str, *, extra: int = 0) -> None:
    """Refuse, before any work, a path with a component longer than the file system takes
    (``NAME_MAX``, 255 bytes on Linux; with ``extra`` bytes for temporary names), or a path
    longer than :data:`MAX_PATH_BYTES`: one line naming the option."""
    text = os.fsencode(str(path))
    if len(text) + extra > MAX_PATH_BYTES:
        raise ValueError(f"{option}: the path is {len(text):,} bytes long, over the limit of "
                         f"{MAX_PATH_BYTES - extra:,}")
    try:
        name_max = os.pathconf(str(_nearest_existing(Path(path).absolute())), "PC_NAME_MAX")
    except (OSError, ValueError):
        name_max = 255
    for part in Path(path).parts:
        n = len(os.fsencode(part))
        if n + extra > name_max:
            shown = part[:40] + "..." if len(part) > 40 else part
            raise ValueError(f"{option}: the name {shown!r} is {n} bytes long, over the file "
                             f"system's limit of {name_max - extra} (with room for a "
                             "temporary name)")


def _check_parent(path: Path, shown: Path, option: str) -> None:
    anc = _nearest_existing(path)
    if not anc.is_dir():
        raise ValueError(f"{option} {shown}: {anc} is a file, not a directory")
    try:
        with tempfile.TemporaryFile(dir=anc):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise ValueError(f"{option} {shown}: cannot write in {anc} ({reason})") from None


def check_output_file(path, option: str) -> Path:
    """Refuse, before any work, an output file that cannot be written: a directory, an existing
    read-only file, or a parent that :func:`check_output_dir` refuses.

    Raises
    ------
    ValueError
        one line naming the option, the path and what is wrong.
    """
    path = Path(path)
    check_name_lengths(path, option, extra=PARTIAL_NAME_EXTRA)
    if path.is_dir():
        raise ValueError(f"{option} {path}: is a directory, not a file")
    if os.path.lexists(path) and not os.access(path, os.W_OK):
        raise ValueError(f"{option} {path}: the file exists and is not writable")
    parent = path.parent
    if os.path.lexists(parent) and not parent.is_dir():
        raise ValueError(f"{option} {path}: {parent} is a file, not a directory")
    _check_parent(parent, path, option)
    return path


def check_outputs_apart(outputs: dict, inputs: dict) -> None:
    """Refuse, before any work, an output that is one of the command's inputs or lies inside an
    input directory (a dataset): one line naming both options.

    Parameters
    ----------
    outputs, inputs : dict option name (``"--out"``) -> path or None
    """
    for out_opt, out in outputs.items():
        if out is None:
            continue
        p = Path(out).resolve()
        for in_opt, given in inputs.items():
            if given is None:
                continue
            q = Path(given).resolve()
            if p == q:
                raise ValueError(f"{out_opt} {out}: is the input {in_opt} {given}; give "
                                 "another output path")
            if q.is_dir() and q in p.parents:
                raise ValueError(f"{out_opt} {out}: lies inside the input {in_opt} {given}; "
                                 "write it elsewhere")


def write_atomic(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically: a temporary file beside it (created with the mode
    any other file gets under the umask), fsync, then ``os.replace``; a failed write leaves the
    previous file as it was and no temporary file behind."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.partial-{os.getpid()}")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path
