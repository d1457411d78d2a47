"""pytest configuration shared by every test: hypothesis profiles and doctest names.

Hypothesis profiles (pick one with ``HYPOTHESIS_PROFILE=name``; default ``ci``):

- ``ci``: ``derandomize=True``: every run tries the same examples (seeded from each test's
  source), so a test passes or fails on its code, never on the draw; no example database; no
  per-example deadline (the machines are shared, wall-clock limits would be flaky without
  testing the code).
- ``long``: a randomized search, new examples on every run, each test's ``max_examples``
  multiplied by ``HYPOTHESIS_LONG_FACTOR`` (default 50); run it now and then, e.g.
  ``HYPOTHESIS_PROFILE=long python -m pytest -q tests/test_ref_equivariance.py``.
  A failure prints the example and a ``@reproduce_failure`` blob; add the example to the test
  with ``@example(...)``.
"""

import os
import warnings

import numpy as np
import pytest
from hypothesis import settings

settings.register_profile("ci", derandomize=True, deadline=None, database=None, print_blob=True)
settings.register_profile("long", derandomize=False, deadline=None, print_blob=True)
PROFILE = os.environ.get("HYPOTHESIS_PROFILE", "ci")
settings.load_profile(PROFILE)


def pytest_collection_modifyitems(config, items):
    """Under the ``long`` profile, scale each hypothesis test's own ``max_examples``."""
    if PROFILE != "long":
        return
    factor = int(os.environ.get("HYPOTHESIS_LONG_FACTOR", "50"))
    done = set()  # a parametrized test is one function behind several items: scale it once
    for item in items:
        fn = getattr(item, "obj", None)
        if not getattr(fn, "is_hypothesis_test", False) or id(fn) in done:
            continue
        done.add(id(fn))
        # the settings that @settings(...) attached; hypothesis keeps them under this name
        own = getattr(fn, "_hypothesis_internal_use_settings", None)
        if own is None:
            warnings.warn(f"cannot scale max_examples of {item.nodeid}", stacklevel=1)
            continue
        fn._hypothesis_internal_use_settings = settings(own, max_examples=own.max_examples * factor)


@pytest.fixture(autouse=True)
def _doctest_numpy(doctest_namespace):
    doctest_namespace["np"] = np
