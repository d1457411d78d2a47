"""The PointMass2D dataset: generator config, shard format, generation with resume, loading.

On disk a dataset is a directory::

    manifest.json            generator config, seeds, counts, one entry (file, sha256) per shard
    shard-00000.npz          one scene: its parameters and all its directed tasks
    ...

A shard is an ``.npz`` of plain arrays (no pickles; loaded with ``allow_pickle=False``) written
deterministically (fixed zip timestamps), so the same config gives the same bytes:

=================  ================  ======================================================
key                shape, dtype      meaning
=================  ================  ======================================================
circles            (m, 3) float64    scene circles ``[cx, cy, r]``, world frame
boxes              (k, 5) float64    scene boxes ``[cx, cy, half_w, half_h, angle]``
workspace          (5,) float64      workspace box, the square [-1, 1]^2
scene_index        () int64          global scene index (train scenes first, then unseen)
split              () str            "train" or "unseen"
starts, goals      (T, 2) float64    directed tasks, world frame (float32-representable)
trajectories       (T, K, N, 2) f32  experts: ``[t, k, 0] == starts[t]``, ``[t, k, -1] == goals[t]``
task_id            (T,) int64        unique per directed task
config_sha256      () str            sha256 of the generator config and version (resume guard)
=================  ================  ======================================================

Task ids: the ``j``-th task of global scene ``g`` has id ``2 * (g * tasks_per_scene + j)`` and
its time-reversed copy (start and goal swapped, waypoints reversed) ``id + 1``.
"""

from __future__ import annotations

import copy
import hashlib
import io
import json
import os
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bfref.scene import Scene2D

__all__ = [
    "Dataset2D",
    "load_dataset",
    "DEFAULT_CONFIG",
    "load_config",
    "validate_config",
    "scene_plan",
    "generate_scene_shard",
    "write_npz",
    "generate_dataset",
    "GenerationSummary",
]

FORMAT = "bridgeflow-pointmass2d/1"
#: Bumped whenever the generator's output for a given config changes; part of ``config_sha256``,
#: so a resume never mixes shards of two generator versions.
GENERATOR_VERSION = 2

#: Generator config with every allowed key and its default (YAML configs override a subset).
DEFAULT_CONFIG: dict = {
    "name": "pointmass2d",
    "seed": 0,
    "scenes": {"train": 4, "unseen": 2},
    "tasks_per_scene": 2,
    "experts_per_task": 8,
    "waypoints": 64,
    "margin": 0.01,
    "min_task_distance": 1.0,
    "time_reversal": True,
    "max_task_attempts": 10,
    "expert_attempts": 3,
    "scene": {
        "occupancy": 0.3,
        "size_range": [0.05, 0.15],
        "box_fraction": 0.5,
        "occupancy_grid": 128,
    },
    "expert": {
        "max_checks": 20000,
        "subdivide": 0.1,
        "shortcut_iterations": 60,
        "shortcut_clearance": 0.02,
        "smoothing": [0.02, 0.01, 0.005],
        "dense_checks_per_segment": 5,
    },
}


@dataclass(frozen=True)
class Dataset2D:
    """A loaded PointMass2D dataset (see the module docstring for the layout).

    Fields
    ------
    scenes : list of Scene2D, world frame; the global scene index is the list position
    scene_split : (S,) str array, "train" or "unseen"
    starts, goals : (T, 2) float64 arrays, world frame
    trajectories : (T, K, N, 2) float32 array, world frame
    scene_index : (T,) int64 array into ``scenes``
    task_id : (T,) int64 array, unique per directed task
    config : dict, the generator config from the manifest
    """

    scenes: list
    scene_split: np.ndarray
    starts: np.ndarray
    goals: np.ndarray
    trajectories: np.ndarray
    scene_index: np.ndarray
    task_id: np.ndarray
    config: dict = field(default_factory=dict)


