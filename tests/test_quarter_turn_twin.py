"""The torch twin keeps quarter turns exact like bfref (bflightning.twins.se2.cos_sin,
SE2.quarter)."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import bfref.se2  # noqa: E402
from bflightning.twins import se2  # noqa: E402


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_cos_sin_exact_for_quarter_turns(dtype):
    theta = torch.tensor([0.0, np.pi / 2, np.pi, -np.pi / 2, 2 * np.pi, 0.3], dtype=dtype)
    c, s = se2.cos_sin(theta)
    assert c[:5].tolist() == [1.0, 0.0, -1.0, 0.0, 1.0]
    assert s[:5].tolist() == [0.0, 1.0, 0.0, -1.0, 0.0]
    assert c.dtype == dtype and float(c[5]) == pytest.approx(np.cos(0.3), rel=1e-6)
    x = torch.tensor([[0.375, -1.25]], dtype=dtype)
    assert se2.rotate(np.pi, x).tolist() == [[-0.375, 1.25]]


def test_twin_matches_bfref():
    rng = np.random.default_rng(0)
    theta = np.concatenate([rng.uniform(-np.pi, np.pi, 50), np.arange(-4, 5) * (np.pi / 2)])
    c, s = se2.cos_sin(torch.as_tensor(theta))
    rc, rs = bfref.se2.cos_sin(theta)
    np.testing.assert_array_equal(c.numpy(), rc)
    np.testing.assert_array_equal(s.numpy(), rs)
    for k in range(4):
        Q = se2.SE2.quarter_turn(k, [0.5, -2.0])
        assert Q.quarter == k and Q.to_bfref() == bfref.se2.SE2.quarter_turn(k, [0.5, -2.0])
        assert se2.quarter_turns(torch.tensor(Q.theta)) == k  # float32: pi/2 rounded to float32
        assert se2.quarter_turns(torch.tensor(Q.theta, dtype=torch.float64)) == k
        assert se2.SE2.from_angle(Q.theta).quarter == k
