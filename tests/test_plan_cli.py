"""`bf plan --checkpoint`: outputs, ranking, the shipped default, equivariance, bad input."""

import json
from pathlib import Path

import numpy as np
import pytest
from make_modules import build_planar

from bflightning.training import DiffusionModule, FlowMatchingModule
from bfref.scene import Scene2D
from cli.main import main

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "fixtures" / "scenes" / "demo.json"
TASK = ["--start", "-0.85,-0.85", "--goal", "0.85,0.8"]


@pytest.fixture(scope="module")
def planner(tmp_path_factory):
    """A small random-weight planner file (the CLI path does not depend on training)."""
    from bflightning import planners

    path = tmp_path_factory.mktemp("ckpt") / "planner.pt"
    m = build_planar(FlowMatchingModule, base_width=8, map_features=4, map_width=8, cond_dim=16,
               val_steps=2, val_omega=1.5, ema_decay=0.0)
    planners.save(m.planner(), path, info={"note": "random weights, for tests"})
    return path


def _plan(args, out):
    main(["plan", "--scene", str(DEMO), *TASK, "--out", str(out), "--json", "--candidates", "6",
          *args])


def test_checkpoint_plan_writes_ranked_outputs(planner, tmp_path, capsys):
    _plan(["--checkpoint", str(planner)], tmp_path)
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["planner"] == f"checkpoint {planner}"
    assert res["steps"] == 2 and res["omega"] == 1.5 and res["sigma"] == 0.5  # the checkpoint's
    for f in ("candidates.npz", "plan.json", "plan.png"):
        assert (tmp_path / f).stat().st_size > 0
    with np.load(tmp_path / "candidates.npz", allow_pickle=False) as z:
        x, valid = z["trajectories"], z["valid"]
    assert x.shape == (6, 64, 2)
    assert list(valid) == sorted(valid, reverse=True)
    lengths = np.linalg.norm(np.diff(x, axis=1), axis=-1).sum(-1)
    for group in (valid, ~valid):
        assert np.all(np.diff(lengths[group]) >= 0) if group.sum() > 1 else True
    # the PNG is a real image
    assert (tmp_path / "plan.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_options_override_the_checkpoint(planner, tmp_path, capsys):
    _plan(["--checkpoint", str(planner), "--steps", "1", "--omega", "0", "--sigma", "0.2"],
          tmp_path)
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (res["steps"], res["omega"], res["sigma"]) == (1, 0.0, 0.2)


def test_shipped_checkpoint_is_the_default(planner, tmp_path, capsys, monkeypatch):
    import cli.commands.plan as plan_cmd

    monkeypatch.setattr(plan_cmd, "SHIPPED_CHECKPOINT", planner)
    _plan([], tmp_path)
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert last["planner"].startswith("checkpoint")
    monkeypatch.setattr(plan_cmd, "SHIPPED_CHECKPOINT", tmp_path / "absent.pt")
    _plan([], tmp_path)
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert last["planner"].startswith("reference")


def test_plan_is_equivariant_under_a_rigid_motion(planner, tmp_path, capsys):
    theta, shift = 0.7, np.array([0.3, -0.2])
    R = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    moved = Scene2D.load(DEMO).transformed(theta, shift)
    moved.save(tmp_path / "moved.json")
    s, g = np.array([-0.85, -0.85]), np.array([0.85, 0.8])
    s2, g2 = R @ s + shift, R @ g + shift
    _plan(["--checkpoint", str(planner)], tmp_path / "a")
    main(["plan", "--scene", str(tmp_path / "moved.json"),
          "--start", f"{float(s2[0])!r},{float(s2[1])!r}",
          "--goal", f"{float(g2[0])!r},{float(g2[1])!r}", "--out", str(tmp_path / "b"), "--json",
          "--candidates", "6", "--checkpoint", str(planner)])
    capsys.readouterr()
    with (np.load(tmp_path / "a" / "candidates.npz") as a,
          np.load(tmp_path / "b" / "candidates.npz") as b):
        np.testing.assert_allclose(a["trajectories"] @ R.T + shift, b["trajectories"], atol=1e-5)
        assert np.array_equal(a["valid"], b["valid"])


@pytest.mark.parametrize("args, msg", [
    (["--checkpoint", "nope.pt"], "checkpoint not found"),
    (["--checkpoint", str(DEMO)], "is a JSON file (a manifest or a scene?), not a planner file"),
    (["--reference", "--omega", "2"], "--omega needs a trained planner"),
])
def test_bad_input_is_one_line_error(args, msg, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        _plan(args, tmp_path)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert msg in err and len(err.splitlines()) == 1


def test_waypoint_mismatch_and_reference_conflict(planner, tmp_path, capsys):
    for args, msg in [(["--checkpoint", str(planner), "--waypoints", "32"], "does not match"),
                      (["--checkpoint", str(planner), "--reference"], "not both")]:
        with pytest.raises(SystemExit):
            _plan(args, tmp_path)
        assert msg in capsys.readouterr().err


def test_shipped_checkpoint_is_small_self_describing_and_plans(tmp_path, capsys):
    import hashlib

    import torch

    from bflightning.planners import load
    from cli.commands.plan import SHIPPED_CHECKPOINT

    assert SHIPPED_CHECKPOINT.is_file()
    data = SHIPPED_CHECKPOINT.read_bytes()
    assert len(data) <= 10 * 2**20
    manifest = json.loads(SHIPPED_CHECKPOINT.with_suffix(".manifest.json").read_text())
    assert manifest["sha256"] == hashlib.sha256(data).hexdigest()
    raw = torch.load(SHIPPED_CHECKPOINT, weights_only=True)
    # the manifest repeats what the file (format 2) says of itself
    assert all(raw[k] == manifest[k] for k in ("net", "space", "settings", "info"))
    planner = load(SHIPPED_CHECKPOINT)  # no config file needed
    assert planner.net_kwargs == manifest["net"] and planner.name == "bridgeflow"
    assert planner.settings.sigma == manifest["settings"]["sigma"]
    _plan([], tmp_path)  # bf plan uses it by default
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["planner"] == f"checkpoint {SHIPPED_CHECKPOINT}"
    assert res["method"] == "bridgeflow+refine" and res["refine"] == 30  # refined by default
    assert 0.0 <= res["valid_rate"] <= 1.0


@pytest.mark.parametrize("kind", ["mpd", "flowmp"])
def test_baseline_checkpoints_plan_with_their_own_sampler(kind, tmp_path, capsys):
    """A diffusion checkpoint plans by DDIM (not as a flow), a world-frame FlowMP in its frame; both
    end exactly on the task."""
    from bflightning import planners

    net = dict(base_width=8, map_features=4, map_width=8, cond_dim=16, ema_decay=0.0,
               canonicalize=False)
    m = (build_planar(DiffusionModule, val_steps=3, **net) if kind == "mpd"
         else build_planar(FlowMatchingModule, prior="gaussian", ot="none", val_steps=3, **net))
    path = planners.save(m.planner(), tmp_path / f"{kind}.pt")
    _plan(["--checkpoint", str(path)], tmp_path)
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["steps"] == 3 and (res["sigma"] is None) is (kind == "mpd")
    assert res["method"] == f"{kind}+refine"  # refined by default; refinement keeps the ends
    with np.load(tmp_path / "candidates.npz", allow_pickle=False) as z:
        x = z["trajectories"]
    np.testing.assert_allclose(x[:, 0], np.tile([-0.85, -0.85], (6, 1)), rtol=0, atol=1e-12)
    np.testing.assert_allclose(x[:, -1], np.tile([0.85, 0.8], (6, 1)), rtol=0, atol=1e-12)