# -- config ------------------------------------------------------------------------------------
def _merge(defaults: dict, given: dict, where: str) -> dict:
    if not isinstance(given, dict):
        raise ValueError(f"config {where or 'root'} must be a mapping, got {type(given).__name__}")
    unknown = sorted(set(given) - set(defaults))
    if unknown:
        prefix = f"{where}." if where else ""
        raise ValueError(
            f"unknown config key {prefix}{unknown[0]} (allowed: {', '.join(sorted(defaults))})"
        )
    out = {}
    for key, default in defaults.items():
        if key not in given:
            out[key] = copy.deepcopy(default)
        elif isinstance(default, dict):
            out[key] = _merge(default, given[key], f"{where}.{key}" if where else key)
        else:
            out[key] = given[key]
    return out


def validate_config(given: dict) -> dict:
    """The full generator config: ``given`` merged over :data:`DEFAULT_CONFIG`, checked.

    Raises a one-line ``ValueError`` for an unknown key or a value out of its domain.
    """
    cfg = _merge(DEFAULT_CONFIG, given or {}, "")

    def integer(name, value, lo):
        if isinstance(value, bool) or not isinstance(value, int) or value < lo:
            raise ValueError(f"config {name} must be an integer >= {lo}, got {value!r}")

    integer("seed", cfg["seed"], 0)
    integer("scenes.train", cfg["scenes"]["train"], 0)
    integer("scenes.unseen", cfg["scenes"]["unseen"], 0)
    integer("tasks_per_scene", cfg["tasks_per_scene"], 1)
    integer("experts_per_task", cfg["experts_per_task"], 1)
    integer("waypoints", cfg["waypoints"], 2)
    integer("max_task_attempts", cfg["max_task_attempts"], 1)
    integer("expert_attempts", cfg["expert_attempts"], 1)
    if cfg["scenes"]["train"] + cfg["scenes"]["unseen"] < 1:
        raise ValueError("config scenes must hold at least one scene")
    if not (isinstance(cfg["margin"], (int, float)) and cfg["margin"] > 0):
        raise ValueError(f"config margin must be a number > 0, got {cfg['margin']!r}")
    if not (isinstance(cfg["min_task_distance"], (int, float)) and cfg["min_task_distance"] >= 0):
        raise ValueError(
            f"config min_task_distance must be a number >= 0, got {cfg['min_task_distance']!r}"
        )
    if not isinstance(cfg["time_reversal"], bool):
        raise ValueError(
            f"config time_reversal must be true or false, got {cfg['time_reversal']!r}"
        )
    if not isinstance(cfg["name"], str) or not cfg["name"]:
        raise ValueError("config name must be a non-empty string")
    _expert_config(cfg)  # domain checks of the expert section
    from bflightning.scenes2d import generate_scene

    sc = cfg["scene"]
    try:  # domain checks of the scene section, on a throwaway scene with no obstacles
        generate_scene(
            0,
            "train",
            0,
            occupancy=0.0,
            size_range=tuple(sc["size_range"]),
            box_fraction=sc["box_fraction"],
            occupancy_grid=8,
        )
    except (TypeError, ValueError) as exc:
        raise ValueError(f"config scene: {exc}") from None
    if not 0.0 <= sc["occupancy"] <= 0.9:
        raise ValueError(f"config scene.occupancy must be in [0, 0.9], got {sc['occupancy']}")
    return cfg


def _expert_config(cfg: dict):
    from bflightning.experts2d import ExpertConfig

    e = dict(cfg["expert"])
    e["smoothing"] = tuple(e["smoothing"])
    return ExpertConfig(**e)


def read_yaml(path) -> dict:
    """Read a YAML file as data (``yaml.safe_load``); one-line errors for a missing or bad file."""
    import yaml

    path = Path(path)
    try:
        given = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"config file not found: {path}") from None
    except yaml.YAMLError as exc:
        raise ValueError(
            f"config file {path} is not valid YAML: {str(exc).splitlines()[0]}"
        ) from None
    return given or {}


def load_config(path) -> dict:
    """Read a YAML generator config (``yaml.safe_load``) and validate it."""
    return validate_config(read_yaml(path))


