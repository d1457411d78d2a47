"""Bad input through the real ``bf`` executable: one line ``bf: error: ...``, exit status 2.

Each row of ``CASES`` runs ``bf`` in a subprocess, in its own empty working directory, and asserts:
exit status 2; stderr is exactly one line, starting ``bf: error:`` and naming the offending option,
file or value; no traceback; no file left behind (neither in the working directory nor in the
shared input directory). Cases are cheap (most fail while click parses the arguments, before
torch is imported) and run in parallel threads, each its own process.

A row marked ``owner=...`` is a known failure whose fix belongs to another part of the code (named
in the reason); it is ``xfail(strict=True)``, so it turns into a failure, to be unmarked, once
fixed.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "fixtures" / "scenes" / "demo.json"
TINY = ROOT / "fixtures" / "data" / "pointmass2d-tiny"
CKPT = ROOT / "fixtures" / "checkpoints" / "pointmass2d-small.pt"
ARM_CKPT = ROOT / "fixtures" / "checkpoints" / "franka-small.pt"
TINY_CONFIG = ROOT / "configs" / "data" / "pointmass2d-tiny.yaml"
IS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0


def bf_command() -> list[str]:
    """The installed ``bf`` next to this interpreter, else ``bf`` on PATH, else ``-m cli.main``."""
    exe = Path(sys.executable).with_name("bf")
    if exe.is_file():
        return [str(exe)]
    found = shutil.which("bf")
    return [found] if found else [sys.executable, "-m", "cli.main"]


@dataclass(frozen=True)
class Case:
    id: str
    args: tuple[str, ...]
    names: tuple[str, ...]  # each must appear in the error line
    owner: str = ""  # "where the fix belongs: what is missing" for a known failure (xfail strict)
    needs_non_root: bool = False


PLAN = ("plan", "--scene", "{DEMO}", "--reference")
TASK = ("--start", "-0.85,-0.85", "--goal", "0.85,0.8")
ARM = ("plan", "--checkpoint", "{ARM}")
SHOW = ("show-scene", "--data", "{TINY}")
EVAL = ("evaluate", "--checkpoint", "{CKPT}", "--data", "{TINY}")
EQUIV = ("check-equivariance",)
BENCH = ("bench", "--tasks", "1", "--repeats", "1")
GEN = ("generate", "--config", "{TINY_CONFIG}", "--no-progress")


def c(id, args, *names, owner="", needs_non_root=False):
    return Case(id, tuple(args), tuple(names), owner, needs_non_root)


CASES = [
    # --- bf (the group) ---
    c("unknown-command", ["plna"], "plna"),
    c("unknown-global-option", ["--verbose", "plan"], "--verbose"),
    # --- bf plan: the scene file ---
    c("plan-scene-missing", ["plan", "--scene", "{IN}/missing.json", *TASK], "missing.json"),
    c("plan-scene-not-utf8", ["plan", "--scene", "{IN}/latin1.json", *TASK], "latin1.json",
      "UTF-8"),
    c("plan-scene-not-json", ["plan", "--scene", "{IN}/notjson.json", *TASK], "notjson.json"),
    c("plan-scene-json-list", ["plan", "--scene", "{IN}/list.json", *TASK], "list.json"),
    c("plan-scene-unknown-key", ["plan", "--scene", "{IN}/unknown_key.json", *TASK],
      "unknown_key.json", "polygons"),
    c("plan-scene-bad-radius", ["plan", "--scene", "{IN}/bad_radius.json", *TASK],
      "bad_radius.json", "radii"),
    c("plan-scene-nan", ["plan", "--scene", "{IN}/nan.json", *TASK], "nan.json", "NaN"),
    c("plan-scene-is-dir", ["plan", "--scene", "{IN}/adir", *TASK], "--scene", "adir"),
    c("plan-scene-option-missing", ["plan", *TASK], "--scene"),
    # --- bf plan: the task ---
    c("plan-goal-missing", [*PLAN, "--start", "0,0"], "--goal"),
    c("plan-start-one-number", [*PLAN, "--start", "1", "--goal", "0.85,0.8"], "--start", "'1'"),
    c("plan-start-three-numbers", [*PLAN, "--start", "0,0,0", "--goal", "0.85,0.8"], "--start"),
    c("plan-start-text", [*PLAN, "--start", "a,b", "--goal", "0.85,0.8"], "--start", "a,b"),
    c("plan-start-nan", [*PLAN, "--start", "nan,0", "--goal", "0.85,0.8"], "--start", "NaN"),
    c("plan-goal-inf", [*PLAN, "--start", "-0.85,-0.85", "--goal", "inf,0"], "--goal", "inf"),
    c("plan-start-in-obstacle", [*PLAN, "--start", "0.05,-0.05", "--goal", "0.85,0.8"],
      "--start", "(0.05, -0.05)", "inside an obstacle"),
    c("plan-goal-outside", [*PLAN, "--start", "-0.85,-0.85", "--goal", "3,0"], "--goal", "(3, 0)",
      "outside the workspace"),
    c("plan-start-equals-goal", [*PLAN, "--start", "0.9,0.9", "--goal", "0.9,0.9"],
      "start equals goal", "(0.9, 0.9)"),
    c("plan-start-near-goal", [*PLAN, "--start", "0.85,0.8", "--goal", "0.85,0.8000001"],
      "start equals goal", "1e-06"),
    # --- bf plan with an arm planner file ---
    c("plan-arm-joint-count", [*ARM, "--start", "0.1,0.2,0.3", "--goal", "C"], "--start",
      "7 joints", "got 3"),
    c("plan-arm-out-of-limits", [*ARM, "--start", "0,0,0,-1,0,1,9", "--goal", "C"], "--start",
      "joint 7", "limits"),
    c("plan-arm-goal-nan", [*ARM, "--start", "A", "--goal", "0,0,0,-1,0,1,nan"], "--goal", "NaN"),
    c("plan-arm-unknown-region", [*ARM, "--start", "A", "--goal", "E"], "--goal", "region 'E'"),
    c("plan-arm-same-region", [*ARM, "--start", "B", "--goal", "B"], "--start B", "same region"),
    c("plan-arm-start-in-collision", [*ARM, "--start", "0,0,0,0,0,0,0", "--goal", "C"],
      "--start", "in collision"),
    c("plan-arm-scene-2d", [*ARM, "--scene", "{DEMO}", "--start", "A", "--goal", "C"], "--scene",
      "demo.json", "not a tabletop scene"),
    c("plan-arm-scene-list", [*ARM, "--scene", "{IN}/list.json", "--start", "A", "--goal", "C"],
      "--scene", "list.json"),
    c("plan-arm-scene-not-json", [*ARM, "--scene", "{IN}/notjson.json", "--start", "A",
                                  "--goal", "C"], "--scene", "notjson.json", "not valid JSON"),
    c("plan-arm-scene-obstacle-on-base", [*ARM, "--scene", "{IN}/arm_on_base.json", "--start",
                                          "A", "--goal", "C"], "--scene", "arm_on_base.json"),
    c("plan-arm-waypoints", [*ARM, "--start", "A", "--goal", "C", "--waypoints", "32"],
      "--waypoints 32", "64"),
    c("plan-arm-candidates-too-many", [*ARM, "--start", "A", "--goal", "C", "--candidates",
                                       "100000"], "--candidates", "100000"),
    c("plan-arm-frames-one", [*ARM, "--start", "A", "--goal", "C", "--frames", "1"], "--frames"),
    c("plan-arm-width-huge", [*ARM, "--start", "A", "--goal", "C", "--width", "99999"],
      "--width"),
    # --- bf plan: options ---
    c("plan-margin-nan", [*PLAN, *TASK, "--margin", "nan"], "--margin", "nan"),
    c("plan-margin-negative", [*PLAN, *TASK, "--margin", "-0.5"], "--margin", "-0.5"),
    c("plan-margin-inf", [*PLAN, *TASK, "--margin", "inf"], "--margin", "inf"),
    c("plan-margin-text", [*PLAN, *TASK, "--margin", "wide"], "--margin", "wide"),
    c("plan-margin-too-big", [*PLAN, *TASK, "--margin", "0.5"], "--start", "margin 0.5"),
    c("plan-steps-zero", [*PLAN, *TASK, "--steps", "0"], "--steps", "0"),
    c("plan-steps-text", [*PLAN, *TASK, "--steps", "five"], "--steps", "five"),
    c("plan-candidates-zero", [*PLAN, *TASK, "--candidates", "0"], "--candidates"),
    c("plan-waypoints-one", [*PLAN, *TASK, "--waypoints", "1"], "--waypoints"),
    c("plan-sigma-negative", [*PLAN, *TASK, "--sigma", "-1"], "--sigma", "-1"),
    c("plan-sigma-nan", [*PLAN, *TASK, "--sigma", "nan"], "--sigma", "nan"),
    c("plan-omega-nan", [*PLAN, *TASK, "--omega", "nan"], "--omega", "nan"),
    c("plan-omega-reference", [*PLAN, *TASK, "--omega", "1.5"], "--omega", "--checkpoint"),
    c("plan-seed-negative", [*PLAN, *TASK, "--seed", "-1"], "--seed", "-1"),
    c("plan-seed-text", [*PLAN, *TASK, "--seed", "x"], "--seed"),
    c("plan-unknown-option", [*PLAN, *TASK, "--stpes", "2"], "--stpes"),
    c("plan-flag-with-value", [*PLAN, *TASK, "--json=yes"], "--json"),
    # --- bf plan: output location, checked before any work ---
    c("plan-out-is-file", [*PLAN, *TASK, "--out", "{IN}/afile"], "--out", "afile"),
    c("plan-out-below-file", [*PLAN, *TASK, "--out", "{IN}/afile/sub"], "--out", "afile"),
    c("plan-out-read-only-fs", [*PLAN, *TASK, "--out", "/sys/bf-out"], "--out", "/sys"),
    c("plan-out-read-only-dir", [*PLAN, *TASK, "--out", "{IN}/ro/sub"], "--out", "ro",
      needs_non_root=True),
    # --- bf plan: the checkpoint ---
    c("plan-ckpt-and-reference", [*PLAN, *TASK, "--checkpoint", "{CKPT}"], "--checkpoint",
      "--reference"),
    c("plan-ckpt-missing", ["plan", "--scene", "{DEMO}", *TASK, "--checkpoint", "{IN}/none.pt"],
      "--checkpoint", "none.pt"),
    c("plan-ckpt-is-dir", ["plan", "--scene", "{DEMO}", *TASK, "--checkpoint", "{IN}/adir"],
      "--checkpoint", "adir"),
    c("plan-ckpt-empty", ["plan", "--scene", "{DEMO}", *TASK, "--checkpoint", "{IN}/empty.pt"],
      "empty.pt"),
    c("plan-ckpt-keys-missing",
      ["plan", "--scene", "{DEMO}", *TASK, "--checkpoint", "{IN}/nokeys.pt"], "nokeys.pt",
      "planner"),
    # --- bf show-scene ---
    c("show-data-missing", ["show-scene", "--data", "{IN}/nodata"], "nodata"),
    c("show-data-is-file", ["show-scene", "--data", "{IN}/afile"], "--data", "afile"),
    c("show-data-no-manifest", ["show-scene", "--data", "{IN}/adir"], "adir", "manifest"),
    c("show-manifest-not-json", ["show-scene", "--data", "{IN}/ds_badjson"], "ds_badjson"),
    c("show-manifest-other-format", ["show-scene", "--data", "{IN}/ds_format"], "ds_format"),
    c("show-manifest-no-shards", ["show-scene", "--data", "{IN}/ds_noshards"], "ds_noshards",
      "shards"),
    c("show-manifest-shards-not-list", ["show-scene", "--data", "{IN}/ds_shards_str"],
      "ds_shards_str", "shards"),
    c("show-manifest-no-sha256", ["show-scene", "--data", "{IN}/ds_nosha"], "ds_nosha", "sha256"),
    c("show-scene-out-of-range", [*SHOW, "--scene", "99"], "--scene", "99"),
    c("show-scene-negative", [*SHOW, "--scene", "-1"], "--scene", "-1"),
    c("show-tasks-zero", [*SHOW, "--tasks", "0"], "--tasks"),
    c("show-out-is-dir", [*SHOW, "--out", "{IN}/adir"], "--out", "adir"),
    c("show-out-below-file", [*SHOW, "--out", "{IN}/afile/x.png"], "--out", "afile"),
    c("show-out-read-only-fs", [*SHOW, "--out", "/sys/x.png"], "--out", "/sys"),
    c("show-out-read-only-dir", [*SHOW, "--out", "{IN}/ro/x.png"], "--out", "ro",
      needs_non_root=True),
    # --- bf evaluate (parse-time errors) ---
    c("eval-checkpoint-missing-option", ["evaluate", "--data", "{TINY}"], "--checkpoint"),
    c("eval-steps-zero", [*EVAL, "--steps", "0"], "--steps", "0"),
    c("eval-steps-text", [*EVAL, "--steps", "2,x"], "--steps", "2,x"),
    c("eval-steps-empty", [*EVAL, "--steps", ","], "--steps"),
    c("eval-candidates-zero", [*EVAL, "--candidates", "0"], "--candidates"),
    c("eval-seed-negative", [*EVAL, "--seed", "-3"], "--seed", "-3"),
    c("eval-omega-nan", [*EVAL, "--omega", "nan"], "--omega", "nan"),
    c("eval-max-translation-nan", [*EVAL, "--max-translation", "nan"], "--max-translation"),
    c("eval-bootstrap-zero", [*EVAL, "--bootstrap", "0"], "--bootstrap"),
    c("eval-data-is-file", ["evaluate", "--checkpoint", "{CKPT}", "--data", "{IN}/afile"],
      "--data", "afile"),
    c("eval-figure-below-file", [*EVAL, "--figure", "{IN}/afile/fig.png"], "--figure", "afile"),
    # --- bf check-equivariance ---
    c("equiv-steps-zero", [*EQUIV, "--steps", "0"], "--steps"),
    c("equiv-candidates-text", [*EQUIV, "--candidates", "many"], "--candidates", "many"),
    c("equiv-omega-inf", [*EQUIV, "--omega", "inf"], "--omega", "inf"),
    c("equiv-max-translation-negative", [*EQUIV, "--max-translation", "-2"], "--max-translation"),
    c("equiv-seed-negative", [*EQUIV, "--seed", "-1"], "--seed"),
    c("equiv-unknown-option", [*EQUIV, "--tolerance", "1"], "--tolerance"),
    # --- bf bench ---
    c("bench-tasks-zero", ["bench", "--tasks", "0"], "--tasks"),
    c("bench-repeats-negative", ["bench", "--repeats", "-1"], "--repeats"),
    c("bench-flow-steps-zero", [*BENCH, "--flow-steps", "0,2"], "--flow-steps", "0,2"),
    c("bench-diffusion-steps-text", [*BENCH, "--diffusion-steps", "ten"], "--diffusion-steps"),
    c("bench-seed-negative", [*BENCH, "--seed", "-1"], "--seed"),
    c("bench-data-is-file", [*BENCH, "--data", "{IN}/afile"], "--data", "afile"),
    # --- bf generate (config and arguments) ---
    c("gen-config-option-missing", ["generate"], "--config"),
    c("gen-config-missing", ["generate", "--config", "{IN}/none.yaml"], "none.yaml"),
    c("gen-config-not-yaml", ["generate", "--config", "{IN}/notyaml.yaml"], "notyaml.yaml"),
    c("gen-config-python-tag", ["generate", "--config", "{IN}/python_tag.yaml"], "python_tag.yaml"),
    c("gen-config-unknown-key", ["generate", "--config", "{IN}/unknown_key.yaml"], "waypoint"),
    c("gen-workers-zero", [*GEN, "--workers", "0"], "--workers"),
    c("gen-shard-order", [*GEN, "--shard", "3/2"], "--shard", "3/2"),
    c("gen-shard-text", [*GEN, "--shard", "half"], "--shard", "half"),
    c("gen-out-is-file", [*GEN, "--out", "{IN}/afile"], "--out", "afile"),
    c("gen-out-below-file", ["generate", "--config", "{IN}/one_scene.yaml", "--no-progress",
                             "--out", "{IN}/afile/data"], "afile/data"),
    # --- bf fit (fails while parsing, before any training) ---
    c("fit-config-missing", ["fit", "--config", "{IN}/none.yaml"], "none.yaml"),
    # fails in the DataModule's setup, after Lightning's Trainer printed its banner lines and
    # the logger made its version directory: the error alone on stderr, nothing left behind
    c("fit-data-missing", ["fit", "--config", str(ROOT / "configs" / "pointmass2d-tiny.yaml"),
                           "--data.path", "{IN}/no-dataset", "--trainer.default_root_dir",
                           "run"], "dataset not found", "no-dataset"),
    # --- issue 34: tabletop fields checked, outputs never inputs, options once ---
    *[c(f"plan-arm-tabletop-{name}", [*ARM, "--scene", f"{{IN}}/tt_{name}.json", "--start", "A",
                                      "--goal", "C"], "--scene", f"tt_{name}.json", words)
      for name, words in [("huge", "half sizes"), ("far", "centres"), ("yaw", "yaws"),
                          ("rotation", "rotation"), ("radius", "region_radius"),
                          ("heights3", "target_height"), ("heights1", "target_height"),
                          ("heights_reversed", "target_height"), ("table_neg", "table_half"),
                          ("table_zero", "table_half"), ("table_huge", "table_half"),
                          ("thickness", "table_thickness"), ("region_half", "region_half")]],
    # IK fails after pybullet has loaded: its start-up banner must not reach stderr
    c("plan-arm-unreachable-region", [*ARM, "--scene", "{IN}/tt_unreachable.json", "--start",
                                      "A", "--goal", "C"], "--start A"),
    c("plan-out-holds-scene", [*PLAN, *TASK, "--scene", "{IN}/o1/plan.json", "--out", "{IN}/o1"],
      "--out", "overwrite the input --scene"),
    c("plan-out-holds-checkpoint", ["plan", "--checkpoint", "{IN}/o2/candidates.npz", *TASK,
                                    "--scene", "{DEMO}", "--out", "{IN}/o2"],
      "--out", "overwrite the input --checkpoint"),
    c("eval-checkpoint-name-twice", ["evaluate", "--data", "{TINY}", "--checkpoint", "a={CKPT}",
                                     "--checkpoint", "a={ARM}"], "--checkpoint",
      "'a' is given twice"),
    c("eval-checkpoint-file-twice", [*EVAL, "--checkpoint", "{CKPT}"], "--checkpoint",
      "same file is given twice"),
    c("eval-steps-twice", [*EVAL, "--steps", "3,3"], "--steps", "3 twice"),
    c("eval-steps-empty-item", [*EVAL, "--steps", "2,,4"], "--steps", "empty item"),
    c("eval-split-twice", [*EVAL, "--split", "train,train"], "--split", "'train' twice"),
    c("show-scene-out-inside-data", ["show-scene", "--data", "{IN}/ds_copy", "--out",
                                     "{IN}/ds_copy/scene.png"], "--out", "inside the input --data"),
    c("render-out-is-scene", ["franka-render", "--scene", "{IN}/tt_copy.json", "--out",
                              "{IN}/tt_copy.json"], "--out", "is the input --scene"),
    c("plan-out-name-too-long", [*PLAN, *TASK, "--out", "o" * 300], "--out", "300 bytes"),
    c("bench-arm-beside-2d", ["bench", "--checkpoint", "{ARM}", "--checkpoint", "{CKPT}"],
      "--checkpoint", "given twice"),
]

assert len(CASES) >= 60 and len({k.id for k in CASES}) == len(CASES)

SCENE = {"circles": [[0.0, 0.0, 0.2]], "boxes": []}
MANIFEST_FORMAT = "bridgeflow-pointmass2d/1"


def _without_sha256(manifest: Path) -> dict:
    """The tiny dataset's manifest with the first shard entry's checksum removed."""
    m = json.loads(manifest.read_text())
    del m["shards"][0]["sha256"]
    return m


def _make_inputs(d: Path) -> None:
    """The bad input files the cases point at (``{IN}``)."""
    d.mkdir()
    (d / "afile").write_text("a plain file\n")
    (d / "adir").mkdir()
    (d / "latin1.json").write_bytes('{"circles": [], "note": "d\xe9mo"}'.encode("latin-1"))
    (d / "notjson.json").write_text("{circles: [}\n")
    (d / "list.json").write_text("[1, 2, 3]\n")
    (d / "unknown_key.json").write_text(json.dumps({**SCENE, "polygons": []}))
    (d / "bad_radius.json").write_text(json.dumps({"circles": [[0.0, 0.0, -0.2]], "boxes": []}))
    (d / "nan.json").write_text('{"circles": [[0.0, NaN, 0.2]], "boxes": []}')
    (d / "empty.pt").write_bytes(b"")
    (d / "arm_on_base.json").write_text(json.dumps(
        {"obstacles": [[0.0, 0.0, 0.1, 0.05, 0.05, 0.1, 0.0]]}))
    for name, manifest in [("ds_badjson", "{"),
                           ("ds_format", json.dumps({"format": "something-else/1", "shards": []})),
                           ("ds_noshards", json.dumps({"format": MANIFEST_FORMAT})),
                           ("ds_shards_str", json.dumps({"format": MANIFEST_FORMAT,
                                                         "shards": "shard-00000.npz"})),
                           ("ds_nosha", json.dumps(_without_sha256(TINY / "manifest.json")))]:
        (d / name).mkdir()
        (d / name / "manifest.json").write_text(manifest)
    for shard in TINY.glob("shard-*.npz"):
        shutil.copy(shard, d / "ds_nosha" / shard.name)
    tabletop = json.loads((ROOT / "fixtures" / "scenes" / "franka" / "tabletop.json").read_text())
    box = tabletop["obstacles"][0]
    for name, change in [
        ("huge", {"obstacles": [box[:3] + [3e150, 0.05, 0.05] + box[6:]]}),
        ("far", {"obstacles": [[4e299] + box[1:]]}),
        ("yaw", {"obstacles": [box[:6] + [7e300]]}),
        ("rotation", {"rotation": float("nan")}), ("radius", {"region_radius": float("inf")}),
        ("heights3", {"target_height": [0.1, 0.2, 0.3]}), ("heights1", {"target_height": [0.2]}),
        ("heights_reversed", {"target_height": [0.3, 0.1]}), ("table_neg", {"table_half": -0.5}),
        ("table_zero", {"table_half": 0}), ("table_huge", {"table_half": 1e299}),
        ("thickness", {"table_thickness": -2}), ("region_half", {"region_half": -0.05}),
        ("unreachable", {"region_radius": 2.5}),
    ]:
        (d / f"tt_{name}.json").write_text(json.dumps({**tabletop, **change}))
    shutil.copytree(TINY, d / "ds_copy")
    (d / "tt_copy.json").write_text(json.dumps(tabletop))
    for sub, name, src in [("o1", "plan.json", DEMO), ("o2", "candidates.npz", CKPT)]:
        (d / sub).mkdir()
        shutil.copy(src, d / sub / name)
    (d / "notyaml.yaml").write_text("name: [unclosed\n")
    (d / "python_tag.yaml").write_text("name: !!python/object/apply:os.system ['echo hi']\n")
    cfg = TINY_CONFIG.read_text()
    (d / "unknown_key.yaml").write_text(cfg + "waypoint: 8\n")
    (d / "one_scene.yaml").write_text(
        "name: one\nseed: 0\nscenes: {train: 1, unseen: 0}\ntasks_per_scene: 1\n"
        "experts_per_task: 1\nwaypoints: 16\nmargin: 0.01\nmin_task_distance: 1.0\n")
    (d / "ro").mkdir()
    (d / "ro").chmod(0o555)
    try:  # a planner file with its format but none of its keys (needs torch to write)
        import torch

        torch.save({"format": "bridgeflow-planner", "version": 1}, d / "nokeys.pt")
    except ImportError:
        pass


def _snapshot(d: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(d)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(d.rglob("*")) if p.is_file() or p.is_dir()}


def _expand(s: str, inputs: Path) -> str:
    return s.format(IN=inputs, DEMO=DEMO, TINY=TINY, CKPT=CKPT, TINY_CONFIG=TINY_CONFIG,
                    ARM=ARM_CKPT)


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """Run every case once, in parallel; ``{id: (CompletedProcess, files left behind)}``."""
    base = tmp_path_factory.mktemp("bad_inputs")
    inputs = base / "in"
    _make_inputs(inputs)
    before = _snapshot(inputs)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    cmd = bf_command()

    def run(case: Case):
        cwd = base / case.id
        cwd.mkdir()
        t0 = time.perf_counter()
        proc = subprocess.run([*cmd, *(_expand(a, inputs) for a in case.args)], cwd=cwd, env=env,
                              capture_output=True, text=True, timeout=300)
        seconds = time.perf_counter() - t0
        return case.id, proc, sorted(str(p.relative_to(cwd)) for p in cwd.rglob("*")), seconds

    runnable = [k for k in CASES if not (k.needs_non_root and IS_ROOT)]
    try:
        with ThreadPoolExecutor(max_workers=4) as pool:
            out = {cid: (proc, left) for cid, proc, left, _ in pool.map(run, runnable)}
        changed = _snapshot(inputs)
        out["__inputs__"] = sorted(set(changed.items()) ^ set(before.items()))
        yield out
    finally:
        (inputs / "ro").chmod(0o755)


def _params():
    params = []
    for case in CASES:
        marks = []
        if case.owner:
            marks.append(pytest.mark.xfail(strict=True, reason=f"owned by {case.owner}"))
        if case.needs_non_root:
            marks.append(pytest.mark.skipif(IS_ROOT, reason="root writes to read-only dirs"))
        params.append(pytest.param(case, id=case.id, marks=marks))
    return params


@pytest.mark.parametrize("case", _params())
def test_bad_input_is_one_line_exit_2(case, results):
    proc, left = results[case.id]
    err = proc.stderr
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    line = lines[0]
    assert line.startswith("bf: error: "), line
    for name in case.names:
        assert name in line, f"{name!r} not named in: {line}"
    assert "np.float64(" not in line and "np.int64(" not in line, line
    assert proc.returncode == 2, (proc.returncode, line)
    assert left == [], f"left behind in the working directory: {left}"


def test_no_input_file_changed_or_added(results):
    assert results["__inputs__"] == []


PLAN_ARGS = ["plan", "--scene", str(DEMO), "--reference", "--start", "-0.85,-0.85", "--goal",
             "0.85,0.8"]


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full (Linux)")
def test_a_full_standard_output_is_named(tmp_path):
    with open("/dev/full", "w") as full:
        proc = subprocess.run([*bf_command(), *PLAN_ARGS, "--out", str(tmp_path / "o")],
                              stdout=full, stderr=subprocess.PIPE, text=True, timeout=300,
                              env={**os.environ, "OMP_NUM_THREADS": "1"})
    (line,) = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and line.startswith("bf: error: standard output could not be "
                                                    "written (No space left on device)"), line
    assert (tmp_path / "o" / "candidates.npz").is_file()  # the work itself was kept


def test_a_closed_standard_output_is_named(tmp_path):
    r, w = os.pipe()
    os.close(r)  # nobody will ever read it
    try:
        proc = subprocess.run([*bf_command(), *PLAN_ARGS, "--out", str(tmp_path / "o")],
                              stdout=w, stderr=subprocess.PIPE, text=True, timeout=300,
                              env={**os.environ, "OMP_NUM_THREADS": "1"})
    finally:
        os.close(w)
    (line,) = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and line.startswith("bf: error: standard output was closed"), line
