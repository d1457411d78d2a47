"""The Franka joint-space dataset: its config keys, shard arrays and loader.

The shared layer (:mod:`bflightning.scenes.dataset`, :mod:`bflightning.scenes.shards`) writes
the shards atomically, resumes, verifies, locks and reports progress exactly as for the point
mass; this module says what a Franka shard holds. The layout::

    manifest.json            format, generator config and its sha256, seeds, counts, shards
    shard-00000.npz          one tabletop scene and all its tasks
    ...

Tasks are split by region, not by scene: **training tasks start in region A** (``A->B, A->C,
A->D``) and **evaluation tasks start in the other regions** (``B->*``, ``C->*``, ``D->*``), which
are quarter turns of training tasks in the symmetric scene (the zero-shot transfer of the paper's
Table II). There is no time reversal (a reversed training task would start outside A).

``tasks_per_pair`` tasks are drawn for each training pair and ``eval_tasks_per_pair`` (default:
``tasks_per_pair``) for each evaluation pair. With ``heldout_tasks_per_pair: h`` the last ``h``
slots of each training pair are stored with split ``"heldout"``: region-A tasks that no training
run sees, so the in-distribution evaluation set is a property of the dataset, not of a seed.
Both keys are left out of ``config_sha256`` while unset (``null``), so datasets written before
they existed keep their digest.

=================  ================  ======================================================
key                shape, dtype      meaning
=================  ================  ======================================================
obstacles          (k, 7) float64    boxes ``[cx, cy, cz, hx, hy, hz, yaw]``, world (base) frame
scene_json         () str            the TabletopScene as JSON (``TabletopScene.from_dict``)
scene_index        () int64          scene number
starts, goals      (T, 7) float64    configurations (radians, float32-representable)
p_starts, p_goals  (T, 3) float64    their IK targets, world frame
start_region       (T,) str          "A".."D"; ``goal_region`` likewise
split              (T,) str          "train" (starts in A), "heldout" (starts in A, never
                                     trained on) or "eval"
trajectories       (T, K, N, 7) f32  experts, ``[t, k, 0] == starts[t]``, ``[t, k, -1] == goals[t]``
task_id            (T,) int64        unique over the dataset
config_sha256      () str            sha256 of the canonical JSON of the generator config
=================  ================  ======================================================
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from bflightning.franka.collision import FrankaCollisionChecker
from bflightning.franka.ik import IKSolver, sample_task
from bflightning.franka.scene import TabletopScene, default_scene, random_scene
from bflightning.robots import DEFAULT_ROBOT, ROBOTS, get_robot, load_robot
from bflightning.scenes import dataset, shards
from bflightning.scenes.config import (
    Choice,
    Int,
    Name,
    Num,
    NumList,
    Optional,
    check_fields,
    show,
)
from bflightning.scenes.dataset import seed31
from bflightning.scenes.experts import scene_experts
from bflightning.scenes.franka.experts import JointExpertConfig, JointExpertSpace

__all__ = [
    "FORMAT",
    "GENERATOR_VERSION",
    "DEFAULT_CONFIG",
    "SPEC",
    "FrankaDataset",
    "validate_config",
    "load_config",
    "config_sha256",
    "scene_plan",
    "generate_scene_shard",
    "generate_dataset",
    "load_dataset",
]

FORMAT = "bridgeflow-franka/1"
GENERATOR_VERSION = 1

#: Generator config with every allowed key and its default.
DEFAULT_CONFIG: dict = {
    "name": "franka",
    "robot": DEFAULT_ROBOT,
    "seed": 0,
    "scenes": 1,
    "scene": {"kind": "default", "n_motif": 2},
    "train_pairs": ["AB", "AC", "AD"],
    "eval_pairs": ["BA", "BC", "BD", "CA", "CB", "CD", "DA", "DB", "DC"],
    "tasks_per_pair": 1,
    "eval_tasks_per_pair": None,
    "heldout_tasks_per_pair": None,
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


def _expert_config(cfg: dict) -> JointExpertConfig:
    e = dict(cfg["expert"])
    e["smoothing"] = tuple(e["smoothing"])
    return JointExpertConfig(**e)


#: Largest shard (one scene's experts, float32), bytes: the medium tier's is under 20 MB.
MAX_SHARD_BYTES = 1 << 30


def _pairs(value):
    """A problem with a list of region pairs (``["AB", ...]``), or None."""
    if not isinstance(value, list) or not all(
        isinstance(p, str) and len(p) == 2 and set(p) <= set("ABCD") and p[0] != p[1]
        for p in value
    ):
        return f"must be a list of region pairs like 'AB', got {show(value)}"
    if not value:
        return "must name at least one region pair (no pairs, no tasks)"
    if len(set(value)) != len(value):
        return f"names a pair twice: {value}"
    return None


#: Every key's type and domain, checked before any work (docs/data.md, "The config, checked
#: before any work").
#: Upper bounds far above the shipped configs; the lower bounds of the radian steps keep one
#: motion's checked configurations (about 6 rad / step) in the tens of thousands.
SCHEMA: dict = {
    "name": Name(),
    "robot": Choice(tuple(ROBOTS)),  # a registered robot description (bflightning.robots)
    "seed": Int(0, 2**63 - 1),
    "scenes": Int(1, 100_000),
    "scene": {"kind": Choice(("default", "random")), "n_motif": Int(0, 16)},
    "train_pairs": _pairs,
    "eval_pairs": _pairs,
    "tasks_per_pair": Int(1, 10_000),
    "eval_tasks_per_pair": Optional(Int(1, 10_000)),
    "heldout_tasks_per_pair": Optional(Int(0, 10_000)),
    "experts_per_task": Int(1, 1000),
    "waypoints": Int(2, 4096),
    "margin": Num(0.0, 0.2),  # metres added to every sphere
    "max_task_attempts": Int(1, 10_000),
    "expert_attempts": Int(1, 1000),
    "expert": {
        "max_checks": Int(1, 10_000_000),
        "resolution": Num(1e-4, 1.0),
        "subdivide": Num(1e-3, 10.0),
        "shortcut_iterations": Int(0, 100_000),
        "shortcut_clearance": Num(0.0, 0.2),
        "smoothing": NumList(Num(0.0, 1.0), 1, 16),
        "spacing": Num(1e-4, 1.0),
        "dense_resolution": Num(1e-4, 1.0),
    },
}


def _check_pairs(name: str, pairs, *, from_a: bool) -> None:
    if from_a and any(p[0] != "A" for p in pairs):
        raise ValueError(f"{name}: must all start in region A, got {pairs}")
    if not from_a and any(p[0] == "A" for p in pairs):
        raise ValueError(f"{name}: must not start in region A, got {pairs}")


def _check(cfg: dict) -> None:
    """Domain checks of a merged Franka config (one-line ``ValueError`` ``FIELD: problem``)."""
    check_fields(SCHEMA, cfg)
    if _heldout(cfg) >= cfg["tasks_per_pair"]:
        raise ValueError(
            f"heldout_tasks_per_pair: ({_heldout(cfg)}) must be below tasks_per_pair "
            f"({cfg['tasks_per_pair']}): no training task would be left"
        )
    if cfg["scene"]["kind"] == "random" and cfg["scene"]["n_motif"] < 1:
        raise ValueError("scene.n_motif: must be >= 1 for a random scene (0 gives no obstacles)")
    _check_pairs("train_pairs", cfg["train_pairs"], from_a=True)
    _check_pairs("eval_pairs", cfg["eval_pairs"], from_a=False)
    tasks = (len(cfg["train_pairs"]) * cfg["tasks_per_pair"]
             + len(cfg["eval_pairs"]) * _eval_per_pair(cfg))
    shard = tasks * cfg["experts_per_task"] * cfg["waypoints"] * get_robot(cfg["robot"]).dof * 4
    if shard > MAX_SHARD_BYTES:
        raise ValueError(
            f"tasks_per_pair x experts_per_task x waypoints: one scene's experts would take "
            f"{shard / 2**30:.1f} GiB, over the limit of {MAX_SHARD_BYTES / 2**30:g} GiB per shard"
        )
    _expert_config(cfg)


def _eval_per_pair(cfg: dict) -> int:
    e = cfg["eval_tasks_per_pair"]
    return cfg["tasks_per_pair"] if e is None else e


def _heldout(cfg: dict) -> int:
    return cfg["heldout_tasks_per_pair"] or 0


def _slots(cfg: dict) -> list:
    """``[((pair_number, (pair, split)), slot), ...]`` in shard order: train pairs first."""
    pairs = [(p, "train") for p in cfg["train_pairs"]] + [(p, "eval") for p in cfg["eval_pairs"]]
    n_train = cfg["tasks_per_pair"]
    out = []
    for pi, (pair, split) in enumerate(pairs):
        n = n_train if split == "train" else _eval_per_pair(cfg)
        for j in range(n):
            sp = "heldout" if split == "train" and j >= n_train - _heldout(cfg) else split
            out.append(((pi, (pair, sp)), j))
    return out


def _hashed(cfg: dict) -> dict:
    """The config as hashed: the optional count keys dropped while unset, the robot while it is
    the Panda (so every Panda dataset keeps its hash and manifest)."""
    return {
        k: v
        for k, v in cfg.items()
        if not (k in ("eval_tasks_per_pair", "heldout_tasks_per_pair") and v is None)
        and not (k == "robot" and v == DEFAULT_ROBOT)
    }


def scene_plan(cfg: dict) -> list:
    """``[(scene_index,), ...]``, one job per scene."""
    return [(i,) for i in range(cfg["scenes"])]


def _scene(cfg: dict, i: int):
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
    ``seed31(seed, i, 2, p, j, a, k, r)``. A task is redrawn when RRT-Connect fails or fewer
    than ``experts_per_task`` trajectories survive ``expert_attempts`` tries each.
    """
    seed = cfg["seed"]
    scene = _scene(cfg, i)
    ecfg = _expert_config(cfg)
    margin = float(cfg["margin"])
    robot = load_robot(cfg["robot"])
    checker = FrankaCollisionChecker(scene, margin=margin, robot=robot)
    sc_checker = FrankaCollisionChecker(scene, margin=margin + ecfg.shortcut_clearance,
                                        robot=robot)
    space = JointExpertSpace(checker, sc_checker, ecfg)
    solver = IKSolver(checker.robot)

    def draw(slot, a):
        (pi, (pair, _)), j = slot
        rng = np.random.default_rng([seed, i, 1, pi, j, a])
        try:
            task = sample_task(scene, pair[0], pair[1], rng, checker=checker, solver=solver)
        except ValueError:
            return None
        qs = _float32_task(checker.robot, checker, task.q_start)
        qg = _float32_task(checker.robot, checker, task.q_goal)
        return None if qs is None or qg is None else (qs, qg, task)

    def seed_of(slot, a, k, r):
        (pi, _), j = slot
        return seed31(seed, i, 2, pi, j, a, k, r)

    def failure(slot):
        (_, (pair, _)), j = slot
        return (
            f"scene {i}: task {pair} slot {j} failed {cfg['max_task_attempts']} "
            "times (no IK solution or no expert trajectories)"
        )

    slots = _slots(cfg)
    tasks, failed_tasks, failed_traj = scene_experts(
        space, cfg, ecfg, slots, draw, seed_of, failure, progress
    )
    splits = [split for (_, (_, split)), _ in slots]
    rows = [
        (t.info, t.start, t.goal, t.trajectories, sp) for t, sp in zip(tasks, splits, strict=True)
    ]
    solver.close()
    T, K = len(rows), cfg["experts_per_task"]
    per_scene = _tasks_per_shard(cfg)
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
            "planned": T * K,
            "failed_tasks": failed_tasks,
            "failed_trajectories": failed_traj,
        },
    }


