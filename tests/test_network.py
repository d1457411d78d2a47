"""PlannerNet: shapes, map conditioning, the null embedding, the map cache, bad input."""

import numpy as np
import pytest
import torch
from tolerances import F32_FIELD_VS_F64, F64

from bflightning.nets import MapCode, PlannerNet, sample_feature_map
from bfref.scene import sample_canonical_map

SMALL = dict(n_waypoints=16, base_width=8, map_features=4, map_width=8, cond_dim=16,
             map_resolution=16)


def _inputs(B=3, K=2, N=16, C=2, H=16, seed=0, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(B, K, N, 2, generator=g, dtype=dtype)
    m = torch.randn(B, C, H, H, generator=g, dtype=dtype)
    d = torch.rand(B, generator=g, dtype=dtype) + 0.5
    t = torch.rand(B, K, generator=g, dtype=dtype)
    return x, t, d, m


@pytest.mark.parametrize("mode", ["global", "waypoint", "both"])
def test_shapes_and_map_dependence(mode):
    net = PlannerNet(map_mode=mode, **SMALL).eval()
    x, t, d, m = _inputs()
    with torch.no_grad():
        v = net.field(x, t, d, m, torch.zeros(3, dtype=torch.bool))
        v2 = net.field(x, t, d, m + 1.0, torch.zeros(3, dtype=torch.bool))
    assert v.shape == x.shape and v.dtype == x.dtype
    assert torch.isfinite(v).all()
    assert (v - v2).abs().max() > 1e-6  # the map is used


@pytest.mark.parametrize("mode", ["global", "waypoint", "both"])
def test_null_mask_removes_the_map(mode):
    net = PlannerNet(map_mode=mode, **SMALL).eval()
    with torch.no_grad():  # make the null embeddings non-trivial
        for p in (net.null_embedding, net.null_waypoint):
            if p is not None:
                p.normal_()
    x, t, d, m = _inputs()
    null = torch.tensor([True, False, True])
    other = torch.randn_like(m) * 3
    with torch.no_grad():
        v = net.field(x, t, d, m, null)
        w = net.field(x, t, d, other, null)
    torch.testing.assert_close(v[null], w[null], rtol=0, atol=0)
    assert (v[~null] - w[~null]).abs().max() > 1e-6


def test_tasks_are_independent_and_t_forms_agree():
    """In float64: a batch of 2 and one of 4 may take other matmul / convolution kernels, whose
    float32 rounding differs by a few ulp with the CPU and the thread schedule (2.7e-6 was seen
    on a loaded machine); in float64 that is ~1e-16, so ``F64`` separates rounding from a task
    leaking into another by many orders of magnitude."""
    net = PlannerNet(**SMALL).double().eval()
    x, _, d, m = _inputs(B=4, dtype=torch.float64)
    with torch.no_grad():
        full = net.field(x, 0.3, d, m)
        part = net.field(x[1:3], 0.3, d[1:3], m[1:3])
        as_b = net.field(x, torch.full((4,), 0.3, dtype=torch.float64), d, m)
        as_bk = net.field(x, torch.full((4, 2), 0.3, dtype=torch.float64), d, m)
    torch.testing.assert_close(full[1:3], part, rtol=0, atol=F64)
    torch.testing.assert_close(full, as_b, rtol=0, atol=F64)
    torch.testing.assert_close(full, as_bk, rtol=0, atol=F64)


def test_encoded_map_and_cache_match_fresh_encoding():
    net = PlannerNet(**SMALL).eval()
    x, t, d, m = _inputs()
    with torch.no_grad():
        code = net.encode_map(m)
        assert isinstance(code, MapCode)
        a = net.field(x, t, d, code)
        b = net.field(x, t, d, m)       # cached encoding of m
        c = net.field(x, t, d, m)       # cache hit
        m.add_(1.0)                     # in-place change invalidates the cache
        e = net.field(x, t, d, m)
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    torch.testing.assert_close(b, c, rtol=0, atol=0)
    assert (e - c).abs().max() > 1e-6


def test_gradients_reach_every_parameter_but_unused_nulls():
    net = PlannerNet(**SMALL)
    x, t, d, m = _inputs()
    v = net.field(x, t, d, m, torch.tensor([True, False, False]))
    v.square().mean().backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None]
    assert missing == []


def test_float64_runs_and_agrees_with_float32():
    net = PlannerNet(**SMALL).eval()
    x, t, d, m = _inputs()
    with torch.no_grad():
        v32 = net.field(x, t, d, m)
        v64 = net.double().field(x.double(), t.double(), d.double(), m.double())
    assert v64.dtype == torch.float64
    np.testing.assert_allclose(v64.numpy(), v32.double().numpy(), rtol=0, atol=F32_FIELD_VS_F64)


def test_feature_sampling_matches_bfref_oracle():
    g = torch.Generator().manual_seed(1)
    fmap = torch.randn(2, 3, 8, 8, generator=g, dtype=torch.float64)
    pts = torch.randn(2, 4, 5, 2, generator=g, dtype=torch.float64) * 1.2
    d = torch.tensor([0.7, 1.9], dtype=torch.float64)
    out = sample_feature_map(fmap, pts, d, size=3.0)
    ref = np.stack([sample_canonical_map(fmap[b].numpy(), pts[b].numpy(), float(d[b]), size=3.0)
                    for b in range(2)])
    np.testing.assert_allclose(out.numpy(), ref, atol=1e-12)


def test_bad_input_is_one_line_value_error():
    net = PlannerNet(**SMALL)
    x, t, d, m = _inputs()
    with pytest.raises(ValueError, match="waypoints"):
        net.field(x[:, :, :8], t, d, m)
    with pytest.raises(ValueError, match="map_canon must have shape"):
        net.field(x, t, d, m[:, :1])
    with pytest.raises(ValueError, match="t must be"):
        net.field(x, torch.zeros(3, 5), d, m)
    with pytest.raises(ValueError, match="map_mode"):
        PlannerNet(map_mode="nope", **SMALL)
    with pytest.raises(ValueError, match="divisible"):
        PlannerNet(**{**SMALL, "n_waypoints": 18})


def test_cache_never_serves_a_freed_map_whose_memory_is_reused():
    """Maps allocated one after the other (often at the same address) are encoded each time."""
    net = PlannerNet(**SMALL).eval()
    x, t, d, _ = _inputs()
    g = torch.Generator().manual_seed(3)
    for _ in range(4):
        m = torch.randn(3, 2, 16, 16, generator=g)
        with torch.no_grad():
            cached = net.field(x, t, d, m.clone())
            fresh = net.field(x, t, d, net.encode_map(m))
        torch.testing.assert_close(cached, fresh, rtol=0, atol=0)
    with torch.inference_mode():  # inference tensors have no version counter
        m = torch.randn(3, 2, 16, 16, generator=g)
        torch.testing.assert_close(net.field(x, t, d, m), net.field(x, t, d, net.encode_map(m)),
                                   rtol=0, atol=0)
