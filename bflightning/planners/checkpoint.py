"""One planner file format and one loader for every method and robot.

A planner file (version 2) is a dict of plain types and tensors (safe for
``torch.load(weights_only=True)``)::

    {"format": "bridgeflow-planner", "version": 2,
     "name": "bridgeflow" | "flowmp" | "mpd" | "mpd-prior" | ...,
     "space": {"kind": "planar" | "joint", TaskSpace fields},
     "settings": {"method": "flow" | "diffusion", FlowSettings / DiffusionSettings fields},
     "net": {network constructor arguments},   # the space's network (space.build_net)
     "info": {free-form provenance},
     "state_dict": {name: tensor},             # float16 when saved with half=True
     "integrity": {"sha256": hex}}             # the seal of everything above

The seal (:mod:`bflightning.planners.integrity`) is written by :func:`save` and checked by
:func:`load` in every format that carries one (the shipped files are sealed by
``fixtures/checkpoints/seal_checkpoints.py``): a file whose weights or settings changed after
it was written is refused as damaged, and so is a zip with a repeated entry or an entry
outside its root folder, a version-2 file with an entry the format does not have, and a file
whose ``<stem>.manifest.json`` beside it names another sha256. A file written before seals
existed carries none and loads as it did.

:func:`load` also reads, unchanged on disk:

- version 1 of this format (2D flow and diffusion planners, ``"planner": {...}`` settings);
- ``"bridgeflow-franka-planner/1"`` files (the Panda's flow and diffusion planners);
- Lightning ``.ckpt`` files: with a ``"planner"`` entry (:func:`spec`, written by a module's
  ``on_save_checkpoint``) or, for checkpoints of the module classes of b70044d, from their
  hyper-parameters (:func:`planner_from_hparams`); the EMA weights when present.

Version-1 files are read with the behaviour their planners had: the 2D flow sampler encoded the
doubled guidance batch (``encode_map_once=False``), the Panda's DDIM skipped the last training
step (``skip_last_step=True``).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import torch

from bflightning.planners.base import Planner
from bflightning.planners.diffusion import DiffusionPlanner
from bflightning.planners.flow import FlowPlanner
from bflightning.planners.integrity import SEAL_KEY, check_archive, check_manifest, seal, verify
from bflightning.planners.settings import DiffusionSettings, FlowSettings, GuidanceSettings
from bflightning.spaces import JointSpace, PlanarSpace, space_from_dict

__all__ = ["FORMAT", "VERSION", "MAX_CHECKPOINT_BYTES", "load", "read_checkpoint", "save",
           "export", "spec",
           "make_planner", "planner_from_hparams"]

FORMAT = "bridgeflow-planner"
VERSION = 2
#: largest planner file or Lightning checkpoint :func:`load` reads (bytes), checked before
#: ``torch.load`` maps it: shipped planners are under 2 MB, the arm's training checkpoints
#: (weights, EMA copy, optimiser moments) under 10 MB
MAX_CHECKPOINT_BYTES = 512 << 20
FRANKA_V1 = "bridgeflow-franka-planner/1"

#: dtypes a planner file's floating-point weights may have (float16: ``half=True`` exports)
WEIGHT_DTYPES = (torch.float32, torch.float16, torch.float64, torch.bfloat16)
#: The planner classes and their settings by method name (the settings' ``method``, saved in
#: every file): a new method is one entry here, read and written by :func:`make_planner`,
#: :func:`save` and :func:`load` with no change of their own
PLANNERS = {"flow": (FlowPlanner, FlowSettings), "diffusion": (DiffusionPlanner, DiffusionSettings)}


def make_planner(space, net, settings, *, net_kwargs=None, name: str = "", info=None) -> Planner:
    """The planner class registered for ``settings.method`` (:data:`PLANNERS`) around ``net``.

    Parameters
    ----------
    space : TaskSpace; net : the network; settings : the method's settings dataclass
    net_kwargs : dict, the network's constructor arguments (saved in the file)
    name, info : the planner's display name and free-form record

    Returns
    -------
    Planner (a one-line ValueError for settings of no registered method)
    """
    method = getattr(settings, "method", None)
    if method not in PLANNERS or not isinstance(settings, PLANNERS[method][1]):
        raise ValueError(f"no planner registered for settings {type(settings).__name__}; "
                         f"known methods: {sorted(PLANNERS)}")
    cls = PLANNERS[method][0]
    return cls(space, net, settings, dict(net_kwargs or {}), str(name or ""), dict(info or {}))


# -- writing ----------------------------------------------------------------------------------
def _umask() -> int:
    """The process's file-mode creation mask (reading it means setting it: set it straight back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _atomic_save(obj, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    # mkstemp creates the file 0600; give it the mode any other written file gets (0644 under
    # the usual umask 022), since os.replace keeps it
    os.fchmod(fd, 0o666 & ~_umask())
    os.close(fd)
    try:
        # through a file object, not the path: torch names the zip's root folder after a path it
        # is given (here the random temp name), so identical weights gave different bytes; a
        # file object gets the fixed name "archive"
        with open(tmp, "wb") as fh:
            torch.save(obj, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _plain_net_kwargs(kw: dict) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in kw.items()}


