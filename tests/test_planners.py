"""The planner object (issue 10): typed settings, one loader for every file kind, the version-2
format, bf plan on any checkpoint kind."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from make_modules import build_planar

from bflightning import planners
from bflightning.planners import (
    DiffusionPlanner,
    DiffusionSettings,
    FlowPlanner,
    FlowSettings,
    GuidanceSettings,
)
from bflightning.spaces import JointSpace, PlanarSpace, space_from_dict
from bflightning.training import DiffusionModule, FlowMatchingModule
from bfref.scene import Scene2D

ROOT = Path(__file__).resolve().parents[1]
CKPT = ROOT / "fixtures" / "checkpoints"
SHIPPED = {
    "pointmass2d-small.pt": ("bridgeflow", "flow", "planar"),
    "table2d/bridgeflow.pt": ("bridgeflow", "flow", "planar"),
    "table2d/flowmp.pt": ("flowmp", "flow", "planar"),
    "table2d/mpd.pt": ("mpd", "diffusion", "planar"),
    "franka-small.pt": ("bridgeflow", "flow", "joint"),
    **{f"table2d-recipe/{m}-s{seed}.pt": (m, kind, "planar") for seed in (0, 1)
       for m, kind in (("bridgeflow", "flow"), ("flowmp", "flow"), ("mpd", "diffusion"))},
}
NET2D = dict(base_width=8, map_features=4, map_width=8, cond_dim=16)
DEMO = Scene2D.load(ROOT / "fixtures" / "scenes" / "demo.json")

#: ``hparams`` of the 2D module classes of b70044d (``bflightning.module.BridgeFlowModule``,
#: ``bflightning.diffusion.DiffusionModule``) at their defaults: what their Lightning checkpoints
#: carry, read by ``bflightning.planners.checkpoint.planner_from_hparams``
_B70044D_NET = dict(n_waypoints=64, base_width=32, multipliers=(1, 2, 4), map_mode="both",
                    map_features=16, map_width=32, cond_dim=128,
                    map_channels=("occupancy", "sdf"), map_size=3.0, map_resolution=64,
                    p_drop=0.1, reflect=True, canonicalize=True, lr=1e-3, weight_decay=0.0,
                    warmup_steps=200, lr_schedule="cosine", min_lr_ratio=0.1, ema_decay=0.999,
                    val_candidates=40, val_omega=1.0, val_seed=0)
B70044D_HPARAMS = {
    "BridgeFlowModule": {**_B70044D_NET, "sigma": 0.5, "prior": "bridge", "ot": "context",
                         "pin_endpoints": False, "val_steps": 5, "val_pin_endpoints": True},
    "DiffusionModule": {**_B70044D_NET, "diffusion_steps": 100, "beta_schedule": "cosine",
                        "cost_guidance": True, "collision_weight": 1.0, "smooth_weight": 0.05,
                        "guide_steps": 2, "guide_lr": 0.01, "max_step": 0.02, "val_steps": 15},
}


def _task2d(K=3, seed=0):
    start = torch.tensor([[-0.85, -0.85]], dtype=torch.float64)
    goal = torch.tensor([[0.85, 0.8]], dtype=torch.float64)
    eps = torch.randn(1, K, 64, 2, generator=torch.Generator().manual_seed(seed),
                      dtype=torch.float64)
    return start, goal, eps


# -- settings ------------------------------------------------------------------------------------
@pytest.mark.parametrize("settings", [
    FlowSettings(), FlowSettings(prior="gaussian", omega=None, encode_map_once=False),
    DiffusionSettings(), DiffusionSettings(guidance=None, state_scale=([0.0] * 7, [1.0] * 7)),
])
def test_settings_round_trip_through_plain_types(settings):
    d = settings.to_dict()
    json.dumps(d)  # plain types only
    assert type(settings).from_dict(d) == settings


@pytest.mark.parametrize("cls,d,word", [
    (FlowSettings, {"sigmaa": 0.5}, "sigmaa"),
    (FlowSettings, {"sigma": -1.0}, "sigma"),
    (FlowSettings, {"prior": "laplace"}, "prior"),
    (FlowSettings, {"steps": 0}, "steps"),
    (FlowSettings, {"omega": "default"}, "omega"),
    (FlowSettings, {"pin_endpoints": "yes"}, "pin_endpoints"),
    (DiffusionSettings, {"beta_schedule": "sqrt"}, "beta_schedule"),
    (DiffusionSettings, {"steps": 200}, "exceeds"),
    (DiffusionSettings, {"guidance": {"wieght": 1.0}}, "wieght"),
    (DiffusionSettings, {"state_scale": [[0.0], [-1.0]]}, "state_scale"),
    (GuidanceSettings, {"max_step": 0.0}, "max_step"),
])
def test_bad_settings_are_one_line_errors_naming_the_key(cls, d, word):
    with pytest.raises(ValueError, match=word) as e:
        cls.from_dict(d)
    assert "\n" not in str(e.value)


def test_with_settings_overrides_and_rejects_unknown_keys():
    p = planners.load(CKPT / "pointmass2d-small.pt")
    q = p.with_settings(omega=2.0, sigma=0.3)
    assert (q.settings.omega, q.settings.sigma, p.settings.omega) == (2.0, 0.3, 1.0)
    assert q.net is p.net
    with pytest.raises(ValueError, match="guidance"):
        p.with_settings(guidance=None)


def test_task_spaces_round_trip():
    for space in (PlanarSpace(canonicalize=False), JointSpace(map_resolution=16)):
        assert space_from_dict(json.loads(json.dumps(space.to_dict()))) == space
    with pytest.raises(ValueError, match="kind"):
        space_from_dict({"kind": "hexapod"})


# -- the loader ------------------------------------------------------------------------------------
@pytest.mark.parametrize("rel", sorted(SHIPPED))
def test_every_shipped_checkpoint_loads_as_a_planner(rel):
    p = planners.load(CKPT / rel)
    name, method, kind = SHIPPED[rel]
    assert (p.name, p.method, p.space.kind) == (name, method, kind)
    assert not p.net.training and p.n_waypoints == 64 and p.d == (2 if kind == "planar" else 7)


@pytest.mark.parametrize("rel", sorted(r for r in SHIPPED if r.startswith("table2d-recipe/")))
def test_recipe_table_files_match_their_manifests(rel):
    """docs/results.md's recipe table: each file is what its manifest says (bytes, the recipe's
    network and prior, the equal CPU budget of the table)."""
    import hashlib

    path = CKPT / rel
    manifest = json.loads(path.with_suffix(".manifest.json").read_text())
    assert manifest["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert manifest["dtype_stored"] == "float16" and manifest["info"]["train_cpu_s"] == 1200
    p = planners.load(path)
    assert sum(q.numel() for q in p.net.parameters()) == manifest["parameters"] < 400_000
    assert list(p.space.map_channels) == ["occupancy", "sdf", "sdf_dx", "sdf_dy"]
    if p.name == "bridgeflow":
        assert p.settings.prior_correlation == "walk"


@pytest.mark.parametrize("rel", ["pointmass2d-small.pt", "table2d/mpd.pt", "table2d/flowmp.pt"])
def test_version_2_export_plans_identically(rel, tmp_path):
    """Re-exporting a shipped version-1 file as version 2 (full precision) gives the same plans
    for the same noise, bit for bit."""
    old = planners.load(CKPT / rel)
    new = planners.load(planners.export(CKPT / rel, tmp_path / "v2.pt", half=False))
    assert torch.load(tmp_path / "v2.pt", weights_only=True)["version"] == 2
    assert (new.name, new.settings, new.space) == (old.name, old.settings, old.space)
    start, goal, eps = _task2d()
    a = old.plan(start, goal, [DEMO], eps, 2)
    b = new.plan(start, goal, [DEMO], eps, 2)
    assert torch.equal(a, b)


def test_franka_version_2_export_plans_identically(tmp_path):
    from bflightning.franka.scene import default_scene

    old = planners.load(CKPT / "franka-small.pt")
    new = planners.load(planners.export(CKPT / "franka-small.pt", tmp_path / "v2.pt", half=False))
    assert (new.settings, new.space) == (old.settings, old.space)
    q0 = torch.tensor([[0.7, -0.3, 0.1, -2.2, 0.05, 1.9, 0.8]], dtype=torch.float64)
    q1 = torch.tensor([[-1.2, 0.2, -0.1, -1.8, -0.1, 2.1, 0.3]], dtype=torch.float64)
    eps = torch.randn(1, 2, 64, 7, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    a = old.plan(q0, q1, [default_scene()], eps, 2)
    assert torch.equal(a, new.plan(q0, q1, [default_scene()], eps, 2))
    assert torch.equal(a[0, :, 0], q0.expand(2, 7)) and torch.equal(a[0, :, -1], q1.expand(2, 7))


@pytest.mark.parametrize("make,word", [
    (lambda: {"format": "bridgeflow-planner", "version": 2, "space": {"kind": "planar"},
              "settings": {"method": "flow"}, "state_dict": {}}, "'net'"),
    (lambda: {"format": "bridgeflow-planner", "version": 1, "planner": {"sigma": 0.5},
              "state_dict": {}}, "'net'"),
    (lambda: {"format": "bridgeflow-franka-planner/1", "planner": {}}, "net_kwargs"),
    (lambda: {"format": "bridgeflow-planner", "version": 2, "space": {"kind": "planar"},
              "settings": {"method": "ode"}, "net": {}, "state_dict": {}}, "ode"),
    (lambda: {"format": "bridgeflow-planner", "version": 2, "space": {"kind": "planar"},
              "settings": {"method": "flow", "sigmaa": 1.0}, "net": {}, "state_dict": {}},
     "sigmaa"),
    (lambda: {"format": "bridgeflow-planner", "version": 2, "space": {"kind": "planar"},
              "settings": {"method": "flow"}, "net": {"n_waypoints": 64},
              "state_dict": {"w": torch.zeros(1)}}, "weights do not fit"),
    (lambda: {"pytorch-lightning_version": "2", "state_dict": {}, "hyper_parameters": {"lr": 1}},
     "not a checkpoint of a BridgeFlow planner module"),
    (lambda: [1, 2], "not a BridgeFlow planner checkpoint"),
])
def test_foreign_or_corrupt_files_are_one_line_errors(make, word, tmp_path):
    path = tmp_path / "bad.pt"
    torch.save(make(), path)
    with pytest.raises(ValueError, match=word) as e:
        planners.load(path)
    assert "\n" not in str(e.value) and str(path) in str(e.value)


def test_truncated_file_is_a_one_line_error(tmp_path):
    path = tmp_path / "cut.pt"
    path.write_bytes((CKPT / "pointmass2d-small.pt").read_bytes()[:1000])
    with pytest.raises(ValueError, match="not a readable") as e:
        planners.load(path)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("cls_name", ["BridgeFlowModule", "DiffusionModule"])
def test_lightning_checkpoint_with_and_without_the_planner_entry(cls_name, tmp_path):
    """A .ckpt of the current modules carries the planner spec; one of b70044d (no spec) is read
    from its hyper-parameters: the same planner either way, EMA weights taken."""
    cls = {"BridgeFlowModule": FlowMatchingModule, "DiffusionModule": DiffusionModule}[cls_name]
    m = build_planar(cls, ema_decay=0.9, val_steps=3, **NET2D)
    with torch.no_grad():
        for p in m.net_ema.parameters():
            p.add_(0.01)
    ck = {"pytorch-lightning_version": "2", "hyper_parameters": dict(m.hparams),
          "state_dict": m.state_dict(), "global_step": 5}
    m.on_save_checkpoint(ck)
    torch.save(ck, tmp_path / "new.ckpt")
    del ck["planner"]
    # a b70044d checkpoint: the flat hyper-parameters of the old class instead of the training
    # module's space + settings
    ck["hyper_parameters"] = {**B70044D_HPARAMS[cls_name], "ema_decay": 0.9, "val_steps": 3,
                              **NET2D}
    torch.save(ck, tmp_path / "old.ckpt")
    a, b = planners.load(tmp_path / "new.ckpt"), planners.load(tmp_path / "old.ckpt")
    assert a.settings == b.settings == m.planner().settings and a.space == b.space
    assert a.name == b.name == ("bridgeflow" if cls is FlowMatchingModule else "mpd")
    for x, y in zip(a.net.state_dict().values(), m.net_ema.state_dict().values(), strict=True):
        assert torch.equal(x, y)
    start, goal, eps = _task2d(K=2)
    assert torch.equal(a.plan(start, goal, [DEMO], eps), b.plan(start, goal, [DEMO], eps))


# -- planners -----------------------------------------------------------------------------------
def test_flow_planner_is_equivariant_and_ends_on_the_task():
    from bflightning.twins.scene import transform_scene
    from bfref.se2 import SE2

    net = planners.load(CKPT / "pointmass2d-small.pt", dtype=torch.float64).net
    p = FlowPlanner(PlanarSpace(), net, FlowSettings(steps=3))
    start, goal, eps = _task2d()
    x = p.plan(start, goal, [DEMO], eps)
    np.testing.assert_allclose(x[0, :, 0].numpy(), start.expand(3, 2).numpy(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(x[0, :, -1].numpy(), goal.expand(3, 2).numpy(), rtol=0, atol=1e-12)
    T = SE2.from_angle(0.7, [0.3, -0.2])
    y = p.plan(torch.as_tensor(T.apply(start.numpy())), torch.as_tensor(T.apply(goal.numpy())),
               [transform_scene(DEMO, T)], eps)
    np.testing.assert_allclose(y[0].numpy(), T.apply(x[0].numpy()), rtol=0, atol=1e-9)


def test_plan_rejects_bad_shapes_in_one_line():
    p = planners.load(CKPT / "pointmass2d-small.pt")
    start, goal, eps = _task2d()
    for bad, word in [(eps[..., :1], "eps must have shape"), (eps[:, :, :32], "32 waypoints"),
                      (torch.cat([eps, eps]), "B=1")]:
        with pytest.raises(ValueError, match=word):
            p.plan(start, goal, [DEMO], bad)


def test_diffusion_planner_without_scenes_cannot_guide():
    p = planners.load(CKPT / "table2d" / "mpd.pt")
    assert isinstance(p, DiffusionPlanner)
    start, goal, eps = _task2d()
    maps = p.space.maps([DEMO], *p.task(start, goal).frame[:2])
    with pytest.raises(ValueError, match="scenes"):
        p.plan(start, goal, None, eps, 2, maps=maps)
    x = p.with_settings(guidance=None).plan(start, goal, None, eps, 2, maps=maps)
    assert torch.equal(x, p.with_settings(guidance=None).plan(start, goal, [DEMO], eps, 2))


def test_bf_plan_names_the_method_and_plans_a_diffusion_ckpt(tmp_path, capsys):
    from cli.main import main

    m = build_planar(DiffusionModule, val_steps=3, ema_decay=0.0, **NET2D)
    ck = {"pytorch-lightning_version": "2", "hyper_parameters": dict(m.hparams),
          "state_dict": m.state_dict(), "global_step": 1}
    m.on_save_checkpoint(ck)
    torch.save(ck, tmp_path / "mpd.ckpt")
    args = ["plan", "--scene", str(ROOT / "fixtures" / "scenes" / "demo.json"), "--start",
            "-0.85,-0.85", "--goal", "0.85,0.8", "--out", str(tmp_path), "--candidates", "4"]
    main(args + ["--checkpoint", str(tmp_path / "mpd.ckpt")])
    out = capsys.readouterr().out
    assert out.startswith("MPD (mpd.ckpt) + refine: valid")  # refined by default
    main(args + ["--checkpoint", str(tmp_path / "mpd.ckpt"), "--json"])
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["method"] == "mpd+refine" and res["steps"] == 3 and res["sigma"] is None
    main(args + ["--checkpoint", str(CKPT / "table2d" / "flowmp.pt")])
    assert capsys.readouterr().out.startswith("FlowMP (flowmp.pt) + refine: valid")
    with pytest.raises(SystemExit) as e:
        main(args + ["--checkpoint", str(tmp_path / "mpd.ckpt"), "--sigma", "0.2"])
    assert e.value.code == 2 and "--sigma" in capsys.readouterr().err


def test_metrics_callback_plans_a_world_frame_module():
    """The callback plans with the module's planner, frame included (it used to drop
    ``canonicalize`` and fail on a world-frame module)."""
    from bflightning.training.callbacks import PlanningMetricsCallback

    cb = PlanningMetricsCallback(scenes=[DEMO, DEMO], starts=[[-0.85, -0.85], [0.5, -0.7]],
                                 goals=[[0.85, 0.8], [-0.6, 0.6]], candidates=3, steps=2)
    m = build_planar(FlowMatchingModule, canonicalize=False, **NET2D)
    out = cb.compute(m)
    assert 0.0 <= out["valid_rate"] <= 1.0 and m.planner().space.canonicalize is False
