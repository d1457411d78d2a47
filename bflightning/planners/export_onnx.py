"""Export a planner's guided field to ONNX: the network with its map encoder and both branches
of classifier-free guidance (Eq. (6) of docs/method.md) in one graph, and a manifest beside it.

The graph is one Euler step's field, ``v = guided(x_t, t | goal distance, map)``; the prior, the
Euler steps, the frames and the maps stay outside it, in NumPy
(:mod:`bflightning.runtime.onnx_planner` plans with :mod:`bfref` and ``onnxruntime`` only).

Graph (float32, opset :data:`OPSET`)::

    inputs   x_t (B*K, N, d)   canonical waypoints of the K candidates of each of B tasks
             t ()              flow time
             goal_distance (B,)  ||goal - start||, the canonical map window's reference length
             map (B, C, H, W)  the canonical maps (the space's map channels)
             omega ()          the guidance weight of Eq. (6)
    output   v (B*K, N, d)     v_null + omega (v_map - v_null), canonical frame (not end-pinned)

The manifest ``<stem>.manifest.json`` (format :data:`MANIFEST_FORMAT`) names the ONNX file and
its sha256 (``file``, ``sha256``: the convention of the planner files' manifests, so
:func:`bflightning.planners.integrity.check_manifest` reads it too), the source planner file and
its sha256, the planner's settings (steps, sigma, omega, the time grid, the prior), the task
space's map settings and the graph's inputs.

Only canonical planar flow planners whose field is the network's velocity are exported: the
arm's network reads per-waypoint features computed inside each step from the trajectory
(forward kinematics to sphere-scene distances and their joint-space gradient by
``torch.func.grad``, :mod:`bflightning.franka.features`), which this export does not put in the
graph (and :mod:`bfref` has no NumPy twin of); world-frame planners, cost guidance (a torch
collision cost inside the steps), the ``x1`` prediction and average-velocity fields are refused
with one line each.
"""

from __future__ import annotations

import copy
import hashlib
import io
import warnings
from pathlib import Path
from typing import NamedTuple

import torch
from torch import nn

from bflightning.nets.planar import MapCode
from bflightning.planners.base import Planner
from bflightning.twins import sampler

__all__ = ["OPSET", "MANIFEST_FORMAT", "INPUTS", "ExportedField", "GuidedField", "exportable",
           "export_onnx", "manifest_path", "sha256_file"]

#: the ONNX opset of every exported graph (GridSample needs >= 16)
OPSET = 17
#: the manifest's format tag; a runtime refuses any other
MANIFEST_FORMAT = "bridgeflow-onnx/1"
#: the graph's input names, in order, and the output name
INPUTS = ("x_t", "t", "goal_distance", "map", "omega")
OUTPUT = "v"


def sha256_file(path) -> str:
    """The sha256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class ExportedField(NamedTuple):
    """What :func:`export_onnx` returns: the ONNX file's bytes and its manifest."""

    onnx: bytes
    manifest: dict


def manifest_path(out) -> Path:
    """The manifest beside an exported file: ``F.onnx`` -> ``F.manifest.json``."""
    out = Path(out)
    return out.with_suffix(".manifest.json")


class _Conv1dAs2d(nn.Module):
    """A ``Conv1d`` / ``ConvTranspose1d`` as the 2D convolution of a ``(1, k)`` kernel on
    ``(M, C, 1, L)``: the same weights and the same numbers in torch (bit for bit), but
    onnxruntime runs 2D convolutions in its blocked-channel (NCHWc) kernels, which its 1D
    convolutions miss (measured ~1.3x faster for the whole field, benchmarks/bench_onnx.py)."""

    def __init__(self, conv: nn.Module):
        super().__init__()
        transposed = isinstance(conv, nn.ConvTranspose1d)
        cls = nn.ConvTranspose2d if transposed else nn.Conv2d
        if conv.groups != 1 or conv.dilation != (1,) or conv.padding_mode != "zeros" or (
                transposed and conv.output_padding != (0,)):
            raise ValueError("only plain convolutions (groups 1, dilation 1, zero padding) "
                             "are exported")
        self.conv = cls(conv.in_channels, conv.out_channels, (1, conv.kernel_size[0]),
                        stride=(1, conv.stride[0]), padding=(0, conv.padding[0]),
                        bias=conv.bias is not None)
        with torch.no_grad():
            self.conv.weight.copy_(conv.weight[:, :, None, :])
            if conv.bias is not None:
                self.conv.bias.copy_(conv.bias)

    def forward(self, x):
        return self.conv(x.unsqueeze(2)).squeeze(2)


def _convs_as_2d(module: nn.Module) -> nn.Module:
    """``module`` with every ``Conv1d`` / ``ConvTranspose1d`` replaced (in place) by
    :class:`_Conv1dAs2d`."""
    for name, child in module.named_children():
        if isinstance(child, (nn.Conv1d, nn.ConvTranspose1d)):
            setattr(module, name, _Conv1dAs2d(child))
        else:
            _convs_as_2d(child)
    return module


