"""FlowMatchingModule (Algorithm 1) on the planar space, PlannerDataModule batches, checkpoints,
the metrics callback."""

from pathlib import Path

import numpy as np
import pytest
import torch
from make_modules import build_planar, tiny_planar_data

from bflightning import planners
from bflightning.planners.integrity import seal
from bflightning.training import FlowMatchingModule, TaskBatchSampler
from bflightning.training.base import ema_update

ROOT = Path(__file__).resolve().parents[1]
NET = dict(base_width=8, map_features=4, map_width=8, cond_dim=16)


@pytest.fixture(scope="module")
def dm():
    return tiny_planar_data(tasks_per_batch=4, trajectories_per_task=6, batches_per_epoch=2,
                            val_train_tasks=2, val_unseen_tasks=2)


@pytest.fixture(scope="module")
def batch(dm):
    return next(iter(dm.train_dataloader()))


def test_batch_layout_and_groups(dm, batch):
    B, M = 4, 6
    assert batch["x1_world"].shape == (B, M, 64, 2) and batch["x1_world"].dtype == torch.float64
    assert batch["maps"].shape == (B, 2, 64, 64)
    assert len(set(batch["task_id"].tolist())) == B  # distinct tasks
    # every trajectory of a group belongs to its task: endpoints equal the task's start/goal
    torch.testing.assert_close(batch["x1_world"][:, :, 0], batch["start"][:, None].expand(B, M, 2),
                               rtol=0, atol=1e-6)
    held = set(dm.val_train_idx.tolist()) | set(dm.val_unseen_idx.tolist())
    assert held.isdisjoint(dm.train_idx.tolist())


def test_sampler_is_seeded_and_draws_without_replacement():
    a = list(TaskBatchSampler(np.arange(10), 8, 4, 5, 3, seed=7))
    b = list(TaskBatchSampler(np.arange(10), 8, 4, 5, 3, seed=7))
    c = list(TaskBatchSampler(np.arange(10), 8, 4, 5, 3, seed=8))
    assert a == b and a != c
    for bt in a:
        assert len({t for t, _ in bt}) == 4
        assert all(len(set(idx)) == 5 for _, idx in bt)


def _flow(module, batch, seed=0):
    return module.flow_batch(batch, generator=torch.Generator().manual_seed(seed))


def test_context_ot_lowers_cost_and_global_lower_still(batch):
    fbs = {ot: _flow(build_planar(FlowMatchingModule, ot=ot, reflect=False, **NET), batch)
           for ot in ("none", "context", "global")}
    none, ctx, glob = fbs["none"], fbs["context"], fbs["global"]
    assert ctx["group_size"] == 6 and glob["group_size"] == 24
    assert none["ot_cost_after"] == pytest.approx(none["ot_cost_before"])
    assert ctx["ot_cost_before"] == pytest.approx(none["ot_cost_before"])  # same noise
    assert ctx["ot_cost_after"] < ctx["ot_cost_before"]
    assert glob["ot_cost_after"] <= ctx["ot_cost_after"] + 1e-9


def test_context_ot_only_permutes_within_a_task(batch):
    fb = _flow(build_planar(FlowMatchingModule, reflect=False, **NET), batch)
    none = _flow(build_planar(FlowMatchingModule, ot="none", reflect=False, **NET), batch)
    # ut = x1 - x0 with the same x0: x1 = ut + x0 is a permutation of the task's own experts
    x0 = none["xt"] - none["t"][..., None, None] * none["ut"]
    x1_ctx = fb["ut"] + x0
    x1_none = none["ut"] + x0
    for b in range(4):
        got = sorted(map(tuple, x1_ctx[b].reshape(6, -1).round(decimals=4).tolist()))
        want = sorted(map(tuple, x1_none[b].reshape(6, -1).round(decimals=4).tolist()))
        assert got == want


def test_bridge_targets_vanish_at_the_ends(batch):
    fb = _flow(build_planar(FlowMatchingModule, **NET), batch)
    assert fb["xt"][..., 0, :].abs().max() == 0.0  # canonical start is the origin, exactly
    assert fb["ut"][..., 0, :].abs().max() == 0.0
    assert fb["ut"][..., -1, :].abs().max() < 1e-5


