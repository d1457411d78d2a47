"""The contract every registered planner class keeps (one test per class of
:data:`bflightning.planners.checkpoint.PLANNERS`): world-frame ``(B, d)`` tasks and
``(B, K, N, d)`` noise in, ``(B, K, N, d)`` world-frame trajectories out that start and end on
the task; a save/load round trip plans the same numbers; a rigid motion of the task and scene
moves the plan with it (float64, a tiny random network: the contract, not a trained quality).
A new method registered in ``PLANNERS`` is tested here with no change to this file.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bflightning import planners
from bflightning.nets import PlannerNet
from bflightning.planners.checkpoint import PLANNERS
from bflightning.spaces import PlanarSpace
from bfref.scene import Scene2D
from bfref.se2 import SE2

pytestmark = pytest.mark.usefixtures("one_torch_thread")

N, K, B = 16, 3, 2
NET = dict(n_waypoints=N, base_width=8, multipliers=(1, 2), map_resolution=16, map_features=4,
           map_width=8, cond_dim=16, groups=4)
SCENE = Scene2D(np.array([[0.1, 0.05, 0.2]]), np.array([[-0.4, 0.3, 0.1, 0.2, 0.3]]),
                np.array([0.0, 0.0, 1.0, 1.0, 0.0]))
STARTS = torch.tensor([[-0.7, -0.6], [0.6, -0.7]], dtype=torch.float64)
GOALS = torch.tensor([[0.65, 0.7], [-0.5, 0.6]], dtype=torch.float64)


def _planner(method: str):
    torch.manual_seed(0)  # the network's initial weights only
    net = PlannerNet(**NET).double().eval()
    settings = PLANNERS[method][1](steps=2)
    space = PlanarSpace(map_resolution=NET["map_resolution"])
    return planners.make_planner(space, net, settings, net_kwargs=NET, name=method)


def _eps():
    return torch.randn(B, K, N, 2, generator=torch.Generator().manual_seed(1), dtype=torch.float64)


@pytest.fixture(params=sorted(PLANNERS))
def method(request):
    return request.param


def test_registered_class_shapes_and_world_frame_ends(method):
    p = _planner(method)
    assert type(p) is PLANNERS[method][0] and p.method == method
    x = p.plan(STARTS, GOALS, [SCENE, SCENE], _eps())
    assert x.shape == (B, K, N, 2) and x.dtype == torch.float64
    assert torch.isfinite(x).all()
    np.testing.assert_allclose(x[:, :, 0].numpy(), STARTS[:, None].expand(B, K, 2).numpy(),
                               rtol=0, atol=1e-9)
    np.testing.assert_allclose(x[:, :, -1].numpy(), GOALS[:, None].expand(B, K, 2).numpy(),
                               rtol=0, atol=1e-9)


def test_save_load_round_trip_plans_the_same(method, tmp_path):
    p = _planner(method)
    path = planners.save(p, tmp_path / f"{method}.pt")
    q = planners.load(path, dtype=torch.float64)
    assert type(q) is type(p) and q.settings == p.settings and q.space == p.space
    eps = _eps()
    assert torch.equal(q.plan(STARTS, GOALS, [SCENE, SCENE], eps),
                       p.plan(STARTS, GOALS, [SCENE, SCENE], eps))


def test_a_rigid_motion_moves_the_plan(method):
    p = _planner(method)
    eps = _eps()
    x = p.plan(STARTS, GOALS, [SCENE, SCENE], eps)
    T = SE2.from_angle(0.7, [0.25, -0.125])
    moved = SCENE.transformed(T.theta, np.asarray(T.translation))
    y = p.plan(torch.as_tensor(T.apply(STARTS.numpy())), torch.as_tensor(T.apply(GOALS.numpy())),
               [moved, moved], eps)
    np.testing.assert_allclose(y.numpy(), T.apply(x.numpy()), rtol=0, atol=1e-8)