class GuidedField(nn.Module):
    """The guided canonical field of a planar planner network as one module (what is exported).

    Encodes each task's map once per call, evaluates the map and null-map branches in one
    forward of the doubled batch (maps ``[M, M]``, null mask ``[False] * B + [True] * B``, as
    :func:`bflightning.twins.cfg.guided_batch`) and mixes them by Eq. (6).

    Parameters
    ----------
    net : PlannerNet (eval mode, float32)
    """

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, x_t, t, goal_distance, map_canon, omega):
        """``x_t (B*K, N, d), t (), goal_distance (B,), map_canon (B, C, H, W), omega ()`` ->
        ``v (B*K, N, d)``, canonical frame."""
        B = map_canon.shape[0]
        BK, N, d = x_t.shape
        x = x_t.reshape(B, BK // B, N, d)
        code = self.net.encode_map(map_canon)

        def twice(a):
            return None if a is None else torch.cat([a, a])

        code2 = MapCode(twice(code.raw), twice(code.embedding), twice(code.features))
        no = torch.zeros(B, dtype=torch.bool, device=x_t.device)
        v2 = self.net.field(torch.cat([x, x]), t, torch.cat([goal_distance, goal_distance]),
                            code2, torch.cat([no, ~no]))
        v_map, v_null = v2[:B], v2[B:]
        return (v_null + omega * (v_map - v_null)).reshape(BK, N, d)


def exportable(planner: Planner) -> str | None:
    """Why ``planner`` cannot be exported (one line), or None when it can."""
    s, space = planner.settings, planner.space
    if space.kind != "planar":
        return (f"a {space.kind} planner cannot be exported yet: its network reads per-waypoint "
                "features computed from the trajectory inside each step (forward kinematics to "
                "sphere-scene distances and their joint-space gradient by torch.func.grad, "
                "bflightning/franka/features.py), which the ONNX export does not put in the "
                "graph and bfref has no NumPy twin of; only planar planners are exported")
    if planner.method != "flow":
        return f"a {planner.method} planner cannot be exported: only flow planners are"
    if not space.canonicalize:
        return "a world-frame planner (canonicalize=False) cannot be exported: only canonical ones"
    if s.cost_guidance is not None:
        return ("a planner with cost guidance cannot be exported: the guidance's collision cost "
                "runs in torch inside the steps (drop it with settings cost_guidance=None)")
    if s.prediction != "velocity" or s.average_velocity:
        return "only velocity fields are exported (not the x1 prediction nor average velocities)"
    if getattr(planner.net, "waypoint_patch", 0) or getattr(planner.net, "output_modes", 0):
        return "waypoint patches and sine output modes are not exported yet"
    return None


def export_onnx(planner: Planner, file_name: str = "planner.onnx", *,
                source=None) -> ExportedField:
    """The guided field of ``planner`` as an ONNX graph (opset :data:`OPSET`) and its manifest
    (written beside it as :func:`manifest_path`; the caller writes both files).

    Parameters
    ----------
    planner : Planner, a canonical planar flow planner (:func:`exportable`)
    file_name : str, the ONNX file's name, recorded in the manifest (``file``)
    source : path of the planner file it was loaded from, optional (its name and sha256 go
        into the manifest)

    Returns
    -------
    ExportedField ``(onnx: bytes, manifest: dict)``

    Raises
    ------
    ValueError
        one line, for a planner :func:`exportable` refuses.
    """
    why = exportable(planner)
    if why is not None:
        raise ValueError(why)
    net = planner.net
    s, space = planner.settings, planner.space
    C, H = int(net.map_channels), int(net.map_resolution)
    N, d = int(planner.n_waypoints), int(planner.d)
    module = GuidedField(_convs_as_2d(copy.deepcopy(net).float())).eval()
    B, K = 2, 3  # example sizes; both axes are dynamic in the graph
    example = (torch.zeros(B * K, N, d), torch.tensor(0.5), torch.ones(B),
               torch.zeros(B, C, H, H), torch.tensor(2.0))
    buf = io.BytesIO()
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the tracer's notes on shape arithmetic (dynamic below)
        torch.onnx.export(module, example, buf, dynamo=False, opset_version=OPSET,
                          input_names=list(INPUTS), output_names=[OUTPUT],
                          dynamic_axes={"x_t": {0: "BK"}, "goal_distance": {0: "B"},
                                        "map": {0: "B"}, OUTPUT: {0: "BK"}})
    data = buf.getvalue()
    times = sampler.euler_times(s.steps, s.time_power).tolist()
    manifest = {
        "format": MANIFEST_FORMAT,
        "file": Path(file_name).name,
        "sha256": hashlib.sha256(data).hexdigest(),
        "bytes": len(data),
        "opset": OPSET,
        "source": None if source is None else {"file": Path(source).name,
                                                "sha256": sha256_file(source)},
        "name": planner.name,
        "kind": space.kind,
        "space": space.to_dict(),
        "settings": s.to_dict(),
        "plan": {"steps": s.steps, "sigma": s.sigma, "omega": s.omega,
                 "step_omega": [list(p) for p in s.step_omega], "time_power": s.time_power,
                 "time_grid": times, "prior": s.prior, "prior_correlation": s.prior_correlation,
                 "prior_length": s.prior_length, "pin_endpoints": s.pin_endpoints},
        "n_waypoints": N,
        "d": d,
        "inputs": {"x_t": ["B*K", N, d], "t": [], "goal_distance": ["B"],
                   "map": ["B", C, H, H], "omega": []},
        "outputs": {OUTPUT: ["B*K", N, d]},
        "dtype": "float32",
        "torch": torch.__version__,
    }
    return ExportedField(data, manifest)
