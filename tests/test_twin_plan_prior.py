"""The `prior` keyword of plan: torch twin against bfref.

The "gaussian" prior is plain flow matching's, with an in-painted start.
"""

import numpy as np
import torch

from bflightning.twins import sampler as tsampler
from bfref import sampler


def test_gaussian_prior_plan_matches_reference():
    rng = np.random.default_rng(0)
    eps = rng.standard_normal((3, 16, 2))
    s, g = np.array([0.4, -0.3]), np.array([-0.6, 0.5])
    A = rng.standard_normal((2, 2))

    def ref_field(x, t, gc, m):
        return np.tanh(x @ A) + t

    def torch_field(x, t, d, m, null):
        return torch.tanh(x @ torch.as_tensor(A, dtype=x.dtype)) + t

    for prior in ("gaussian", "bridge"):
        want = sampler.plan(ref_field, s, g, eps, sigma=0.3, steps=3, prior=prior,
                            pin_endpoints=True)
        got = tsampler.plan(torch_field, torch.tensor(s[None]), torch.tensor(g[None]),
                            torch.tensor(eps[None]), sigma=0.3, steps=3, prior=prior,
                            pin_endpoints=True, dtype=torch.float64)
        np.testing.assert_allclose(got[0].numpy(), want, atol=1e-12)
        np.testing.assert_allclose(got[0, :, 0].numpy(), np.broadcast_to(s, (3, 2)), atol=1e-15)
        np.testing.assert_allclose(got[0, :, -1].numpy(), np.broadcast_to(g, (3, 2)), atol=1e-15)
