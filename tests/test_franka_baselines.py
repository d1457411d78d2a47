"""FlowMP- and MPD-style Franka baselines (issue 6): world frame, Gaussian prior, DDIM."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from make_modules import build_joint

from bflightning import planners
from bflightning.evaluation import evaluate_planner
from bflightning.nets import FrankaNet
from bflightning.planners import DiffusionPlanner, DiffusionSettings, FlowPlanner, FlowSettings
from bflightning.planners.diffusion import guide
from bflightning.spaces import JointSpace, joint_limit_cost
from bflightning.training import DiffusionModule, FlowMatchingModule, PlannerDataModule
from bflightning.twins import joint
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


def _arm_mpd(**kw) -> DiffusionModule:
    return build_joint(DiffusionModule, **{**ARM_MPD, **SMALL_NET, **kw})


def _maps(scenes, scene_index, starts, canonicalize: bool = True) -> np.ndarray:
    """(T, C, H, W) float32 maps of tasks in the network's frame (the planner space's maps)."""
    return JointSpace(canonicalize=canonicalize).maps(
        [scenes[int(s)] for s in scene_index], starts).numpy()
Q_START = np.array([0.7, -0.3, 0.1, -2.2, 0.05, 1.9, 0.8])
Q_GOAL = np.array([-1.2, 0.2, -0.1, -1.8, -0.1, 2.1, 0.3])
TINY_DATA = [
    "--data.path=fixtures/data/franka-tiny",
    "--data.tasks_per_batch=3",
    "--data.trajectories_per_task=4",
    "--data.val_train_tasks=1",
    "--data.val_unseen_tasks=3",
    "--model.init_args.val_candidates=4",
]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _net() -> FrankaNet:
    net = FrankaNet(dof=7, **SMALL_NET).double()
    with torch.no_grad():
        net.null_embedding.normal_(generator=torch.Generator().manual_seed(0))
    return net.eval()


def _tiny_batch(map_frame: str, M: int = 4):
    from bflightning.scenes.franka.data import load_dataset

    d = load_dataset(TINY)
    idx = np.flatnonzero(d.split == "train")
    canon = map_frame == "canon"
    key = "map_canon" if canon else "map_world"
    return {
        "x1_world": torch.from_numpy(d.trajectories[idx, :M].astype(np.float64)),
        "start": torch.from_numpy(d.starts[idx]),
        "goal": torch.from_numpy(d.goals[idx]),
        key: torch.from_numpy(_maps(d.scenes, d.scene_index[idx], d.starts[idx], canon)),
        "maps": torch.from_numpy(_maps(d.scenes, d.scene_index[idx], d.starts[idx], canon)),
        "task_id": torch.from_numpy(d.task_id[idx]),
    }


def _plan_flow(net, scene, qs, qg, eps, canonicalize):
    m = _maps([scene], np.array([0]), qs[None], canonicalize)
    p = FlowPlanner(JointSpace(canonicalize=canonicalize), net,
                    FlowSettings(prior="gaussian", sigma=0.3, steps=3))
    return p.plan(torch.from_numpy(qs[None]), torch.from_numpy(qg[None]), None, eps,
                  maps=torch.from_numpy(m))


def _plan_ddim(net, scene, qs, qg, eps, canonicalize, guided=True):
    m = _maps([scene], np.array([0]), qs[None], canonicalize)
    # the joint-limit guidance uses the robot's fixed limits: it breaks the symmetry on its own
    # (the x0 clip uses the fixed limits too; the normalisation is symmetric for joint 1)
    mod = _arm_mpd(diffusion_steps=20, canonicalize=canonicalize)
    p = mod.planner(net)
    if not guided:
        p = p.with_settings(guidance=None, clip_x0=False)
    return p.plan(torch.from_numpy(qs[None]), torch.from_numpy(qg[None]), None, eps, 4,
                  maps=torch.from_numpy(m))


# -- frames ------------------------------------------------------------------------------------
def test_world_map_is_the_canonical_map_of_rotation_zero_and_turns_with_the_scene():
    from bflightning.franka.scene import canonical_map, default_scene

    sc = default_scene()
    qs = Q_START.copy()
    w = _maps([sc], np.array([0]), qs[None], False)[0]
    np.testing.assert_array_equal(w, canonical_map(sc, np.zeros(7), resolution=32))
    # the canonical map of a start at q1 differs from the world map (the rotation by -q1)
    assert not np.array_equal(w, _maps([sc], np.array([0]), qs[None])[0])
    # a world map does not depend on the start
    qs2 = joint.shift_q1(torch.from_numpy(qs), 1.0).numpy()
    np.testing.assert_array_equal(w, _maps([sc], np.array([0]), qs2[None], False)[0])


def _plan_ddim_prior(*args):
    return _plan_ddim(*args, guided=False)


@pytest.mark.parametrize("planner", [_plan_flow, _plan_ddim_prior], ids=["flowmp", "mpd-prior"])
def test_world_frame_planners_are_not_q1_shift_equivariant(planner):
    # plan a task, then the same task with the scene turned by a quarter turn and q1 shifted by
    # it (same noise): a canonical planner gives the shifted plan (control), a world one does not
    from bflightning.franka.scene import default_scene

    net, sc, a = _net(), default_scene(), math.pi / 2
    eps = torch.randn(1, 3, net.n_waypoints, 7, generator=torch.Generator().manual_seed(1))
    eps = eps.double()
    qs, qg = Q_START, Q_GOAL
    qs_a = joint.shift_q1(torch.from_numpy(qs), a).numpy()
    qg_a = joint.shift_q1(torch.from_numpy(qg), a).numpy()
    err = {}
    for canonicalize in (True, False):
        x0 = planner(net, sc, qs, qg, eps, canonicalize)
        x1 = planner(net, sc.rotated(a), qs_a, qg_a, eps, canonicalize)
        err[canonicalize] = float((x1 - joint.shift_q1(x0, a)).abs().max())
    assert err[True] < 1e-9, err  # the canonical twin is equivariant: the test can tell
    assert err[False] > 1e-3, err  # the world-frame baseline is not


@pytest.mark.parametrize("planner", [_plan_flow, _plan_ddim], ids=["flowmp", "mpd"])
def test_world_frame_plans_hit_the_endpoints_exactly(planner):
    net = _net()
    eps = torch.randn(1, 4, net.n_waypoints, 7, generator=torch.Generator().manual_seed(2))
    from bflightning.franka.scene import default_scene

    x = planner(net, default_scene(), Q_START, Q_GOAL, eps.double(), False)
    assert x.shape == (1, 4, 64, 7) and x.dtype == torch.float64
    assert torch.equal(x[0, :, 0], torch.from_numpy(Q_START)[None].expand(4, 7))
    assert torch.equal(x[0, :, -1], torch.from_numpy(Q_GOAL)[None].expand(4, 7))


def test_flow_batch_world_frame_gaussian_prior_no_ot():
    batch = _tiny_batch("world")
    m = _arm_flow(prior="gaussian", canonicalize=False, ot="none", ema_decay=0.0)
    fb = m.flow_batch(batch, generator=torch.Generator().manual_seed(3))
    B, M, N, d = batch["x1_world"].shape
    # the network sees the world start and goal, the robot's fixed joint-1 interval
    np.testing.assert_array_equal(fb["framed"].start.numpy(), batch["start"].float().numpy())
    np.testing.assert_array_equal(fb["framed"].goal.numpy(), batch["goal"].float().numpy())
    q1 = (JointSpace().lower[0], JointSpace().upper[0])
    np.testing.assert_allclose(fb["framed"].cond.numpy(), np.tile(q1, (B, 1)), atol=1e-6)
    assert fb["ot_cost_after"] == fb["ot_cost_before"]
    # x0 = eps with the world start and goal in-painted; x1 = the raw (world) experts
    x0 = fb["xt"] - fb["t"][..., None, None] * fb["ut"]
    np.testing.assert_allclose(
        x0[:, :, 0].numpy(), fb["framed"].start[:, None].expand(B, M, d).numpy(), atol=1e-5
    )
    np.testing.assert_allclose(
        x0[:, :, -1].numpy(), fb["framed"].goal[:, None].expand(B, M, d).numpy(), atol=1e-5
    )
    x1 = fb["xt"] + (1 - fb["t"])[..., None, None] * fb["ut"]
    np.testing.assert_allclose(x1.numpy(), batch["x1_world"].float().numpy(), atol=1e-5)
    # interior of x0 is standard normal, not a bridge around the straight line
    assert abs(float(x0[:, :, 1:-1].std()) - 1.0) < 0.1


def test_diffusion_batch_inpaints_world_endpoints():
    batch = _tiny_batch("world")
    m = _arm_mpd(ema_decay=0.0)
    db = m.diffusion_batch(batch, generator=torch.Generator().manual_seed(0))
    B, M = batch["x1_world"].shape[:2]
    # the diffusion state is the joint angles normalised by the limits (each joint in [-1, 1])
    center, half = (torch.tensor(v, dtype=torch.float64) for v in m.state_scale())
    z_start = ((batch["start"] - center) / half).float()
    z_goal = ((batch["goal"] - center) / half).float()
    assert torch.equal(db["xk"][:, :, 0], z_start[:, None].expand(B, M, 7))
    assert torch.equal(db["xk"][:, :, -1], z_goal[:, None].expand(B, M, 7))
    assert float(z_start.abs().max()) <= 1.0
    raw = _arm_mpd(ema_decay=0.0, normalize=False)
    db = raw.diffusion_batch(batch, generator=torch.Generator().manual_seed(0))
    assert torch.equal(db["xk"][:, :, 0], batch["start"].float()[:, None].expand(B, M, 7))
    assert torch.all((db["t"] > 0) & (db["t"] <= 1))
    loss = m.training_step(batch, 0)
    assert torch.isfinite(loss)


def test_joint_limit_guidance_moves_violations_inside_and_keeps_ends():
    from bflightning.franka.robot import load_panda

    lim = load_panda().limits
    lo, hi = torch.tensor(lim.lower), torch.tensor(lim.upper)
    x = torch.linspace(0, 1, 16, dtype=torch.float64)[:, None] * (hi - lo) + lo
    x = x[None, None].clone()
    x[0, 0, 5, 3] = float(hi[3]) + 0.3  # joint 4 past its upper limit
    before = float(joint_limit_cost(x, lo, hi))
    y = guide(x, lambda q: 10.0 * joint_limit_cost(q, lo, hi), guide_steps=5, lr=0.05,
              max_step=0.1)
    assert float(joint_limit_cost(y, lo, hi)) < before
    assert torch.equal(y[..., 0, :], x[..., 0, :]) and torch.equal(y[..., -1, :], x[..., -1, :])
    assert float((y - x).norm(dim=-1).max()) <= 5 * 0.1 + 1e-12  # clipped steps


# -- defaults and bad input --------------------------------------------------------------------
def test_default_module_is_the_canonical_bridge_planner():
    m = _arm_flow()
    assert m.hparams.prior == "bridge" and m.canonicalize is True
    p = m.planner()
    assert (p.method, p.settings.prior, p.space.canonicalize) == ("flow", "bridge", True)
    shipped = planners.load(ROOT / "fixtures" / "checkpoints" / "franka-small.pt")
    assert (shipped.method, shipped.settings.prior, shipped.space.canonicalize) == (
        "flow",
        "bridge",
        True,
    )


def test_bad_input_is_one_line_valueerror():
    cases = [
        (lambda: _arm_flow(prior="laplace"), "prior"),
        (lambda: _arm_flow(canonicalize="yes"), "canonicalize"),
        (lambda: build_joint(PlannerDataModule, canonicalize="polar"), "canonicalize"),
        (lambda: _arm_mpd(beta_schedule="sqrt"), "beta_schedule"),
        (lambda: _arm_mpd(val_steps=200, diffusion_steps=100), "val_steps"),
    ]
    for fn, word in cases:
        with pytest.raises(ValueError, match=word) as e:
            fn()
        assert "\n" not in str(e.value)


# -- configs: fast_dev_run, export, evaluation -------------------------------------------------
@pytest.mark.parametrize(
    "name,cls,method",
    [
        ("franka-flowmp.yaml", FlowMatchingModule, "flow"),
        ("franka-mpd.yaml", DiffusionModule, "diffusion"),
    ],
)
def test_baseline_config_fast_dev_run_exports_and_evaluates(
    name, cls, method, tmp_path, monkeypatch
):
    monkeypatch.chdir(ROOT)
    cli = run_cli(["--config",
            f"configs/baselines/{name}",
            "--trainer.fast_dev_run=true",
            f"--trainer.default_root_dir={tmp_path}",
            f"--trainer.logger.init_args.save_dir={tmp_path}",
            *TINY_DATA,
        ]
    )
    assert type(cli.model) is cls and cli.model.canonicalize is False
    metrics = cli.trainer.callback_metrics
    assert torch.isfinite(metrics["train/loss"])
    for k in ("val/train/valid_rate", "val/unseen/valid_rate"):
        assert 0.0 <= float(metrics[k]) <= 1.0
    (ck,) = tmp_path.rglob("franka-planner.pt")
    raw = torch.load(ck, weights_only=True)
    assert raw["settings"]["method"] == method and raw["space"]["canonicalize"] is False
    rows = evaluate_planner(ck, TINY, tasks_per_pair=1, candidates=2, pairs=["AB", "BC"], steps=2)
    assert [r["pair"] for r in rows] == ["AB", "BC"]
    for r in rows:
        assert 0.0 <= r["valid_rate"] <= 1.0 and r["time_s"] > 0


def test_diffusion_module_round_trips_through_a_lightning_checkpoint(tmp_path):
    m = _arm_mpd(ema_decay=0.9, cost_guidance=False)
    assert "sigma" not in m.hparams and "prior" not in m.hparams
    raw = {"hyper_parameters": dict(m.hparams), "state_dict": m.state_dict(), "global_step": 3,
           "planner": planners.spec(m.planner())}  # what bf fit's checkpoints carry
    torch.save(raw, tmp_path / "last.ckpt")
    out = planners.export(tmp_path / "last.ckpt", tmp_path / "p.pt")
    p = planners.load(out)
    assert p.method == "diffusion" and p.settings.guidance is None and p.settings.steps == 15
    assert p.name == "mpd-prior" and p.settings == m.planner().settings


def test_table_task_sets_and_summary_on_the_tiny_fixture(tmp_path):
    from bflightning.evaluation.franka import evaluate_table, markdown, task_sets
    from bflightning.scenes.franka.data import load_dataset

    d = load_dataset(TINY)
    sets = task_sets(TINY, val_train_tasks=1, seed=0)
    dm = build_joint(PlannerDataModule, path=str(TINY), val_train_tasks=1, val_unseen_tasks=0,
                     seed=0)
    dm.setup()
    assert sets["in-dist"] == dm.val_train_idx.tolist()  # the tasks the DataModule held out
    assert all(d.split[i] == "eval" for i in sets["unseen"]) and len(sets["unseen"]) == 3
    ck = ROOT / "fixtures" / "checkpoints" / "franka-small.pt"
    small = {"in-dist": sets["in-dist"], "unseen": sets["unseen"][:1]}
    table = evaluate_table(
        [("bf", ck, [2])], TINY, candidates=2, n_boot=50, sets=small, out=tmp_path
    )
    assert [(r["set"], r["tasks"]) for r in table] == [("in-dist", 1), ("unseen", 1)]
    for r in table:
        lo, hi = r["valid_rate_ci"]
        assert lo <= r["valid_rate"] <= hi and r["time_ms_median"] > 0
    assert (tmp_path / "bf-s2.json").exists() and "| bf | 2 |" in markdown(table)


def test_ddim_x0_clip_keeps_a_random_network_inside_the_joint_limits():
    from bflightning.franka.robot import load_panda
    from bflightning.franka.scene import default_scene

    lim = load_panda().limits
    net = _net()
    eps = torch.randn(1, 4, net.n_waypoints, 7, generator=torch.Generator().manual_seed(4)).double()
    m = torch.from_numpy(_maps([default_scene()], np.array([0]), Q_START[None], False))
    q = torch.from_numpy(Q_START[None]), torch.from_numpy(Q_GOAL[None])

    def ddim(clip):
        st = DiffusionSettings(diffusion_steps=20, steps=4, guidance=None, clip_x0=clip,
                               skip_last_step=True)
        return DiffusionPlanner(JointSpace(canonicalize=False), net, st).plan(*q, None, eps, maps=m)

    free, x = ddim(False), ddim(True)
    lo, hi = torch.tensor(lim.lower), torch.tensor(lim.upper)
    assert not bool(((free >= lo) & (free <= hi)).all())  # unclipped: a random net leaves them
    assert bool(((x >= lo) & (x <= hi)).all())
    assert torch.equal(x[0, :, 0], q[0].expand(4, 7)) and torch.equal(
        x[0, :, -1], q[1].expand(4, 7)
    )