def spec(planner: Planner) -> dict:
    """Everything of a planner file but the weights (plain types)."""
    return {"format": FORMAT, "version": VERSION, "name": planner.name,
            "space": planner.space.to_dict(),
            "settings": {"method": planner.method, **planner.settings.to_dict()},
            "net": _plain_net_kwargs(planner.net_kwargs), "info": dict(planner.info)}


def save(planner: Planner, path, *, half: bool = False, info: dict | None = None) -> Path:
    """Write ``planner`` as a self-describing file (version 2), atomically.

    Parameters
    ----------
    planner : Planner (its ``net_kwargs`` must rebuild its network)
    path : output file (``.pt``)
    half : bool, store the weights as float16 (shipping; cast back to float32 on load)
    info : dict of plain types, merged into the planner's ``info``
    """
    if not planner.net_kwargs:
        raise ValueError("the planner has no net_kwargs: its network cannot be rebuilt from a file")
    state = {k: (v.detach().cpu().half() if half and v.is_floating_point()
                 else v.detach().cpu().float().clone() if v.is_floating_point()
                 else v.detach().cpu().clone())
             for k, v in planner.net.state_dict().items()}
    obj = spec(planner)
    obj["info"] = {**obj["info"], **(info or {}), **({"half": True} if half else {})}
    obj["state_dict"] = state
    path = Path(path)
    _atomic_save(seal(obj), path)
    return path


def export(src, dst, *, half: bool = True, info: dict | None = None,
           settings: dict | None = None) -> Path:
    """Re-write any file :func:`load` reads (a Lightning ``.ckpt``, a version-1 file) as a
    version-2 planner file, float16 weights by default. ``settings``: planner-setting overrides
    stored in the file (``{"omega": 2.0}``; validated by ``with_settings``)."""
    planner = load(src)
    if settings:
        planner = planner.with_settings(**settings)
    return save(planner, dst, half=half, info=info)


# -- reading ----------------------------------------------------------------------------------
def _settings(method, d: dict, path):
    if method not in PLANNERS:
        raise ValueError(f"{path}: unknown planner method {method!r}; "
                         f"expected one of {', '.join(repr(m) for m in PLANNERS)}")
    return PLANNERS[method][1].from_dict(d)


#: the entries of each file kind that must be mappings (``None`` allowed for the optional ones)
MAPPINGS = {"v2": (("space", "settings", "net", "state_dict"), ("info",)),
            "v1": (("planner", "net", "state_dict"), ("info",)),
            "franka-v1": (("planner", "net_kwargs", "state_dict"), ("info",)),
            "lightning": (("state_dict",), ("planner", "hyper_parameters"))}


