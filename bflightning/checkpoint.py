"""Self-describing planner checkpoints: network hyper-parameters, planner settings and weights in
one file; loading needs no config file.

An exported planner file is a dict of plain types and tensors (safe for
``torch.load(weights_only=True)``)::

    {"format": "bridgeflow-planner", "version": 1,
     "net": {PlannerNet keyword arguments},
     "planner": {"sigma", "prior", "pin_endpoints", "map_channels", "map_size", "map_resolution",
                 "steps", "omega"},
     "info": {free-form provenance: steps trained, data, ...},
     "state_dict": {name: tensor}}   # float16 when exported with half=True

:func:`load_planner` also reads a Lightning checkpoint of :class:`~bflightning.module.BridgeFlowModule`
(``.ckpt``), taking the EMA weights when present.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import torch

from bflightning.nets import PlannerNet

__all__ = ["FORMAT", "VERSION", "save_planner", "load_planner", "export_planner"]

FORMAT = "bridgeflow-planner"
VERSION = 1


def _atomic_save(obj, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    os.close(fd)
    try:
        torch.save(obj, tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_planner(module, path, *, half: bool = False, info: dict | None = None) -> Path:
    """Write the planner of a :class:`~bflightning.module.BridgeFlowModule` (EMA weights when
    enabled) as a self-describing file, atomically.

    Parameters
    ----------
    module : BridgeFlowModule
    path : output file (``.pt``)
    half : bool, store the weights as float16 (shipping; they are cast back to float32 on load)
    info : dict of plain types, provenance stored under ``"info"``
    """
    net = module.planner_net
    state = {k: (v.detach().cpu().half() if half and v.is_floating_point() else v.detach().cpu().clone())
             for k, v in net.state_dict().items()}
    obj = {"format": FORMAT, "version": VERSION, "net": module.net_kwargs(),
           "planner": module.planner_settings(), "info": dict(info or {}), "state_dict": state}
    path = Path(path)
    _atomic_save(obj, path)
    return path


def _from_lightning(ckpt: dict, path) -> tuple[dict, dict, dict, dict]:
    from bflightning.module import BridgeFlowModule

    hp = ckpt.get("hyper_parameters")
    if not isinstance(hp, dict):
        raise ValueError(f"{path} is a Lightning checkpoint without hyper_parameters")
    import inspect

    accepted = set(inspect.signature(BridgeFlowModule.__init__).parameters) - {"self"}
    unknown = [k for k in hp if k not in accepted and not k.startswith("_")]  # _instantiator, ...
    if unknown:
        raise ValueError(f"{path} is not a BridgeFlowModule checkpoint (unknown hyper-parameters "
                         f"{sorted(unknown)[:5]})")
    try:
        module = BridgeFlowModule(**{k: v for k, v in hp.items() if k in accepted})
    except TypeError as exc:
        raise ValueError(f"{path} is not a BridgeFlowModule checkpoint ({exc})") from None
    sd = ckpt["state_dict"]
    prefix = "net_ema." if module.net_ema is not None and any(k.startswith("net_ema.") for k in sd) else "net."
    state = {k[len(prefix):]: v for k, v in sd.items() if k.startswith(prefix)}
    info = {"source": "lightning", "global_step": int(ckpt.get("global_step", -1)),
            "weights": prefix.rstrip(".")}
    return module.net_kwargs(), module.planner_settings(), info, state


def load_planner(path, *, map_location="cpu", dtype: torch.dtype = torch.float32):
    """Load a planner network and its settings.

    Parameters
    ----------
    path : an exported planner file (:func:`save_planner`) or a Lightning ``.ckpt`` of
        BridgeFlowModule
    map_location : torch device, default "cpu"
    dtype : the network's dtype, default float32 (float64 for equivariance checks)

    Returns
    -------
    (net, hparams) : ``PlannerNet`` in eval mode, and ``{"net": ..., "planner": ..., "info": ...}``

    Raises
    ------
    ValueError
        one line, for a missing file, a file that is not a BridgeFlow planner, or another version.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"checkpoint not found: {path}")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # noqa: BLE001 - unpickling errors of any kind -> one line
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"{path} is not a readable BridgeFlow checkpoint "
                         f"({type(exc).__name__}: {first[:160]})") from None
    if not isinstance(ckpt, dict):
        raise ValueError(f"{path} is not a BridgeFlow planner checkpoint")
    if "format" in ckpt:
        if ckpt["format"] != FORMAT:
            raise ValueError(f"{path} is a {ckpt['format']!r} checkpoint, not {FORMAT!r}")
        if ckpt.get("version") != VERSION:
            raise ValueError(f"{path} is {FORMAT} version {ckpt.get('version')!r}; this BridgeFlow "
                             f"reads version {VERSION}")
        net_kw, planner, info, state = ckpt["net"], ckpt["planner"], ckpt.get("info", {}), ckpt["state_dict"]
    elif "pytorch-lightning_version" in ckpt and "state_dict" in ckpt:
        net_kw, planner, info, state = _from_lightning(ckpt, path)
    else:
        raise ValueError(f"{path} is not a BridgeFlow planner checkpoint (no 'format' key)")
    try:
        net = PlannerNet(**net_kw)
        net.load_state_dict({k: v.to(torch.float32) if v.is_floating_point() else v
                             for k, v in state.items()})
    except (TypeError, RuntimeError) as exc:
        first = str(exc).strip().splitlines()[0]
        raise ValueError(f"{path}: weights do not fit the stored network ({first[:160]})") from None
    net = net.to(dtype=dtype, device=map_location).eval()
    return net, {"net": dict(net_kw), "planner": dict(planner), "info": dict(info)}


def export_planner(src, dst, *, half: bool = True, info: dict | None = None) -> Path:
    """Export a Lightning ``.ckpt`` (or a planner file) as a small shipped planner file.

    Parameters
    ----------
    src : path of a BridgeFlowModule ``.ckpt`` or planner file
    dst : output path
    half : bool, default True: float16 weights (about half the size)
    info : extra provenance merged into the stored ``info``
    """
    net, hp = load_planner(src)
    state = {k: (v.half() if half and v.is_floating_point() else v) for k, v in net.state_dict().items()}
    obj = {"format": FORMAT, "version": VERSION, "net": hp["net"], "planner": hp["planner"],
           "info": {**hp["info"], **(info or {}), "half": bool(half)}, "state_dict": state}
    dst = Path(dst)
    _atomic_save(obj, dst)
    return dst
