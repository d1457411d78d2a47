"""Classifier-free guidance skips the null-map branch at omega == 1 (issue 11, latency target):
``v_null + 1 (v_M - v_null)`` is ``v_M``, so the guided field is the conditional branch alone,
one network forward of B tasks per Euler step instead of one of 2B. At any other omega both
branches are still computed, in one batched forward of the doubled batch."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from bflightning import planners
from bflightning.twins import cfg

ROOT = Path(__file__).resolve().parents[1]
CKPT = ROOT / "fixtures" / "checkpoints"
DEMO_START = torch.tensor([[-0.85, -0.85]], dtype=torch.float64)
DEMO_GOAL = torch.tensor([[0.85, 0.8]], dtype=torch.float64)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


class _CountingField:
    """Wraps ``net.field``: records each call's batch size and null mask, then calls through."""

    def __init__(self, field):
        self.field, self.calls = field, []

    def __call__(self, x, t, *args):
        null = next(a for a in args if isinstance(a, torch.Tensor) and a.dtype == torch.bool)
        self.calls.append((int(x.shape[0]), null.tolist()))
        return self.field(x, t, *args)


def _planar(name="pointmass2d-small.pt"):
    from bfref.scene import Scene2D

    p = planners.load(CKPT / name, dtype=torch.float64)
    scene = Scene2D.load(ROOT / "fixtures" / "scenes" / "demo.json")
    return p, DEMO_START, DEMO_GOAL, [scene]


def _franka():
    from bflightning.franka.scene import default_scene

    p = planners.load(CKPT / "franka-small.pt", dtype=torch.float64)
    qs = torch.tensor([[0.7, -0.3, 0.1, -2.2, 0.05, 1.9, 0.8]], dtype=torch.float64)
    qg = torch.tensor([[-1.2, 0.2, -0.1, -1.8, -0.1, 2.1, 0.3]], dtype=torch.float64)
    return p, qs, qg, [default_scene()]


@pytest.mark.parametrize("make", [_planar, _franka], ids=["planar", "franka"])
def test_omega_one_field_is_the_conditional_branch(make):
    p, start, goal, scenes = make()
    task = p.task(start, goal, scenes)
    K, N, d = 5, p.n_waypoints, p.space.d
    g = torch.Generator().manual_seed(3)
    x = torch.randn(1, K, N, d, generator=g, dtype=torch.float64)
    with torch.no_grad():
        v1 = p.space.condition(p.net, task, 1.0)(x, 0.3)
        v_cond = p.space.condition(p.net, task, None)(x, 0.3)  # no guidance: conditional only
        v2 = p.space.condition(p.net, task, 2.0)(x, 0.3)
        v_null = 2.0 * v_cond - v2  # Eq. (6) at omega 2 solved for the null branch
    assert torch.equal(v1, v_cond)  # bit for bit: the same single forward
    # and the doubled batch at omega 1 agrees to rounding (independent route through Eq. (6))
    v_doubled = cfg.guided_velocity(v_cond, v_null, 1.0)
    np.testing.assert_allclose(v1.numpy(), v_doubled.numpy(), rtol=1e-9, atol=1e-12)
    assert float((v2 - v1).abs().max()) > 1e-6  # omega 2 really differs: the null branch is used


@pytest.mark.parametrize("make", [_planar, _franka], ids=["planar", "franka"])
@pytest.mark.parametrize("omega,batch", [(1.0, 1), (2.0, 2), (None, 1)])
def test_network_calls_per_euler_step(make, omega, batch, monkeypatch):
    p, start, goal, scenes = make()
    p = p.with_settings(omega=omega)
    counter = _CountingField(p.net.field)
    monkeypatch.setattr(p.net, "field", counter)
    K, steps = 4, 2
    eps = torch.randn(1, K, p.n_waypoints, p.space.d, generator=torch.Generator().manual_seed(0),
                      dtype=torch.float64)
    with torch.no_grad():
        x = p.plan(start, goal, scenes, eps, steps)
    assert tuple(x.shape) == (1, K, p.n_waypoints, p.space.d)
    assert [b for b, _ in counter.calls] == [batch] * steps  # one forward per Euler step
    want_null = [False] if batch == 1 else [False, True]  # conditional first, then null
    assert all(null == want_null for _, null in counter.calls)


def test_diffusion_planner_skips_the_null_branch_at_omega_one(monkeypatch):
    p, start, goal, scenes = _planar(str(Path("table2d") / "mpd.pt"))
    assert p.method == "diffusion"
    for omega, batch in [(1.0, 1), (2.0, 2)]:
        q = p.with_settings(omega=omega)
        counter = _CountingField(q.net.field)
        monkeypatch.setattr(q.net, "field", counter)
        eps = torch.randn(1, 3, q.n_waypoints, 2, generator=torch.Generator().manual_seed(1),
                          dtype=torch.float64)
        with torch.no_grad():
            q.plan(start, goal, scenes, eps, 3)
        assert counter.calls and {b for b, _ in counter.calls} == {batch}
        monkeypatch.undo()
