import numpy as np
import pytest
from hypothesis import settings

# The machine is shared and has two cores: per-example wall-clock deadlines would make property
# tests flaky without testing anything about the code.
settings.register_profile("bridgeflow", deadline=None)
settings.load_profile("bridgeflow")


@pytest.fixture(autouse=True)
def _doctest_numpy(doctest_namespace):
    doctest_namespace["np"] = np
