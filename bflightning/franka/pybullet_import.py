"""pybullet, imported without its banner.

pybullet's C extension prints ``pybullet build time: ...`` on the process's standard error (file
descriptor 2, below Python's ``sys.stderr``) when it is first imported, so every command that
loads it would print a line of its own before its output or its one-line error.
:func:`import_pybullet` imports it once with descriptor 2 pointed at ``os.devnull`` and gives the
module back; later calls return the module already imported.
"""

from __future__ import annotations

import os
import sys

__all__ = ["import_pybullet"]


def import_pybullet():
    """The ``pybullet`` module, imported with its start-up banner silenced (module docstring)."""
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        import pybullet  # optional heavy dependency: loaded only for IK, rendering, oracles
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)
    return pybullet
