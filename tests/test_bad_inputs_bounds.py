"""Sizes, typed configs and odd files through the real ``bf``: one line, exit 2, bounded memory.

The rows of ``CASES`` (issue 24, items 3-8) run in **one** child interpreter (so torch is
imported once, not per case) under a memory cap (``RLIMIT_AS``, :data:`MEMORY_CAP`) set before it
starts, each case through ``cli.main.main`` in its own empty working directory with a time limit
(``SIGALRM``, :data:`CASE_SECONDS`): a case that would allocate gigabytes, or block on a FIFO,
fails here instead of taking the machine. Each asserts what ``tests/test_bad_inputs.py`` asserts:
exit status 2, stderr exactly one line ``bf: error: ...`` naming the option, file or field, no
traceback, nothing left behind (neither in its directory nor among the inputs).

Below the table: the pieces that need no command line (the out-of-memory and Ctrl-C handlers of
``bf``, the full-disk message of ``bf fit``, ``--checkpoint NAME=PATH`` splitting, the default
``--data`` from another directory, byte-identical planner files).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "fixtures" / "scenes" / "demo.json"
ARM_SCENE = ROOT / "fixtures" / "scenes" / "franka" / "tabletop.json"
TINY = ROOT / "fixtures" / "data" / "pointmass2d-tiny"
ARM_TINY = ROOT / "fixtures" / "data" / "franka-tiny"
CKPT = ROOT / "fixtures" / "checkpoints" / "pointmass2d-small.pt"
ARM_CKPT = ROOT / "fixtures" / "checkpoints" / "franka-small.pt"
TINY_CONFIG = ROOT / "configs" / "data" / "pointmass2d-tiny.yaml"
ARM_CONFIG = ROOT / "configs" / "data" / "franka-tiny.yaml"
FIT_CONFIG = ROOT / "configs" / "pointmass2d-tiny.yaml"

#: the child's address-space cap: torch's import maps about 1.5 GB; every case must stay below
MEMORY_CAP = 6 << 30
#: each case's time limit (most end while click parses; the slowest load a planner file)
CASE_SECONDS = 60

TASK = ("--start", "-0.85,-0.85", "--goal", "0.85,0.8")
PLAN = ("plan", "--scene", "{DEMO}", "--reference", *TASK)
PLAN_FILE = ("--reference", *TASK)
EVAL = ("evaluate", "--checkpoint", "{CKPT}", "--data", "{TINY}")
RENDER = ("franka-render",)
GEN = ("generate", "--no-progress", "--config")
FGEN = ("franka-generate", "--no-progress", "--config")

#: (id, args, names that must appear in the error line)
CASES = [
    # --- sizes (item 3): each bound is named in the refusal, before any work ---
    ("plan-candidates-huge", [*PLAN, "--candidates", "100000000"], "--candidates", "1000"),
    ("plan-waypoints-huge", [*PLAN, "--waypoints", "10000000"], "--waypoints", "1024"),
    ("plan-steps-huge", [*PLAN, "--steps", "100000000"], "--steps", "1000"),
    ("plan-sigma-huge", [*PLAN, "--sigma", "1e300"], "--sigma", "1e300"),
    ("plan-omega-huge", ["plan", "--scene", "{DEMO}", "--checkpoint", "{CKPT}", *TASK,
                         "--omega", "1e300"], "--omega"),
    ("plan-refine-huge", [*PLAN, "--refine", "1000000000"], "--refine", "10000"),
    ("plan-time-power-huge", [*PLAN, "--time-power", "1e300"], "--time-power"),
    ("eval-refine-huge", [*EVAL, "--refine", "1000000000"], "--refine"),
    ("eval-bootstrap-huge", [*EVAL, "--bootstrap", "1000000000"], "--bootstrap"),
    ("eval-steps-huge", [*EVAL, "--steps", "2,1000000000"], "--steps", "1000"),
    ("eval-candidates-huge", [*EVAL, "--candidates", "200000"], "--candidates"),
    ("eval-tasks-huge", [*EVAL, "--tasks", "1000000000"], "--tasks"),
    ("eval-se2-translation-huge", [*EVAL, "--split", "se2", "--max-translation", "1e13"],
     "--max-translation", "100"),
    ("equiv-transforms-huge", ["check-equivariance", "--transforms", "1000000000"],
     "--transforms"),
    ("equiv-translation-huge", ["check-equivariance", "--max-translation", "1e13"],
     "--max-translation"),
    ("bench-tasks-huge", ["bench", "--tasks", "1000000000"], "--tasks"),
    ("bench-repeats-huge", ["bench", "--repeats", "1000000000"], "--repeats"),
    ("bench-flow-steps-huge", ["bench", "--flow-steps", "2,100000000"], "--flow-steps"),
    ("bench-candidates-huge", ["bench", "--candidates", "40,100000000"], "--candidates"),
    ("render-width-huge", [*RENDER, "--width", "100000"], "--width", "4096"),
    ("render-height-huge", [*RENDER, "--height", "100000"], "--height", "4096"),
    ("render-poses-huge", [*RENDER, "--poses", "1000000"], "--poses", "64"),
    ("render-poses-over-waypoints", [*RENDER, "--traj", "{IN}/traj3.npz", "--poses", "8"],
     "--poses 8", "3 waypoints"),
    ("render-traj-empty", [*RENDER, "--traj", "{IN}/traj_empty.npz"], "--traj", "traj_empty"),
    ("render-traj-fifo", [*RENDER, "--traj", "{IN}/fifo.npz"], "--traj", "fifo.npz",
     "not a regular file"),
    ("fit-config-fifo", ["fit", "--config", "{IN}/fifo.yaml"], "--config", "fifo.yaml",
     "not a regular file"),
    ("fit-config-duplicate-key", ["fit", "--config", "{IN}/fit_dup.yaml"], "--config",
     "fit_dup.yaml", "trainer.max_steps", "duplicate key"),
    ("fit-ckpt-huge", ["fit", "--config", "{FIT_CONFIG}", "--ckpt_path", "{IN}/huge.ckpt"],
     "--ckpt_path", "huge.ckpt", "limit"),
    ("plan-checkpoint-huge", ["plan", "--scene", "{DEMO}", "--checkpoint", "{IN}/huge.pt",
                              *TASK], "huge.pt", "limit"),
    ("eval-checkpoint-huge", ["evaluate", "--checkpoint", "{IN}/huge.pt", "--data", "{TINY}"],
     "huge.pt", "limit"),
    ("gen-workers-huge", [*GEN, "{TINY_CONFIG}", "--workers", "100000"], "--workers"),
    # --- typed generator configs (item 4): FILE: FIELD: problem, before any work ---
    ("gen-occupancy-text", [*GEN, "{IN}/occ_text.yaml"], "occ_text.yaml", "scene.occupancy",
     "'high'"),
    ("gen-occupancy-null", [*GEN, "{IN}/occ_null.yaml"], "occ_null.yaml", "scene.occupancy",
     "null"),
    ("gen-occupancy-zero", [*GEN, "{IN}/occ_zero.yaml"], "occ_zero.yaml", "scene.occupancy"),
    ("gen-occupancy-grid-zero", [*GEN, "{IN}/grid_zero.yaml"], "scene.occupancy_grid", "8"),
    ("gen-occupancy-grid-huge", [*GEN, "{IN}/grid_huge.yaml"], "scene.occupancy_grid"),
    ("gen-smoothing-text", [*GEN, "{IN}/smooth_text.yaml"], "expert.smoothing", "item 0"),
    ("gen-smoothing-alias-map", [*GEN, "{IN}/smooth_alias.yaml"], "expert.smoothing",
     "a mapping"),
    ("gen-subdivide-text", [*GEN, "{IN}/subdiv_text.yaml"], "expert.subdivide", "'fine'"),
    ("gen-margin-overflow", [*GEN, "{IN}/margin_inf.yaml"], "margin", "inf"),
    ("gen-margin-exponent-text", [*GEN, "{IN}/margin_text.yaml"], "margin", "1.0e-3"),
    ("gen-min-distance-inf", [*GEN, "{IN}/mindist_inf.yaml"], "min_task_distance", "inf"),
    ("gen-clearance-nan", [*GEN, "{IN}/clear_nan.yaml"], "expert.shortcut_clearance", "nan"),
    ("gen-duplicate-key", [*GEN, "{IN}/dup.yaml"], "dup.yaml", "seed", "duplicate key"),
    ("gen-duplicate-nested-key", [*GEN, "{IN}/dup_nested.yaml"], "scene.occupancy",
     "duplicate key"),
    ("gen-name-escapes-data", [*GEN, "{IN}/name_up.yaml"], "name", "'../../x'"),
    ("gen-scenes-huge", [*GEN, "{IN}/scenes_huge.yaml"], "scenes.train", "1000000000000"),
    ("gen-shard-huge", [*GEN, "{IN}/shard_huge.yaml"], "GiB"),
    ("gen-tasks-bool", [*GEN, "{IN}/tasks_bool.yaml"], "tasks_per_scene", "a boolean"),
    ("gen-yaml-deep", [*GEN, "{IN}/deep.yaml"], "deep.yaml", "nested"),
    ("gen-margin-400-digits", [*GEN, "{IN}/margin_digits.yaml"], "margin", "..."),
    ("gen-seed-5000-digits", [*GEN, "{IN}/seed_digits.yaml"], "seed_digits.yaml"),
    ("gen-yaml-big", [*GEN, "{IN}/big.yaml"], "big.yaml", "limit"),
    ("gen-config-fifo", [*GEN, "{IN}/fifo.yaml"], "fifo.yaml", "not a regular file"),
    ("fgen-resolution-text", [*FGEN, "{IN}/arm_res.yaml"], "arm_res.yaml", "expert.resolution"),
    ("fgen-no-pairs", [*FGEN, "{IN}/arm_nopairs.yaml"], "train_pairs", "no tasks"),
    ("fgen-no-motif", [*FGEN, "{IN}/arm_nomotif.yaml"], "scene.n_motif", "no obstacles"),
    ("fgen-name-escapes-data", [*FGEN, "{IN}/arm_name.yaml"], "name"),
    # --- odd files (items 3, 5): regular files only, size, depth, duplicates, types ---
    ("plan-scene-fifo", ["plan", "--scene", "{IN}/fifo.json", *PLAN_FILE], "fifo.json",
     "not a regular file"),
    ("plan-scene-deep", ["plan", "--scene", "{IN}/deep.json", *PLAN_FILE], "deep.json",
     "nested deeper than 32"),
    ("plan-scene-duplicate-key", ["plan", "--scene", "{IN}/dup.json", *PLAN_FILE], "dup.json",
     "duplicate key 'circles'"),
    ("plan-scene-bool", ["plan", "--scene", "{IN}/bool.json", *PLAN_FILE], "bool.json",
     "circles[0]"),
    ("plan-scene-string", ["plan", "--scene", "{IN}/string.json", *PLAN_FILE], "string.json",
     "boxes[0]"),
    ("plan-scene-int-overflow", ["plan", "--scene", "{IN}/digits.json", *PLAN_FILE],
     "digits.json", "circles[0]"),
    ("plan-scene-too-many", ["plan", "--scene", "{IN}/many.json", *PLAN_FILE], "many.json",
     "10000"),
    ("plan-scene-too-big", ["plan", "--scene", "{IN}/huge.json", *PLAN_FILE], "huge.json",
     "limit"),
    ("plan-arm-scene-bool", ["plan", "--checkpoint", "{ARM_CKPT}", "--scene",
                             "{IN}/arm_bool.json", "--start", "A", "--goal", "C"],
     "arm_bool.json", "table_half"),
    ("plan-arm-scene-fifo", ["plan", "--checkpoint", "{ARM_CKPT}", "--scene", "{IN}/fifo.json",
                             "--start", "A", "--goal", "C"], "fifo.json"),
    ("render-scene-fifo", [*RENDER, "--scene", "{IN}/fifo.json"], "fifo.json"),
    ("equiv-scenes-fifo", ["check-equivariance", "--scenes", "{IN}/fifo.json"], "fifo.json"),
    ("show-manifest-fifo", ["show-scene", "--data", "{IN}/ds_fifo"], "manifest.json",
     "not a regular file"),
    ("show-manifest-deep", ["show-scene", "--data", "{IN}/ds_deep"], "manifest.json",
     "nested"),
    ("show-manifest-duplicate", ["show-scene", "--data", "{IN}/ds_dup"], "manifest.json",
     "duplicate key"),
    # --- smaller (item 7) ---
    ("eval-2d-planner-arm-data", ["evaluate", "--checkpoint", "{CKPT}", "--data", "{ARM_TINY}"],
     "--checkpoint", "2D", "arm"),
    ("eval-arm-planner-2d-data", ["evaluate", "--checkpoint", "{ARM_CKPT}", "--data", "{TINY}"],
     "--checkpoint", "an arm", "2D"),
    ("bench-mpd-label-flow-file", ["bench", "--checkpoint", "mpd={CKPT}", "--tasks", "1"],
     "mpd=", "flow planner", "diffusion"),
]

assert len({c[0] for c in CASES}) == len(CASES)

GOOD_2D = TINY_CONFIG.read_text()


def _yaml(base: str, **changes) -> str:
    """``base`` (YAML text) with top-level lines replaced or appended."""
    lines = [ln for ln in base.splitlines() if ln.split(":")[0] not in changes]
    return "\n".join(lines + [f"{k}: {v}" for k, v in changes.items()]) + "\n"


def _make_inputs(d: Path) -> None:
    d.mkdir()
    os.mkfifo(d / "fifo.yaml")
    os.mkfifo(d / "fifo.json")
    os.mkfifo(d / "fifo.npz")
    configs = {
        "occ_text": _yaml(GOOD_2D, scene="{occupancy: high}"),
        "occ_null": _yaml(GOOD_2D, scene="{occupancy: null}"),
        "occ_zero": _yaml(GOOD_2D, scene="{occupancy: 0}"),
        "grid_zero": _yaml(GOOD_2D, scene="{occupancy_grid: 0}"),
        "grid_huge": _yaml(GOOD_2D, scene="{occupancy_grid: 1000000}"),
        "smooth_text": _yaml(GOOD_2D, expert="{smoothing: [a]}"),
        "smooth_alias": _yaml(GOOD_2D, scene="&s {occupancy: 0.3}", expert="{smoothing: *s}"),
        "subdiv_text": _yaml(GOOD_2D, expert="{subdivide: fine}"),
        "margin_inf": _yaml(GOOD_2D, margin="1.0e+400"),
        "margin_text": _yaml(GOOD_2D, margin="1e-3"),
        "mindist_inf": _yaml(GOOD_2D, min_task_distance=".inf"),
        "clear_nan": _yaml(GOOD_2D, expert="{shortcut_clearance: .nan}"),
        "dup": GOOD_2D + "seed: 5\n",
        "dup_nested": _yaml(GOOD_2D, scene="{occupancy: 0.3, occupancy: 0.5}"),
        "name_up": _yaml(GOOD_2D, name="../../x"),
        "scenes_huge": _yaml(GOOD_2D, scenes="{train: 1000000000000, unseen: 0}"),
        "shard_huge": _yaml(GOOD_2D, tasks_per_scene=100000, experts_per_task=1000),
        "tasks_bool": _yaml(GOOD_2D, tasks_per_scene="true"),
        "deep": "name: " + "[" * 5000 + "]" * 5000 + "\n",
        "margin_digits": _yaml(GOOD_2D, margin="1" + "0" * 400),
        "seed_digits": _yaml(GOOD_2D, seed="1" + "0" * 5000),
        "arm_res": _yaml(ARM_CONFIG.read_text(), expert="{resolution: fine}"),
        "arm_nopairs": _yaml(ARM_CONFIG.read_text(), train_pairs="[]"),
        "arm_nomotif": _yaml(ARM_CONFIG.read_text(), scene="{kind: random, n_motif: 0}"),
        "arm_name": _yaml(ARM_CONFIG.read_text(), name="../escape"),
    }
    for name, text in configs.items():
        (d / f"{name}.yaml").write_text(text)
    with open(d / "big.yaml", "wb") as fh:  # sparse: over the limit without using the disk
        fh.truncate((1 << 20) + 1)
    for name in ("huge.pt", "huge.ckpt"):  # sparse, over MAX_CHECKPOINT_BYTES
        with open(d / name, "wb") as fh:
            fh.truncate((512 << 20) + 1)
    fit = FIT_CONFIG.read_text()
    assert "  max_steps:" in fit
    (d / "fit_dup.yaml").write_text(fit.replace("  max_steps:", "  max_steps: 3\n  max_steps:", 1))
    scene = json.loads(DEMO.read_text())
    (d / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
    (d / "dup.json").write_text('{"circles": [], "boxes": [], "circles": [[0, 0, 0.1]]}')
    (d / "digits.json").write_text('{"circles": [[1' + "0" * 400 + ', 0, 0.1]], "boxes": []}')
    (d / "bool.json").write_text(json.dumps({"circles": [[True, 0.0, 0.1]], "boxes": []}))
    (d / "string.json").write_text(json.dumps({"circles": [], "boxes": [[0, 0, "0.1", 0.1, 0]]}))
    (d / "many.json").write_text(json.dumps({"circles": [[0.9, 0.9, 0.001]] * 10_001,
                                             "boxes": []}))
    with open(d / "huge.json", "wb") as fh:
        fh.truncate((64 << 20) + 1)
    arm = json.loads(ARM_SCENE.read_text())
    (d / "arm_bool.json").write_text(json.dumps({**arm, "table_half": True}))
    for name, text in [("ds_deep", "[" * 100_000 + "]" * 100_000),
                       ("ds_dup", '{"format": "a", "format": "b"}')]:
        (d / name).mkdir()
        (d / name / "manifest.json").write_text(text)
    (d / "ds_fifo").mkdir()
    os.mkfifo(d / "ds_fifo" / "manifest.json")
    np.savez(d / "traj3.npz", q=np.zeros((3, 7)))
    np.savez(d / "traj_empty.npz", q=np.zeros((0, 7)))
    assert scene  # the demo scene parses (the inputs above differ from it in one way each)


RUNNER = textwrap.dedent("""
    import contextlib, io, json, os, signal, sys, traceback
    cases = json.load(sys.stdin)
    from cli.main import main

    def alarm(signum, frame):
        raise TimeoutError("case over its time limit")

    signal.signal(signal.SIGALRM, alarm)
    out = []
    for case in cases:
        os.chdir(case["cwd"])
        err, code, trace = io.StringIO(), None, ""
        signal.alarm(case["seconds"])
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                main(case["args"])
            code = 0
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
        except BaseException:
            trace = traceback.format_exc()
        finally:
            signal.alarm(0)
        out.append({"id": case["id"], "code": code, "stderr": err.getvalue(), "trace": trace})
    print(json.dumps(out))
