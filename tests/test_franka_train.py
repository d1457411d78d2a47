"""Joint-space BridgeFlow for the Panda: network, Algorithm 1, planner, equivariance, configs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from make_modules import build_joint

from bflightning import planners
from bflightning.evaluation.equivariance_arm import F32_TOL, F64_TOL, check
from bflightning.nets import FrankaNet
from bflightning.planners import FlowPlanner, FlowSettings
from bflightning.spaces import JointSpace
from bflightning.training import FlowMatchingModule
from cli.commands.fit import run_cli

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "fixtures" / "data" / "franka-tiny"
SMALL_NET = {"base_width": 8, "cond_dim": 32, "map_width": 8}

#: the arm's training settings (configs/franka-small.yaml, configs/baselines/franka-mpd.yaml)
#: where they differ from the module defaults; SMALL_NET sizes the network
ARM_FLOW = dict(sigma=0.3, warmup_steps=100, ema_decay=0.995, val_candidates=16, val_steps=10)
ARM_MPD = dict(canonicalize=False, cost_weight=10.0, max_step=0.05, warmup_steps=100,
               ema_decay=0.995, val_candidates=16)


def _arm_flow(**kw) -> FlowMatchingModule:
    return build_joint(FlowMatchingModule, **{**ARM_FLOW, **SMALL_NET, **kw})


def _maps(scenes, scene_index, starts, canonicalize: bool = True) -> np.ndarray:
    """(T, C, H, W) float32 maps of tasks in the network's frame (the planner space's maps)."""
    return JointSpace(canonicalize=canonicalize).maps(
        [scenes[int(s)] for s in scene_index], starts).numpy()


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _random_net(condition_on_limits: bool) -> FrankaNet:
    """A freshly initialised network (any weights must pass the equivariance check)."""
    net = FrankaNet(dof=7, condition_on_limits=condition_on_limits, **SMALL_NET)
    with torch.no_grad():
        net.null_embedding.normal_(generator=torch.Generator().manual_seed(0))
    return net


def _tiny_batch(M: int = 4):
    from bflightning.scenes.franka.data import load_dataset

    d = load_dataset(TINY)
    idx = np.flatnonzero(d.split == "train")
    maps = _maps(d.scenes, d.scene_index[idx], d.starts[idx])
    return {
        "x1_world": torch.from_numpy(d.trajectories[idx, :M].astype(np.float64)),
        "start": torch.from_numpy(d.starts[idx]),
        "goal": torch.from_numpy(d.goals[idx]),
        "map_canon": torch.from_numpy(maps),
        "maps": torch.from_numpy(maps),
        "task_id": torch.from_numpy(d.task_id[idx]),
    }


# -- equivariance ------------------------------------------------------------------------------
@pytest.mark.parametrize("limits", [False, True])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_q1_shift_equivariance_random_network(limits, dtype):
    r = check(_random_net(limits).to(dtype))
    assert r.maps_equal
    assert r.tolerance == (F64_TOL if dtype == torch.float64 else F32_TOL)
    assert r.passed, r
    assert r.max_error <= r.tolerance


def test_fixed_limits_break_the_symmetry_of_a_limit_aware_network():
    # the check can fail: with the robot's limits held fixed the limit input changes with alpha
    r = check(_random_net(True).double(), shift_limits=False)
    assert r.maps_equal
    assert not r.passed
    assert min(r.errors) > 1e3 * F64_TOL
    # a network without the limit input ignores them: exact either way
    assert check(_random_net(False).double(), shift_limits=False).passed


# -- Algorithm 1 in joint space ----------------------------------------------------------------
def test_flow_batch_canonical_frame_bridge_and_context_ot():
    batch = _tiny_batch()
    m = _arm_flow(sigma=0.3, ema_decay=0.0)
    g = torch.Generator().manual_seed(3)
    fb = m.flow_batch(batch, generator=g)
    B, M, N, d = batch["x1_world"].shape
    assert fb["xt"].shape == (B, M, N, d) and fb["ut"].shape == (B, M, N, d)
    assert torch.all(fb["framed"].start[:, 0] == 0)
    np.testing.assert_array_equal(
        fb["framed"].start[:, 1:].numpy(), batch["start"][:, 1:].float().numpy()
    )
    q1 = (batch["goal"][:, 0] - batch["start"][:, 0]).float()
    np.testing.assert_allclose(fb["framed"].goal[:, 0].numpy(), q1.numpy(), atol=1e-6)
    # x0 = x1 - ut, and the bridge prior ends exactly at the canonical start and goal
    x0 = fb["xt"] - fb["t"][..., None, None] * fb["ut"]
    np.testing.assert_allclose(
        x0[:, :, 0].numpy(), fb["framed"].start[:, None].expand(B, M, d).numpy(), atol=1e-5
    )
    np.testing.assert_allclose(
        x0[:, :, -1].numpy(), fb["framed"].goal[:, None].expand(B, M, d).numpy(), atol=1e-5
    )
    assert fb["ot_cost_after"] <= fb["ot_cost_before"] + 1e-6
    lo, hi = fb["framed"].cond[:, 0], fb["framed"].cond[:, 1]
    np.testing.assert_allclose((hi - lo).numpy(), 2 * 2.9671, atol=1e-5)
    np.testing.assert_allclose(
        lo.numpy(), (-2.9671 - batch["start"][:, 0]).float().numpy(), atol=1e-5
    )


def test_context_ot_stays_inside_each_task():
    # x1 of task b after the coupling must still be one of task b's experts (canonical frame)
    from bflightning.twins import joint

    batch = _tiny_batch()
    m = _arm_flow(ema_decay=0.0)
    fb = m.flow_batch(batch, generator=torch.Generator().manual_seed(0))
    x1 = fb["xt"] + (1 - fb["t"])[..., None, None] * fb["ut"]
    experts = joint.canonicalize(batch["x1_world"], batch["start"]).float()
    B, M = x1.shape[:2]
    for b in range(B):
        dist = torch.cdist(x1[b].reshape(M, -1), experts[b].reshape(M, -1))
        assert torch.all(dist.min(dim=1).values < 1e-4)


def _flow(net):
    return FlowPlanner(JointSpace(), net, FlowSettings(sigma=0.3, steps=3))


def test_joint_flow_planner_ends_exactly_and_shapes():
    net = _random_net(True).double()
    batch = _tiny_batch()
    B = batch["start"].shape[0]
    eps = torch.randn(B, 3, 64, 7, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    p = _flow(net)
    x = p.plan(batch["start"], batch["goal"], None, eps, maps=batch["map_canon"])
    assert x.shape == (B, 3, 64, 7) and x.dtype == torch.float64
    np.testing.assert_allclose(
        x[:, :, 0].numpy(), batch["start"][:, None].expand(B, 3, 7).numpy(), atol=1e-12
    )
    np.testing.assert_allclose(
        x[:, :, -1].numpy(), batch["goal"][:, None].expand(B, 3, 7).numpy(), atol=1e-12
    )
    xc = p.space.to_net(x, p.task(batch["start"], batch["goal"]))
    assert torch.all(xc[:, :, 0, 0] == 0)


def test_bad_input_is_one_line_valueerror():
    net = _random_net(True)
    m = torch.zeros(1, 4, 32, 32)
    with pytest.raises(ValueError, match="shape \\(B, 7\\)"):
        _flow(net).space.task(torch.zeros(1, 6), torch.zeros(1, 6), maps=m)
    with pytest.raises(ValueError, match="map_canon must have shape"):
        net.encode_map(torch.zeros(1, 3, 32, 32))
    with pytest.raises(ValueError, match="limits_canon"):
        net.field(
            torch.zeros(1, 2, 64, 7), 0.5, torch.zeros(1, 7), torch.zeros(1, 7), torch.zeros(1, 32)
        )
    with pytest.raises(ValueError, match="ot must be"):
        _arm_flow(ot="nope")  # global OT is allowed on every space now


def test_planner_checkpoint_round_trip(tmp_path):
    m = _arm_flow(condition_on_limits=True, ema_decay=0.0)
    path = planners.save(m.planner(), tmp_path / "p.pt")
    loaded = planners.load(path)
    assert loaded.settings == m.planner().settings and loaded.space == m.planner().space
    batch = _tiny_batch()
    B = batch["start"].shape[0]
    eps = torch.randn(B, 2, 64, 7, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    a = m.planner().plan(batch["start"], batch["goal"], None, eps, maps=batch["map_canon"])
    b = loaded.plan(batch["start"], batch["goal"], None, eps, maps=batch["map_canon"])
    np.testing.assert_array_equal(a.numpy(), b.numpy())
    with pytest.raises(ValueError, match="not found"):
        planners.load(tmp_path / "missing.pt")


# -- configs through LightningCLI in subclass mode ----------------------------------------------
@pytest.mark.parametrize("name", ["franka.yaml", "franka-small.yaml", "franka-tiny.yaml",
                                  "xarm6.yaml"])
def test_config_validates_with_print_config(name, capsys):
    assert run_cli(["--config", str(ROOT / "configs" / name), "--print_config"]) is None
    out = capsys.readouterr().out
    assert "bflightning.training.FlowMatchingModule" in out
    assert "bflightning.training.JointSpace" in out


def test_tiny_config_fast_dev_run(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    cli = run_cli(["--config",
            "configs/franka-tiny.yaml",
            "--trainer.fast_dev_run=true",
            f"--trainer.default_root_dir={tmp_path}",
            f"--trainer.logger.init_args.save_dir={tmp_path}",
            "--model.init_args.space.init_args.condition_on_limits=true",
        ]
    )
    metrics = cli.trainer.callback_metrics
    assert torch.isfinite(metrics["train/loss"])
    for k in ("val/train/valid_rate", "val/unseen/valid_rate"):
        assert 0.0 <= float(metrics[k]) <= 1.0
    assert isinstance(cli.model, FlowMatchingModule) and cli.model.space.condition_on_limits
    # the planner file records which tasks the run held out (evaluation's in-dist set)
    (path,) = tmp_path.rglob("franka-planner.pt")
    rec = torch.load(path, weights_only=True)["info"]["validation"]
    dm = cli.datamodule
    assert rec["val_train_task_ids"] == dm.data.task_id[dm.val_train_idx].tolist()
    assert rec["seed"] == dm.seed and rec["dataset_heldout"] is False


def test_export_from_lightning_checkpoint_dict(tmp_path):
    m = _arm_flow(ema_decay=0.9)
    with torch.no_grad():
        for p in m.net_ema.parameters():
            p.add_(0.01)  # EMA weights differ from the raw ones: the export must take the EMA
    raw = {
        "hyper_parameters": {**dict(m.hparams), "_instantiator": "lightning.pytorch.cli"},
        "state_dict": m.state_dict(),
        "global_step": 7,
        "planner": planners.spec(m.planner()),  # what bf fit's checkpoints carry
    }
    torch.save(raw, tmp_path / "last.ckpt")
    out = planners.export(tmp_path / "last.ckpt", tmp_path / "p.pt", half=False)
    net = planners.load(out).net
    for (k, a), b in zip(net.state_dict().items(), m.net_ema.state_dict().values(), strict=True):
        assert torch.equal(a, b.float()), k
    assert torch.load(out, weights_only=True)["info"]["global_step"] == 7


def test_shipped_small_checkpoint_loads_and_is_equivariant():
    p = planners.load(ROOT / "fixtures" / "checkpoints" / "franka-small.pt")
    net = p.net
    assert net.condition_on_limits and net.n_waypoints == 64
    assert p.space.map_resolution == net.map_resolution == 32
    np.testing.assert_allclose([p.space.lower[0], p.space.upper[0]], [-2.9671, 2.9671])
    r = check(p, sigma=p.settings.sigma, steps=p.settings.steps)
    assert r.passed, r


# -- reflow on the arm (the same FlowMatchingModule code path as in 2D) -------------------------
def test_reflow_pairs_on_the_arm_are_the_teachers_plans(tmp_path):
    from bflightning import planners
    from bflightning.planners.flow import prior_from_noise

    t_file = planners.save(_arm_flow(seed=3).planner().with_settings(omega=1.5),
                           tmp_path / "arm-teacher.pt")
    m = _arm_flow(teacher=str(t_file), teacher_steps=3, init_from=str(t_file), p_drop=0.0,
                  distill_steps=2)
    batch = _tiny_batch(M=2)
    fb = m.flow_batch(batch, torch.Generator().manual_seed(5))
    B, M, N, d = batch["x1_world"].shape
    eps = torch.randn(B, M, N, d, generator=torch.Generator().manual_seed(5))
    want = planners.load(t_file).plan(batch["start"], batch["goal"], None, eps, 3,
                                      maps=batch["maps"])
    framed = m.space.frame(want, batch["start"], batch["goal"])
    torch.testing.assert_close(fb["framed"].x1, framed.x1.float(), rtol=0, atol=0)
    x0 = prior_from_noise("bridge", framed.start, framed.goal, eps.double(), 0.3)
    torch.testing.assert_close(fb["x0"], x0.float(), rtol=0, atol=1e-6)
    out = m.loss(batch, torch.Generator().manual_seed(5))
    out["loss"].backward()
    assert torch.isfinite(out["loss"]) and torch.isfinite(out["distill_loss"])
    # the sphere model's hinge reads the batch's scenes, so "clear" pairs exist on the arm too
    import json

    from bflightning.scenes.franka.data import load_dataset

    d = load_dataset(TINY)
    idx = np.flatnonzero(d.split == "train")
    scenes = [json.dumps(d.scenes[int(s)].to_dict(), sort_keys=True) for s in d.scene_index[idx]]
    clear = _arm_flow(teacher=str(t_file), teacher_keep="clear")
    out = clear.loss({**batch, "scenes": scenes}, torch.Generator().manual_seed(5))
    assert torch.isfinite(out["loss"]) and 0.0 <= out["teacher_kept"] <= 1.0


def test_reflow_on_the_arm_refines_the_teachers_plans(tmp_path):
    """teacher_refine / teacher_keep "valid" on the arm: the targets are refine_joint's plans of
    the teacher's, the kept pairs those its sphere model finds free, from the batch's scenes."""
    import json

    from bflightning import planners
    from bflightning.franka.refine import refine_joint
    from bflightning.franka.scene import TabletopScene
    from bflightning.training import PlannerDataModule

    t_file = planners.save(_arm_flow(seed=3).planner(), tmp_path / "arm-teacher.pt")
    m = _arm_flow(teacher=str(t_file), teacher_steps=2, p_drop=0.0, teacher_refine=3,
                  teacher_keep="valid")
    dm = PlannerDataModule(str(TINY), tasks_per_batch=2, trajectories_per_task=2,
                           batches_per_epoch=1, val_train_tasks=1, val_unseen_tasks=1,
                           space=m.space)
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    fb = m.flow_batch(batch, torch.Generator().manual_seed(5))
    B, M, N, d = batch["x1_world"].shape
    eps = torch.randn(B, M, N, d, generator=torch.Generator().manual_seed(5))
    raw = planners.load(t_file).plan(batch["start"], batch["goal"], None, eps, 2,
                                     maps=batch["maps"])
    scenes = [TabletopScene.from_dict(json.loads(s)) for s in batch["scenes"]]
    want = refine_joint(raw, scenes, iterations=3)
    framed = m.space.frame(want.trajectories, batch["start"], batch["goal"])
    torch.testing.assert_close(fb["framed"].x1, framed.x1.float(), rtol=0, atol=0)
    torch.testing.assert_close(fb["keep"], want.sphere_free.float(), rtol=0, atol=0)
    assert float((want.trajectories - raw).abs().max()) > 1e-4  # refinement moved some plans
    out = m.loss(batch, torch.Generator().manual_seed(5))
    assert out["teacher_kept"] == float(fb["keep"].mean())


def test_joint_space_parses_each_scene_item_once(monkeypatch):
    """The arm's scene items (JSON text) are parsed once per distinct text, for refinement and
    validation alike; the parsed scene is the item's scene."""
    import json

    import numpy as np

    from bflightning.franka.scene import TabletopScene, default_scene
    from bflightning.spaces import joint as spaces

    spaces._tabletop_scene.cache_clear()
    calls = []
    real = TabletopScene.from_dict
    monkeypatch.setattr(TabletopScene, "from_dict", lambda d: (calls.append(1), real(d))[1])
    scene = default_scene()
    item = json.dumps(scene.to_dict(), sort_keys=True)
    other = json.dumps(scene.quarter_turned(1).to_dict(), sort_keys=True)
    got = [spaces._tabletop_scene(t) for t in (item, other, item, other, item)]
    assert len(calls) == 2 and got[0] is got[2] is got[4] and got[1] is got[3]
    np.testing.assert_array_equal(got[0].obstacles, scene.obstacles)
    np.testing.assert_array_equal(got[1].obstacles, scene.quarter_turned(1).obstacles)
    spaces._tabletop_scene.cache_clear()
