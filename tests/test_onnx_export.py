"""``bf export`` and the torch-free runtime (issue 32 item 3): the exported graph and its
manifest, plans from it without torch, parity with the torch planner from the same noise, SE(2)
equivariance (``bf check-equivariance --onnx``), and the refusals (the arm, damaged files)."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from tolerances import F32_ONNX_VS_TORCH

from bflightning.evaluation.equivariance import random_tasks
from bflightning.planners import load
from bfref.scene import Scene2D
from cli.main import main

pytest.importorskip("onnxruntime", reason="onnxruntime is not installed: pip install -e '.[onnx]'")
from bflightning.runtime import onnx_planner  # noqa: E402  (after the skip: needs onnxruntime)

ROOT = Path(__file__).resolve().parents[1]
CK2D = ROOT / "fixtures" / "checkpoints" / "pointmass2d-long.pt"
CKARM = ROOT / "fixtures" / "checkpoints" / "franka-long.pt"
DEMO = ROOT / "fixtures" / "scenes" / "demo.json"


def run(args, capsys):
    code = 0
    try:
        main(args)
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("onnx") / "p2d.onnx"
    main(["export", "--checkpoint", str(CK2D), "--out", str(out)])
    return out


@pytest.fixture(scope="module")
def tasks():
    rng = np.random.default_rng(7)
    sc, s, g = random_tasks([Scene2D.load(DEMO)], 3, rng)
    return sc, s, g, rng.standard_normal((3, 8, 64, 2))


def test_the_manifest_names_the_settings_and_both_files(exported):
    m = json.loads(exported.with_suffix(".manifest.json").read_text())
    assert m["format"] == "bridgeflow-onnx/1" and m["opset"] == 17
    assert m["file"] == exported.name
    assert m["sha256"] == hashlib.sha256(exported.read_bytes()).hexdigest()
    assert m["source"] == {"file": CK2D.name,
                           "sha256": hashlib.sha256(CK2D.read_bytes()).hexdigest()}
    s = load(CK2D).settings
    plan = m["plan"]
    assert (plan["steps"], plan["sigma"], plan["omega"], plan["prior"]) == (
        s.steps, s.sigma, s.omega, s.prior)
    assert plan["time_grid"][0] == 0.0 and plan["time_grid"][-1] == 1.0
    assert len(plan["time_grid"]) == s.steps + 1
    assert m["settings"] == s.to_dict()
    onnx = pytest.importorskip("onnx", reason="onnx is not installed: pip install -e '.[onnx]'")
    model = onnx.load(str(exported))
    onnx.checker.check_model(model)
    assert [o.version for o in model.opset_import if o.domain in ("", "ai.onnx")] == [17]
    assert [i.name for i in model.graph.input] == ["x_t", "t", "goal_distance", "map", "omega"]


@pytest.mark.parametrize("steps", [5, 2])
def test_plans_match_the_torch_planner_from_the_same_noise(exported, tasks, steps):
    sc, s, g, eps = tasks
    planner = load(CK2D)
    with torch.no_grad():
        want = planner.plan(torch.from_numpy(s), torch.from_numpy(g), sc,
                            torch.from_numpy(eps), steps).numpy()
    got = onnx_planner.load(exported).plan(s, g, sc, eps, steps)
    np.testing.assert_allclose(got, want, rtol=0, atol=F32_ONNX_VS_TORCH)
    np.testing.assert_array_equal(got[:, :, 0], np.broadcast_to(s[:, None], got[:, :, 0].shape))


def test_the_runtime_plans_with_torch_blocked(exported):
    code = f"""
import sys
sys.modules["torch"] = None  # any import of torch now fails
import numpy as np
from bflightning.runtime import onnx_planner
from bfref.scene import Scene2D
p = onnx_planner.load({str(exported)!r})
eps = np.random.default_rng(0).standard_normal((1, 4, p.n_waypoints, 2))
x = p.plan(np.array([[-1.0, -1.0]]), np.array([[1.0, 0.5]]), [Scene2D.load({str(DEMO)!r})], eps)
assert x.shape == (1, 4, 64, 2) and np.isfinite(x).all()
assert np.array_equal(x[0, :, -1], np.tile([1.0, 0.5], (4, 1)))
assert "torch" not in [m for m in sys.modules if sys.modules[m] is not None]
print("planned", x.shape)
"""
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "planned (1, 4, 64, 2)" in r.stdout


def test_check_equivariance_has_the_onnx_rows(exported, capsys):
    code, out, err = run(["check-equivariance", "--checkpoint", str(CK2D), "--onnx",
                          str(exported), "--no-franka", "--transforms", "3", "--candidates", "2",
                          "--reference-tasks", "0", "--json"], capsys)
    assert code == 0, err
    rows = {(c["name"], c["dtype"]): c for c in json.loads(out)["checks"]}
    for key in (("onnx_plan", "float32"), ("onnx_vs_torch", "float32")):
        assert 0 <= rows[key]["max_error"] <= rows[key]["tolerance"]


def test_the_arm_is_refused_in_one_line(tmp_path, capsys):
    code, out, err = run(["export", "--checkpoint", str(CKARM), "--out",
                          str(tmp_path / "arm.onnx")], capsys)
    assert code == 2 and out == ""
    assert err.startswith("bf: error: ") and err.count("\n") == 1
    assert "joint planner cannot be exported" in err
    assert not (tmp_path / "arm.onnx").exists()


@pytest.mark.parametrize("out, says", [
    ("p.txt", "must end in .onnx"),
    (str(CK2D.with_suffix(".onnx")), "would overwrite the checkpoint's manifest"),
])
def test_bad_outputs_are_refused_before_any_work(out, says, capsys):
    code, _, err = run(["export", "--checkpoint", str(CK2D), "--out", out], capsys)
    assert code == 2 and says in err and err.count("\n") == 1


def test_a_damaged_graph_or_manifest_is_refused(exported, tmp_path):
    bad = tmp_path / "p2d.onnx"
    data = bytearray(exported.read_bytes())
    data[len(data) // 2] ^= 0xFF
    bad.write_bytes(bytes(data))
    (tmp_path / "p2d.manifest.json").write_bytes(
        exported.with_suffix(".manifest.json").read_bytes())
    with pytest.raises(ValueError, match="damaged: its sha256 differs"):
        onnx_planner.load(bad)
    (tmp_path / "p2d.manifest.json").write_text('{"format": "other"}')
    with pytest.raises(ValueError, match="not a bridgeflow-onnx/1 manifest"):
        onnx_planner.load(bad)
    (tmp_path / "p2d.manifest.json").unlink()
    with pytest.raises(ValueError, match="no manifest"):
        onnx_planner.load(bad)


def test_the_exported_convolutions_are_the_networks_in_torch():
    """The graph's ``(1, k)`` 2D convolutions (export_onnx._convs_as_2d) compute the network's
    1D ones bit for bit in torch: the export changes the layout onnxruntime sees, not the field."""
    import copy

    from bflightning.planners.export_onnx import GuidedField, _convs_as_2d

    net = load(CK2D).net
    gen = torch.Generator().manual_seed(0)
    args = (torch.randn(2 * 3, 64, 2, generator=gen), torch.tensor(0.4), torch.rand(2) + 0.5,
            torch.randn(2, 4, 64, 64, generator=gen), torch.tensor(2.0))
    with torch.no_grad():
        want = GuidedField(net)(*args)
        got = GuidedField(_convs_as_2d(copy.deepcopy(net)))(*args)
    torch.testing.assert_close(got, want, rtol=0, atol=0)
