"""bflightning.twins.joint is the torch twin of bfref.joint: same signatures, same values."""

import inspect

import numpy as np
import pytest
import torch

import bflightning.twins.joint as twin
import bfref.joint as ref

NO_TWIN = {"points_to_canon", "points_to_world", "boxes_to_canon"}  # NumPy map building only


def test_every_public_function_has_a_twin_with_the_same_signature():
    for name in ref.__all__:
        if name in NO_TWIN:
            assert not hasattr(twin, name)
            continue
        r, t = inspect.signature(getattr(ref, name)), inspect.signature(getattr(twin, name))
        assert list(r.parameters) == list(t.parameters), name
        for p, q in zip(r.parameters.values(), t.parameters.values(), strict=False):
            assert p.default == q.default and p.kind == q.kind, name


@pytest.mark.parametrize("dtype, atol", [(torch.float64, 0.0), (torch.float32, 1e-6)])
def test_values_match_bfref(dtype, atol):
    rng = np.random.default_rng(0)
    q = rng.uniform(-3, 3, (3, 5, 7))
    qs = rng.uniform(-3, 3, (3, 7))
    qt, qst = torch.tensor(q, dtype=dtype), torch.tensor(qs, dtype=dtype)
    for name, args, targs in [
        ("canonicalize", (q, qs), (qt, qst)),
        ("decanonicalize", (q, qs), (qt, qst)),
        ("shift_q1", (q, 0.3), (qt, 0.3)),
        ("velocity_to_canon", (q, qs), (qt, qst)),
        ("velocity_to_world", (q, qs), (qt, qst)),
        ("goal_canon", (qs, q[:, 0]), (qst, qt[:, 0])),
    ]:
        out = getattr(twin, name)(*targs)
        assert out.dtype == dtype
        np.testing.assert_allclose(
            out.numpy(), getattr(ref, name)(*args), rtol=0, atol=atol, err_msg=name
        )
    lo, hi = twin.q1_limits_canon(qst, -2.9671, 2.9671)
    rlo, rhi = ref.q1_limits_canon(qs, -2.9671, 2.9671)
    np.testing.assert_allclose(lo.numpy(), rlo, rtol=0, atol=max(atol, 0) * 4)
    np.testing.assert_allclose(hi.numpy(), rhi, rtol=0, atol=max(atol, 0) * 4)
    c = twin.canonicalize(qt, qst)
    assert torch.all(c[:, :, 1:] == qt[:, :, 1:])
