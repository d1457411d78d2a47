"""The world-frame (non-canonicalized) planners of the baselines: frames, maps, training batches,
planning with exact endpoints, checkpoints, and that they are *not* SE(2)-equivariant while the
canonical planner with the same weights' architecture is."""

from pathlib import Path

import numpy as np
import pytest
import torch
from make_modules import TINY_2D as TINY
from make_modules import build_planar

from bflightning import planners
from bflightning.training import DiffusionModule, FlowMatchingModule, PlannerDataModule
from bflightning.twins import frames
from bflightning.twins.scene import canonical_map, transform_scene

ROOT = Path(__file__).resolve().parents[1]
NET = dict(base_width=8, map_features=4, map_width=8, cond_dim=16)


@pytest.fixture(scope="module")
def dm_world():
    d = build_planar(
        PlannerDataModule,
        path=str(TINY),
        tasks_per_batch=4,
        trajectories_per_task=6,
        batches_per_epoch=2,
        val_train_tasks=2,
        val_unseen_tasks=2,
        canonicalize=False,
    )
    d.setup("fit")
    return d


def test_reference_segment_and_endpoints():
    s = torch.tensor([[0.3, -0.2], [0.0, 0.5]], dtype=torch.float64)
    g = torch.tensor([[-0.4, 0.6], [0.9, -0.5]], dtype=torch.float64)
    fs, fg = frames.reference_segment(s, g, True)
    assert fs is s and fg is g
    fs, fg = frames.reference_segment(s, g, False)
    assert fs.tolist() == [[-1.0, 0.0]] * 2 and fg.tolist() == [[1.0, 0.0]] * 2
    ends = frames.endpoints_in_frame(s, g, fs, fg)
    # the world frame is a pure shift by (1, 0): exact for these numbers
    torch.testing.assert_close(
        ends,
        torch.cat([s + torch.tensor([1.0, 0.0]), g + torch.tensor([1.0, 0.0])], 1),
        rtol=0,
        atol=1e-15,
    )
    e_c = frames.endpoints_in_frame(s, g, s, g)
    torch.testing.assert_close(
        e_c[:, :2], torch.zeros(2, 2, dtype=torch.float64), rtol=0, atol=1e-15
    )
    torch.testing.assert_close(
        e_c[:, 2], torch.linalg.vector_norm(g - s, dim=-1), rtol=0, atol=1e-15
    )


def test_world_maps_are_one_per_scene(dm_world):
    d = dm_world.data
    idx = np.concatenate([dm_world.train_idx, dm_world.val_unseen_idx])
    sc = np.asarray(d.scene_index)[idx]
    for i, t in enumerate(idx):
        ref = (
            canonical_map(
                d.scenes[sc[i]],
                torch.tensor(frames.WORLD_START, dtype=torch.float64),
                torch.tensor(frames.WORLD_GOAL, dtype=torch.float64),
            )
            .float()
            .numpy()
        )
        np.testing.assert_array_equal(dm_world.maps[t], ref)
    # different tasks of one scene share the map; the canonical DataModule's maps differ by task
    same = [t for t in dm_world.train_idx if sc[0] == np.asarray(d.scene_index)[t]]
    assert len(same) >= 2 and np.array_equal(dm_world.maps[same[0]], dm_world.maps[same[1]])


@pytest.mark.parametrize("prior", ["bridge", "gaussian"])
def test_world_flow_batch_ends_are_the_task_in_world_coordinates(dm_world, prior):
    batch = next(iter(dm_world.train_dataloader()))
    m = build_planar(FlowMatchingModule, canonicalize=False, prior=prior, reflect=False, **NET)
    fb = m.flow_batch(batch, generator=torch.Generator().manual_seed(0))
    shift = torch.tensor([1.0, 0.0])
    s_f = (batch["start"] + shift).float()
    g_f = (batch["goal"] + shift).float()
    ends = torch.cat([fb["framed"].start, fb["framed"].goal], -1)
    torch.testing.assert_close(ends, torch.cat([s_f, g_f], 1), rtol=0, atol=1e-6)
    torch.testing.assert_close(
        fb["xt"][..., 0, :], s_f[:, None].expand_as(fb["xt"][..., 0, :]), rtol=0, atol=1e-6
    )
    torch.testing.assert_close(
        fb["xt"][..., -1, :], g_f[:, None].expand_as(fb["xt"][..., -1, :]), rtol=0, atol=1e-6
    )
    assert (
        fb["framed"].cond == 2.0
    ).all()  # the reference segment's length places the map window
    loss = m.training_step(batch, 0)
    assert torch.isfinite(loss)


