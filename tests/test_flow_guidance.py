"""Cost guidance inside the flow's Euler steps (issue 12, item 3) and the Panda's collision-guided
cost (item 5): off by default, exact ends, pathwise SE(2) equivariance, the cost goes down."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from bflightning import planners
from bflightning.planners import FlowPlanner, FlowSettings, GuidanceSettings
from bflightning.planners.diffusion import guide
from bflightning.spaces import (
    JointSpace,
    PlanarSpace,
    collision_cost,
    joint_collision_cost,
    segment_points,
)
from bflightning.twins.scene import transform_scene
from bfref.metrics import dense_points
from bfref.scene import Scene2D
from bfref.se2 import SE2

ROOT = Path(__file__).resolve().parents[1]
CKPT = ROOT / "fixtures" / "checkpoints"
DEMO = Scene2D.load(ROOT / "fixtures" / "scenes" / "demo.json")
GUIDE = GuidanceSettings(guide_steps=3, lr=0.02, max_step=0.03, segment_points=2)


def _task(K=6, seed=0):
    start = torch.tensor([[-0.85, -0.85]], dtype=torch.float64)
    goal = torch.tensor([[0.85, 0.8]], dtype=torch.float64)
    eps = torch.randn(1, K, 64, 2, generator=torch.Generator().manual_seed(seed),
                      dtype=torch.float64)
    return start, goal, eps


@pytest.fixture(scope="module")
def net64():
    return planners.load(CKPT / "pointmass2d-small.pt", dtype=torch.float64).net


def test_settings_default_off_validate_and_round_trip(tmp_path):
    assert FlowSettings().cost_guidance is None
    s = FlowSettings(cost_guidance=GUIDE.to_dict(), guide_from=0.25, guide_on="xt")
    assert s.cost_guidance == GUIDE
    assert FlowSettings.from_dict(json.loads(json.dumps(s.to_dict()))) == s
    for bad, word in [({"guide_from": 1.0}, "guide_from"), ({"guide_from": -0.1}, "guide_from"),
                      ({"guide_on": "x0"}, "guide_on"), ({"cost_guidance": 3}, "cost_guidance"),
                      ({"cost_guidance": {"segment_points": -1}}, "segment_points")]:
        with pytest.raises(ValueError, match=word) as e:
            FlowSettings(**bad)
        assert "\n" not in str(e.value)
    p = planners.load(CKPT / "pointmass2d-small.pt").with_settings(cost_guidance=GUIDE)
    planners.save(p, tmp_path / "g.pt")
    assert planners.load(tmp_path / "g.pt").settings == p.settings


def test_segment_points_mirror_dense_points():
    x = torch.randn(2, 3, 5, 2, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    for c in (0, 1, 5):
        np.testing.assert_allclose(segment_points(x, c).numpy(), dense_points(x.numpy(), c),
                                   rtol=0, atol=1e-15)


def test_zero_guide_steps_is_the_plain_flow_bit_for_bit(net64):
    p = FlowPlanner(PlanarSpace(), net64, FlowSettings(steps=3))
    start, goal, eps = _task()
    x = p.plan(start, goal, [DEMO], eps)
    for on in ("x1", "xt"):
        q = p.with_settings(cost_guidance=GUIDE.replace(guide_steps=0), guide_from=0.0,
                            guide_on=on)
        y = q.plan(start, goal, [DEMO], eps)
        if on == "x1":
            assert torch.equal(x, y)
        else:  # (x + dt v - x) / dt: a rounding away
            np.testing.assert_allclose(y.numpy(), x.numpy(), rtol=0, atol=1e-12)


@pytest.mark.parametrize("on", ["x1", "xt"])
def test_guidance_lowers_the_collision_cost_and_keeps_the_ends(net64, on):
    p = FlowPlanner(PlanarSpace(), net64, FlowSettings(steps=2))
    q = p.with_settings(cost_guidance=GUIDE, guide_on=on)
    start, goal, eps = _task(K=8)
    x, y = p.plan(start, goal, [DEMO], eps), q.plan(start, goal, [DEMO], eps)
    before = collision_cost(x, [DEMO], points=5).sum()
    after = collision_cost(y, [DEMO], points=5).sum()
    assert float(after) < 0.5 * float(before)
    np.testing.assert_allclose(y[0, :, 0].numpy(), start.expand(8, 2).numpy(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(y[0, :, -1].numpy(), goal.expand(8, 2).numpy(), rtol=0, atol=1e-12)
    # guide_from: at 2 steps only the last one is guided, so the first states agree
    P, Q = p.path(start, goal, [DEMO], eps), q.path(start, goal, [DEMO], eps)
    np.testing.assert_allclose(Q[1].numpy(), P[1].numpy(), rtol=0, atol=1e-12)
    assert not torch.allclose(Q[2], P[2])
    np.testing.assert_allclose(Q[-1].numpy(), y.numpy(), rtol=0, atol=1e-12)


@pytest.mark.parametrize("on", ["x1", "xt"])
def test_guided_flow_is_equivariant_pathwise(net64, on):
    """Guidance acts in the canonical frame on a world-frame cost: every Euler state of a moved
    task is the moved state (float64 net, continuous SE(2))."""
    p = FlowPlanner(PlanarSpace(), net64,
                    FlowSettings(steps=4, cost_guidance=GUIDE, guide_from=0.0, guide_on=on))
    start, goal, eps = _task(K=4, seed=3)
    P = p.path(start, goal, [DEMO], eps)
    for T in (SE2.from_angle(0.7, [0.3, -0.2]), SE2.from_angle(-2.1, [-0.6, 0.45])):
        Q = p.path(torch.as_tensor(T.apply(start.numpy())), torch.as_tensor(T.apply(goal.numpy())),
                   [transform_scene(DEMO, T)], eps)
        np.testing.assert_allclose(Q.numpy(), T.apply(P.numpy()), rtol=0, atol=1e-9)
    # the guidance did act: the plain flow differs
    plain = FlowPlanner(PlanarSpace(), net64, FlowSettings(steps=4))
    assert not torch.allclose(plain.path(start, goal, [DEMO], eps), P)


def test_franka_guidance_lowers_the_sphere_cost_inside_the_limits():
    from bflightning.franka.scene import default_scene
    from bflightning.franka.spheres import scene_boxes

    space = JointSpace(map_resolution=8)
    scene = default_scene()
    lo, hi = torch.tensor(space.lower), torch.tensor(space.upper)
    g = torch.Generator().manual_seed(0)
    q = lo + (hi - lo) * torch.rand(1, 4, 6, 7, generator=g, dtype=torch.float64)
    q[..., 1:-1, 3] += 0.3  # some interior waypoints past the joint-4 upper limit
    boxes = scene_boxes([scene])
    task = space.task(q[:, 0, 0], q[:, 0, -1], [scene])
    q[:, :, 0], q[:, :, -1] = task.start[:, None], task.goal[:, None]  # shared ends
    before = joint_collision_cost(q, boxes, clearance=0.02)
    assert float(before.sum()) > 0
    gs = GuidanceSettings(guide_steps=10, lr=0.5, max_step=0.05, clearance=0.02)
    out = space.to_world(space.guide(space.to_net(q, task), task, gs, guide), task)
    after = joint_collision_cost(out, boxes, clearance=0.02)
    assert float(after.sum()) < float(before.sum())
    assert bool(((out >= lo - 1e-12) & (out <= hi + 1e-12)).all())
    np.testing.assert_allclose(out[..., [0, -1], :].numpy(), q[..., [0, -1], :].numpy(), rtol=0,
                               atol=1e-12)


def test_bf_plan_and_evaluate_guidance_options(tmp_path, capsys):
    from cli.main import main

    demo = str(ROOT / "fixtures" / "scenes" / "demo.json")
    args = ["plan", "--scene", demo, "--start", "-0.85,-0.85", "--goal", "0.85,0.8", "--out",
            str(tmp_path), "--candidates", "4", "--steps", "2", "--json"]
    main(args + ["--guidance"])
    assert json.loads(capsys.readouterr().out)["method"] == "bridgeflow+guide+refine"
    with pytest.raises(SystemExit) as exc:
        main(args + ["--guidance", "--reference"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "--guidance" in err and len(err.strip().splitlines()) == 1
    main(["evaluate", "--checkpoint", str(CKPT / "pointmass2d-small.pt"), "--split", "unseen",
          "--tasks", "1", "--steps", "2", "--candidates", "4", "--bootstrap", "10", "--guidance",
          "--json", "--quiet"])
    rows = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [r["method"] for r in rows] == ["bridgeflow", "bridgeflow+guide"]
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "--checkpoint", str(CKPT / "franka-small.pt"), "--data",
              str(ROOT / "fixtures" / "data" / "franka-tiny"), "--guidance", "--quiet"])
    assert exc.value.code == 2 and "Franka" in capsys.readouterr().err
