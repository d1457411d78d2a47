"""The arm's dataset on MotionBenchMaker-like worlds (:mod:`bflightning.scenes.franka.worlds`):
config, shards, loader and MoveIt export.

The shared layer (:mod:`bflightning.scenes.dataset`) writes, resumes, verifies and locks the
shards as for every robot; the expert pipeline is the shared one
(:class:`bflightning.scenes.franka.experts.JointExpertSpace` on
``FrankaCollisionChecker(world)``). **Each shard is one world**: shard ``i`` is world
``j = i // F`` of family ``families[i % F]`` (``F`` families, interleaved so that any prefix of
the shards covers every family). **Splits are by world**: the last
``heldout_worlds_per_family`` worlds of each family are held out: every task of theirs is
stored with split ``"eval"`` (as the tabletop's unseen tasks; training reads it as the
``"unseen"`` split, :meth:`bflightning.spaces.JointSpace.task_split`), the others are
``"train"`` (validation holds some of their tasks out, :func:`bflightning.scenes.split.
validation_split`).

A world is accepted when the ready pose (float32) is collision-free at ``margin`` and at least
one grasp (and, when a task starts there, ``table_under_pick``'s under-table start) has a valid
IK solution; otherwise it is redrawn (``max_world_attempts``). Its tasks are the kinds listed in
``tasks``, ``"START-GOAL"`` with START one of ``bench`` (the family's benchmark start: the ready
pose, or the under-table IK pose of ``table_under_pick``), ``ready``, ``random`` (uniform in the
limits, collision-free) and GOAL one of ``grasp`` (IK at a grasp of a can found solvable when
the world was accepted, solved again with the task's seeds) or ``random``. Every start and goal
is float32-representable and valid (limits + FCL at ``margin``; sampled with the stricter
``margin + expert.shortcut_clearance``, :func:`_accept_world`).

=================  ================  ======================================================
key                shape, dtype      meaning
=================  ================  ======================================================
scene_json         () str            ``json.dumps(world.to_dict())`` (:meth:`World.from_dict`)
scene_index        () int64          shard number ``i``
family             () str            the world's family; ``world_index`` () int64 is ``j``
starts, goals      (T, 7) float64    configurations (radians, float32-representable)
p_starts, p_goals  (T, 3) float64    their grasp-target positions (FK), world frame
start_region       (T,) str          the family (FrankaDataset's field)
goal_region        (T,) str          the task kind, e.g. ``"bench-grasp"``
goal_target        (T,) str          the grasped primitive ("" for a random goal)
split              (T,) str          "train" or "eval" (a held-out world's)
trajectories       (T, K, N, 7) f32  experts, ``[t, k, 0] == starts[t]``, ``[t, k, -1] == goals[t]``
task_id            (T,) int64        unique over the dataset
config_sha256      () str            sha256 of the canonical JSON of the generator config
=================  ================  ======================================================

MoveIt export (:func:`write_moveit`): every task of the dataset as a benchmark problem,
``moveit/<family>/sceneNNNN.yaml`` and ``requestNNNN.yaml`` (``NNNN`` from 0001, over that
family's tasks in shard order), readable by
:func:`bflightning.scenes.franka.moveit.read_moveit_scene` / ``read_moveit_request``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from bflightning.franka.collision import FrankaCollisionChecker
from bflightning.franka.ik import IKSolver
from bflightning.franka.robot import DEFAULT_FINGER
from bflightning.franka.world import World
from bflightning.scenes import dataset, shards
from bflightning.scenes.config import Choice, Int, Name, Num, check_fields, show
from bflightning.scenes.dataset import seed31
from bflightning.scenes.experts import scene_experts
from bflightning.scenes.franka import data as tabletop
from bflightning.scenes.franka import moveit
from bflightning.scenes.franka.experts import JointExpertSpace
from bflightning.scenes.franka.worlds import (
    FAMILIES,
    READY,
    grasp_configuration,
    grasp_targets,
    sample_world,
    under_table_target,
)

__all__ = [
    "FORMAT",
    "GENERATOR_VERSION",
    "DEFAULT_CONFIG",
    "SPEC",
    "START_KINDS",
    "GOAL_KINDS",
    "validate_config",
    "load_config",
    "config_sha256",
    "world_plan",
    "generate_world_shard",
    "generate_dataset",
    "load_dataset",
    "load_arm_dataset",
    "write_moveit",
    "is_worlds_config",
]

FORMAT = "bridgeflow-franka-worlds/1"
GENERATOR_VERSION = 1
START_KINDS = ("bench", "ready", "random")
GOAL_KINDS = ("grasp", "random")
#: uniform draws (one batch) for a random valid configuration
RANDOM_DRAWS = 256

DEFAULT_CONFIG: dict = {
    "name": "franka-worlds",
    "generator": "worlds",
    "seed": 0,
    "families": list(FAMILIES),
    "worlds_per_family": 1,
    "heldout_worlds_per_family": 0,
    "tasks": ["bench-grasp", "random-grasp", "bench-random"],
    "experts_per_task": 4,
    "waypoints": 64,
    "margin": 0.01,
    "max_world_attempts": 20,
    "max_task_attempts": 5,
    "expert_attempts": 3,
    "expert": dict(tabletop.DEFAULT_CONFIG["expert"]),
}


def _families(value):
    if not (isinstance(value, list) and value and all(v in FAMILIES for v in value)):
        return f"must be a non-empty list of families from {', '.join(FAMILIES)}, got {show(value)}"
    if len(set(value)) != len(value):
        return f"names a family twice: {value}"
    return None


def _tasks(value):
    kinds = {f"{s}-{g}" for s in START_KINDS for g in GOAL_KINDS}
    if not (isinstance(value, list) and 1 <= len(value) <= 1000
            and all(v in kinds for v in value)):
        return (f"must be a list of 1 to 1000 task kinds START-GOAL (START in "
                f"{', '.join(START_KINDS)}, GOAL in {', '.join(GOAL_KINDS)}), got {show(value)}")
    return None


SCHEMA: dict = {
    "name": Name(),
    "generator": Choice(("worlds",)),
    "seed": Int(0, 2**63 - 1),
    "families": _families,
    "worlds_per_family": Int(1, 100_000),
    "heldout_worlds_per_family": Int(0, 100_000),
    "tasks": _tasks,
    "experts_per_task": Int(1, 1000),
    "waypoints": Int(2, 4096),
    "margin": Num(0.0, 0.2),
    "max_world_attempts": Int(1, 10_000),
    "max_task_attempts": Int(1, 10_000),
    "expert_attempts": Int(1, 1000),
    "expert": tabletop.SCHEMA["expert"],
}


def _check(cfg: dict) -> None:
    """Domain checks of a merged config (one-line ``ValueError`` ``FIELD: problem``)."""
    check_fields(SCHEMA, cfg)
    if cfg["heldout_worlds_per_family"] >= cfg["worlds_per_family"]:
        raise ValueError(
            f"heldout_worlds_per_family: ({cfg['heldout_worlds_per_family']}) must be below "
            f"worlds_per_family ({cfg['worlds_per_family']}): no training world would be left")
    shard = len(cfg["tasks"]) * cfg["experts_per_task"] * cfg["waypoints"] * 7 * 4
    if shard > tabletop.MAX_SHARD_BYTES:
        raise ValueError(f"tasks x experts_per_task x waypoints: one world's experts would take "
                         f"{shard / 2**30:.1f} GiB, over the limit of "
                         f"{tabletop.MAX_SHARD_BYTES / 2**30:g} GiB per shard")
    tabletop._expert_config(cfg)


def world_plan(cfg: dict) -> list:
    """``[(shard_index,), ...]``, one job per world (``worlds_per_family x families``)."""
    return [(i,) for i in range(cfg["worlds_per_family"] * len(cfg["families"]))]


def _world_of(cfg: dict, i: int) -> tuple[str, int, str]:
    """``(family, world_index, split)`` of shard ``i``."""
    F = len(cfg["families"])
    j = i // F
    held = j >= cfg["worlds_per_family"] - cfg["heldout_worlds_per_family"]
    return cfg["families"][i % F], j, "eval" if held else "train"


def _float32(robot, checker, q):
    return tabletop._float32_task(robot, checker, q)


def _random_configuration(robot, checker, rng):
    """A uniform valid float32 configuration (one batch of :data:`RANDOM_DRAWS`), or None."""
    lo, hi = robot.limits
    Q = rng.uniform(lo, hi, size=(RANDOM_DRAWS, len(lo))).astype(np.float32).astype(np.float64)
    Q = Q[robot.within_limits(Q)]
    free = ~checker.in_collision(Q)
    return Q[int(np.argmax(free))] if free.any() else None


def _solvable(solver, checker, grasps, rng) -> list:
    """The grasps (their reached targets, as Grasp) that had a valid IK solution."""
    out = []
    for g in grasps:
        got = grasp_configuration(solver, checker, g, rng)
        if got is not None:
            out.append(g._replace(position=got[1]))
    return out


def _accept_world(cfg, i, family, solver, margin: float, clearance: float, first: int = 0):
    """The first accepted world of shard ``i``: ``(world, checker, clear, grasps, under)``,
    ``checker`` at ``margin`` and ``clear`` at ``margin + clearance`` (every sampled start and
    goal keeps the shortcut clearance: a grasp that hugs its can at the bare margin leaves the
    smoothed experts no room to end there). Attempts ``first, first + 1, ...``; the attempt
    number comes first in the result."""
    needs_under = family == "table_under_pick" and any(
        t.startswith("bench-") for t in cfg["tasks"])
    for a in range(first, cfg["max_world_attempts"]):
        rng = np.random.default_rng([cfg["seed"], i, 0, a])
        try:
            world = sample_world(family, rng)
        except ValueError:  # no room for the objects: redraw
            continue
        clear = FrankaCollisionChecker(world, margin=margin + clearance)
        if _float32(clear.robot, clear, READY) is None:
            continue
        under = _solvable(solver, clear, under_table_target(world), rng) if needs_under else []
        if needs_under and not under:
            continue
        grasps = _solvable(solver, clear, grasp_targets(family, world, rng), rng)
        if grasps:
            return a, world, FrankaCollisionChecker(world, margin=margin), clear, grasps, under
    raise ValueError(f"world {i} ({family}): no world with a free ready pose and a solvable "
                     f"grasp in {cfg['max_world_attempts']} attempts")


def _world_tasks(cfg, i, family, ecfg, solver, checker, clear, grasps, under, slots):
    """:func:`bflightning.scenes.experts.scene_experts` on one accepted world (its tasks,
    failed tasks, failed trajectories); a one-line ValueError when a slot fails every attempt."""
    seed = cfg["seed"]
    robot = checker.robot
    space = JointExpertSpace(checker, clear, ecfg)

    def start_of(kind, rng):
        if kind == "ready" or (kind == "bench" and family != "table_under_pick"):
            return _float32(robot, clear, READY), ""
        if kind == "bench":
            g = under[int(rng.integers(len(under)))]
        else:
            return _random_configuration(robot, clear, rng), ""
        q = solver.solve_pose(g.position, g.quaternion, rng, checker=clear, polish=True)
        return (None if q is None else _float32(robot, clear, q)), g.target

    def goal_of(kind, rng):
        if kind == "random":
            return _random_configuration(robot, clear, rng), ""
        g = grasps[int(rng.integers(len(grasps)))]
        q = solver.solve_pose(g.position, g.quaternion, rng, checker=clear, polish=True)
        return (None if q is None else _float32(robot, clear, q)), g.target

    def draw(slot, a):
        s, kind = slot
        rng = np.random.default_rng([seed, i, 1, s, a])
        start_kind, goal_kind = kind.split("-")
        qs, _ = start_of(start_kind, rng)
        qg, target = goal_of(goal_kind, rng)
        if qs is None or qg is None or np.array_equal(qs, qg):
            return None
        return qs, qg, (kind, target)

    def seed_of(slot, a, k, r):
        return seed31(seed, i, 2, slot[0], a, k, r)

    def failure(slot):
        return (f"world {i} ({family}): task {slot[1]} slot {slot[0]} failed "
                f"{cfg['max_task_attempts']} times (no IK solution or no expert trajectories)")

    return scene_experts(space, cfg, ecfg, slots, draw, seed_of, failure)


def generate_world_shard(cfg: dict, i: int, progress=None) -> dict:
    """All arrays of world ``i``'s shard, a pure function of ``(cfg, i)``.

    World attempt ``a``: ``default_rng([seed, i, 0, a])`` draws the world, its grasp offsets and
    the IK seeds of its acceptance; task slot ``s``, attempt ``a``: ``default_rng([seed, i, 1,
    s, a])``; expert ``k``, try ``r``: OMPL seed ``seed31(seed, i, 2, s, a, k, r)``. When a
    task slot fails all its attempts the world is redrawn (the next world attempt); the task
    seeds do not depend on the world attempt.
    """
    family, j, split = _world_of(cfg, i)
    ecfg = tabletop._expert_config(cfg)
    margin = float(cfg["margin"])
    solver = IKSolver()
    slots = list(enumerate(cfg["tasks"]))
    attempt, failed_worlds = 0, 0
    while True:
        attempt, world, checker, clear, grasps, under = _accept_world(
            cfg, i, family, solver, margin, ecfg.shortcut_clearance, attempt)
        try:
            tasks, failed_tasks, failed_traj = _world_tasks(
                cfg, i, family, ecfg, solver, checker, clear, grasps, under, slots)
            break
        except ValueError:  # a task of this world failed every attempt: redraw the world
            failed_worlds += 1
            attempt += 1
    if progress is not None:
        progress(len(slots))
    robot = checker.robot
    solver.close()
    T, K = len(tasks), cfg["experts_per_task"]
    starts = np.stack([t.start for t in tasks])
    goals = np.stack([t.goal for t in tasks])
    return {
        "scene_json": np.array(json.dumps(world.to_dict())),
        "scene_index": np.int64(i),
        "family": np.array(family),
        "world_index": np.int64(j),
        "starts": starts,
        "goals": goals,
        "p_starts": robot.ee_position(starts),
        "p_goals": robot.ee_position(goals),
        "start_region": np.array([family] * T),
        "goal_region": np.array([t.info[0] for t in tasks]),
        "goal_target": np.array([t.info[1] for t in tasks]),
        "split": np.array([split] * T),
        "trajectories": np.ascontiguousarray(np.stack([t.trajectories for t in tasks]),
                                             np.float32),
        "task_id": (i * len(cfg["tasks"]) + np.arange(T)).astype(np.int64),
        "config_sha256": np.array(config_sha256(cfg)),
        "stats": {"tasks": T, "trajectories": T * K, "planned": T * K,
                  "failed_tasks": failed_tasks, "failed_trajectories": failed_traj,
                  "failed_worlds": failed_worlds},
    }


def _entry(job, arrays) -> dict:
    split = arrays["split"]
    return {"scene_index": job[0], "family": str(arrays["family"]),
            "world_index": int(arrays["world_index"]), "tasks": int(len(arrays["task_id"])),
            "train_tasks": int(np.sum(split == "train")),
            "heldout_tasks": int(np.sum(split == "eval"))}


def _scene_counts(entries: list) -> dict:
    fams = {}
    for e in entries:
        fams[e["family"]] = fams.get(e["family"], 0) + 1
    return {"worlds_per_family": fams,
            "heldout_worlds": sum(1 for e in entries if e["heldout_tasks"])}


def _task_counts(entries: list) -> dict:
    return {"train_tasks": sum(e["train_tasks"] for e in entries),
            "heldout_tasks": sum(e["heldout_tasks"] for e in entries)}


def _seeds(cfg: dict) -> dict:
    return {
        "world_rng": "default_rng([seed, world, 0, attempt])",
        "task_rng": "default_rng([seed, world, 1, slot, attempt])",
        "ompl_seed": "default_rng([seed, world, 2, slot, attempt, k, try])"
        ".integers(1, 2**31 - 1)",
    }


def _tasks_per_shard(cfg: dict) -> int:
    return len(cfg["tasks"])


SPEC = dataset.DatasetSpec(
    format=FORMAT,
    generator_version=GENERATOR_VERSION,
    defaults=DEFAULT_CONFIG,
    check=_check,
    plan=world_plan,
    generate=generate_world_shard,
    tasks_per_shard=_tasks_per_shard,
    entry=_entry,
    seeds=_seeds,
    scene_counts=_scene_counts,
    task_counts=_task_counts,
)
validate_config = SPEC.validate_config
load_config = SPEC.load_config
config_sha256 = SPEC.config_sha256
generate_dataset = SPEC.generate_dataset


def load_dataset(path, *, verify: bool = True) -> tabletop.FrankaDataset:
    """Load a worlds dataset directory; ``scenes`` are :class:`World` objects (one per shard).

    Parameters
    ----------
    path : directory holding ``manifest.json`` and its shards
    verify : bool, default True: check each shard's sha256 against the manifest

    Returns
    -------
    FrankaDataset (``start_region`` the family, ``goal_region`` the task kind); a one-line
    ``ValueError`` names a missing, corrupt or malformed file
    """
    manifest, parts = shards.read_dataset(path, FORMAT, verify=verify)
    keys = ("starts", "goals", "trajectories", "start_region", "goal_region", "split", "task_id")

    def check(g, entry, z, T):
        if (z["starts"].shape != (T, 7) or z["goals"].shape != (T, 7)
                or z["trajectories"].shape[0] != T or z["trajectories"].shape[-1] != 7):
            raise ValueError("array shapes do not agree")

    def read_scene(z):
        return World.from_dict(json.loads(str(z["scene_json"])))

    scenes, cat = shards.gather_shards(path, parts, keys, check, read_scene)
    return tabletop.FrankaDataset(scenes=scenes, manifest=manifest, **cat)


def load_arm_dataset(path, *, verify: bool = True) -> tabletop.FrankaDataset:
    """Either arm dataset by its manifest's ``format``: a worlds dataset (:func:`load_dataset`)
    or a tabletop one (:func:`bflightning.scenes.franka.data.load_dataset`)."""
    try:
        fmt = json.loads((Path(path) / shards.MANIFEST).read_text()).get("format")
    except (OSError, ValueError, AttributeError):
        fmt = None  # the tabletop loader names what is wrong
    if fmt == FORMAT:
        return load_dataset(path, verify=verify)
    return tabletop.load_dataset(path, verify=verify)


def write_moveit(out, *, finger: float = DEFAULT_FINGER) -> list:
    """Write every task of the dataset in ``out`` as a MoveIt problem (module docstring).

    Parameters
    ----------
    out : the dataset directory (its manifest must exist)
    finger : float, metres, the start state's finger opening written (the checker's)

    Returns
    -------
    list of the request paths written, in order
    """
    data = load_dataset(out, verify=False)
    out = Path(out)
    counters: dict = {}
    written = []
    for t in range(len(data.task_id)):
        family = str(data.start_region[t])
        n = counters[family] = counters.get(family, 0) + 1
        folder = out / "moveit" / family
        folder.mkdir(parents=True, exist_ok=True)
        world = data.scenes[int(data.scene_index[t])]
        moveit.write_yaml(folder / f"scene{n:04d}.yaml", moveit.moveit_scene(world, name=family))
        req = folder / f"request{n:04d}.yaml"
        moveit.write_yaml(req, moveit.moveit_request(data.starts[t], data.goals[t],
                                                     finger=finger))
        written.append(req)
    return written


def is_worlds_config(given: dict) -> bool:
    """Whether a config file's mapping asks for this generator (``generator: worlds``)."""
    return isinstance(given, dict) and given.get("generator") == "worlds"
