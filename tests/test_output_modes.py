"""The smooth output of the fields (``output_modes``): the sine projection, the networks that
use it, the training module's option and the planner file that keeps it (docs/franka.md,
"A smooth output")."""

from __future__ import annotations

import math

import pytest
import torch
from make_modules import build_joint, build_planar

from bflightning.evaluation.equivariance_arm import F32_TOL, F64_TOL, check
from bflightning.nets import FrankaNet, PlannerNet
from bflightning.nets.blocks import sine_projection
from bflightning.planners import load, save
from bflightning.training import FlowMatchingModule

SMALL = {"base_width": 8, "multipliers": (1, 2), "map_width": 8, "cond_dim": 32}
#: float64 linear algebra on at most 64 x 64 matrices: rounding stays near 1e-15
EXACT64 = 1e-12


def _modes(n, ks):
    g = torch.linspace(0.0, 1.0, n, dtype=torch.float64)
    return torch.stack([torch.sin(math.pi * k * g) for k in ks], 1)


@pytest.mark.parametrize("n, m", [(8, 1), (16, 6), (64, 6), (64, 62)])
def test_sine_projection_is_the_orthogonal_projection_onto_the_first_modes(n, m):
    P = sine_projection(n, m)
    assert P.shape == (n, n) and P.dtype == torch.float64
    torch.testing.assert_close(P, P.T, rtol=0, atol=EXACT64)
    torch.testing.assert_close(P @ P, P, rtol=0, atol=EXACT64)
    assert abs(float(P.trace()) - m) < EXACT64
    assert float(P[0].abs().max()) < EXACT64 and float(P[-1].abs().max()) < EXACT64
    kept = _modes(n, range(1, m + 1))
    torch.testing.assert_close(P @ kept, kept, rtol=0, atol=EXACT64)
    if m < n - 2:  # the next mode is orthogonal to the kept ones on the grid: removed
        assert float((P @ _modes(n, [m + 1])).abs().max()) < EXACT64


@pytest.mark.parametrize("n, m", [(64, 0), (64, 63), (64, -1), (2, 1)])
def test_sine_projection_refuses_bad_mode_counts(n, m):
    with pytest.raises(ValueError, match="output_modes must be in"):
        sine_projection(n, m)


def test_output_modes_change_no_weight_and_no_state_dict_key():
    torch.manual_seed(0)
    a = FrankaNet(dof=7, **SMALL)
    torch.manual_seed(0)
    b = FrankaNet(dof=7, output_modes=6, **SMALL)
    sa, sb = a.state_dict(), b.state_dict()
    assert list(sa) == list(sb)  # the projection is a non-persistent buffer
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    with pytest.raises(ValueError, match="output_modes must be >= 0"):
        FrankaNet(dof=7, output_modes=-2, **SMALL)


def _franka_field(net, gen):
    B, K, N = 2, 3, net.n_waypoints
    x = torch.randn(B, K, N, 7, dtype=torch.float64, generator=gen)
    s = torch.zeros(B, 7, dtype=torch.float64)
    g = torch.randn(B, 7, dtype=torch.float64, generator=gen)
    emb = net.encode_map(torch.randn(B, 4, 32, 32, dtype=torch.float64, generator=gen))
    return net.field(x, 0.3, s, g, emb)


def _planar_field(net, gen):
    B, K, N = 2, 3, net.n_waypoints
    x = torch.randn(B, K, N, 2, dtype=torch.float64, generator=gen)
    maps = torch.rand(B, net.map_channels, net.map_resolution, net.map_resolution,
                      dtype=torch.float64, generator=gen)
    return net.field(x, 0.3, torch.tensor([1.0, 0.5], dtype=torch.float64), maps)


@pytest.mark.parametrize("kind", ["joint", "planar"])
def test_field_is_the_projection_of_the_unprojected_field(kind):
    torch.manual_seed(0)
    plain = (FrankaNet(dof=7, **SMALL) if kind == "joint" else PlannerNet(map_features=4, **SMALL))
    torch.manual_seed(0)
    smooth = (FrankaNet(dof=7, output_modes=5, **SMALL) if kind == "joint"
              else PlannerNet(map_features=4, output_modes=5, **SMALL))
    field = _franka_field if kind == "joint" else _planar_field
    v0 = field(plain.double(), torch.Generator().manual_seed(1))
    v = field(smooth.double(), torch.Generator().manual_seed(1))
    P = sine_projection(smooth.n_waypoints, 5)
    torch.testing.assert_close(v, torch.einsum("nm,bkmd->bknd", P, v0), rtol=0, atol=EXACT64)
    assert float(v[:, :, [0, -1]].abs().max()) < EXACT64  # the ends do not move
    # smooth by construction: its second difference is far below the unprojected one's
    rough = lambda u: float(u.diff(n=2, dim=2).abs().mean())  # noqa: E731
    assert rough(v) < 0.25 * rough(v0)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_smooth_output_planner_is_q1_shift_equivariant(dtype):
    net = FrankaNet(dof=7, output_modes=6, **SMALL)
    with torch.no_grad():
        net.null_embedding.normal_(generator=torch.Generator().manual_seed(0))
    r = check(net.to(dtype), omega=2.0)
    assert r.passed, r
    assert r.tolerance == (F64_TOL if dtype == torch.float64 else F32_TOL)


def test_module_option_reaches_the_network_and_the_planner_file(tmp_path):
    m = build_joint(FlowMatchingModule, output_modes=6, prior_correlation="smooth",
                    prior_length=0.2, sigma=0.3, n_waypoints=32, **SMALL)
    assert m.net.output_modes == 6 and m.net_kwargs()["output_modes"] == 6
    plain = build_joint(FlowMatchingModule, n_waypoints=32, **SMALL)
    assert "output_modes" not in plain.net_kwargs()  # older configs' files are unchanged
    p = m.planner()
    path = save(p, tmp_path / "smooth.pt")
    q = load(path, dtype=torch.float64)
    assert q.net.output_modes == 6 and q.net_kwargs["output_modes"] == 6
    planar = build_planar(FlowMatchingModule, output_modes=4, n_waypoints=32, map_features=4,
                          **SMALL)
    assert planar.net.output_modes == 4


@pytest.mark.parametrize("kw, match", [
    ({"output_modes": 31}, r"output_modes must be an integer in \[0, 30\]"),
    ({"output_modes": True}, "output_modes must be an integer"),
    ({"output_modes": 2.5}, "output_modes must be an integer"),
    ({"output_modes": 4, "prediction": "x1"}, "needs prediction 'velocity'"),
])
def test_module_refuses_bad_output_modes(kw, match):
    with pytest.raises(ValueError, match=match):
        build_joint(FlowMatchingModule, n_waypoints=32, **SMALL, **kw)
