"""Outputs written atomically: a reader (or a full disk, or a kill) never sees half a file.

Each output goes to ``.NAME.tmp-PID`` beside it, is flushed and fsynced, and replaces ``NAME`` in
one rename; on any error the temp file is removed (by its exact name) and the previous ``NAME``,
if there was one, is left as it was.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_output"]


@contextmanager
def atomic_output(path) -> Iterator:
    """``with atomic_output(path) as f: f.write(...)``: a binary file object whose content
    becomes ``path`` when the block ends without an exception."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
