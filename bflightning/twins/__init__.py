"""The torch twins of :mod:`bfref`, file for file: the same functions, names, argument order and
defaults, batched and on any device (``tests/test_twin_signatures.py`` walks them).

``se2``, ``canon``, ``joint``, ``prior``, ``flow``, ``coupling``, ``cfg``, ``sampler``, ``scene``,
``refine`` and ``_validate`` each mirror the bfref module of the same name (a "Mirrors bfref.X"
line in each docstring); ``frames`` is the one twin without a spec counterpart (the fixed world
frame of the non-canonicalized baselines). Import the modules themselves
(``from bflightning.twins import prior``); this package exports nothing of its own.
"""
