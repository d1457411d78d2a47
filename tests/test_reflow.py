"""Reflow and fine-tuning in FlowMatchingModule (issue 11, the 2-step lever): ``teacher=`` trains
on a flow planner's own plans paired with the prior samples they started from, ``init_from=``
starts the network from a planner file's weights."""

from pathlib import Path

import pytest
import torch
from make_modules import build_planar, tiny_planar_data

from bflightning import planners
from bflightning.planners.flow import prior_from_noise
from bflightning.training import DiffusionModule, FlowMatchingModule

ROOT = Path(__file__).resolve().parents[1]
NET = dict(base_width=8, map_features=4, map_width=8, cond_dim=16)


@pytest.fixture(scope="module")
def batch():
    dm = tiny_planar_data(tasks_per_batch=4, trajectories_per_task=3, batches_per_epoch=2,
                          val_train_tasks=2, val_unseen_tasks=2)
    return next(iter(dm.train_dataloader()))


@pytest.fixture(scope="module")
def teacher(tmp_path_factory):
    """A small planar flow planner guided at omega 2 on the 0.65 time grid (weights of seed 4)."""
    m = build_planar(FlowMatchingModule, seed=4, prior_correlation="walk", **NET)
    p = m.planner().with_settings(omega=2.0, time_power=0.65)
    return planners.save(p, tmp_path_factory.mktemp("teacher") / "teacher.pt")


def _gen(seed):
    return torch.Generator().manual_seed(seed)


def _student(teacher, **kw):
    return build_planar(FlowMatchingModule, teacher=str(teacher),
                        **{**NET, "prior_correlation": "walk", "p_drop": 0.0, **kw})


def test_init_from_starts_from_the_files_weights(teacher):
    m = build_planar(FlowMatchingModule, seed=9, init_from=str(teacher), **NET)
    ref = planners.load(teacher).net.state_dict()
    fresh = build_planar(FlowMatchingModule, seed=9, **NET).net.state_dict()
    for k, v in m.net.state_dict().items():
        assert torch.equal(v, ref[k]), k
        assert torch.equal(m.net_ema.state_dict()[k], ref[k]), k
    assert any(not torch.equal(fresh[k], ref[k]) for k in ref)  # seed 9 alone differs


def test_init_from_refuses_another_shape(teacher):
    with pytest.raises(ValueError, match=r"init_from .*teacher.pt: its network shape") as e:
        build_planar(FlowMatchingModule, init_from=str(teacher), **{**NET, "base_width": 16})
    assert "\n" not in str(e.value)


def test_pairs_are_the_teachers_plans_of_their_own_prior_samples(teacher, batch):
    m = _student(teacher, reflect=False)
    fb = m.flow_batch(batch, _gen(3))
    B, M, N, d = batch["x1_world"].shape
    eps = torch.randn(B, M, N, d, generator=_gen(3))  # the first draw of the batch
    t = planners.load(teacher)
    want = t.plan(batch["start"], batch["goal"], None, eps, 5, maps=batch["maps"])
    framed = m.space.frame(want, batch["start"], batch["goal"])
    x0 = prior_from_noise("bridge", framed.start, framed.goal, eps.double(), 0.5, "walk")
    torch.testing.assert_close(fb["framed"].x1, framed.x1.float(), rtol=0, atol=0)
    torch.testing.assert_close(fb["ut"], (framed.x1.float() - x0.float()), rtol=0, atol=1e-6)
    # the plan is the teacher's own setting: omega 2 on the 0.65 grid, not the conditional branch
    plain = t.with_settings(omega=1.0, time_power=1.0).plan(batch["start"], batch["goal"], None,
                                                           eps, 5, maps=batch["maps"])
    assert float((plain - want).abs().max()) > 1e-3
    assert fb["group_size"] == 1.0 and fb["ot_cost_before"] == fb["ot_cost_after"]


def test_the_mirror_acts_on_both_ends_of_each_pair(teacher, batch):
    plain = _student(teacher, reflect=False).flow_batch(batch, _gen(3))
    mirrored = _student(teacher, reflect=True).flow_batch(batch, _gen(3))
    x0p = plain["xt"] - plain["t"][..., None, None] * plain["ut"]
    x1p = plain["framed"].x1
    x1m = mirrored["framed"].x1
    x0m = mirrored["xt"] - mirrored["t"][..., None, None] * mirrored["ut"]
    flipped = 0
    for b in range(x1p.shape[0]):
        same = torch.equal(x1m[b], x1p[b])
        sign = torch.tensor([1.0, -1.0])
        mirror = torch.equal(x1m[b], x1p[b] * sign)
        assert same or mirror, b
        want0 = x0p[b] if same else x0p[b] * sign
        torch.testing.assert_close(x0m[b], want0, rtol=0, atol=1e-5)
        flipped += int(mirror and not same)
    assert 0 < flipped < x1p.shape[0]  # this draw mirrors some tasks and keeps others