def config_sha256(cfg: dict) -> str:
    """sha256 of the canonical JSON of the config and :data:`GENERATOR_VERSION`."""
    key = {"config": cfg, "generator_version": GENERATOR_VERSION}
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()


def scene_plan(cfg: dict) -> list:
    """``[(global_index, split, family_index), ...]``: train scenes first, then unseen."""
    out = []
    for split in ("train", "unseen"):
        for i in range(cfg["scenes"][split]):
            out.append((len(out), split, i))
    return out


# -- generation --------------------------------------------------------------------------------
def _seed31(*key) -> int:
    return int(np.random.default_rng(list(key)).integers(1, 2**31 - 1))


def generate_scene_shard(
    cfg: dict, global_index: int, split: str, family_index: int, progress=None
) -> dict:
    """All arrays of one scene's shard (see the module docstring), a pure function of the config.

    For task slot ``j`` and attempt ``a`` the task is drawn from
    ``default_rng([seed, family, i, 1, j, a])``; expert ``k`` of try ``r`` uses OMPL seed
    ``_seed31(seed, family, i, 2, j, a, k, r)``. A task is dropped (and slot ``j`` retried with
    ``a + 1``) when RRT-Connect finds no path or fewer than ``experts_per_task`` trajectories
    survive ``expert_attempts`` tries each.

    Parameters
    ----------
    cfg : dict, a validated config
    global_index, split, family_index : from :func:`scene_plan`
    progress : callable(n_tasks) or None, called after each task

    Returns
    -------
    arrays : dict of np.ndarray; ``arrays["stats"]`` is a dict (not stored) with ``tasks``,
        ``trajectories``, ``failed_tasks``, ``failed_trajectories``, ``homotopy_classes`` (list)
    """
    from bflightning.collision2d import FCLChecker2D
    from bflightning.experts2d import count_homotopy_classes, expert_trajectory
    from bflightning.scenes2d import FAMILIES, generate_scene, sample_task

    seed, fam = cfg["seed"], FAMILIES[split]
    sc = cfg["scene"]
    scene = generate_scene(
        seed,
        split,
        family_index,
        occupancy=sc["occupancy"],
        size_range=tuple(sc["size_range"]),
        box_fraction=sc["box_fraction"],
        occupancy_grid=sc["occupancy_grid"],
    )
    ecfg = _expert_config(cfg)
    margin = float(cfg["margin"])
    checker = FCLChecker2D(scene, margin)
    sc_checker = FCLChecker2D(scene, margin + ecfg.shortcut_clearance)
    K, N = cfg["experts_per_task"], cfg["waypoints"]
    centres = np.concatenate([scene.circles[:, :2], scene.boxes[:, :2]], axis=0)
    starts, goals, trajs, classes = [], [], [], []
    failed_tasks = failed_traj = 0
    for j in range(cfg["tasks_per_scene"]):
        for a in range(cfg["max_task_attempts"]):
            rng = np.random.default_rng([seed, fam, family_index, 1, j, a])
            try:
                start, goal = sample_task(
                    checker, rng, min_distance=float(cfg["min_task_distance"])
                )
            except ValueError as exc:
                raise ValueError(f"scene {global_index} ({split} {family_index}): {exc}") from None
            kept, dropped = [], False
            for k in range(K):
                for r in range(cfg["expert_attempts"]):
                    x, planned = expert_trajectory(
                        checker,
                        sc_checker,
                        start,
                        goal,
                        _seed31(seed, fam, family_index, 2, j, a, k, r),
                        N,
                        ecfg,
                    )
                    if not planned:
                        dropped = True
                        break
                    if x is not None:
                        kept.append(x)
                        break
                    failed_traj += 1
                if dropped or len(kept) < k + 1:
                    dropped = True
                    break
            if not dropped:
                break
            failed_tasks += 1
        else:
            raise ValueError(
                f"scene {global_index} ({split} {family_index}): task slot {j} failed "
                f"{cfg['max_task_attempts']} times (no expert trajectories found)"
            )
        x = np.stack(kept)
        classes.append(count_homotopy_classes(x, start, goal, centres))
        starts.append(start)
        goals.append(goal)
        trajs.append(x)
        if progress is not None:
            progress(1)
    starts, goals, trajs = np.array(starts), np.array(goals), np.stack(trajs)
    base = 2 * (global_index * cfg["tasks_per_scene"] + np.arange(cfg["tasks_per_scene"]))
    task_id = base
    if cfg["time_reversal"]:
        starts, goals = np.concatenate([starts, goals]), np.concatenate([goals, starts])
        trajs = np.concatenate([trajs, trajs[:, :, ::-1]])
        task_id = np.concatenate([base, base + 1])
        order = np.argsort(task_id, kind="stable")
        starts, goals, trajs, task_id = starts[order], goals[order], trajs[order], task_id[order]
    T = len(task_id)
    return {
        "circles": scene.circles.copy(),
        "boxes": scene.boxes.copy(),
        "workspace": scene.workspace.copy(),
        "scene_index": np.int64(global_index),
        "split": np.array(split),
        "starts": starts.astype(np.float64),
        "goals": goals.astype(np.float64),
        "trajectories": np.ascontiguousarray(trajs, np.float32),
        "task_id": task_id.astype(np.int64),
        "config_sha256": np.array(config_sha256(cfg)),
        "stats": {
            "tasks": T,
            "trajectories": T * K,
            "planned": len(classes) * K,
            "failed_tasks": failed_tasks,
            "failed_trajectories": failed_traj,
            "homotopy_classes": classes,
        },
    }


