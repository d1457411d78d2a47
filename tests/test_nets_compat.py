"""The networks of :mod:`bflightning.nets` are the old ``bflightning/network.py`` and
``bflightning/franka/network.py`` classes, bit for bit: every shipped checkpoint loads strictly,
with the same state_dict keys in the same order (the optimiser state of a Lightning checkpoint
is indexed by that order), the same parameter count, the same seeded random initialisation and
the same field outputs in float32 and float64 as the golden outputs of
fixtures/compat/make_nets_outputs.py, computed by the old code (main b70044d) single-threaded,
up to float rounding (their last bits follow the CPU they run on).
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from bflightning.nets import FrankaNet, MapCode, PlannerNet

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "fixtures" / "compat" / "nets_outputs.npz"
SCRIPT = GOLDEN.with_name("make_nets_outputs.py")
MANIFEST = json.loads(GOLDEN.with_name("nets_outputs.manifest.json").read_text())
NAMES = sorted(MANIFEST["checkpoints"])
CLASSES = {"PlannerNet": PlannerNet, "FrankaNet": FrankaNet}
DTYPES = [torch.float32, torch.float64]
#: shipped checkpoints that b70044d's networks cannot build (silu, sdf-gradient channels), so they
#: have no golden output here; tests/test_default_planner.py pins what the default plans, and
#: tests/test_planners.py what the recipe table's files are, tests/test_reflow.py the reflow file,
#: tests/test_franka_long_planner.py the arm's long run
NEWER_THAN_THE_OLD_CODE = {"fixtures/checkpoints/pointmass2d-long.pt",
                           "fixtures/checkpoints/pointmass2d-reflow.pt",
                           "fixtures/checkpoints/franka-long.pt"} | {
    f"fixtures/checkpoints/table2d-recipe/{m}-s{seed}.pt"
    for m in ("bridgeflow", "flowmp", "mpd") for seed in (0, 1)}


def _assert_rounding_close(got: np.ndarray, want: np.ndarray) -> None:
    """Equal up to float rounding: 16 float32 ulps of the output's scale, in either dtype. The
    golden outputs were computed on another CPU; the last bits of a convolution follow the
    machine's vector kernels (measured on an AMD EPYC: at most 1.2e-6 in float32 and 2.3e-15 in
    float64, on outputs of size up to 4.8). torch's scalar kernels (``ATEN_CPU_CAPABILITY=default``,
    a CPU without AVX2) move the float64 field by up to 1.6e-8 on outputs of size 0.4 (part of
    it is evaluated at float32 precision there), so float64 gets float32's tolerance too; a
    changed layer or weight moves the outputs by orders of magnitude more."""
    assert got.shape == want.shape and got.dtype == want.dtype
    scale = max(1.0, float(np.abs(want).max()))
    np.testing.assert_allclose(got, want, rtol=0, atol=16 * np.finfo(np.float32).eps * scale)


@pytest.fixture(scope="module")
def golden():
    with np.load(GOLDEN, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(autouse=True)
def _one_thread():
    """The golden outputs were computed single-threaded; more threads reorder the reductions
    of the convolutions (differences near 1e-7 in float32, 1e-15 in float64)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _load(name: str) -> torch.nn.Module:
    entry = MANIFEST["checkpoints"][name]
    ck = torch.load(ROOT / entry["file"], map_location="cpu", weights_only=True)
    if entry["class"] == "PlannerNet":
        kw = dict(ck["net"])
    else:
        kw = dict(ck["net_kwargs"])
        kw["multipliers"] = tuple(kw["multipliers"])
        kw["dof"] = 7  # a Panda file (its space names no robot): the space's build_net adds it
    net = CLASSES[entry["class"]](**kw)
    state = {k: v.to(torch.float32) if v.is_floating_point() else v
             for k, v in ck["state_dict"].items()}
    net.load_state_dict(state, strict=True)
    return net.eval()


def _inputs(golden, name: str, dtype) -> dict[str, torch.Tensor]:
    out = {}
    for key in MANIFEST["checkpoints"][name]["shapes"]:
        v = golden[f"{name}__{key}"]
        out[key] = torch.as_tensor(v) if v.dtype == bool else torch.as_tensor(v, dtype=dtype)
    return out


