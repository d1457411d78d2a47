"""MoveIt problem sets (MotionBenchMaker's layout) planned by BridgeFlow and the expert pipeline.

A problem set is a directory of family folders, each holding ``sceneNNNN.yaml`` (a MoveIt
planning scene) and ``requestNNNN.yaml`` (a joint-goal motion plan request) of the same number
(:mod:`bflightning.scenes.franka.moveit` reads them). Every problem is solved by every planner
named, once, and gives one result record (a JSON-ready dict, :func:`solve`):

- **ends**: the request's start and goal must be within the URDF's joint limits and free under
  the project's model (FCL, :class:`~bflightning.franka.collision.FrankaCollisionChecker`, the
  fingers held at the request's opening clamped into ``[0, 0.04]`` m, the scene's allowed
  collision matrix honoured). A problem whose ends are not is recorded with what touches
  (``"start: panda_hand touches Can1"``) and not planned: counted, named, never dropped.
- **bridgeflow**: ``candidates`` samples at ``steps`` Euler steps, all refined
  (:func:`~bflightning.franka.refine.refine_joint`) and checked
  (:func:`~bflightning.franka.metrics.evaluate`) as ``bf plan`` does: success (a valid
  candidate after refinement) and the valid rate as sampled. Separately, timed, the early exit:
  any-time planning (:func:`~bflightning.planners.anytime.plan_first_valid`, as ``bf plan
  --first-valid``) up to ``min(candidates, early_candidates)`` samples: 4 sampled, each checked
  in the planner's order, then each refined alone and checked; only when none is valid, more
  (the total doubling); the clock stops at the first valid one, whose length and second
  difference are reported, with what it sampled, refined and checked.
- **expert**: OMPL RRT-Connect in the joint-limit box, shortcut, B-spline, dense re-check
  (:func:`~bflightning.scenes.franka.experts.expert_trajectory`), timed to its first valid
  path (checkers built outside the timing), then checked again with ``evaluate``.

:func:`run` solves a whole set with resumable, atomic per-record files; :func:`summarize` gives
the per-family rows and :func:`markdown_table` their table. Nothing here prints.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import re
import statistics
import time
import zlib
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from bflightning.evaluation.first_valid import arm_stages
from bflightning.franka.collision import FrankaCollisionChecker
from bflightning.franka.metrics import evaluate
from bflightning.franka.motion import second_difference
from bflightning.franka.refine import refine_joint
from bflightning.franka.robot import DEFAULT_FINGER, check_configuration, load_panda
from bflightning.planners import load
from bflightning.planners.anytime import DEFAULT_K0, plan_first_valid
from bflightning.scenes.franka.experts import JointExpertConfig, expert_trajectory
from bflightning.scenes.franka.moveit import read_moveit_request, read_moveit_scene

__all__ = [
    "PLANNERS",
    "BenchmarkConfig",
    "OtherSettings",
    "Problem",
    "ProblemSetup",
    "find_problems",
    "load_problem",
    "end_issues",
    "solve",
    "result_path",
    "run",
    "summarize",
    "markdown_table",
]

PLANNERS = ("bridgeflow", "expert")
#: the URDF's finger range (metres per finger)
FINGER_RANGE = (0.0, 0.04)
_SCENE = re.compile(r"^scene(\d+)\.yaml$")


@dataclass(frozen=True)
class BenchmarkConfig:
    """Settings of one benchmark run (saved with it; a resumed run must have the same).

    Fields
    ------
    candidates : int >= 1, K sampled for success and the valid rate (default 40, ``bf plan``'s)
    steps : int >= 1, Euler steps (default 2)
    refine : int >= 0, refinement iterations (default 30, ``bf plan``'s)
    early_candidates : int >= 1, at most this many samples in the timed early exit (16)
    seed : int, seeds the noise (with each problem's name) and OMPL
    margin : float >= 0, the checker's clearance (metres), the same for every planner
    waypoints : int >= 3, the expert's N when no network is run (else the network's)
    checkpoint : str, the BridgeFlow planner file ("" when only the expert runs)
    pybullet : bool, also judge BridgeFlow's K refined candidates by pybullet's own Panda
        (:func:`~bflightning.franka.pybullet_check.pybullet_verdicts`) and count the agreement
    """

    candidates: int = 40
    steps: int = 2
    refine: int = 30
    early_candidates: int = 16
    seed: int = 0
    margin: float = 0.0
    waypoints: int = 64
    checkpoint: str = ""
    pybullet: bool = False

    def to_dict(self) -> dict:
        d = asdict(self)
        if not d["pybullet"]:  # records written before the option existed keep their settings
            del d["pybullet"]
        return d

    def of_planner(self, planner_name: str) -> dict:
        """The settings a record of ``planner_name`` depends on (the expert's: seed, margin,
        waypoints), saved in the record and compared when a run resumes."""
        d = self.to_dict()
        if planner_name == "expert":
            return {k: d[k] for k in ("seed", "margin", "waypoints")}
        return d


class OtherSettings(ValueError):
    """A record on disk was solved with other settings than the run resuming it."""


class Problem(NamedTuple):
    """One problem: its family (folder name), number (``"0001"``) and the two files."""

    family: str
    number: str
    scene: Path
    request: Path

    @property
    def name(self) -> str:
        return f"{self.family}/{self.number}"


def find_problems(root, per_family: int | None = None) -> list[Problem]:
    """The problems under ``root`` (``root/<family>/sceneNNNN.yaml`` + ``requestNNNN.yaml``),
    families and numbers sorted, the first ``per_family`` of each family when given.

    A scene without its request is a one-line ``ValueError`` naming the missing file; a
    ``root`` without any family folder holding a scene is one too.
    """
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"{root}: not a directory")
    out = []
    for fam in sorted(p for p in root.iterdir() if p.is_dir()):
        numbers = sorted(m.group(1) for f in fam.iterdir() if (m := _SCENE.match(f.name)))
        if per_family is not None:
            numbers = numbers[: int(per_family)]
        for n in numbers:
            req = fam / f"request{n}.yaml"
            if not req.is_file():
                raise ValueError(f"{req}: missing request for {fam / f'scene{n}.yaml'}")
            out.append(Problem(fam.name, n, fam / f"scene{n}.yaml", req))
    if not out:
        raise ValueError(f"{root}: no family folder with sceneNNNN.yaml and requestNNNN.yaml")
    return out


class ProblemSetup(NamedTuple):
    """A problem read and checked: its world, ends (``(7,)`` radians), the finger opening
    asked and used (metres), a note when they differ, and the checker of the run's margin."""

    world: object
    start: np.ndarray
    goal: np.ndarray
    finger_requested: float | None
    finger: float
    finger_note: str | None
    checker: object


def load_problem(scene, request, *, margin: float = 0.0) -> ProblemSetup:
    """Read one problem (one-line ``ValueError`` naming the file and the field) and build its
    checker: the fingers at the request's opening clamped into :data:`FINGER_RANGE` (the
    default opening when it names none), the scene's allowed pairs honoured."""

    world = read_moveit_scene(scene)
    req = read_moveit_request(request)
    asked = req.finger
    finger = DEFAULT_FINGER if asked is None else min(max(asked, FINGER_RANGE[0]),
                                                       FINGER_RANGE[1])
    note = None
    if asked is not None and finger != asked:
        note = (f"the request opens the fingers to {asked:g} m; the URDF allows "
                f"[{FINGER_RANGE[0]:g}, {FINGER_RANGE[1]:g}], so {finger:g} m is used")
    try:
        checker = FrankaCollisionChecker(world, robot=load_panda(finger), margin=float(margin))
    except ValueError as exc:  # an obstacle on the robot's base
        raise ValueError(f"{scene}: {exc}") from None
    return ProblemSetup(world, req.start, req.goal, asked, finger, note, checker)


def end_issues(checker, start, goal, *, most: int = 3) -> list[str]:
    """What is wrong with each end, one text per bad end (empty when both are fine):
    ``"start: joint 2 = 1.9000 rad is outside its limits [...]"`` or
    ``"goal: panda_hand touches Can1, panda_leftfinger touches Can1"`` (at most ``most``
    contacts named, then how many more)."""

    out = []
    for name, q in (("start", start), ("goal", goal)):
        try:
            check_configuration(checker.robot, q, name)
        except ValueError as exc:
            out.append(str(exc))
            continue
        hits = checker.contacts(q)
        if not hits and checker.in_collision(np.asarray(q)[None])[0]:
            hits = [("a link", "the world (within the margin)")]
        if hits:
            text = ", ".join(f"{a} touches {b}" for a, b in hits[:most])
            if len(hits) > most:
                text += f" and {len(hits) - most} more"
            out.append(f"{name}: {text}")
    return out


def _problem_seed(config: BenchmarkConfig, problem: Problem) -> int:
    return (int(config.seed) * 1_000_003 + zlib.crc32(problem.name.encode())) % (2**31 - 2) + 1


def _stats(traj) -> dict:

    x = np.asarray(traj, dtype=np.float64)[None]
    return {"path_length": float(np.linalg.norm(np.diff(x[0], axis=0), axis=-1).sum()),
            "second_difference": float(second_difference(x)[0])}


def _expert(problem, setup, config, n_waypoints: int) -> dict:

    ecfg = JointExpertConfig()
    shortcut = FrankaCollisionChecker(setup.world, robot=setup.checker.robot,
                                      margin=float(config.margin) + ecfg.shortcut_clearance)
    start = setup.start.astype(np.float32).astype(np.float64)
    goal = setup.goal.astype(np.float32).astype(np.float64)
    t0 = time.perf_counter()
    traj, planned = expert_trajectory(setup.checker, shortcut, start, goal,
                                      _problem_seed(config, problem), int(n_waypoints), ecfg)
    elapsed = time.perf_counter() - t0
    out = {"planned": bool(planned), "time_s": elapsed, "success": False, "found": False,
           "first_valid_s": None, "path_length": None, "second_difference": None,
           "valid_rate_sampled": None}
    if traj is not None:
        ok = bool(evaluate(traj[None].astype(np.float64), setup.checker, start=start,
                           goal=goal).valid[0])
        out.update(success=ok, found=ok, first_valid_s=elapsed if ok else None)
        if ok:
            out.update(_stats(traj))
    return out


_WARM = set()


def _bridgeflow(planner, problem, setup, config) -> dict:


    K, N = int(config.candidates), planner.n_waypoints
    rng = np.random.default_rng([int(config.seed), zlib.crc32(problem.name.encode())])
    eps = torch.as_tensor(rng.standard_normal((1, K, N, 7)))
    s = torch.as_tensor(setup.start[None])
    g = torch.as_tensor(setup.goal[None])
    scenes = [setup.world]
    steps = int(config.steps)
    if id(planner) not in _WARM:  # the first call of a process builds caches: untimed
        planner.plan(s, g, scenes, eps[:, :1], steps)
        _WARM.add(id(planner))
    check = setup.checker

    # the timed early exit: any-time planning (plan_first_valid) up to early_candidates
    k_early = min(K, int(config.early_candidates))
    stages = arm_stages(setup.world, check, setup.start, setup.goal,
                        iterations=int(config.refine))
    rec = plan_first_valid(planner, setup.start, setup.goal, setup.world, eps[0, :k_early],
                           stages.check, stages.refine, steps=steps,
                           k0=min(DEFAULT_K0, k_early))
    found, stage, elapsed = rec.trajectory, rec.stage, rec.time_s
    out = {"found": found is not None, "first_valid_s": elapsed if found is not None else None,
           "early_candidates": k_early, "early_stage": stage, "early_time_s": elapsed,
           "early_sampled": rec.sampled, "early_refined": rec.refined,
           "early_checked": rec.checked,
           "path_length": None, "second_difference": None}
    if found is not None:
        out.update(_stats(found))
    # success and the valid rate: all K, refined together, as bf plan does
    x = planner.plan(s, g, scenes, eps, steps)
    m = evaluate(x[0].numpy().astype(np.float64), check, start=setup.start, goal=setup.goal)
    out["valid_rate_sampled"] = float(m.valid_rate)
    if config.refine:
        x = refine_joint(x, scenes, iterations=int(config.refine)).trajectories
        m = evaluate(x[0].numpy().astype(np.float64), check, start=setup.start, goal=setup.goal)
    out["valid_rate_refined"] = float(m.valid_rate)
    out["success"] = bool(m.n_valid > 0)
    if config.pybullet:  # the independent check of the plans a user would get
        from bflightning.franka.pybullet_check import pybullet_verdicts  # pybullet: optional

        q = x[0].numpy().astype(np.float64)
        v = pybullet_verdicts(q, setup.world, robot=check.robot)
        out["pybullet_agree"] = int(np.sum(v.valid == m.valid))
        out["pybullet_checked"] = int(len(q))
        out["pybullet_only_project_valid"] = int(np.sum(m.valid & ~v.valid))
    return out


def solve(problem: Problem, planner_name: str, config: BenchmarkConfig, planner=None) -> dict:
    """One problem by one planner (module docstring): a JSON-ready record with ``problem``,
    ``family``, ``planner``, ``ends_valid``, ``ends`` (the issues, :func:`end_issues`), the
    finger opening, and (ends valid) ``success``, ``found`` (a first valid plan in the timed
    run), ``first_valid_s``, ``valid_rate_sampled``, ``path_length`` (radians, joint space)
    and ``second_difference`` (radians per waypoint) of that first valid plan.

    ``planner``: the loaded BridgeFlow planner (needed for ``"bridgeflow"``)."""
    if planner_name not in PLANNERS:
        raise ValueError(f"unknown planner {planner_name!r}; planners are {', '.join(PLANNERS)}")
    setup = load_problem(problem.scene, problem.request, margin=config.margin)
    issues = end_issues(setup.checker, setup.start, setup.goal)
    rec = {"problem": problem.name, "family": problem.family, "planner": planner_name,
           "settings": config.of_planner(planner_name), "scene": str(problem.scene),
           "request": str(problem.request),
           "ends_valid": not issues, "ends": issues,
           "finger": {"requested": setup.finger_requested, "used": setup.finger,
                      "note": setup.finger_note}}
    if issues:
        return rec
    if planner_name == "expert":
        n = planner.n_waypoints if planner is not None else int(config.waypoints)
        rec.update(_expert(problem, setup, config, n))
    else:
        if planner is None:
            raise ValueError("the bridgeflow planner needs a checkpoint")
        rec.update(_bridgeflow(planner, problem, setup, config))
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in rec.items()}


def result_path(out, problem: Problem, planner_name: str) -> Path:
    """Where one record lives under ``out``: ``out/results/<family>/<number>.<planner>.json``."""
    return Path(out) / "results" / problem.family / f"{problem.number}.{planner_name}.json"


def _write_json_atomic(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.partial-{os.getpid()}")
    try:
        with open(tmp, "w") as fh:
            fh.write(json.dumps(data, indent=1) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


_WORKER_PLANNER = {}


def _worker(args):
    problem, name, config = args
    planner = None
    if config.checkpoint:
        planner = _WORKER_PLANNER.get(config.checkpoint)
        if planner is None:


            torch.set_num_threads(1)
            planner = _WORKER_PLANNER[config.checkpoint] = load(config.checkpoint)
    return problem, name, solve(problem, name, config, planner)


def run(problems, planners, out, config: BenchmarkConfig, *, planner=None, workers: int = 1,
        on_result: Callable[[dict, bool], None] | None = None) -> list[dict]:
    """Solve every problem with every planner, resumably: a record already written under
    ``out`` (:func:`result_path`) is read, not solved again; each new one is written atomically
    as soon as it is done. Returns the records, problems in order, planners in the order given.

    A record solved with other settings (:meth:`BenchmarkConfig.of_planner`) is a one-line
    :class:`OtherSettings` (a ``ValueError``) naming its file. ``on_result(record, resumed)``
    is called once per record (e.g. to move a progress bar); ``workers > 1`` solves in that
    many processes (each loads the planner itself).
    """
    records, todo = {}, []
    for p in problems:
        for name in planners:
            path = result_path(out, p, name)
            if path.is_file():
                try:
                    rec = json.loads(path.read_text())
                except (OSError, ValueError):
                    rec = None
                if isinstance(rec, dict) and rec.get("problem") == p.name:
                    if rec.get("settings") != config.of_planner(name):
                        theirs = rec.get("settings") or {}
                        diff = sorted(k for k, v in config.of_planner(name).items()
                                      if theirs.get(k) != v)
                        raise OtherSettings(
                            f"{path}: solved with other settings ({', '.join(diff)} differ); "
                            "resume with the same settings or use another output directory")
                    records[(p.name, name)] = rec
                    if on_result:
                        on_result(rec, True)
                    continue
            todo.append((p, name, config))

    def done(p, name, rec):
        _write_json_atomic(result_path(out, p, name), rec)
        records[(p.name, name)] = rec
        if on_result:
            on_result(rec, False)

    if int(workers) <= 1:
        for p, name, cfg in todo:
            done(p, name, solve(p, name, cfg, planner))
    elif todo:

        with ProcessPoolExecutor(int(workers), mp_context=mp.get_context("spawn")) as pool:
            for p, name, rec in pool.map(_worker, todo):
                done(p, name, rec)
    return [records[(p.name, name)] for p in problems for name in planners]


def _median(v):
    return statistics.median(v) if v else None


def _p95(v):
    return float(np.percentile(v, 95)) if v else None


def _mean(v):
    return float(np.mean(v)) if v else None


def _ratio(a: int, n: int):
    return None if n == 0 else a / n


def summarize(records: list[dict], planners) -> dict:
    """Per family (and ``"all"``) and planner: ``problems``, ``ends_valid``, ``ends_invalid``
    (the problems' names and issues), ``success`` (count; of the problems with valid ends),
    ``valid_rate_sampled`` (mean; BridgeFlow only), ``found`` (a first valid plan in the timed
    run), ``first_valid_median_s`` and ``first_valid_p95_s`` (over the found ones),
    ``path_length`` and ``second_difference`` (means over the found ones)."""
    families = list(dict.fromkeys(r["family"] for r in records))
    rows = []
    for fam in families + ["all"]:
        for name in planners:
            rs = [r for r in records if r["planner"] == name and fam in ("all", r["family"])]
            if not rs:
                continue
            ok = [r for r in rs if r["ends_valid"]]
            found = [r for r in ok if r.get("found")]
            times = [r["first_valid_s"] for r in found]
            rates = [r["valid_rate_sampled"] for r in ok if r.get("valid_rate_sampled") is not None]
            rows.append({
                "family": fam, "planner": name, "problems": len(rs), "ends_valid": len(ok),
                "ends_invalid": [{"problem": r["problem"], "ends": r["ends"]}
                                 for r in rs if not r["ends_valid"]],
                "success": sum(bool(r.get("success")) for r in ok),
                "planned": (sum(bool(r.get("planned")) for r in ok) if name == "expert"
                            else None),
                "valid_rate_sampled": _mean(rates), "found": len(found),
                "first_valid_median_s": _median(times), "first_valid_p95_s": _p95(times),
                "path_length": _mean([r["path_length"] for r in found]),
                "second_difference": _mean([r["second_difference"] for r in found]),
                "pybullet_agreement": _ratio(sum(r.get("pybullet_agree", 0) for r in ok),
                                             sum(r.get("pybullet_checked", 0) for r in ok)),
            })
    return {"rows": rows, "problems": len({r["problem"] for r in records}),
            "planners": list(planners)}


def markdown_table(summary: dict) -> str:
    """The rows of :func:`summarize` as a markdown table, then every problem with invalid ends
    by name."""

    def num(v, fmt):
        return "–" if v is None else format(v, fmt)

    lines = [
        "| family | planner | problems | ends valid | success | valid rate (sampled) | "
        "first valid median (s) | first valid p95 (s) | found | path length (rad) | "
        "second difference (rad) |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in summary["rows"]:
        lines.append(
            f"| {r['family']} | {r['planner']} | {r['problems']} | {r['ends_valid']} | "
            f"{r['success']}/{r['ends_valid']} | {num(r['valid_rate_sampled'], '.2f')} | "
            f"{num(r['first_valid_median_s'], '.3f')} | {num(r['first_valid_p95_s'], '.3f')} | "
            f"{r['found']}/{r['ends_valid']} | {num(r['path_length'], '.2f')} | "
            f"{num(r['second_difference'], '.4f')} |")
    for r in summary["rows"]:
        if r["family"] == "all" and r["planner"] == "expert" and r["planned"] != r["success"]:
            lines.append("")
            lines.append(f"expert: RRT-Connect found a path in {r['planned']}/{r['ends_valid']}; "
                         f"{r['planned'] - r['success']} of them failed after it (no smoothing "
                         "passed the dense re-check)")
    invalid = {}
    for r in summary["rows"]:
        if r["family"] == "all":
            for e in r["ends_invalid"]:
                invalid.setdefault(e["problem"], e["ends"])
    agree = [r for r in summary["rows"] if r.get("pybullet_agreement") is not None]
    if agree:
        lines.append("")
        lines.append("pybullet's own Panda on BridgeFlow's refined candidates (agreement with the "
                     "project's verdict): " + ", ".join(
                         f"{r['family']} {100 * r['pybullet_agreement']:.2f}%" for r in agree))
    if invalid:
        lines.append("")
        lines.append(f"Problems with invalid ends ({len(invalid)}, not planned, counted above):")
        for name, issues in invalid.items():
            lines.append(f"- {name}: {'; '.join(issues)}")
    return "\n".join(lines) + "\n"