""")


def _cap_memory():
    import resource

    try:
        resource.setrlimit(resource.RLIMIT_AS, (MEMORY_CAP, MEMORY_CAP))
    except (ValueError, OSError):  # a platform without RLIMIT_AS (macOS): the time limit stays
        pass


def _snapshot(d: Path) -> dict:
    return {str(p.relative_to(d)): (p.lstat().st_size, p.lstat().st_mtime_ns)
            for p in sorted(d.rglob("*"))}


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    base = tmp_path_factory.mktemp("bounds")
    inputs = base / "in"
    _make_inputs(inputs)
    before = _snapshot(inputs)
    fill = {"IN": inputs, "DEMO": DEMO, "TINY": TINY, "ARM_TINY": ARM_TINY, "CKPT": CKPT,
            "ARM_CKPT": ARM_CKPT, "TINY_CONFIG": TINY_CONFIG, "FIT_CONFIG": FIT_CONFIG}
    cases = []
    for cid, args, *_ in CASES:
        (base / cid).mkdir()
        cases.append({"id": cid, "cwd": str(base / cid), "seconds": CASE_SECONDS,
                      "args": [a.format(**fill) for a in args]})
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore",
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-c", RUNNER], input=json.dumps(cases), env=env,
                          cwd=base, capture_output=True, text=True, preexec_fn=_cap_memory,
                          timeout=CASE_SECONDS * 4 + 2 * len(CASES))
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = {r["id"]: r for r in json.loads(proc.stdout.strip().splitlines()[-1])}
    for cid, *_ in CASES:
        out[cid]["left"] = sorted(str(p.relative_to(base / cid)) for p in (base / cid).rglob("*"))
    out["__inputs__"] = sorted(set(_snapshot(inputs).items()) ^ set(before.items()))
    return out


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_exit_2(case, results):
    cid, _, *names = case
    r = results[cid]
    assert not r["trace"], r["trace"]
    err = r["stderr"]
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    line = lines[0]
    assert line.startswith("bf: error: "), line
    for name in names:
        assert name in line, f"{name!r} not named in: {line}"
    assert r["code"] == 2, (r["code"], line)
    assert r["left"] == [], f"left behind in the working directory: {r['left']}"


def test_no_input_file_changed_or_added(results):
    assert results["__inputs__"] == []


# -- the handlers, without a command line --------------------------------------------------------
@pytest.mark.parametrize("exc", [
    MemoryError(),
    RuntimeError("[enforce fail at alloc_cpu.cpp:117] data. DefaultCPUAllocator: can't allocate "
                 "memory: you tried to allocate 95000000000 bytes. Error code 12"),
    RuntimeError("CUDA out of memory. Tried to allocate 20.00 GiB"),
])
def test_out_of_memory_is_one_line_exit_2(monkeypatch, capsys, exc):
    import click

    from cli import main as bf_main

    @click.command("boom")
    def boom():
        raise exc

    monkeypatch.setattr(bf_main.LazyGroup, "get_command", lambda self, ctx, name: boom)
    with pytest.raises(SystemExit) as out:
        bf_main.main(["boom"])
    assert out.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("bf: error: out of memory"), lines
    assert "enforce fail" not in lines[0]


def test_other_runtime_errors_keep_their_traceback(monkeypatch):
    import click

    from cli import main as bf_main

    @click.command("boom")
    def boom():
        raise RuntimeError("a bug")

    monkeypatch.setattr(bf_main.LazyGroup, "get_command", lambda self, ctx, name: boom)
    with pytest.raises(RuntimeError, match="a bug"):
        bf_main.main(["boom"])


def test_ctrl_c_is_one_line_exit_130(monkeypatch, capsys):
    import click

    from cli import main as bf_main

    @click.command("boom")
    def boom():
        raise KeyboardInterrupt("bf fit interrupted (Ctrl-C)")

    monkeypatch.setattr(bf_main.LazyGroup, "get_command", lambda self, ctx, name: boom)
    with pytest.raises(SystemExit) as out:
        bf_main.main(["boom"])
    assert out.value.code == 130
    assert capsys.readouterr().err.strip() == "bf: error: bf fit interrupted (Ctrl-C)"


def test_fit_disk_full_message(tmp_path):
    import errno

    from cli.commands.fit import disk_full_message

    full = OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "last.ckpt"))
    assert disk_full_message(full).startswith("bf fit: the disk is full")
    zip_full = RuntimeError("[enforce fail at inline_container.cc:783] . PytorchStreamWriter "
                            "failed writing file data/3: file write failed")
    assert "disk is full" in disk_full_message(zip_full)
    assert disk_full_message(OSError(errno.EACCES, "Permission denied")) is None
    assert disk_full_message(RuntimeError("a bug")) is None


def test_checkpoint_name_and_path_split_alike(tmp_path):
    from cli.options import split_checkpoint

    odd = tmp_path / "run=3" / "planner.pt"
    odd.parent.mkdir()
    odd.write_bytes(b"")
    assert split_checkpoint(str(odd)) == ("", str(odd))  # an existing file is a path
    assert split_checkpoint(f"mpd={odd}") == ("mpd", str(odd))  # the first '=' names
    assert split_checkpoint("runs/a=b/planner.pt") == ("", "runs/a=b/planner.pt")
    assert split_checkpoint("planner.pt") == ("", "planner.pt")


def test_default_data_from_another_directory(tmp_path, monkeypatch):
    from cli.commands.evaluate import DEFAULT_DATA
    from cli.options import default_data

    monkeypatch.chdir(tmp_path)
    assert Path(default_data(DEFAULT_DATA, DEFAULT_DATA)) == TINY
    assert default_data("mine", DEFAULT_DATA) == "mine"  # a given value is never moved


def test_planner_files_are_byte_identical_for_identical_weights(tmp_path):
    from bflightning.planners import load, save

    planner = load(CKPT)
    a, b = save(planner, tmp_path / "a.pt"), save(planner, tmp_path / "b.pt")
    assert a.read_bytes() == b.read_bytes()
    assert {n.split("/")[0] for n in zipfile.ZipFile(a).namelist()} == {"archive"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.pt", "b.pt"]  # no temp file


def _dead(pid: int) -> bool:
    """Whether process ``pid`` has ended (gone, or a zombie nobody reaped yet)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except FileNotFoundError:
        return True
    except OSError:  # no /proc (not Linux): ask the process itself
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        return False


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc to see the worker end")
def test_generate_workers_die_with_their_parent():
    import signal
    import time

    script = textwrap.dedent("""
        import multiprocessing as mp, os, sys, time
        from bflightning.scenes.dataset import _die_with_parent
        pool = mp.get_context("spawn").Pool(1, initializer=_die_with_parent,
                                            initargs=(os.getpid(),))
        print(pool.apply(os.getpid), flush=True)
        pool.apply_async(time.sleep, (60,))  # busy, as while generating a shard: no EOF is read
        time.sleep(0.5)
        print("busy", flush=True)
        time.sleep(120)
    """)
    env = {**os.environ, "OMP_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True,
                              env=env)
    try:
        worker = int(parent.stdout.readline())
        assert parent.stdout.readline().strip() == "busy" and not _dead(worker)
        os.kill(parent.pid, signal.SIGKILL)  # no clean-up of the pool can run
        parent.wait(10)
        deadline = time.monotonic() + 10
        while not _dead(worker) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _dead(worker), f"worker {worker} outlived its parent"
    finally:
        parent.kill()
        parent.stdout.close()


def test_bootstrap_memory_is_estimated_before_planning():
    from cli.commands.evaluate import check_bootstrap_memory

    check_bootstrap_memory(1000, 100_000)  # the default over a large split: 1.5 GiB, allowed
    with pytest.raises(ValueError, match=r"^--bootstrap 100000: the intervals over 200,000 "
                                         r"tasks would need 298\.0 GiB"):
        check_bootstrap_memory(100_000, 200_000)
