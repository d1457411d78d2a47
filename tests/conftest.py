"""Fixtures shared by the test modules (the hypothesis profiles and markers are in the
repository's ``conftest.py``)."""

import pytest
import torch


def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


#: torch on one thread for one test: tiny tensors on the shared 2-core machine run 10-25x slower
#: with two OpenMP threads spinning against other jobs (e.g. 21 s vs 0.8 s for one small
#: equivariance check), and recorded float32 values were measured on one thread. Use with
#: ``pytestmark = pytest.mark.usefixtures("one_torch_thread")``.
one_torch_thread = pytest.fixture(_one_thread, name="one_torch_thread")
#: the same for a whole module (its module-scoped fixtures then run on one thread too)
one_torch_thread_module = pytest.fixture(_one_thread, name="one_torch_thread_module",
                                         scope="module")
