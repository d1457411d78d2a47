"""pytest configuration shared by every test: hypothesis profiles and doctest names.

Float-sensitive tests: the modules of ``FLOAT_SENSITIVE`` compare results of torch's float32
kernels (matmuls, convolutions, reductions, transcendental functions, whose last bits follow the
CPU's vector width and the thread schedule) with recorded values or with a second computation.
They carry the ``float_sensitive`` marker, and ``.ci/run`` runs them a second time under another
thread count (``OMP_NUM_THREADS=1`` after the whole suite's ``OMP_NUM_THREADS=2``), so a green CI
is not tied to one schedule; their tolerances and the perturbations measured to set them are in
``tests/tolerances.py``.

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


#: test modules whose assertions hold float32 torch results to a tolerance (see the docstring)
FLOAT_SENSITIVE = {
    # recorded outputs: b70044d's numbers, the golden network outputs
    "test_compat", "test_nets_compat",
    # a second computation of a network or a planner: another batch size, dtype, frame or twin
    "test_network", "test_module", "test_features_nets", "test_cfg_skip", "test_reflow",
    "test_twin_parity", "test_twin_equivariance", "test_twin_refine", "test_twin_plan_prior",
    "test_quarter_turn_twin", "test_prior_correlated", "test_world_frame", "test_planners",
    "test_plan_cli", "test_default_planner", "test_franka_spheres", "test_franka_joint_twin",
    "test_franka_train", "test_franka_baselines", "test_learning_curve", "test_onnx_export",
}


def pytest_collection_modifyitems(config, items):
    """Mark the ``FLOAT_SENSITIVE`` modules' tests; under the ``long`` profile, scale each
    hypothesis test's own ``max_examples``."""
    for item in items:
        if item.path.stem in FLOAT_SENSITIVE:
            item.add_marker(pytest.mark.float_sensitive)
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