def test_reflow_loss_trains_and_keeps_the_teacher_out_of_the_checkpoint(teacher, batch):
    m = _student(teacher, init_from=str(teacher))
    out = m.loss(batch, _gen(1))
    out["loss"].backward()
    assert torch.isfinite(out["loss"]) and out["loss"].item() > 0
    assert all(p.grad is not None for p in m.net.parameters() if p.requires_grad)
    assert all(k.startswith(("net.", "net_ema.")) for k in m.state_dict())
    # the student plans at its own settings: omega 1, no null branch
    assert m.planner().settings.omega == 1.0


@pytest.mark.parametrize("kw, msg", [
    (dict(prior_correlation="independent"), r"teacher .*its prior .* differs"),
    (dict(sigma=0.3), r"teacher .*its prior .* differs"),
    (dict(reflect=False, map_channels=("occupancy",)), r"teacher .*its task space"),
    (dict(teacher_steps=0), r"teacher_steps must be >= 1"),
])
def test_a_mismatched_teacher_is_one_line(teacher, kw, msg):
    with pytest.raises(ValueError, match=msg) as e:
        _student(teacher, **kw)
    assert "\n" not in str(e.value)


def test_a_missing_or_diffusion_teacher_is_one_line(tmp_path, teacher):
    with pytest.raises(ValueError, match="checkpoint not found"):
        _student(tmp_path / "nope.pt")
    diff = planners.save(build_planar(DiffusionModule, **NET).planner(), tmp_path / "mpd.pt")
    with pytest.raises(ValueError, match="is a diffusion planner; reflow needs a flow planner"):
        _student(diff)


def test_reflow_config_trains_from_the_shipped_planner(tmp_path, monkeypatch):
    """configs/pointmass2d-reflow.yaml through ``bf fit``'s LightningCLI, one batch on the tiny
    fixture: the student starts from the shipped planner and plans at omega 1."""
    from cli.commands.fit import run_cli

    monkeypatch.chdir(ROOT)
    cli = run_cli(["--config", "configs/pointmass2d-reflow.yaml", "--trainer.fast_dev_run=true",
                   "--data.path", "fixtures/data/pointmass2d-tiny",
                   "--data.tasks_per_batch", "2", "--data.val_train_tasks", "1",
                   "--data.val_unseen_tasks", "1", "--model.init_args.val_candidates", "2",
                   f"--trainer.default_root_dir={tmp_path}",
                   f"--trainer.logger.init_args.save_dir={tmp_path}"])
    assert torch.isfinite(cli.trainer.callback_metrics["train/loss"])
    m = cli.model
    assert m.hparams.teacher == m.hparams.init_from == "fixtures/checkpoints/pointmass2d-long.pt"
    assert m.hparams.p_drop == 0.0 and m.planner().settings.omega == 1.0
    assert m.teacher_planner().settings.omega_at(5) == 2.0


def test_distill_term_is_the_students_own_two_step_plan_against_the_teachers(teacher, batch):
    m = _student(teacher, distill_steps=2, distill_weight=0.5)
    out = m.loss(batch, _gen(2))
    fb = m.flow_batch(batch, _gen(2))
    x0, framed = fb["x0"], fb["framed"]
    B, M = x0.shape[:2]
    keep = torch.zeros(B, dtype=torch.bool)
    with torch.no_grad():
        x = x0
        for t in (0.0, 0.5):
            v = m.space.field(m.net, x, torch.full((B, M), t), framed, fb["maps"], keep)
            x = x + 0.5 * v
        want = torch.mean((x - framed.x1) ** 2)
    torch.testing.assert_close(out["distill_loss"], want, rtol=1e-6, atol=0)
    torch.testing.assert_close(out["loss"], out["flow_loss"] + 0.5 * want, rtol=1e-6, atol=0)
    out["loss"].backward()
    assert all(torch.isfinite(p.grad).all() for p in m.net.parameters() if p.grad is not None)
    with pytest.raises(ValueError, match="distill_steps > 0 needs a teacher"):
        build_planar(FlowMatchingModule, distill_steps=2, **NET)
    with pytest.raises(ValueError, match="distill_steps must be >= 0"):
        _student(teacher, distill_steps=-1)