def test_reflection_mirrors_map_rows_and_canonical_y(batch):
    base = _flow(build_planar(FlowMatchingModule, reflect=False, ot="none", **NET), batch)
    refl = _flow(build_planar(FlowMatchingModule, reflect=True, ot="none", **NET), batch)
    flipped = [b for b in range(4) if not torch.equal(refl["maps"][b], base["maps"][b])]
    for b in flipped:
        torch.testing.assert_close(refl["maps"][b], base["maps"][b].flip(-2), rtol=0, atol=0)


def test_training_inputs_are_invariant_under_a_quarter_turn(batch):
    """Canonicalization in float64: a quarter turn with a dyadic shift gives identical inputs."""
    R = torch.tensor([[0.0, -1.0], [1.0, 0.0]], dtype=torch.float64)
    shift = torch.tensor([0.5, -0.25], dtype=torch.float64)
    moved = dict(batch)
    moved["x1_world"] = batch["x1_world"] @ R.T + shift
    moved["start"] = batch["start"] @ R.T + shift
    moved["goal"] = batch["goal"] @ R.T + shift
    m = build_planar(FlowMatchingModule, **NET)
    a, b = _flow(m, batch), _flow(m, moved)
    for k in ("xt", "t", "ut"):
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0)
    torch.testing.assert_close(a["framed"].cond, b["framed"].cond, rtol=0, atol=0)


def test_a_few_steps_lower_the_loss(batch):
    m = build_planar(FlowMatchingModule, reflect=False, p_drop=0.0, ema_decay=0.0, **NET)
    opt = torch.optim.Adam(m.net.parameters(), lr=3e-3)
    fb = _flow(m, batch)
    losses = []
    for _ in range(30):
        v = m.net.field(fb["xt"], fb["t"], fb["framed"].cond, fb["maps"], fb["null_mask"])
        loss = torch.mean((v - fb["ut"]) ** 2)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.5 * losses[0]


def test_ema_tracks_the_weights(batch):
    m = build_planar(FlowMatchingModule, ema_decay=0.5, **NET)
    with torch.no_grad():
        for p in m.net.parameters():
            p.add_(1.0)
    before = [p.clone() for p in m.net_ema.parameters()]
    ema_update(m.net_ema, m.net, 0.5, 0)  # what each optimiser step does; decay min(0.5, 1/10)
    for pe, p, b in zip(m.net_ema.parameters(), m.net.parameters(), before, strict=True):
        torch.testing.assert_close(pe, 0.1 * b + 0.9 * p)


def test_pin_endpoints_plans_hit_start_and_goal(dm):
    m = build_planar(FlowMatchingModule, pin_endpoints=True, **NET)
    vb = next(iter(dm.val_dataloader()))
    eps = torch.randn(len(vb["scenes"]), 3, 64, 2, generator=torch.Generator().manual_seed(0))
    x = m.planner().plan(vb["start"], vb["goal"], vb["scenes"], eps, 2)
    torch.testing.assert_close(x[:, :, 0], vb["start"][:, None].expand_as(x[:, :, 0]), rtol=0,
                               atol=1e-12)
    torch.testing.assert_close(x[:, :, -1], vb["goal"][:, None].expand_as(x[:, :, -1]), rtol=0,
                               atol=1e-12)


def test_gaussian_prior_trains_and_plans(batch, dm):
    m = build_planar(FlowMatchingModule, prior="gaussian", **NET)
    fb = _flow(m, batch)
    # plain flow matching: x0 = eps inside, the ends in-painted (canonical start and goal), so
    # x_t's ends are the task's ends and the interior is not a bridge
    torch.testing.assert_close(fb["xt"][..., 0, :], torch.zeros_like(fb["xt"][..., 0, :]))
    end = fb["xt"][..., -1, 0]
    torch.testing.assert_close(end, fb["framed"].cond[:, None].expand_as(end))
    assert fb["xt"][..., 1:-1, 1].abs().max() > 0.5
    vb = next(iter(dm.val_dataloader()))
    eps = torch.randn(len(vb["scenes"]), 2, 64, 2, generator=torch.Generator().manual_seed(0))
    assert torch.isfinite(m.planner().plan(vb["start"], vb["goal"], vb["scenes"], eps, 2)).all()