def write_npz(path, arrays: dict) -> str:
    """Write ``arrays`` as an uncompressed ``.npz`` with fixed zip timestamps, atomically
    (temp file in the same directory, then ``os.replace``). Returns the file's sha256."""
    from numpy.lib import format as npformat

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for key in sorted(arrays):
            arr = np.asarray(arrays[key])
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            with zf.open(info, "w", force_zip64=True) as f:
                npformat.write_array(f, arr, allow_pickle=False)
    data = buf.getvalue()
    _atomic_write(Path(path), data)
    return hashlib.sha256(data).hexdigest()


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _shard_name(global_index: int) -> str:
    return f"shard-{global_index:05d}.npz"


def _read_shard(path: Path, *, expect_sha=None) -> dict:
    if not path.exists():
        raise ValueError(f"dataset shard {path.name} is missing from {path.parent}")
    if expect_sha is not None and _sha256(path) != expect_sha:
        raise ValueError(
            f"dataset shard {path.name} is corrupt: its sha256 does not match the manifest"
        )
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception as exc:  # BadZipFile, ValueError, EOFError, OSError ...
        raise ValueError(
            f"dataset shard {path.name} cannot be read: {type(exc).__name__}: {exc}"
        ) from None


@dataclass(frozen=True)
class GenerationSummary:
    """What :func:`generate_dataset` did in this run (scenes reused by a resume not counted).

    Fields
    ------
    scenes_generated, scenes_reused : int
    tasks : int, directed tasks written (sampled tasks x 2 with time reversal)
    trajectories : int, trajectories written (tasks x K)
    planned : int, expert trajectories computed (sampled tasks x K; reversal is free)
    failed_tasks : int, sampled tasks dropped (no RRT-Connect path, or too few experts)
    failed_trajectories : int, expert tries that failed the dense re-check after smoothing
    homotopy_classes_mean : float, mean distinct classes per sampled task (NaN when none)
    seconds : float, wall time of the generation
    planned_per_second : float, ``planned / seconds``
    manifest : str or None, the manifest written (None until every shard is present)
    """

    scenes_generated: int
    scenes_reused: int
    tasks: int
    trajectories: int
    planned: int
    failed_tasks: int
    failed_trajectories: int
    homotopy_classes_mean: float
    seconds: float
    planned_per_second: float
    manifest: str | None


def _work(args):
    cfg, g, split, i = args
    return g, generate_scene_shard(cfg, g, split, i)


