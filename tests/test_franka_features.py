"""The arm's per-waypoint collision features (bflightning.franka.features) and the network that
reads them: frame invariance of the features, the q1-shift equivariance of a planner built on
them, the learned null value of the CFG branch, and the sphere hinge of training."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from bflightning.evaluation.equivariance_arm import F32_TOL, F64_TOL, check
from bflightning.franka.features import (
    WaypointFeatures,
    canonical_boxes,
    pack_boxes,
    packed_canonical_boxes,
    unpack_boxes,
)
from bflightning.franka.spheres import SphereCollision, scene_boxes
from bflightning.nets import FrankaNet
from bflightning.scenes.franka.data import load_dataset

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "fixtures" / "data" / "franka-tiny"
SMALL_NET = {"base_width": 8, "multipliers": (1, 2), "map_width": 8, "cond_dim": 32}
FEATURES = WaypointFeatures()


def _tasks(n=2, M=3):
    d = load_dataset(TINY)
    idx = np.arange(n)
    q = torch.from_numpy(np.asarray(d.trajectories[idx, :M], dtype=np.float64))
    return d, idx, q, torch.from_numpy(d.starts[idx])


def test_pack_round_trip_and_canonical_turn_keeps_distances():
    d, idx, q, qs = _tasks()
    scenes = [d.scenes[int(s)] for s in d.scene_index[idx]]
    boxes = scene_boxes(scenes)
    back = unpack_boxes(pack_boxes(boxes))
    for a, b in zip(back, boxes, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    # the q1 shift turns the arm and the scene together: every sphere-box distance is kept.
    # Independent oracle: the sphere model's own distances in the world frame.
    col = SphereCollision()
    world = col.signed_distance(q, boxes)
    qc = q.clone()
    qc[..., 0] -= qs[:, None, None, 0]
    canon = col.signed_distance(qc, canonical_boxes(boxes, qs[:, 0]))
    finite = torch.isfinite(world)
    assert torch.equal(finite, torch.isfinite(canon))
    # float64 rounding of one rotation and the FK chain: metres, far below any feature scale
    torch.testing.assert_close(canon[finite], world[finite], rtol=0, atol=1e-12)


def test_features_are_frame_invariant_and_bounded():
    d, idx, q, qs = _tasks()
    scenes = [d.scenes[int(s)] for s in d.scene_index[idx]]
    qc = q.clone()
    qc[..., 0] -= qs[:, None, None, 0]
    f_canon = FEATURES(qc, packed_canonical_boxes(scenes, qs))
    f_world = FEATURES(q, packed_canonical_boxes(scenes, qs, canonicalize=False))
    B, M, N, _ = q.shape
    assert f_canon.shape == (B, M, FEATURES.channels, N)
    G = FEATURES.groups
    # distances and the potential's joint-space gradient do not depend on the frame; the end
    # effector's position does (it is turned with the arm), so it is left out here
    keep = list(range(2 * G)) + list(range(2 * G + 3, FEATURES.channels))
    torch.testing.assert_close(f_canon[:, :, keep], f_world[:, :, keep], rtol=0, atol=1e-12)
    dist = f_canon[:, :, : 2 * G]
    assert float(dist.abs().max()) <= 1.0 and not f_canon.requires_grad


def test_features_see_a_collision_that_the_free_expert_does_not():
    # an expert waypoint is free; the same waypoint with the arm folded onto the table is not
    d, idx, q, qs = _tasks(n=1, M=1)
    scenes = [d.scenes[int(d.scene_index[0])]]
    pb = packed_canonical_boxes(scenes, torch.zeros(1, 7, dtype=torch.float64))
    q_bad = q.clone()
    q_bad[..., 1] = 1.7  # shoulder pitched down to its limit: links reach the table
    f_ok, f_bad = FEATURES(q, pb), FEATURES(q_bad, pb)
    G = FEATURES.groups
    assert float(f_ok[:, :, : 2 * G].min()) > 0.0  # every link clear of every box
    assert float(f_bad[:, :, G: 2 * G].min()) < 0.0  # some link inside the table


def _feature_net(limits=False):
    net = FrankaNet(dof=7, condition_on_limits=limits, waypoint_features=FEATURES.channels,
                    **SMALL_NET)
    with torch.no_grad():
        net.null_embedding.normal_(generator=torch.Generator().manual_seed(0))
        net.null_features.normal_(generator=torch.Generator().manual_seed(1))
    return net


@pytest.mark.parametrize("omega", [1.0, 2.0])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_feature_network_planner_is_q1_shift_equivariant(dtype, omega):
    r = check(_feature_net().to(dtype), omega=omega)
    assert r.passed, r
    assert r.tolerance == (F64_TOL if dtype == torch.float64 else F32_TOL)


def test_null_branch_replaces_the_features():
    net = _feature_net().double()
    B, K, N = 2, 3, net.n_waypoints
    x = torch.randn(B, K, N, 7, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    s, g = torch.zeros(B, 7, dtype=torch.float64), torch.ones(B, 7, dtype=torch.float64)
    emb = net.encode_map(torch.zeros(B, 4, 32, 32, dtype=torch.float64))
    f1 = torch.randn(B, K, FEATURES.channels, N, dtype=torch.float64)
    f2 = torch.randn(B, K, FEATURES.channels, N, dtype=torch.float64)
    null = torch.ones(B, dtype=torch.bool)
    # with the map dropped, the features are not read: any two give the same field
    torch.testing.assert_close(net.field(x, 0.3, s, g, emb, null, None, f1),
                               net.field(x, 0.3, s, g, emb, null, None, f2), rtol=0, atol=0)
    keep = torch.zeros(B, dtype=torch.bool)
    assert not torch.equal(net.field(x, 0.3, s, g, emb, keep, None, f1),
                           net.field(x, 0.3, s, g, emb, keep, None, f2))
    with pytest.raises(ValueError, match="feature channels"):
        net.field(x, 0.3, s, g, emb, keep, None, None)


def test_training_loss_reads_the_scene_and_the_hinge_pulls_out_of_collision():
    import json

    from make_modules import build_joint

    from bflightning.training import FlowMatchingModule

    d = load_dataset(TINY)
    idx = np.flatnonzero(d.split == "train")
    space_maps = _space_maps(d, idx)
    batch = {"x1_world": torch.from_numpy(d.trajectories[idx, :2].astype(np.float64)),
             "start": torch.from_numpy(d.starts[idx]), "goal": torch.from_numpy(d.goals[idx]),
             "maps": space_maps, "task_id": torch.from_numpy(d.task_id[idx]),
             "scenes": [json.dumps(d.scenes[int(s)].to_dict(), sort_keys=True)
                        for s in d.scene_index[idx]]}
    m = build_joint(FlowMatchingModule, waypoint_features=True, collision_weight=0.05,
                    prior_correlation="smooth", prior_length=0.2, sigma=0.3, **SMALL_NET)
    assert m.net.waypoint_features == FEATURES.channels
    out = m.loss(batch, torch.Generator().manual_seed(0))
    out["loss"].backward()
    assert torch.isfinite(out["loss"]) and float(out["collision_loss"]) >= 0.0
    # the hinge is zero on the (collision-free) experts and positive on a colliding copy,
    # and its gradient points out of the table
    framed = m.space.frame(batch["x1_world"], batch["start"], batch["goal"], batch["scenes"])
    assert float(m.space.collision_loss(framed.x1, framed, None, clearance=0.0).max()) == 0.0
    bad = framed.x1.clone()
    bad[..., 1] = 1.7
    bad.requires_grad_(True)
    c = m.space.collision_loss(bad, framed, None, clearance=0.0)
    assert float(c.min()) > 0.0
    (g,) = torch.autograd.grad(c.sum(), bad)
    assert float(g[..., 1].sum()) > 0.0  # descending lifts the shoulder (q2 decreases)


def _space_maps(d, idx):
    from bflightning.spaces import JointSpace

    return JointSpace().maps([d.scenes[int(s)] for s in d.scene_index[idx]], d.starts[idx])


def test_closest_pair_distances_and_gradients_equal_the_dense_minimum():
    # oracle: the minimum over every (sphere, box) pair of the sphere model, differentiated
    # through all of them; the features' shortcut differentiates only the argmin pair
    d = load_dataset(TINY)
    pb = packed_canonical_boxes([d.scenes[0]] * 2, torch.zeros(2, 7, dtype=torch.float64))
    boxes = unpack_boxes(pb)
    g = torch.Generator().manual_seed(0)
    q = (0.8 * torch.randn(2, 40, 7, dtype=torch.float64, generator=g)).requires_grad_(True)
    model = FEATURES._model(torch.float64, None)
    fast = FEATURES._link_distances(model, q, boxes)
    sd = model.signed_distance(q, boxes)
    table = boxes.is_table[:, None, None, :]
    inf = torch.full_like(sd, torch.inf)
    dense = torch.cat([torch.stack([v[..., sl].amin(-1) for _, sl in model._groups], -1)
                       for v in (torch.where(table, inf, sd).amin(-1),
                                 torch.where(table, sd, inf).amin(-1))], -1)
    fin = torch.isfinite(dense)
    assert torch.equal(fin, torch.isfinite(fast)) and fin.any() and not fin.all()
    # the same pair, the same float64 operations: equal, not only close
    torch.testing.assert_close(fast[fin], dense[fin], rtol=0, atol=0)
    w = torch.randn(dense.shape, dtype=torch.float64, generator=g)
    (g_fast,) = torch.autograd.grad((torch.where(fin, fast, 0.0) * w).sum(), q)
    (g_dense,) = torch.autograd.grad((torch.where(fin, dense, 0.0) * w).sum(), q)
    # the two graphs may add the FK chain's contributions in another order: float64 rounding of
    # O(1) gradients, so 1e-12 leaves about 4,000 ulp of room (measured: 0 on this machine)
    torch.testing.assert_close(g_fast, g_dense, rtol=0, atol=1e-12)