def _check_entries(ck: dict, kind: str, path) -> None:
    """One-line ValueError naming the first entry of a planner file of ``kind`` whose type is
    not the format's: the mappings of :data:`MAPPINGS`, a ``name`` string, ``state_dict`` of
    tensors keyed by strings."""
    required, optional = MAPPINGS[kind]
    for key in required + optional:
        if key not in ck:
            if key in required:
                raise ValueError(f"{path} is not a complete planner checkpoint (no {key!r} entry)")
            continue
        v = ck[key]
        if not isinstance(v, dict) and not (key in optional and v is None):
            raise ValueError(f"{path}: entry {key!r} must be a mapping, got "
                             f"{type(v).__name__}")
    if "name" in ck and ck["name"] is not None and not isinstance(ck["name"], str):
        raise ValueError(f"{path}: entry 'name' must be a string, got {type(ck['name']).__name__}")
    for k, v in ck["state_dict"].items():
        if not isinstance(k, str) or not isinstance(v, torch.Tensor):
            raise ValueError(f"{path}: entry 'state_dict' must map names to tensors, got "
                             f"{type(k).__name__} -> {type(v).__name__} ({str(k)[:40]!r})")


def _entry(path, key: str, fn, *args):
    """``fn(*args)``, its TypeError / ValueError as one line naming the entry ``key``."""
    try:
        return fn(*args)
    except (TypeError, ValueError, KeyError, AttributeError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ValueError(f"{path}: entry {key!r} is not valid ({first[:160]})") from None


#: the entries of a version-2 file; any other is refused (a renamed entry is a damaged file)
V2_KEYS = frozenset({"format", "version", "name", "space", "settings", "net", "info",
                     "state_dict", SEAL_KEY})


def _read_v2(ck: dict, path):
    unknown = sorted(set(ck) - V2_KEYS, key=str)
    if unknown:
        raise ValueError(f"{path} is damaged: unexpected entry {str(unknown[0])[:40]!r}")
    _check_entries(ck, "v2", path)
    settings = dict(ck["settings"])
    method = settings.pop("method", None)
    return (_entry(path, "space", space_from_dict, ck["space"]), dict(ck["net"]),
            _entry(path, "settings", _settings, method, settings, path),
            str(ck.get("name") or ""), dict(ck.get("info") or {}), ck["state_dict"])


def _read_planar_v1(ck: dict, path):
    _check_entries(ck, "v1", path)
    return _entry(path, "planner", _planar_v1, ck, path)


def _planar_v1(ck: dict, path):
    p, info = dict(ck["planner"]), dict(ck.get("info") or {})
    space = PlanarSpace(canonicalize=bool(p.get("canonicalize", True)),
                        map_channels=tuple(p.get("map_channels", ("occupancy", "sdf"))),
                        map_size=float(p.get("map_size", 3.0)),
                        map_resolution=int(p.get("map_resolution", 64)))
    if p.get("method", "flow") == "diffusion":
        g = p.get("guidance")
        guidance = None if not g else GuidanceSettings(
            weight=g["collision_weight"], smooth_weight=g["smooth_weight"],
            guide_steps=g["guide_steps"], lr=g["lr"], max_step=g["max_step"])
        settings = DiffusionSettings(
            diffusion_steps=p["diffusion_steps"], beta_schedule=p.get("beta_schedule", "cosine"),
            steps=p["steps"], omega=p.get("omega"), guidance=guidance,
            clip_x0=bool(p.get("clip_denoised", True)), skip_last_step=False)
    elif p.get("method", "flow") == "flow":
        settings = FlowSettings(prior=p.get("prior", "bridge"), sigma=p["sigma"],
                                steps=p.get("steps", 5), omega=p.get("omega"),
                                pin_endpoints=bool(p.get("pin_endpoints", False)),
                                encode_map_once=False)
    else:
        raise ValueError(f"{path}: unknown planner method {p.get('method')!r}")
    return space, dict(ck["net"]), settings, "", info, ck["state_dict"]


def _joint_space(p: dict, q1_limits, limits=None) -> JointSpace:
    base = JointSpace()
    lower, upper = (list(v) for v in (limits or (base.lower, base.upper)))
    if q1_limits is not None:
        lower[0], upper[0] = (float(v) for v in q1_limits)
    return JointSpace(canonicalize=bool(p.get("canonicalize", True)),
                      map_heights=tuple(p["map_heights"]), map_size=float(p["map_size"]),
                      map_resolution=int(p["map_resolution"]), lower=tuple(lower),
                      upper=tuple(upper))


def _read_franka_v1(ck: dict, path):
    _check_entries(ck, "franka-v1", path)
    return _entry(path, "planner", _franka_v1, ck, path)


def _franka_v1(ck: dict, path):
    p, info = dict(ck["planner"]), dict(ck.get("info") or {})
    kw = dict(ck["net_kwargs"])
    if p.get("method", "flow") == "diffusion":
        g = p.get("guidance")
        limits = p.get("x0_clip") or (None if not g else (g["lower"], g["upper"]))
        space = _joint_space(p, ck.get("q1_limits"), limits)
        guidance = None if not g else GuidanceSettings(
            weight=g["limit_weight"], smooth_weight=g["smooth_weight"],
            guide_steps=g["guide_steps"], lr=g["lr"], max_step=g["max_step"],
            clearance=g.get("clearance", 0.0))
        settings = DiffusionSettings(
            diffusion_steps=p["diffusion_steps"], beta_schedule=p.get("beta_schedule", "cosine"),
            steps=p["steps"], omega=p.get("omega"), guidance=guidance,
            clip_x0=p.get("x0_clip") is not None, state_scale=p.get("state_scale"),
            skip_last_step=True)
    elif p.get("method", "flow") == "flow":
        space = _joint_space(p, ck.get("q1_limits"))
        settings = FlowSettings(prior=p.get("prior", "bridge"), sigma=p["sigma"], steps=p["steps"],
                                omega=p.get("omega"), pin_endpoints=True, encode_map_once=True)
    else:
        raise ValueError(f"{path}: unknown planner method {p.get('method')!r}")
    return space, kw, settings, "", info, ck["state_dict"]


def planner_from_hparams(hp, net=None, *, info: dict | None = None) -> Planner:
    """The planner of a module of b70044d (BridgeFlowModule, DiffusionModule, FrankaModule,
    FrankaDiffusionModule) from its hyper-parameters, around ``net`` (default: a new network).

    Parameters
    ----------
    hp : mapping of the module's ``hparams``
    net : the planning network (the module's EMA net), or None to build a fresh one
    """
    hp = dict(hp)
    info = dict(info or {})
    joint_robot = "map_heights" in hp
    diffusion = "diffusion_steps" in hp
    if joint_robot:
        space = JointSpace(canonicalize=bool(hp.get("canonicalize", not diffusion)),
                           map_heights=tuple(hp["map_heights"]), map_size=float(hp["map_size"]),
                           map_resolution=int(hp["map_resolution"]))
        net_kwargs = {"n_waypoints": int(hp["n_waypoints"]), "base_width": int(hp["base_width"]),
                      "multipliers": [int(m) for m in hp["multipliers"]],
                      "map_channels": len(hp["map_heights"]),
                      "map_resolution": int(hp["map_resolution"]),
                      "map_width": int(hp["map_width"]),
                      "cond_dim": int(hp["cond_dim"]),
                      "condition_on_limits": bool(hp["condition_on_limits"])}
    else:
        space = PlanarSpace(canonicalize=bool(hp["canonicalize"]),
                            map_channels=tuple(hp["map_channels"]), map_size=float(hp["map_size"]),
                            map_resolution=int(hp["map_resolution"]))
        net_kwargs = {"n_waypoints": int(hp["n_waypoints"]), "base_width": int(hp["base_width"]),
                      "multipliers": [int(m) for m in hp["multipliers"]],
                      "map_channels": len(hp["map_channels"]),
                      "map_resolution": int(hp["map_resolution"]),
                      "map_size": float(hp["map_size"]),
                      "map_mode": str(hp["map_mode"]), "map_features": int(hp["map_features"]),
                      "map_width": int(hp["map_width"]), "cond_dim": int(hp["cond_dim"]),
                      "endpoint_cond": not bool(hp["canonicalize"])}
    omega = None if hp["val_omega"] is None else float(hp["val_omega"])
    if diffusion:
        if not hp["cost_guidance"]:
            guidance = None
        elif joint_robot:
            guidance = GuidanceSettings(weight=hp["limit_weight"],
                                        smooth_weight=hp["smooth_weight"],
                                        guide_steps=hp["guide_steps"], lr=hp["guide_lr"],
                                        max_step=hp["max_step"], clearance=hp["limit_clearance"])
        else:
            guidance = GuidanceSettings(weight=hp["collision_weight"],
                                        smooth_weight=hp["smooth_weight"],
                                        guide_steps=hp["guide_steps"], lr=hp["guide_lr"],
                                        max_step=hp["max_step"])
        scale = None
        if joint_robot and hp.get("normalize", False):
            lo, hi = np.array(space.lower), np.array(space.upper)
            scale = (((hi + lo) / 2).tolist(), ((hi - lo) / 2).tolist())
        settings = DiffusionSettings(
            diffusion_steps=int(hp["diffusion_steps"]), beta_schedule=str(hp["beta_schedule"]),
            steps=int(hp["val_steps"]), omega=omega, guidance=guidance,
            clip_x0=bool(hp.get("clip_x0", True)), state_scale=scale, skip_last_step=joint_robot)
    else:
        pin = True if joint_robot else bool(hp["pin_endpoints"] or hp["val_pin_endpoints"])
        settings = FlowSettings(prior=str(hp.get("prior", "bridge")), sigma=float(hp["sigma"]),
                                steps=int(hp["val_steps"]), omega=omega, pin_endpoints=pin,
                                encode_map_once=joint_robot,
                                prior_correlation=str(hp.get("prior_correlation", "independent")),
                                prior_length=float(hp.get("prior_length", 0.1)))
    if net is None:
        net = space.build_net(_net_args(net_kwargs))
    return make_planner(space, net, settings, net_kwargs=net_kwargs, info=info)


def _net_args(kw: dict) -> dict:
    kw = dict(kw)
    if "multipliers" in kw:
        kw["multipliers"] = tuple(int(m) for m in kw["multipliers"])
    return kw


def _read_lightning(ck: dict, path):
    _check_entries(ck, "lightning", path)
    sd = ck["state_dict"]
    prefix = "net_ema." if any(k.startswith("net_ema.") for k in sd) else "net."
    state = {k[len(prefix):]: v for k, v in sd.items() if k.startswith(prefix)}
    info = {"source": "lightning", "global_step": int(ck.get("global_step", -1)),
            "weights": prefix.rstrip(".")}
    if isinstance(ck.get("planner"), dict):
        space, kw, settings, name, info0, _ = _read_v2({**ck["planner"], "state_dict": state}, path)
        return space, kw, settings, name, {**info0, **info}, state
    hp = ck.get("hyper_parameters")
    if not isinstance(hp, dict):
        raise ValueError(f"{path} is a Lightning checkpoint without hyper_parameters")
    hp = {k: v for k, v in hp.items() if not k.startswith("_")}  # _instantiator, ...
    try:
        p = planner_from_hparams(hp, net=torch.nn.Identity(), info=info)
    except (KeyError, TypeError) as exc:
        raise ValueError(f"{path} is not a checkpoint of a BridgeFlow planner module "
                         f"(hyper-parameter {exc} missing or bad)") from None
    return p.space, p.net_kwargs, p.settings, "", info, state


def read_checkpoint(path) -> dict:
    """The dict of a planner file or Lightning checkpoint, read safely and checked: at most
    :data:`MAX_CHECKPOINT_BYTES`, not a JSON file, a sound archive
    (:func:`~bflightning.planners.integrity.check_archive`), the manifest beside it agreeing
    (:func:`~bflightning.planners.integrity.check_manifest`), ``torch.load(weights_only=True)``,
    and its seal matching its content when it carries one
    (:func:`~bflightning.planners.integrity.verify`). One-line ValueError naming ``path``."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"checkpoint not found: {path}")
    size = path.stat().st_size
    if size > MAX_CHECKPOINT_BYTES:
        raise ValueError(f"{path}: {size:,} bytes, over the limit of {MAX_CHECKPOINT_BYTES:,} "
                         "bytes for a planner file or checkpoint")
    with open(path, "rb") as fh:
        head = fh.read(64).lstrip()
    if head[:1] in (b"{", b"["):
        raise ValueError(f"{path} is a JSON file (a manifest or a scene?), not a planner file")
    check_archive(path)
    check_manifest(path)
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - unpickling errors of any kind -> one line
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"{path} is not a readable BridgeFlow checkpoint, or is damaged "
                         f"({type(exc).__name__}: {first[:160]})") from None
    if not isinstance(ck, dict):
        raise ValueError(f"{path} is not a BridgeFlow planner checkpoint")
    verify(ck, path)
    return ck


def load(path, *, name: str | None = None, dtype: torch.dtype = torch.float32,
         map_location="cpu") -> Planner:
    """Load any planner file: every method (BridgeFlow, FlowMP and variants, MPD, MPD-prior) and
    robot, in every format of the module docstring.

    Parameters
    ----------
    path : planner file (``.pt``) or Lightning checkpoint (``.ckpt``)
    name : str, optional; the method's name in tables (default: the file's, else from the
        settings, :func:`bflightning.planners.base.default_name`)
    dtype : the network's dtype, default float32 (float64 for equivariance checks)
    map_location : torch device of the network, default "cpu"

    Returns
    -------
    Planner (FlowPlanner or DiffusionPlanner), network in eval mode

    Raises
    ------
    ValueError
        one line naming the path, for a missing, unreadable, corrupt or foreign file.
    """
    path = Path(path)
    ck = read_checkpoint(path)
    try:
        if ck.get("format") == FORMAT and ck.get("version") == 2:
            space, kw, settings, stored_name, info, state = _read_v2(ck, path)
        elif ck.get("format") == FORMAT and ck.get("version") == 1:
            space, kw, settings, stored_name, info, state = _read_planar_v1(ck, path)
        elif ck.get("format") == FORMAT:
            raise ValueError(f"{path} is {FORMAT} version {ck.get('version')!r}; this BridgeFlow "
                             f"reads versions 1 and {VERSION}")
        elif ck.get("format") == FRANKA_V1:
            space, kw, settings, stored_name, info, state = _read_franka_v1(ck, path)
        elif "format" in ck:
            raise ValueError(f"{path} is a {ck['format']!r} checkpoint, not {FORMAT!r}")
        elif (("pytorch-lightning_version" in ck or "hyper_parameters" in ck)
              and isinstance(ck.get("state_dict"), dict)):
            space, kw, settings, stored_name, info, state = _read_lightning(ck, path)
        else:
            raise ValueError(f"{path} is not a BridgeFlow planner checkpoint (no 'format' key)")
    except KeyError as exc:
        raise ValueError(f"{path} is not a complete planner checkpoint (no {exc} entry)") from None
    except ValueError as exc:
        msg = str(exc)
        raise ValueError(msg if str(path) in msg else f"{path}: {msg}") from None
    if not isinstance(state, dict) or not isinstance(kw, dict):
        raise ValueError(f"{path} is not a complete planner checkpoint (bad 'net' or 'state_dict')")
    try:
        net = space.build_net(_net_args(kw))
    except (TypeError, RuntimeError, ValueError, AttributeError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ValueError(f"{path}: entry 'net' does not build a network ({first[:160]})") from None
    own = net.state_dict()
    for k, v in state.items():  # a float weight stored as integers would load truncated
        if k in own and own[k].is_floating_point() and v.dtype not in WEIGHT_DTYPES:
            raise ValueError(f"{path}: weight {k!r} is {str(v.dtype).removeprefix('torch.')}; "
                             "planner weights are float32 or float16")
        if v.is_floating_point() and not bool(torch.isfinite(v).all()):
            raise ValueError(f"{path}: weight {k!r} holds NaN or inf (a damaged or diverged "
                             "planner)")
    try:
        net.load_state_dict({k: v.to(torch.float32) if v.is_floating_point() else v
                             for k, v in state.items()})
    except (TypeError, RuntimeError, ValueError, AttributeError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ValueError(f"{path}: weights do not fit the stored network ({first[:160]})") from None
    net = net.to(dtype=dtype, device=map_location).eval()
    return make_planner(space, net, settings, net_kwargs=kw, name=name or stored_name, info=info)