def _field(net, a):
    with torch.no_grad():
        if isinstance(net, FrankaNet):
            return net.field(a["x_canon"], a["t"], a["start_canon"], a["goal_canon"],
                             net.encode_map(a["map_canon"]), a["null_mask"], a["limits_canon"])
        return net.field(a["x_canon"], a["t"], a["goal_distance"], a["map_canon"],
                         a["null_mask"], a["endpoints"])


def test_every_shipped_checkpoint_is_covered():
    shipped = {p.relative_to(ROOT).as_posix() for p in (ROOT / "fixtures").rglob("*.pt")}
    covered = {e["file"] for e in MANIFEST["checkpoints"].values()}
    assert shipped - NEWER_THAN_THE_OLD_CODE == covered


@pytest.mark.parametrize("name", NAMES)
def test_keys_order_and_parameter_count(golden, name):
    net = _load(name)
    assert list(net.state_dict()) == golden[f"{name}__keys"].tolist()
    n_params = sum(p.numel() for p in net.parameters())
    assert n_params == int(golden[f"{name}__parameters"])
    assert n_params == MANIFEST["checkpoints"][name]["parameters"]


@pytest.mark.parametrize("dtype", DTYPES, ids=["float32", "float64"])
@pytest.mark.parametrize("name", NAMES)
def test_field_outputs_match_the_old_code(golden, name, dtype):
    net = _load(name).to(dtype)
    v = _field(net, _inputs(golden, name, dtype))
    assert v.dtype == dtype
    want = golden[f"{name}__out_{str(dtype).split('.')[-1]}"]
    _assert_rounding_close(v.numpy(), want)


PLANAR = [n for n in NAMES if MANIFEST["checkpoints"][n]["class"] == "PlannerNet"]


@pytest.mark.parametrize("name", PLANAR)
def test_planar_map_code_and_gradient_paths_agree(golden, name):
    """The encoded-map path (MapCode), the inference cache and the training path (gradients on)
    give the same field as the golden outputs."""
    net = _load(name).to(torch.float64)
    a = _inputs(golden, name, torch.float64)
    want = golden[f"{name}__out_float64"]
    code = net.encode_map(a["map_canon"])
    assert isinstance(code, MapCode)
    with torch.no_grad():
        v_code = net.field(a["x_canon"], a["t"], a["goal_distance"], code, a["null_mask"],
                           a["endpoints"])
    v_grad = net.field(a["x_canon"], a["t"], a["goal_distance"], a["map_canon"], a["null_mask"],
                       a["endpoints"])
    with torch.no_grad():
        v = _field(net, a)
    # the three paths of this process agree bit for bit; with the old code's outputs, to rounding
    np.testing.assert_array_equal(v_code.numpy(), v.numpy())
    np.testing.assert_array_equal(v_grad.detach().numpy(), v.numpy())
    _assert_rounding_close(v.numpy(), want)


@pytest.mark.parametrize("name", NAMES)
def test_seeded_random_init_unchanged(name):
    """Random-init networks (``bf check-equivariance`` and ``bf bench`` without a checkpoint)
    draw the same weights from the same seed: the modules are created in the old order.

    Compared with the rows of ``nets_init_summary.npz`` (``init_summary`` of the script: per
    tensor three sums and the first values, recorded where the exact checksum equals b70044d's)
    at 4 float32 ulps of each tensor's largest value (sums: of its sum of sizes; sums of
    squares: 8 ulps): the random transforms' vector and scalar kernels differ by at most one
    ulp of the draw's range (1.1e-7 of the largest value measured), while another creation
    order moves a row by its own size."""
    spec = importlib.util.spec_from_file_location("make_nets_outputs", SCRIPT)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    with np.load(script.SUMMARY, allow_pickle=False) as z:
        want = z[name]
    got = script.init_summary(ROOT / MANIFEST["checkpoints"][name]["file"])
    assert got.shape == want.shape
    eps = float(np.finfo(np.float32).eps)
    atol = np.empty_like(want)
    atol[:, 0] = atol[:, 1] = 4 * eps * want[:, 1]  # |sum| and sum |v| move by <= eps sum |v|
    atol[:, 2] = 8 * eps * want[:, 2]
    atol[:, 3:] = 4 * eps * want[:, 3:4]  # max |v| and the values: ulps of the largest value
    bad = np.flatnonzero((np.abs(got - want) > atol).any(1))
    assert not bad.size, f"{bad.size} tensors differ from the old initialisation: rows {bad[:5]}"
