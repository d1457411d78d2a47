"""The PointMass2D dataset: its config keys, shard arrays and loader.

The shared layer (:mod:`bflightning.scenes.dataset`, :mod:`bflightning.scenes.shards`) writes,
resumes, verifies and locks; this module says what a planar shard holds. A dataset is a
directory::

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

from dataclasses import dataclass, field

import numpy as np

from bflightning.planar.collision2d import FCLChecker2D
from bflightning.scenes import dataset, shards
from bflightning.scenes.config import Bool, Int, Name, Num, NumList, check_fields
from bflightning.scenes.dataset import seed31
from bflightning.scenes.experts import scene_experts
from bflightning.scenes.planar.experts import (
    PlanarExpertConfig,
    PlanarExpertSpace,
    count_homotopy_classes,
)
from bflightning.scenes.planar.scenes import FAMILIES, generate_scene, sample_task
from bfref.scene import Scene2D

__all__ = [
    "FORMAT",
    "GENERATOR_VERSION",
    "DEFAULT_CONFIG",
    "SPEC",
    "Dataset2D",
    "validate_config",
    "load_config",
    "config_sha256",
    "scene_plan",
    "generate_scene_shard",
    "generate_dataset",
    "load_dataset",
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
#: Largest scene count per split: a shard per scene (the shipped configs use at most 400).
MAX_SCENES = 100_000
#: Largest shard (the arrays of one scene's experts, float32), bytes: the paper tier's is 10 MB.
MAX_SHARD_BYTES = 1 << 30

#: Every key's type and domain, checked before any work (docs/data.md, "The config, checked
#: before any work").
#: The upper bounds are far above every shipped config and keep one shard, one scene's obstacle
#: test grid and one expert's checks within a few hundred MB.
SCHEMA: dict = {
    "name": Name(),
    "seed": Int(0, 2**63 - 1),
    "scenes": {"train": Int(0, MAX_SCENES), "unseen": Int(0, MAX_SCENES)},
    "tasks_per_scene": Int(1, 100_000),
    "experts_per_task": Int(1, 1000),
    "waypoints": Int(2, 4096),
    "margin": Num(0.0, 0.5, lo_open=True),  # the point mass's radius; the workspace is [-1, 1]^2
    "min_task_distance": Num(0.0, 2.8),  # start-goal distance; 2.83 is the workspace diagonal
    "time_reversal": Bool(),
    "max_task_attempts": Int(1, 10_000),
    "expert_attempts": Int(1, 1000),
    "scene": {
        # > 0: a scene with no obstacles is no planning problem (occupancy 0 wrote empty scenes)
        "occupancy": Num(0.0, 0.9, lo_open=True),
        "size_range": NumList(Num(0.0, 2.0, lo_open=True), 2, 2),  # radius, half sizes
        "box_fraction": Num(0.0, 1.0),
        "occupancy_grid": Int(8, 1024),  # grid points per side of the occupancy estimate
    },
    "expert": {
        "max_checks": Int(1, 10_000_000),
        "subdivide": Num(1e-3, 10.0),
        "shortcut_iterations": Int(0, 100_000),
        "shortcut_clearance": Num(0.0, 0.5),
        "smoothing": NumList(Num(0.0, 1.0), 1, 16),
        "dense_checks_per_segment": Int(0, 1000),
    },
}


def _check(cfg: dict) -> None:
    """Domain checks of a merged planar config (one-line ``ValueError`` ``FIELD: problem``)."""
    check_fields(SCHEMA, cfg)
    if cfg["scenes"]["train"] + cfg["scenes"]["unseen"] < 1:
        raise ValueError("scenes: must hold at least one scene (train + unseen >= 1)")
    lo, hi = cfg["scene"]["size_range"]
    if lo > hi:
        raise ValueError(f"scene.size_range: must be [lo, hi] with lo <= hi, got {[lo, hi]}")
    directed = cfg["tasks_per_scene"] * (2 if cfg["time_reversal"] else 1)
    shard = directed * cfg["experts_per_task"] * cfg["waypoints"] * 2 * 4
    if shard > MAX_SHARD_BYTES:
        raise ValueError(
            f"tasks_per_scene x experts_per_task x waypoints: one scene's experts would take "
            f"{shard / 2**30:.1f} GiB, over the limit of {MAX_SHARD_BYTES / 2**30:g} GiB per shard"
        )
    _expert_config(cfg)  # the expert section's own checks


def _expert_config(cfg: dict) -> PlanarExpertConfig:
    e = dict(cfg["expert"])
    e["smoothing"] = tuple(e["smoothing"])
    return PlanarExpertConfig(**e)


def scene_plan(cfg: dict) -> list:
    """``[(global_index, split, family_index), ...]``: train scenes first, then unseen."""
    out = []
    for split in ("train", "unseen"):
        for i in range(cfg["scenes"][split]):
            out.append((len(out), split, i))
    return out


# -- generation --------------------------------------------------------------------------------
def _scene(cfg: dict, split: str, family_index: int) -> Scene2D:
    sc = cfg["scene"]
    return generate_scene(
        cfg["seed"],
        split,
        family_index,
        occupancy=sc["occupancy"],
        size_range=tuple(sc["size_range"]),
        box_fraction=sc["box_fraction"],
        occupancy_grid=sc["occupancy_grid"],
    )


def _directed_tasks(tasks: list, base, time_reversal: bool):
    """``(starts, goals, trajectories, task_id)`` of the sampled tasks (TaskExperts) with ids
    ``base``, plus with ``time_reversal`` their reversed copies (start and goal swapped,
    waypoints reversed, id ``+ 1``), sorted by id."""
    starts = np.array([t.start for t in tasks])
    goals = np.array([t.goal for t in tasks])
    trajs = np.stack([t.trajectories for t in tasks])
    if not time_reversal:
        return starts, goals, trajs, base
    starts, goals = np.concatenate([starts, goals]), np.concatenate([goals, starts])
    trajs = np.concatenate([trajs, trajs[:, :, ::-1]])
    task_id = np.concatenate([base, base + 1])
    order = np.argsort(task_id, kind="stable")
    return starts[order], goals[order], trajs[order], task_id[order]


def generate_scene_shard(
    cfg: dict, global_index: int, split: str, family_index: int, progress=None
) -> dict:
    """All arrays of one scene's shard (see the module docstring), a pure function of the config.

    For task slot ``j`` and attempt ``a`` the task is drawn from
    ``default_rng([seed, family, i, 1, j, a])``; expert ``k`` of try ``r`` uses OMPL seed
    ``seed31(seed, family, i, 2, j, a, k, r)``. A task is dropped (and slot ``j`` retried with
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
    seed, fam = cfg["seed"], FAMILIES[split]
    scene = _scene(cfg, split, family_index)
    ecfg = _expert_config(cfg)
    margin = float(cfg["margin"])
    checker = FCLChecker2D(scene, margin)
    space = PlanarExpertSpace(checker, FCLChecker2D(scene, margin + ecfg.shortcut_clearance), ecfg)
    where = f"scene {global_index} ({split} {family_index})"

    def draw(j, a):
        rng = np.random.default_rng([seed, fam, family_index, 1, j, a])
        try:
            start, goal = sample_task(checker, rng, min_distance=float(cfg["min_task_distance"]))
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
        return start, goal, None

    def seed_of(j, a, k, r):
        return seed31(seed, fam, family_index, 2, j, a, k, r)

    def failure(j):
        return (
            f"{where}: task slot {j} failed {cfg['max_task_attempts']} times "
            "(no expert trajectories found)"
        )

    slots = range(cfg["tasks_per_scene"])
    tasks, failed_tasks, failed_traj = scene_experts(
        space, cfg, ecfg, slots, draw, seed_of, failure, progress
    )
    centres = np.concatenate([scene.circles[:, :2], scene.boxes[:, :2]], axis=0)
    classes = [count_homotopy_classes(t.trajectories, t.start, t.goal, centres) for t in tasks]
    K = cfg["experts_per_task"]
    base = 2 * (global_index * cfg["tasks_per_scene"] + np.arange(cfg["tasks_per_scene"]))
    starts, goals, trajs, task_id = _directed_tasks(tasks, base, cfg["time_reversal"])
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


def _entry(job, arrays) -> dict:
    g, split, i = job
    return {
        "scene_index": g,
        "split": split,
        "family_index": i,
        "tasks": int(arrays["task_id"].shape[0]),
    }


def _scene_counts(entries: list) -> dict:
    return {
        "train_scenes": sum(e["split"] == "train" for e in entries),
        "unseen_scenes": sum(e["split"] == "unseen" for e in entries),
    }


def _seeds(cfg: dict) -> dict:
    return {
        "family_seed": cfg["seed"],
        "scene_rng": "default_rng([seed, family, i]), family train=0 unseen=1",
        "task_rng": "default_rng([seed, family, i, 1, slot, attempt])",
        "ompl_seed": "default_rng([seed, family, i, 2, slot, attempt, k, try])"
        ".integers(1, 2**31 - 1)",
    }


def _tasks_per_shard(cfg: dict) -> int:
    return cfg["tasks_per_scene"]


SPEC = dataset.DatasetSpec(
    format=FORMAT,
    generator_version=GENERATOR_VERSION,
    defaults=DEFAULT_CONFIG,
    check=_check,
    plan=scene_plan,
    generate=generate_scene_shard,
    tasks_per_shard=_tasks_per_shard,
    entry=_entry,
    seeds=_seeds,
    scene_counts=_scene_counts,
)
validate_config = SPEC.validate_config
load_config = SPEC.load_config
config_sha256 = SPEC.config_sha256
generate_dataset = SPEC.generate_dataset


# -- loading -----------------------------------------------------------------------------------
def load_dataset(path, *, verify: bool = True) -> Dataset2D:
    """Load a planar dataset directory (:func:`bflightning.scenes.shards.read_dataset`).

    Parameters
    ----------
    path : directory holding ``manifest.json`` and its shards
    verify : bool, default True: check each shard's sha256 against the manifest

    Returns
    -------
    Dataset2D; a one-line ``ValueError`` names a missing, corrupt or malformed file
    """
    manifest, parts = shards.read_dataset(path, FORMAT, verify=verify)

    def check(g, entry, z, T):
        if int(z["scene_index"]) != g or int(entry["scene_index"]) != g:
            raise ValueError("scene index out of order")
        if (
            z["trajectories"].dtype != np.float32
            or z["trajectories"].shape[0] != T
            or z["starts"].shape != (T, 2)
            or z["goals"].shape != (T, 2)
        ):
            raise ValueError("array shapes do not agree")

    def read_scene(z):
        return Scene2D(z["circles"], z["boxes"], z["workspace"]), str(z["split"])

    read, arrays = shards.gather_shards(path, parts, ("starts", "goals", "trajectories",
                                                      "task_id"), check, read_scene)
    return Dataset2D(
        scenes=[sc for sc, _ in read],
        scene_split=np.array([split for _, split in read]),
        starts=arrays["starts"],
        goals=arrays["goals"],
        trajectories=arrays["trajectories"],
        scene_index=arrays["scene_index"],
        task_id=arrays["task_id"].astype(np.int64),
        config=manifest["config"],
    )
