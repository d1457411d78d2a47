"""Dataset generation written once for every robot: config hashing, the seeded shard plan,
shard writing with resume and verification, sharding across machines, the manifest, progress.

A robot describes its dataset by a :class:`DatasetSpec` (its format string, default config and
checks, shard plan, shard generator and manifest fields); :func:`generate_dataset` does the
rest the same way for every robot (:meth:`DatasetSpec.generate_dataset`):

1. the output directory is created and checked (a file, a path below a file, a read-only
   directory: one-line ``ValueError``) and locked (:class:`~bflightning.scenes.shards.OutputLock`;
   a second run into it refuses, naming the holder's pid) before any work starts;
2. temp files of a killed run are removed; every shard already present is **verified** before
   it is reused: it must be readable, carry this config's ``config_sha256``, and, when a
   manifest from an earlier run lists it, match that manifest's sha256. A shard that fails the
   sha256 check is regenerated (the generator is deterministic, so the manifest written at the
   end is the one the untouched dataset had); a shard of another config is an error;
3. the missing shards are generated (in ``workers`` processes), each written atomically;
4. once every shard of the config is present, ``manifest.json`` is written atomically.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bflightning.scenes import shards as io
from bflightning.scenes.config import merge_config, read_yaml
from bflightning.scenes.experts import import_ompl

__all__ = ["DatasetSpec", "seed31", "GenerationProgress", "GenerationSummary"]


def _no_counts(entries: list) -> dict:
    return {}


def _whole_config(cfg: dict) -> dict:
    return cfg


@dataclass(frozen=True)
class DatasetSpec:
    """One robot's dataset: what it adds to the shared layer (the fields) and the shared
    operations on it (the methods). A robot module exports the methods of its ``SPEC`` as its
    ``validate_config``, ``load_config``, ``config_sha256`` and ``generate_dataset``. Every
    callable field is a module-level function (the spec is pickled to worker processes).

    Fields
    ------
    format : str, the manifest's ``format`` (e.g. ``bridgeflow-pointmass2d/1``)
    generator_version : int, bumped whenever the shards of a given config change
    defaults : dict, every allowed config key with its default
    check : callable(cfg), raises a one-line ValueError for a merged config out of its domain
    plan : callable(cfg) -> list of tuples, one job per shard; ``job[0]`` is the shard index
    generate : callable(cfg, *job, progress=None) -> dict of arrays (and ``"stats"``, a dict
        with ``tasks``, ``trajectories``, ``planned``, ``failed_tasks``,
        ``failed_trajectories`` and optionally ``homotopy_classes``); ``progress(1)`` after
        each task
    tasks_per_shard : callable(cfg) -> int, sampled tasks per shard (for progress totals)
    entry : callable(job, arrays) -> dict, the shard's manifest fields after ``file``/``sha256``
    scene_counts, task_counts : callable(entries) -> dict, the robot's manifest ``counts``
        placed after ``scenes`` and after ``tasks`` (default: none)
    seeds : callable(cfg) -> dict, the manifest's ``seeds`` (how each random stream is seeded)
    hash_format : bool, whether ``config_sha256`` also hashes ``format`` (the Franka layout
        did from its start; kept so existing shards stay valid)
    hashed : callable(cfg) -> dict, the part of the config that ``config_sha256`` hashes
        (default: all of it; a robot drops keys added later while they are unset, so existing
        shards stay valid)
    """

    format: str
    generator_version: int
    defaults: dict
    check: Callable
    plan: Callable
    generate: Callable
    tasks_per_shard: Callable
    entry: Callable
    seeds: Callable
    scene_counts: Callable = _no_counts
    task_counts: Callable = _no_counts
    hash_format: bool = False
    hashed: Callable = _whole_config

    def validate_config(self, given: dict | None) -> dict:
        """The full generator config: ``given`` merged over the defaults, checked.

        Raises a one-line ``ValueError`` for an unknown key or a value out of its domain.
        """
        cfg = merge_config(self.defaults, given or {})
        self.check(cfg)
        return cfg

    def load_config(self, path) -> dict:
        """Read a YAML generator config (:func:`bflightning.scenes.config.read_yaml`) and
        validate it; a value out of its domain is one line ``FILE: FIELD: problem``."""
        given = read_yaml(path)
        try:
            return self.validate_config(given)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None

    def config_sha256(self, cfg: dict) -> str:
        """sha256 of the canonical JSON of the config and the generator version (and format);
        stored in every shard, so a resume never mixes shards of two configs or versions."""
        key = {"config": self.hashed(cfg), "generator_version": self.generator_version}
        if self.hash_format:
            key["format"] = self.format
        return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()

    def generate_dataset(
        self, cfg: dict, out, *, workers: int = 1, shard: tuple = (0, 1), progress=None
    ) -> GenerationSummary:
        """Generate, resume or repair the dataset of ``cfg`` in directory ``out`` (see the
        module docstring for the steps).

        With ``shard=(i, n)`` only shards whose index is ``i`` mod ``n`` are generated and
        ``manifest.json`` is written only once every shard of the config is present, so copying
        the parts of ``n`` machines into one directory and running once more without ``shard``
        writes the full manifest.

        Parameters
        ----------
        cfg : dict, a generator config (validated again here)
        out : path of the output directory
        workers : int >= 1, processes
        shard : (i, n) with 0 <= i < n
        progress : callable(GenerationProgress) or None

        Returns
        -------
        GenerationSummary
        """
        cfg = self.validate_config(cfg)
        i_shard, n_shard = shard
        if not (isinstance(workers, int) and workers >= 1):
            raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
        if not (0 <= i_shard < n_shard):
            raise ValueError(f"shard must be i/n with 0 <= i < n, got {i_shard}/{n_shard}")
        import_ompl()
        out = io.prepare_output_dir(out)
        with io.OutputLock(out):
            io.remove_stale_temp_files(out)
            plan = self.plan(cfg)
            mine = [job for job in plan if job[0] % n_shard == i_shard]
            todo, reused, replaced = _verify_existing(self, cfg, out, mine)
            summary = _generate(self, cfg, out, todo, workers, progress)
            manifest = None
            if all((out / io.shard_name(job[0])).exists() for job in plan):
                manifest = str(self.write_manifest(cfg, out))
        return GenerationSummary(
            scenes_generated=len(todo),
            scenes_reused=reused,
            scenes_replaced=replaced,
            manifest=manifest,
            **summary,
        )

    def write_manifest(self, cfg: dict, out) -> Path:
        """Write ``out/manifest.json`` (atomically) for a directory holding every shard.

        Key order (and so the bytes): ``format``, ``generator_version``, ``config``,
        ``config_sha256``, ``seeds``, ``counts``, ``shards`` (``file``, ``sha256``, then the
        robot's fields); ``json.dumps(indent=1)`` and a final newline.
        """
        out = Path(out)
        digest = self.config_sha256(cfg)
        entries = []
        for job in self.plan(cfg):
            path = out / io.shard_name(job[0])
            z = io.read_shard(path)
            if str(z.get("config_sha256")) != digest:
                raise ValueError(f"dataset shard {path.name} was generated from a different config")
            entry = {"file": path.name, "sha256": io.file_sha256(path), **self.entry(job, z)}
            entries.append(entry)
        tasks = sum(e["tasks"] for e in entries)
        counts = {
            "scenes": len(entries),
            **self.scene_counts(entries),
            "tasks": tasks,
            **self.task_counts(entries),
            "experts_per_task": cfg["experts_per_task"],
            "waypoints": cfg["waypoints"],
            "trajectories": tasks * cfg["experts_per_task"],
        }
        manifest = {
            "format": self.format,
            "generator_version": self.generator_version,
            "config": self.hashed(cfg),  # the keys a robot adds later appear once set
            "config_sha256": digest,
            "seeds": self.seeds(cfg),
            "counts": counts,
            "shards": entries,
        }
        path = out / io.MANIFEST
        io.atomic_write(path, (json.dumps(manifest, indent=1) + "\n").encode())
        return path


def seed31(*key) -> int:
    """An OMPL seed in ``[1, 2**31 - 1)`` drawn from ``default_rng(list(key))``."""
    return int(np.random.default_rng(list(key)).integers(1, 2**31 - 1))


@dataclass(frozen=True)
class GenerationProgress:
    """Passed to the ``progress`` callback of :meth:`DatasetSpec.generate_dataset` after each
    task (one process) or each shard (worker processes).

    Fields
    ------
    tasks_done, tasks_total : int, sampled tasks of this run's shards
    shards_done, shards_total : int, shards of this run
    trajectories : int, trajectories written so far
    failed_trajectories : int, expert tries that failed the dense re-check so far
    """

    tasks_done: int
    tasks_total: int
    shards_done: int
    shards_total: int
    trajectories: int
    failed_trajectories: int


@dataclass(frozen=True)
class GenerationSummary:
    """What :meth:`DatasetSpec.generate_dataset` did in this run (reused shards not counted).

    Fields
    ------
    scenes_generated : int, shards written in this run (including replaced ones)
    scenes_reused : int, shards kept after verification
    scenes_replaced : int, shards regenerated because their sha256 did not match the manifest
    tasks : int, tasks written (sampled tasks x 2 with time reversal)
    trajectories : int, trajectories written (tasks x K)
    planned : int, expert trajectories computed (reversal is free)
    failed_tasks : int, sampled tasks dropped (no path, no IK, or too few experts)
    failed_trajectories : int, expert tries that failed (re-check, or no path)
    homotopy_classes_mean : float or None, mean distinct classes per sampled task (None when
        the robot does not count them or no task was generated)
    seconds : float, wall time of the generation
    planned_per_second : float, ``planned / seconds``
    manifest : str or None, the manifest written (None until every shard is present)
    """

    scenes_generated: int
    scenes_reused: int
    scenes_replaced: int
    tasks: int
    trajectories: int
    planned: int
    failed_tasks: int
    failed_trajectories: int
    homotopy_classes_mean: float | None
    seconds: float
    planned_per_second: float
    manifest: str | None


def _work(args):
    spec, cfg, job = args
    return job, spec.generate(cfg, *job)


#: seconds between a worker's checks that its parent is alive (the portable fallback)
PARENT_POLL_SECONDS = 1.0


def _watch_parent(parent: int) -> None:
    while True:
        time.sleep(PARENT_POLL_SECONDS)
        if os.getppid() != parent:  # re-parented: the generator died (kill -9 included)
            os._exit(1)


def _die_with_parent(parent: int) -> None:
    """Pool initializer: a worker ends when the generating process dies, even by ``kill -9``
    (a pool's own clean-up never runs then). On Linux the kernel sends SIGKILL at the parent's
    death (``prctl(PR_SET_PDEATHSIG)``); everywhere, a daemon thread checks ``os.getppid()``
    every :data:`PARENT_POLL_SECONDS` and exits once the parent is gone."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes  # only here: the Linux-only prctl call

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass  # the polling thread below still ends the worker
    if os.getppid() != parent:  # the parent died before the call above
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True,
                     name="bf-parent-watch").start()


def _previous_sha(out: Path, spec: DatasetSpec) -> dict:
    """``{file: sha256}`` of the manifest an earlier run left in ``out`` (empty when none);
    a manifest that cannot be read is an error (its shards could not be verified)."""
    if not (out / io.MANIFEST).exists():
        return {}
    try:
        manifest = io.read_manifest(out, spec.format)
    except ValueError as exc:
        raise ValueError(
            f"{exc}; cannot verify the shards already in {out}: remove {io.MANIFEST} (the shards "
            "are then checked by their config hash only) or use a fresh --out directory"
        ) from None
    return {e["file"]: e["sha256"] for e in manifest["shards"]}


def _verify_existing(spec, cfg, out: Path, jobs) -> tuple[list, int, int]:
    """Split ``jobs`` into those to generate and count the reused and replaced shards."""
    digest = spec.config_sha256(cfg)
    known = _previous_sha(out, spec)
    todo, reused, replaced = [], 0, 0
    for job in jobs:
        path = out / io.shard_name(job[0])
        if not path.exists():
            todo.append(job)
            continue
        if path.name in known and io.file_sha256(path) != known[path.name]:
            path.unlink()  # modified since the manifest was written: never trusted
            replaced += 1
            todo.append(job)
            continue
        z = io.read_shard(path)
        if str(z.get("config_sha256")) != digest:
            raise ValueError(
                f"{out} already holds shard {path.name} generated from a different "
                f"config; use a fresh --out directory"
            )
        reused += 1
    return todo, reused, replaced


def _generate(spec, cfg, out: Path, todo: list, workers: int, progress) -> dict:
    keys = ("tasks", "trajectories", "planned", "failed_tasks", "failed_trajectories")
    stats = dict.fromkeys(keys, 0)
    classes: list = []
    per_shard = spec.tasks_per_shard(cfg)
    done = {"tasks": 0, "shards": 0}

    def report():
        if progress is not None:
            progress(
                GenerationProgress(
                    tasks_done=done["tasks"],
                    tasks_total=len(todo) * per_shard,
                    shards_done=done["shards"],
                    shards_total=len(todo),
                    trajectories=stats["trajectories"],
                    failed_trajectories=stats["failed_trajectories"],
                )
            )

    def task_done(n):
        done["tasks"] += n
        report()

    def finish(job, arrays, *, count_tasks: bool):
        s = arrays.pop("stats")
        io.write_npz(out / io.shard_name(job[0]), arrays)
        for key in keys:
            stats[key] += s[key]
        classes.extend(s.get("homotopy_classes", []))
        done["shards"] += 1
        if count_tasks:
            done["tasks"] += per_shard
        report()

    t0 = time.perf_counter()
    workers = min(workers, max(len(todo), 1))  # never more processes than shards to write
    if workers == 1:
        for job in todo:
            finish(job, spec.generate(cfg, *job, progress=task_done), count_tasks=False)
    elif todo:
        with mp.get_context("spawn").Pool(
            workers, initializer=_die_with_parent, initargs=(os.getpid(),)
        ) as pool:
            for job, arrays in pool.imap_unordered(_work, [(spec, cfg, job) for job in todo]):
                finish(job, arrays, count_tasks=True)
    seconds = time.perf_counter() - t0
    return {
        **stats,
        "homotopy_classes_mean": float(np.mean(classes)) if classes else None,
        "seconds": seconds,
        "planned_per_second": stats["planned"] / seconds if seconds > 0 else float("nan"),
    }