def generate_dataset(
    cfg: dict, out, *, workers: int = 1, shard=(0, 1), progress=True
) -> GenerationSummary:
    """Generate (or resume) the dataset of ``cfg`` into directory ``out``.

    Every scene becomes one shard, written atomically; existing shards generated from the same
    config are kept (resume), a shard from another config is an error. With ``shard=(i, n)`` only
    scenes whose global index is ``i`` mod ``n`` are generated and ``manifest.json`` is written
    only once every shard of the config is present, so copying the parts of ``n`` machines into
    one directory and running once more without ``--shard`` writes the full manifest.

    Parameters
    ----------
    cfg : dict, a validated config
    out : path of the output directory
    workers : int >= 1, processes
    shard : (i, n) with 0 <= i < n
    progress : bool, show a tqdm bar on stderr

    Returns
    -------
    GenerationSummary
    """
    i_shard, n_shard = shard
    if not (isinstance(workers, int) and workers >= 1):
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    if not (0 <= i_shard < n_shard):
        raise ValueError(f"shard must be i/n with 0 <= i < n, got {i_shard}/{n_shard}")
    from bflightning.experts2d import import_ompl

    import_ompl()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for stale in out.glob(".shard-*.npz.tmp-*"):  # a temp file left by a killed run
        stale.unlink()
    digest = config_sha256(cfg)
    plan = scene_plan(cfg)
    todo, reused = [], 0
    for g, split, i in plan:
        if g % n_shard != i_shard:
            continue
        path = out / _shard_name(g)
        if path.exists():
            z = _read_shard(path)
            if str(z.get("config_sha256")) != digest:
                raise ValueError(
                    f"{out} already holds shard {path.name} generated from a different "
                    f"config; use a fresh --out directory"
                )
            reused += 1
        else:
            todo.append((cfg, g, split, i))
    from tqdm import tqdm

    bar = tqdm(
        total=len(todo) * cfg["tasks_per_scene"],
        unit="task",
        disable=not progress,
        desc=f"generate {cfg['name']}",
        dynamic_ncols=True,
    )
    stats = {
        "tasks": 0,
        "trajectories": 0,
        "planned": 0,
        "failed_tasks": 0,
        "failed_trajectories": 0,
    }
    classes = []
    t0 = time.perf_counter()

    def finish(g, arrays):
        s = arrays.pop("stats")
        write_npz(out / _shard_name(g), arrays)
        for key in stats:
            stats[key] += s[key]
        classes.extend(s["homotopy_classes"])
        bar.set_postfix(traj=stats["trajectories"], failed=stats["failed_trajectories"])

    try:
        if workers == 1:
            for cfg_, g, split, i in todo:
                finish(g, generate_scene_shard(cfg_, g, split, i, progress=bar.update))
        else:
            import multiprocessing as mp

            with mp.get_context("spawn").Pool(workers) as pool:
                for g, arrays in pool.imap_unordered(_work, todo):
                    finish(g, arrays)
                    bar.update(cfg["tasks_per_scene"])
    finally:
        bar.close()
    seconds = time.perf_counter() - t0
    manifest = None
    if all((out / _shard_name(g)).exists() for g, _, _ in plan):
        manifest = str(write_manifest(cfg, out))
    planned = stats["planned"]
    return GenerationSummary(
        scenes_generated=len(todo),
        scenes_reused=reused,
        tasks=stats["tasks"],
        trajectories=stats["trajectories"],
        planned=planned,
        failed_tasks=stats["failed_tasks"],
        failed_trajectories=stats["failed_trajectories"],
        homotopy_classes_mean=float(np.mean(classes)) if classes else float("nan"),
        seconds=seconds,
        planned_per_second=planned / seconds if seconds > 0 else float("nan"),
        manifest=manifest,
    )