def test_world_reflection_mirrors_endpoints(dm_world):
    batch = next(iter(dm_world.train_dataloader()))
    m = build_planar(FlowMatchingModule, canonicalize=False, reflect=True, **NET)
    fb = m.flow_batch(batch, generator=torch.Generator().manual_seed(3))
    # whatever was flipped, x_t's ends stay the (possibly mirrored) endpoints given to the network
    torch.testing.assert_close(
        fb["xt"][..., 0, :], fb["framed"].start[:, None].expand_as(fb["xt"][..., 0, :])
    )
    torch.testing.assert_close(
        fb["xt"][..., -1, :], fb["framed"].goal[:, None].expand_as(fb["xt"][..., -1, :])
    )
    assert (
        fb["framed"].start[:, 1] * (batch["start"][:, 1]).float() < 0
    ).any()  # some task was mirrored


def _task(dm):
    vb = next(iter(dm.val_dataloader()))
    return vb["start"][:1].double(), vb["goal"][:1].double(), vb["scenes"][:1]


def _moved(start, goal, scenes, angle=0.7, shift=(0.3, -0.2)):
    from bfref.se2 import SE2

    T = SE2.from_angle(angle, shift)
    s2 = torch.as_tensor(T.apply(start.numpy()))
    g2 = torch.as_tensor(T.apply(goal.numpy()))
    return s2, g2, [transform_scene(scenes[0], T)], T


@pytest.mark.parametrize("cls", [FlowMatchingModule, DiffusionModule])
def test_world_planner_exact_ends_and_not_equivariant(dm_world, cls):
    torch.manual_seed(0)
    start, goal, scenes = _task(dm_world)
    eps = torch.randn(1, 3, 64, 2, generator=torch.Generator().manual_seed(1))
    results = {}
    for canon_ in (True, False):
        torch.manual_seed(0)
        m = build_planar(cls, canonicalize=canon_, **NET).eval()
        x = m.planner().plan(start, goal, scenes, eps, 3)
        torch.testing.assert_close(x[:, :, 0], start[:, None].expand(1, 3, 2), rtol=0, atol=1e-12)
        torch.testing.assert_close(x[:, :, -1], goal[:, None].expand(1, 3, 2), rtol=0, atol=1e-12)
        s2, g2, sc2, T = _moved(start, goal, scenes)
        x2 = m.planner().plan(s2, g2, sc2, eps, 3)
        results[canon_] = float(np.abs(T.apply(x.numpy()) - x2.numpy()).max())
    assert results[True] < 1e-9, results  # canonical: equivariant to rounding
    assert results[False] > 1e-3, results  # world frame: the moved task gets another plan


def test_world_checkpoint_round_trip(tmp_path, dm_world):
    m = build_planar(FlowMatchingModule, canonicalize=False, prior="gaussian", ema_decay=0.0,
                     **NET).eval()
    path = planners.save(m.planner(), tmp_path / "w.pt")
    planner = planners.load(path)
    assert planner.space.canonicalize is False and planner.net.endpoint_cond
    assert planner.name == "flowmp"
    start, goal, scenes = _task(dm_world)
    eps = torch.randn(1, 2, 64, 2, generator=torch.Generator().manual_seed(2))
    torch.testing.assert_close(
        planner.plan(start, goal, scenes, eps, 2),
        m.planner().plan(start, goal, scenes, eps, 2),
        rtol=0,
        atol=0,
    )


def test_endpoint_network_needs_endpoints():
    from bflightning.nets import PlannerNet

    net = PlannerNet(endpoint_cond=True, **NET)
    x, mp, d = torch.randn(1, 2, 64, 2), torch.zeros(1, 2, 64, 64), torch.tensor([2.0])
    with pytest.raises(ValueError, match="endpoints"):
        net.field(x, 0.5, d, mp)
    with pytest.raises(ValueError, match=r"shape \(1, 4\)"):
        net.field(x, 0.5, d, mp, None, torch.zeros(1, 3))
    a = net.field(x, 0.5, d, mp, None, torch.zeros(1, 4))
    b = net.field(x, 0.5, d, mp, None, torch.ones(1, 4))
    assert (a - b).abs().max() > 0  # the endpoints reach the output


def test_check_equivariance_refuses_a_world_frame_checkpoint(tmp_path, capsys):
    from cli.main import main

    m = build_planar(FlowMatchingModule, canonicalize=False, ema_decay=0.0, **NET)
    path = planners.save(m.planner(), tmp_path / "w.pt")
    with pytest.raises(SystemExit) as exc:
        main(["check-equivariance", "--checkpoint", str(path), "--no-franka", "--transforms", "1"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "world-frame planner" in err and len(err.splitlines()) == 1