def _entry(job, arrays) -> dict:
    out = {
        "scene_index": job[0],
        "tasks": int(len(arrays["task_id"])),
        "train_tasks": int(np.sum(arrays["split"] == "train")),
    }
    heldout = int(np.sum(arrays["split"] == "heldout"))
    if heldout:  # only datasets that hold tasks out say so (older manifests stay as they were)
        out["heldout_tasks"] = heldout
    return out


def _task_counts(entries: list) -> dict:
    out = {"train_tasks": sum(e["train_tasks"] for e in entries)}
    heldout = sum(e.get("heldout_tasks", 0) for e in entries)
    if heldout:
        out["heldout_tasks"] = heldout
    return out


def _seeds(cfg: dict) -> dict:
    return {
        "ik_rng": "default_rng([seed, scene, 1, pair, slot, attempt])",
        "ompl_seed": "default_rng([seed, scene, 2, pair, slot, attempt, k, try])"
        ".integers(1, 2**31 - 1)",
        "random_scene_rng": "default_rng([seed, scene, 0])",
    }


def _tasks_per_shard(cfg: dict) -> int:
    return len(cfg["train_pairs"]) * cfg["tasks_per_pair"] + len(cfg["eval_pairs"]) * (
        _eval_per_pair(cfg)
    )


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
    task_counts=_task_counts,
    hash_format=True,
    hashed=_hashed,
)
validate_config = SPEC.validate_config
load_config = SPEC.load_config
config_sha256 = SPEC.config_sha256
generate_dataset = SPEC.generate_dataset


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

    @property
    def robot(self) -> str:
        """The robot the dataset was generated for (its config's ``robot``; the Panda for
        datasets written before robot descriptions)."""
        return str(self.manifest.get("config", {}).get("robot", DEFAULT_ROBOT))


def load_dataset(path, *, verify: bool = True) -> FrankaDataset:
    """Load a Franka dataset directory (:func:`bflightning.scenes.shards.read_dataset`).

    Parameters
    ----------
    path : directory holding ``manifest.json`` and its shards
    verify : bool, default True: check each shard's sha256 against the manifest

    Returns
    -------
    FrankaDataset; a one-line ``ValueError`` names a missing, corrupt or malformed file
    """
    manifest, parts = shards.read_dataset(path, FORMAT, verify=verify)
    keys = ("starts", "goals", "trajectories", "start_region", "goal_region", "split", "task_id")

    d = get_robot(manifest.get("config", {}).get("robot", DEFAULT_ROBOT)).dof

    def check(g, entry, z, T):
        if (
            z["starts"].shape != (T, d)
            or z["trajectories"].shape[0] != T
            or z["trajectories"].shape[-1] != d
        ):
            raise ValueError("array shapes do not agree")

    def read_scene(z):
        return TabletopScene.from_dict(json.loads(str(z["scene_json"])))

    scenes, cat = shards.gather_shards(path, parts, keys, check, read_scene)
    return FrankaDataset(scenes=scenes, manifest=manifest, **cat)