class _ExpertsAndALine:
    """A stand-in teacher: plans the batch's experts, except the straight line from start to goal
    for the last of each task."""

    def __init__(self, batch):
        self.batch = batch

    def plan(self, start, goal, scenes, eps, steps, *, maps=None):
        x = self.batch["x1_world"].clone()
        g = torch.linspace(0, 1, x.shape[2], dtype=x.dtype)[:, None]
        x[:, -1] = start[:, None] * (1 - g) + goal[:, None] * g
        return x


def test_teacher_keep_clear_trains_on_the_clear_pairs_only(teacher, batch):
    m = _student(teacher, teacher_keep="clear")

    m.teacher_planner = lambda: _ExpertsAndALine(batch)  # the line is blocked here
    fb = m.flow_batch(batch, _gen(3))
    hinge = m.space.collision_loss(fb["framed"].x1, fb["framed"], fb["maps"], clearance=0.0)
    torch.testing.assert_close(fb["keep"], (hinge == 0).float(), rtol=0, atol=0)
    assert fb["keep"][:, :-1].all() and not fb["keep"][:, -1].any()  # the line is blocked
    out = m.loss(batch, _gen(3))
    v = m.space.field(m.net, fb["xt"], fb["t"], fb["framed"], fb["maps"], fb["null_mask"])
    per = ((v - fb["ut"]) ** 2).mean((-2, -1))
    want = (per * fb["keep"]).sum() / fb["keep"].sum()
    torch.testing.assert_close(out["flow_loss"], want, rtol=1e-6, atol=0)
    assert out["teacher_kept"] == float(fb["keep"].mean())
    assert _student(teacher).flow_batch(batch, _gen(3))["keep"] is None
    with pytest.raises(ValueError, match="teacher_keep must be one of"):
        _student(teacher, teacher_keep="nope")


def test_training_batches_carry_their_tasks_scenes():
    dm = tiny_planar_data(tasks_per_batch=4, trajectories_per_task=3, batches_per_epoch=2,
                          val_train_tasks=2, val_unseen_tasks=2)
    d, batch = dm.data, next(iter(dm.train_dataloader()))
    assert len(batch["scenes"]) == batch["start"].shape[0]
    for i, scene in enumerate(batch["scenes"]):
        task = next(k for k in range(len(d.starts))
                    if int(d.task_id[k]) == int(batch["task_id"][i]))
        assert scene is d.scenes[int(d.scene_index[task])]


def test_teacher_refine_trains_on_the_refined_plans(teacher, batch):
    from bflightning.twins.refine import refine

    m = _student(teacher, reflect=False, teacher_refine=7)
    fb = m.flow_batch(batch, _gen(3))
    B, M, N, d = batch["x1_world"].shape
    eps = torch.randn(B, M, N, d, generator=_gen(3))
    raw = planners.load(teacher).plan(batch["start"], batch["goal"], None, eps, 5,
                                      maps=batch["maps"])
    want = refine(raw.double(), batch["scenes"], iterations=7)
    framed = m.space.frame(want.trajectories, batch["start"], batch["goal"])
    torch.testing.assert_close(fb["framed"].x1, framed.x1.float(), rtol=0, atol=0)
    assert float((want.trajectories - raw).abs().max()) > 1e-4  # refinement moved some plans
    assert fb["keep"] is None  # teacher_keep "all"
    kept = _student(teacher, reflect=False, teacher_refine=7, teacher_keep="valid")
    fk = kept.flow_batch(batch, _gen(3))
    torch.testing.assert_close(fk["keep"], want.valid.float(), rtol=0, atol=0)
    torch.testing.assert_close(fk["framed"].x1, fb["framed"].x1, rtol=0, atol=0)


def test_teacher_keep_valid_is_the_exact_check_of_the_plans(teacher, batch):
    import numpy as np

    from bfref import metrics

    m = _student(teacher, teacher_keep="valid")

    m.teacher_planner = lambda: _ExpertsAndALine(batch)
    fb = m.flow_batch(batch, _gen(3))
    x = _ExpertsAndALine(batch).plan(batch["start"], batch["goal"], None, None, 5)
    want = [[bool(metrics.evaluate(x[b, k:k + 1].numpy(), batch["scenes"][b],
                                   start=batch["start"][b].numpy(),
                                   goal=batch["goal"][b].numpy()).valid_rate == 1.0)
             for k in range(x.shape[1])] for b in range(x.shape[0])]
    np.testing.assert_array_equal(fb["keep"].numpy(), np.array(want, dtype=np.float32))
    assert 0 < fb["keep"].sum() < fb["keep"].numel()
    out = m.loss(batch, _gen(3))
    assert out["teacher_kept"] == float(fb["keep"].mean())
    no_scenes = {k: v for k, v in batch.items() if k != "scenes"}
    with pytest.raises(ValueError, match="need the batch's scenes"):
        m.flow_batch(no_scenes, _gen(3))


