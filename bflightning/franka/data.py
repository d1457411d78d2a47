"""The Franka joint-space dataset: generator config, shard format, generation, loading.

The same layout as the PointMass2D dataset (:mod:`bflightning.data2d`, whose deterministic
:func:`~bflightning.data2d.write_npz` writes the shards)::

    manifest.json            format, generator config and its sha256, seeds, counts, shards
    shard-00000.npz          one tabletop scene and all its tasks
    ...

Tasks are split by region, not by scene: **training tasks start in region A** (``A->B, A->C,
A->D``) and **evaluation tasks start in the other regions** (``B->*``, ``C->*``, ``D->*``), which
are quarter turns of training tasks in the symmetric scene (the zero-shot transfer of the paper's
Table II). There is no time reversal (a reversed training task would start outside A).

=================  ================  ======================================================
key                shape, dtype      meaning
=================  ================  ======================================================
obstacles          (k, 7) float64    boxes ``[cx, cy, cz, hx, hy, hz, yaw]``, world (base) frame
scene_json         () str            the TabletopScene as JSON (``TabletopScene.from_dict``)
scene_index        () int64          scene number
starts, goals      (T, 7) float64    configurations (radians, float32-representable)
p_starts, p_goals  (T, 3) float64    their IK targets, world frame
start_region       (T,) str          "A".."D"; ``goal_region`` likewise
split              (T,) str          "train" (starts in A) or "eval"
trajectories       (T, K, N, 7) f32  experts, ``[t, k, 0] == starts[t]``, ``[t, k, -1] == goals[t]``
task_id            (T,) int64        unique over the dataset
config_sha256      () str            sha256 of the canonical JSON of the generator config
=================  ================  ======================================================
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bflightning.data2d import _merge, _seed31, read_yaml

__all__ = [
    "FORMAT",
    "DEFAULT_CONFIG",
    "validate_config",
    "load_config",
    "config_sha256",
    "generate_scene_shard",
    "generate_dataset",
    "FrankaDataset",
    "load_dataset",
]

FORMAT = "bridgeflow-franka/1"
GENERATOR_VERSION = 1

#: Generator config with every allowed key and its default.
DEFAULT_CONFIG: dict = {
    "name": "franka",
    "seed": 0,
    "scenes": 1,
    "scene": {"kind": "default", "n_motif": 2},
    "train_pairs": ["AB", "AC", "AD"],
    "eval_pairs": ["BA", "BC", "BD", "CA", "CB", "CD", "DA", "DB", "DC"],
    "tasks_per_pair": 1,
    "experts_per_task": 20,
    "waypoints": 64,
    "margin": 0.01,
    "max_task_attempts": 5,
    "expert_attempts": 3,
    "expert": {
        "max_checks": 20000,
        "resolution": 0.05,
        "subdivide": 0.3,
        "shortcut_iterations": 40,
        "shortcut_clearance": 0.01,
        "smoothing": [0.05, 0.02, 0.01],
        "spacing": 0.05,
        "dense_resolution": 0.02,
    },
}


def _expert_config(cfg: dict):
    from bflightning.franka.experts import JointExpertConfig

    e = dict(cfg["expert"])
    e["smoothing"] = tuple(e["smoothing"])
    return JointExpertConfig(**e)


def validate_config(given: dict) -> dict:
    """``given`` merged over :data:`DEFAULT_CONFIG` and checked (one-line ``ValueError``)."""
    cfg = _merge(DEFAULT_CONFIG, given or {}, "")

    def integer(name, value, lo):
        if isinstance(value, bool) or not isinstance(value, int) or value < lo:
            raise ValueError(f"config {name} must be an integer >= {lo}, got {value!r}")

    for name, lo in (
        ("seed", 0),
        ("scenes", 1),
        ("tasks_per_pair", 1),
        ("experts_per_task", 1),
        ("waypoints", 2),
        ("max_task_attempts", 1),
        ("expert_attempts", 1),
    ):
        integer(name, cfg[name], lo)
    integer("scene.n_motif", cfg["scene"]["n_motif"], 0)
    if cfg["scene"]["kind"] not in ("default", "random"):
        raise ValueError(
            f"config scene.kind must be 'default' or 'random', got {cfg['scene']['kind']!r}"
        )
    for key, first in (("train_pairs", "A"), ("eval_pairs", None)):
        pairs = cfg[key]
        if not isinstance(pairs, list) or not all(
            isinstance(p, str) and len(p) == 2 and set(p) <= set("ABCD") and p[0] != p[1]
            for p in pairs
        ):
            raise ValueError(
                f"config {key} must be a list of region pairs like 'AB', got {pairs!r}"
            )
        if first == "A" and any(p[0] != "A" for p in pairs):
            raise ValueError(f"config train_pairs must all start in region A, got {pairs}")
        if first is None and any(p[0] == "A" for p in pairs):
            raise ValueError(f"config eval_pairs must not start in region A, got {pairs}")
    if not (isinstance(cfg["margin"], (int, float)) and cfg["margin"] >= 0):
        raise ValueError(f"config margin must be a number >= 0, got {cfg['margin']!r}")
    _expert_config(cfg)
    return cfg


def load_config(path) -> dict:
    """Read a YAML generator config (``yaml.safe_load``) and validate it."""
    return validate_config(read_yaml(path))


def config_sha256(cfg: dict) -> str:
    key = {"config": cfg, "generator_version": GENERATOR_VERSION, "format": FORMAT}
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()


def _scene(cfg: dict, i: int):
    from bflightning.franka.scene import default_scene, random_scene

    if cfg["scene"]["kind"] == "default":
        return default_scene()
    return random_scene(np.random.default_rng([cfg["seed"], i, 0]), n_motif=cfg["scene"]["n_motif"])


def _float32_task(robot, checker, q):
    """``q`` rounded to float32 (as float64), or None if rounding made it invalid."""
    q32 = np.asarray(q, dtype=np.float32).astype(np.float64)
    if not robot.within_limits(q32) or checker.in_collision(q32[None])[0]:
        return None
    return q32


def generate_scene_shard(cfg: dict, i: int, progress=None) -> dict:
    """All arrays of scene ``i``'s shard, a pure function of ``(cfg, i)``.

    Task slot ``j`` of pair number ``p`` (train pairs first, then eval pairs), attempt ``a``:
    IK seeds from ``default_rng([seed, i, 1, p, j, a])``; expert ``k``, try ``r``: OMPL seed
    ``_seed31(seed, i, 2, p, j, a, k, r)``. A task is redrawn when RRT-Connect fails or fewer
    than ``experts_per_task`` trajectories survive ``expert_attempts`` tries each.
    """
    from bflightning.franka.collision import FrankaCollisionChecker
    from bflightning.franka.experts import expert_trajectory
    from bflightning.franka.scene import IKSolver, sample_task

    seed = cfg["seed"]
    scene = _scene(cfg, i)
    ecfg = _expert_config(cfg)
    checker = FrankaCollisionChecker(scene, margin=float(cfg["margin"]))
    sc_checker = FrankaCollisionChecker(
        scene, margin=float(cfg["margin"]) + ecfg.shortcut_clearance
    )
    solver = IKSolver(checker.robot)
    K, N = cfg["experts_per_task"], cfg["waypoints"]
    pairs = [(p, "train") for p in cfg["train_pairs"]] + [(p, "eval") for p in cfg["eval_pairs"]]
    rows = []
    failed_tasks = failed_traj = 0
    for pi, (pair, split) in enumerate(pairs):
        for j in range(cfg["tasks_per_pair"]):
            for a in range(cfg["max_task_attempts"]):
                rng = np.random.default_rng([seed, i, 1, pi, j, a])
                try:
                    task = sample_task(scene, pair[0], pair[1], rng, checker=checker, solver=solver)
                except ValueError:
                    failed_tasks += 1
                    continue
                qs = _float32_task(checker.robot, checker, task.q_start)
                qg = _float32_task(checker.robot, checker, task.q_goal)
                if qs is None or qg is None:
                    failed_tasks += 1
                    continue
                kept, dropped = [], False
                for k in range(K):
                    for r in range(cfg["expert_attempts"]):
                        x, planned = expert_trajectory(
                            checker,
                            sc_checker,
                            qs,
                            qg,
                            _seed31(seed, i, 2, pi, j, a, k, r),
                            N,
                            ecfg,
                        )
                        if x is not None:
                            kept.append(x)
                            break
                        failed_traj += 1
                        if not planned:
                            break
                    if len(kept) < k + 1:
                        dropped = True
                        break
                if not dropped:
                    rows.append((task, qs, qg, np.stack(kept), split))
                    break
                failed_tasks += 1
            else:
                raise ValueError(
                    f"scene {i}: task {pair} slot {j} failed {cfg['max_task_attempts']} "
                    "times (no IK solution or no expert trajectories)"
                )
            if progress is not None:
                progress(1)
    solver.close()
    T = len(rows)
    per_scene = len(pairs) * cfg["tasks_per_pair"]
    return {
        "obstacles": scene.obstacles.copy(),
        "scene_json": np.array(json.dumps(scene.to_dict())),
        "scene_index": np.int64(i),
        "starts": np.stack([r[1] for r in rows]),
        "goals": np.stack([r[2] for r in rows]),
        "p_starts": np.stack([r[0].p_start for r in rows]),
        "p_goals": np.stack([r[0].p_goal for r in rows]),
        "start_region": np.array([r[0].start_region for r in rows]),
        "goal_region": np.array([r[0].goal_region for r in rows]),
        "split": np.array([r[4] for r in rows]),
        "trajectories": np.ascontiguousarray(np.stack([r[3] for r in rows]), np.float32),
        "task_id": (i * per_scene + np.arange(T)).astype(np.int64),
        "config_sha256": np.array(config_sha256(cfg)),
        "stats": {
            "tasks": T,
            "trajectories": T * K,
            "failed_tasks": failed_tasks,
            "failed_trajectories": failed_traj,
        },
    }


def generate_dataset(cfg: dict, out, *, progress: bool = True) -> dict:
    """Generate every shard of ``cfg`` into ``out`` and write ``manifest.json``; returns counts
    and seconds. Shards already present with the same config are kept (resume)."""
    import time

    from bflightning.data2d import write_npz

    cfg = validate_config(cfg)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    shards, stats = [], {"tasks": 0, "trajectories": 0, "failed_tasks": 0, "failed_trajectories": 0}
    sha = config_sha256(cfg)
    for i in range(cfg["scenes"]):
        path = out / f"shard-{i:05d}.npz"
        arrays = None
        if path.exists():
            try:
                with np.load(path, allow_pickle=False) as z:
                    if str(z["config_sha256"]) == sha:
                        arrays = {k: z[k] for k in z.files}
            except Exception:
                arrays = None
        if arrays is None:
            arrays = generate_scene_shard(cfg, i)
            s = arrays.pop("stats")
            for k in stats:
                stats[k] += s[k]
            write_npz(path, arrays)
        if progress:
            print(f"scene {i + 1}/{cfg['scenes']}: {len(arrays['task_id'])} tasks", flush=True)
        shards.append(
            {
                "file": path.name,
                "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
                "scene_index": i,
                "tasks": int(len(arrays["task_id"])),
                "train_tasks": int(np.sum(arrays["split"] == "train")),
            }
        )
    tasks = sum(s["tasks"] for s in shards)
    manifest = {
        "format": FORMAT,
        "generator_version": GENERATOR_VERSION,
        "config": cfg,
        "config_sha256": sha,
        "seeds": {
            "ik_rng": "default_rng([seed, scene, 1, pair, slot, attempt])",
            "ompl_seed": "default_rng([seed, scene, 2, pair, slot, attempt, k, try])"
            ".integers(1, 2**31 - 1)",
            "random_scene_rng": "default_rng([seed, scene, 0])",
        },
        "counts": {
            "scenes": len(shards),
            "tasks": tasks,
            "train_tasks": sum(s["train_tasks"] for s in shards),
            "experts_per_task": cfg["experts_per_task"],
            "waypoints": cfg["waypoints"],
            "trajectories": tasks * cfg["experts_per_task"],
        },
        "shards": shards,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    stats["seconds"] = time.perf_counter() - t0
    return stats


@dataclass(frozen=True)
class FrankaDataset:
    """A loaded Franka dataset (see the module docstring for the fields' meaning).

    Fields
    ------
    scenes : list of TabletopScene
    scene_index : (T,) int64, the scene of each task
    starts, goals : (T, 7) float64 arrays, radians
    trajectories : (T, K, N, 7) float32 array
    start_region, goal_region, split : (T,) str arrays
    task_id : (T,) int64
    manifest : dict
    """

    scenes: list
    scene_index: np.ndarray
    starts: np.ndarray
    goals: np.ndarray
    trajectories: np.ndarray
    start_region: np.ndarray
    goal_region: np.ndarray
    split: np.ndarray
    task_id: np.ndarray
    manifest: dict


def load_dataset(path, *, verify: bool = True) -> FrankaDataset:
    """Load a Franka dataset directory; one-line ``ValueError`` naming a missing, corrupt or
    malformed file."""
    from bflightning.franka.scene import TabletopScene

    path = Path(path)
    mpath = path / "manifest.json"
    try:
        manifest = json.loads(mpath.read_text())
    except FileNotFoundError:
        raise ValueError(f"dataset manifest not found: {mpath}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"dataset manifest {mpath} is not valid JSON: {exc.msg}") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise ValueError(f"{mpath} is not a {FORMAT} manifest")
    parts = {
        k: []
        for k in (
            "scene_index",
            "starts",
            "goals",
            "trajectories",
            "start_region",
            "goal_region",
            "split",
            "task_id",
        )
    }
    scenes = []
    for entry in manifest["shards"]:
        f = path / entry["file"]
        if not f.exists():
            raise ValueError(f"dataset shard {entry['file']} is missing from {path}")
        if verify and hashlib.sha256(f.read_bytes()).hexdigest() != entry["sha256"]:
            raise ValueError(
                f"dataset shard {entry['file']} is corrupt: its sha256 does not match the manifest"
            )
        with np.load(f, allow_pickle=False) as z:
            T = z["task_id"].shape[0]
            if (
                z["starts"].shape != (T, 7)
                or z["trajectories"].shape[0] != T
                or z["trajectories"].shape[-1] != 7
            ):
                raise ValueError(
                    f"dataset shard {entry['file']} is malformed: array shapes do not agree"
                )
            scenes.append(TabletopScene.from_dict(json.loads(str(z["scene_json"]))))
            parts["scene_index"].append(np.full(T, len(scenes) - 1, dtype=np.int64))
            for k in (
                "starts",
                "goals",
                "trajectories",
                "start_region",
                "goal_region",
                "split",
                "task_id",
            ):
                parts[k].append(z[k])
    if not scenes:
        raise ValueError(f"dataset manifest {mpath} lists no shards")
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    return FrankaDataset(scenes=scenes, manifest=manifest, **cat)
