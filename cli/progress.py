"""A heartbeat on stderr for one long step of a command (sampling thousands of candidates x
steps, thousands of refinement iterations), so a long plan shows that it is working.

:func:`stage` is a context manager: when the step's expected work is long (the caller's
estimate, :data:`LONG_WORK`), a one-line tqdm status (``bf plan: refining 1000 candidates
(10000 iterations): 00:42``) is refreshed on stderr every half second while the step runs, and
closed when it ends; a short step prints nothing (the README's commands print no bar).
"""

from __future__ import annotations

import sys
import threading
from contextlib import contextmanager

__all__ = ["LONG_WORK", "stage", "is_long"]

#: the work units (candidates x Euler steps, or candidates x refinement iterations) above which
#: a step shows its heartbeat: the README's plans are 40 x 2 and 40 x 30, far below
LONG_WORK = 20_000


def is_long(work: int) -> bool:
    """Whether ``work`` units are long enough to show a heartbeat."""
    return int(work) >= LONG_WORK


@contextmanager
def stage(label: str, work: int):
    """Show ``label`` with the elapsed time on stderr while the block runs, when ``work`` is
    long (:func:`is_long`); nothing otherwise."""
    if not is_long(work):
        yield
        return
    from tqdm import tqdm  # optional: only a long step draws it

    bar = tqdm(total=None, desc=label, bar_format="{desc}: {elapsed}", file=sys.stderr,
               leave=False, dynamic_ncols=True)
    done = threading.Event()

    def beat():
        while not done.wait(0.5):
            bar.refresh()

    t = threading.Thread(target=beat, daemon=True)
    t.start()
    try:
        yield
    finally:
        done.set()
        t.join()
        bar.close()