def write_manifest(cfg: dict, out) -> Path:
    """Write ``out/manifest.json`` (atomically) for a directory holding every shard of ``cfg``."""
    out = Path(out)
    shards = []
    totals = {"train": 0, "unseen": 0}
    tasks = 0
    for g, split, i in scene_plan(cfg):
        path = out / _shard_name(g)
        z = _read_shard(path)
        if str(z["config_sha256"]) != config_sha256(cfg):
            raise ValueError(f"dataset shard {path.name} was generated from a different config")
        T = int(z["task_id"].shape[0])
        shards.append(
            {
                "file": path.name,
                "sha256": _sha256(path),
                "scene_index": g,
                "split": split,
                "family_index": i,
                "tasks": T,
            }
        )
        totals[split] += 1
        tasks += T
    manifest = {
        "format": FORMAT,
        "generator_version": GENERATOR_VERSION,
        "config": cfg,
        "config_sha256": config_sha256(cfg),
        "seeds": {
            "family_seed": cfg["seed"],
            "scene_rng": "default_rng([seed, family, i]), family train=0 unseen=1",
            "task_rng": "default_rng([seed, family, i, 1, slot, attempt])",
            "ompl_seed": "default_rng([seed, family, i, 2, slot, attempt, k, try])"
            ".integers(1, 2**31 - 1)",
        },
        "counts": {
            "scenes": len(shards),
            "train_scenes": totals["train"],
            "unseen_scenes": totals["unseen"],
            "tasks": tasks,
            "experts_per_task": cfg["experts_per_task"],
            "waypoints": cfg["waypoints"],
            "trajectories": tasks * cfg["experts_per_task"],
        },
        "shards": shards,
    }
    path = out / "manifest.json"
    _atomic_write(path, (json.dumps(manifest, indent=1, sort_keys=False) + "\n").encode())
    return path


# -- loading -----------------------------------------------------------------------------------
def load_dataset(path, *, verify: bool = True) -> Dataset2D:
    """Load a dataset directory (``manifest.json`` and the shards it lists).

    Parameters
    ----------
    path : directory holding ``manifest.json``
    verify : bool, default True: check each shard's sha256 against the manifest

    Returns
    -------
    Dataset2D

    Raises
    ------
    ValueError
        naming the file when the manifest or a shard is missing, corrupt or mismatched.
    """
    path = Path(path)
    mpath = path / "manifest.json"
    try:
        manifest = json.loads(mpath.read_text())
    except FileNotFoundError:
        raise ValueError(f"dataset manifest not found: {mpath}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(
            f"dataset manifest {mpath} is not valid JSON: {exc.msg} (line {exc.lineno})"
        ) from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise ValueError(f"{mpath} is not a {FORMAT} manifest")
    scenes, split, starts, goals, trajs, sidx, tid = [], [], [], [], [], [], []
    for g, entry in enumerate(manifest["shards"]):
        z = _read_shard(path / entry["file"], expect_sha=entry["sha256"] if verify else None)
        try:
            if int(z["scene_index"]) != g or int(entry["scene_index"]) != g:
                raise ValueError("scene index out of order")
            T = z["task_id"].shape[0]
            if (
                z["trajectories"].dtype != np.float32
                or z["trajectories"].shape[0] != T
                or z["starts"].shape != (T, 2)
                or z["goals"].shape != (T, 2)
            ):
                raise ValueError("array shapes do not agree")
            scene = Scene2D(z["circles"], z["boxes"], z["workspace"])
        except (KeyError, ValueError) as exc:
            raise ValueError(f"dataset shard {entry['file']} is malformed: {exc}") from None
        scenes.append(scene)
        split.append(str(z["split"]))
        starts.append(z["starts"])
        goals.append(z["goals"])
        trajs.append(z["trajectories"])
        sidx.append(np.full(T, g, dtype=np.int64))
        tid.append(z["task_id"].astype(np.int64))
    if not scenes:
        raise ValueError(f"dataset manifest {mpath} lists no shards")
    shapes = {t.shape[1:] for t in trajs}
    if len(shapes) != 1:
        raise ValueError(f"dataset shards in {path} disagree on (K, N, 2): {sorted(shapes)}")
    return Dataset2D(
        scenes=scenes,
        scene_split=np.array(split),
        starts=np.concatenate(starts),
        goals=np.concatenate(goals),
        trajectories=np.concatenate(trajs),
        scene_index=np.concatenate(sidx),
        task_id=np.concatenate(tid),
        config=manifest["config"],
    )
