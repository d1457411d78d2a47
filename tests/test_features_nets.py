"""The network options of the map-features levers: ``activation``, ``waypoint_patch`` and the
gradient map channels. Defaults build today's network bit for bit; every option survives a planner
file round trip (planners.save / planners.load) and keeps the planner exactly SE(2)-equivariant
(:func:`bflightning.evaluation.equivariance.check_equivariance`, float64 tier)."""

import numpy as np
import pytest
import torch
from make_modules import build_planar

from bflightning import planners
from bflightning.evaluation.equivariance import check_equivariance
from bflightning.nets import FrankaNet, PlannerNet
from bflightning.nets.blocks import ACTIVATIONS
from bflightning.training import FlowMatchingModule, JointSpace
from bfref.scene import Scene2D

GRAD_CHANNELS = ["occupancy", "sdf", "sdf_dx", "sdf_dy"]
SMALL = dict(n_waypoints=16, base_width=8, multipliers=(1, 2), map_width=8, cond_dim=16,
             map_features=4, map_resolution=32, ema_decay=0.0)
SCENE = Scene2D(
    [[0.1, 0.2, 0.15], [-0.5, -0.3, 0.1], [0.55, -0.4, 0.12]],
    [[-0.2, 0.55, 0.1, 0.05, 0.3], [0.4, 0.3, 0.06, 0.12, -0.7]],
)
OPTIONS = {
    "gradient channels": dict(map_channels=GRAD_CHANNELS),
    "silu": dict(activation="silu"),
    "patch 3": dict(waypoint_patch=3),
    "all": dict(map_channels=GRAD_CHANNELS, activation="silu", waypoint_patch=3,
                patch_spacing=0.05),
}


pytestmark = pytest.mark.usefixtures("one_torch_thread_module")


def small_net(**kw):
    torch.manual_seed(0)  # the constructor draws its initial weights from the global generator
    args = dict(n_waypoints=16, base_width=8, multipliers=(1, 2), map_width=8, cond_dim=16,
                map_features=4, map_resolution=32)
    return PlannerNet(**{**args, **kw})


def net_inputs(C=2, seed=1):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(2, 3, 16, 2, generator=g), torch.rand(2, 3, generator=g),
            torch.tensor([0.9, 1.4]), torch.randn(2, C, 32, 32, generator=g))


def test_defaults_build_todays_network():
    base, explicit = small_net(), small_net(activation="mish", waypoint_patch=0,
                                            patch_spacing=None)
    assert base.state_dict().keys() == explicit.state_dict().keys()
    for k, v in base.state_dict().items():
        torch.testing.assert_close(explicit.state_dict()[k], v, rtol=0, atol=0)
    x, t, d, m = net_inputs()
    torch.testing.assert_close(explicit(x, t, d, m), base(x, t, d, m), rtol=0, atol=0)
    assert all(isinstance(a, torch.nn.Mish) for a in base.modules()
               if type(a) in set(ACTIVATIONS.values()))


def test_activation_changes_no_weight_but_the_output():
    base, silu = small_net(), small_net(activation="silu")
    for k, v in base.state_dict().items():  # parameter-free: the seeded init is the same
        torch.testing.assert_close(silu.state_dict()[k], v, rtol=0, atol=0)
    assert not any(isinstance(a, torch.nn.Mish) for a in silu.modules())
    x, t, d, m = net_inputs()
    assert (silu(x, t, d, m) - base(x, t, d, m)).abs().max() > 1e-4
    with pytest.raises(ValueError, match="activation"):
        small_net(activation="tanh")


def test_patch_reads_the_raw_map_around_each_waypoint():
    net = small_net(waypoint_patch=3)
    off = net.patch_offsets()
    h = 3.0 / 32
    assert off.shape == (9, 2)
    np.testing.assert_allclose(off[4].numpy(), [0.0, 0.0])  # the waypoint itself
    np.testing.assert_allclose(off[0].numpy(), [-h, -h])
    np.testing.assert_allclose(off[5].numpy(), [h, 0.0])
    x, _, d, m = net_inputs()
    reads = net._raw_reads(m, x, d)  # (B, 9 C, K, N), channel fastest
    assert reads.shape == (2, 2 * 9, 3, 16)
    centre = small_net()._raw_reads(m, x, d)
    torch.testing.assert_close(reads[:, 4 * 2:5 * 2], centre, rtol=0, atol=0)
    with pytest.raises(ValueError, match="waypoint_patch"):
        small_net(waypoint_patch=-1)
    with pytest.raises(ValueError, match="waypoint_patch"):
        small_net(waypoint_patch=3, map_mode="global")


@pytest.mark.parametrize("option", list(OPTIONS))
def test_planner_file_round_trip_and_equivariance(option, tmp_path):
    module = build_planar(FlowMatchingModule, **SMALL, **OPTIONS[option])
    kw = module.net_kwargs()
    assert kw["map_channels"] == len(module.space.map_channels)  # the count follows the space
    planner = module.planner()
    path = planners.save(planner, tmp_path / "planner.pt")
    loaded = planners.load(path)
    assert list(loaded.space.map_channels) == list(module.space.map_channels)
    assert loaded.net_kwargs == planners.spec(planner)["net"]
    for k in ("activation", "waypoint_patch"):
        assert getattr(loaded.net, k) == getattr(module.net, k)
    eps = torch.as_tensor(np.random.default_rng(0).standard_normal((1, 2, 16, 2)))
    start, goal = torch.tensor([[-0.8, -0.7]]), torch.tensor([[0.75, 0.6]])
    a = planner.plan(start, goal, [SCENE], eps, steps=2)
    b = loaded.plan(start, goal, [SCENE], eps, steps=2)
    torch.testing.assert_close(b, a, rtol=0, atol=0)
    report = check_equivariance(planners.load(path, dtype=torch.float64), [SCENE], transforms=3,
                                candidates=2, reference_tasks=1, dtypes=("float64",), seed=0)
    assert report.passed, report.table()


def test_franka_net_takes_the_same_activation_option():
    torch.manual_seed(0)
    base = FrankaNet(dof=7, n_waypoints=16, base_width=8, multipliers=(1, 2), map_width=8,
                     cond_dim=16)
    torch.manual_seed(0)
    silu = FrankaNet(dof=7, n_waypoints=16, base_width=8, multipliers=(1, 2), map_width=8,
                     cond_dim=16, activation="silu")
    for k, v in base.state_dict().items():
        torch.testing.assert_close(silu.state_dict()[k], v, rtol=0, atol=0)
    assert not any(isinstance(a, torch.nn.Mish) for a in silu.modules())
    assert any(isinstance(a, torch.nn.SiLU) for a in silu.modules())
    space = JointSpace()
    kw = space.net_kwargs(n_waypoints=16, base_width=8, multipliers=(1, 2), map_width=8,
                          cond_dim=16, activation="silu")
    assert kw["activation"] == "silu" and space.build_net(kw).activation == "silu"