@pytest.mark.parametrize("kw, msg", [({"ot": "x"}, "ot must be"),
                                     ({"prior": "x"}, "prior must be"),
                                     ({"p_drop": 2.0}, "p_drop"),
                                     ({"ema_decay": 1.0}, "ema_decay")])
def test_bad_hparams(kw, msg):
    with pytest.raises(ValueError, match=msg):
        build_planar(FlowMatchingModule, **kw)


def test_checkpoint_round_trip_half_and_errors(tmp_path, dm):
    m = build_planar(FlowMatchingModule, ema_decay=0.0, **NET)
    full = planners.save(m.planner(), tmp_path / "p.pt")
    half = planners.export(full, tmp_path / "h.pt", half=True)
    p, ph = planners.load(full), planners.load(half)
    net, neth = p.net, ph.net
    assert p.settings == m.planner().settings and ph.info["half"] is True
    assert half.stat().st_size < 0.7 * full.stat().st_size
    x = torch.randn(2, 3, 64, 2)
    mp = torch.randn(2, 2, 64, 64)
    d = torch.tensor([1.0, 1.5])
    with torch.no_grad():
        ref = m.net.eval().field(x, 0.5, d, mp)
        torch.testing.assert_close(net.field(x, 0.5, d, mp), ref, rtol=0, atol=0)
        assert (neth.field(x, 0.5, d, mp) - ref).abs().max() < 5e-2
    # another format / version / not a checkpoint: one-line ValueError
    obj = torch.load(full, weights_only=True)
    # sealed as their own writers would (an unsealed edit is refused as damaged first)
    torch.save(seal({**obj, "version": 99}), tmp_path / "v.pt")
    torch.save(seal({**obj, "format": "other-model"}), tmp_path / "f.pt")
    torch.save({"weights": torch.zeros(1)}, tmp_path / "n.pt")
    (tmp_path / "t.pt").write_text("not a checkpoint")
    for name, msg in [("v.pt", "version 99"), ("f.pt", "other-model"), ("n.pt", "not a BridgeFlow"),
                      ("t.pt", "not a readable"), ("missing.pt", "not found")]:
        with pytest.raises(ValueError, match=msg) as e:
            planners.load(tmp_path / name)
        assert "\n" not in str(e.value)


def test_metrics_callback_logs_from_explicit_tasks(dm):
    from bflightning.training.callbacks import PlanningMetricsCallback

    d = dm.data
    idx = dm.val_unseen_idx[:2]
    cb = PlanningMetricsCallback(scenes=[d.scenes[int(d.scene_index[i])] for i in idx],
                                 starts=d.starts[idx], goals=d.goals[idx], candidates=4, steps=2)
    out = cb.compute(build_planar(FlowMatchingModule, **NET))
    assert 0.0 <= out["valid_rate"] <= 1.0 and 0.0 <= out["collision_intensity"] <= 100.0
    assert set(out) == {"success_rate", "valid_rate", "collision_intensity", "path_length"}


def test_planner_is_batch_consistent(dm):
    """Planning two tasks together equals planning them one by one (maps are per task)."""
    m = build_planar(FlowMatchingModule, **NET)
    vb = next(iter(dm.val_dataloader()))
    eps = torch.randn(2, 3, 64, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    m.planner_net.double().eval()  # float64: batch-size-dependent float32 rounding stays out
    p = m.planner().with_settings(sigma=0.5, steps=2, omega=1.5)
    both = p.plan(vb["start"][:2], vb["goal"][:2], vb["scenes"][:2], eps)
    one = p.plan(vb["start"][1:2], vb["goal"][1:2], vb["scenes"][1:2], eps[1:2])
    torch.testing.assert_close(both[1:2], one, rtol=0, atol=1e-10)