@pytest.mark.parametrize("kw, msg", [
    (dict(teacher_refine=-1), r"teacher_refine must be >= 0"),
    (dict(val_time_power=0.0), r"val_time_power must be a finite number > 0"),
])
def test_bad_refine_options_are_one_line(teacher, kw, msg):
    with pytest.raises(ValueError, match=msg) as e:
        _student(teacher, **kw)
    assert "\n" not in str(e.value)


def test_refine_and_keep_need_a_teacher():
    for kw in (dict(teacher_refine=5), dict(teacher_keep="valid")):
        with pytest.raises(ValueError, match="need a teacher"):
            build_planar(FlowMatchingModule, **NET, **kw)


def test_val_time_power_sets_the_grid_of_plans_and_of_the_distill_term(teacher, batch):
    m = _student(teacher, distill_steps=2, val_time_power=0.5)
    assert m.planner().settings.time_power == 0.5
    fb = m.flow_batch(batch, _gen(2))
    x0, framed = fb["x0"], fb["framed"]
    B, M = x0.shape[:2]
    keep = torch.zeros(B, dtype=torch.bool)
    with torch.no_grad():
        x = x0
        for t, dt in ((0.0, 0.5 ** 0.5), (0.5 ** 0.5, 1 - 0.5 ** 0.5)):
            v = m.space.field(m.net, x, torch.full((B, M), t), framed, fb["maps"], keep)
            x = x + dt * v
        want = torch.mean((x - framed.x1) ** 2)
    torch.testing.assert_close(m.loss(batch, _gen(2))["distill_loss"], want, rtol=1e-5, atol=0)
    assert build_planar(FlowMatchingModule, **NET).planner().settings.time_power == 1.0


# -- the shipped reflow planner (fixtures/checkpoints/pointmass2d-reflow.pt) ----------------------
REFLOW_FILE = ROOT / "fixtures" / "checkpoints" / "pointmass2d-reflow.pt"
#: measured on this file, 2026-12-20, on the README's demo task (40 candidates): valid as sampled
#: at 5 steps (omega 1.5) and at 2 steps (omega 1), and after bf plan's default refinement
DEMO_RAW5, DEMO_RAW2, DEMO_REFINED5 = 35, 22, 40


def test_shipped_reflow_planner_manifest_and_settings():
    import hashlib
    import json

    manifest = json.loads(REFLOW_FILE.with_suffix(".manifest.json").read_text())
    assert manifest["sha256"] == hashlib.sha256(REFLOW_FILE.read_bytes()).hexdigest()
    assert manifest["dtype_stored"] == "float16"
    info = manifest["info"]
    assert info["config"] == "configs/pointmass2d-reflow.yaml" and info["weights"] == "net_ema"
    assert "pointmass2d-long.pt" in info["teacher"]
    p = planners.load(REFLOW_FILE)
    s = p.settings
    assert (s.steps, s.omega, s.time_power, s.step_omega) == (5, 1.5, 0.65, ((2, 1.0),))
    assert s.omega_at(2) == 1.0  # 2 steps: the conditional branch alone, one pass per step
    teacher = planners.load(ROOT / "fixtures" / "checkpoints" / "pointmass2d-long.pt")
    assert p.space == teacher.space and p.net_kwargs == teacher.net_kwargs


def test_shipped_reflow_planner_on_the_readme_demo(tmp_path, capsys):
    import json

    from cli.main import main

    demo = ["--scene", str(ROOT / "fixtures" / "scenes" / "demo.json"), "--start", "-0.85,-0.85",
            "--goal", "0.85,0.8", "--checkpoint", str(REFLOW_FILE), "--json"]
    got = {}
    for steps in (5, 2):
        main(["plan", *demo, "--steps", str(steps), "--out", str(tmp_path / str(steps))])
        got[steps] = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert got[5]["omega"] == 1.5 and got[2]["omega"] == 1.0
    # float32 rounding may flip a border case
    assert got[5]["before_refine"]["n_valid"] >= DEMO_RAW5 - 2
    assert got[2]["before_refine"]["n_valid"] >= DEMO_RAW2 - 2
    assert got[5]["n_valid"] >= DEMO_REFINED5 - 2
