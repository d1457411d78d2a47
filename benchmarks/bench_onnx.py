"""Plan latency of the exported planner (onnxruntime field, bfref steps) against eager torch, one
thread, in one process (issue 32 item 4: target onnxruntime <= 0.8x torch at K = 40).

    OMP_NUM_THREADS=1 python benchmarks/bench_onnx.py            # table; --json for the dict
    OMP_NUM_THREADS=1 python benchmarks/bench_onnx.py --profile  # + onnxruntime's time per op

The 2D planner (``--checkpoint``, default fixtures/checkpoints/pointmass2d-long.pt, float32) is
exported to a temporary folder (what ``bf export`` writes,
:func:`bflightning.planners.export_onnx.export_onnx`) and both planners plan the same
``--tasks`` random tasks on the demo scene with the same noise, B = 1 task of K candidates per
call, at each step count of ``--steps``, over ``--rounds`` rounds after one untimed warm-up each;
in each round both plan every task, one planner after the other (``--interleave round``, the
default: each runs with its own weights in cache) or alternating task by task (``--interleave
task``: each plan starts with caches the other one filled), so both see the same machine load.
Reported per step count: the median wall time of a whole plan call (maps from the scene, prior,
Euler steps, back to the world) of each, their ratio (onnxruntime / torch), the median time of
the maps alone on each side and of one network call, and the largest difference of the plans.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from bflightning.evaluation.equivariance import random_tasks
from bflightning.planners import load
from bflightning.planners.export_onnx import export_onnx
from bflightning.runtime import onnx_planner
from bfref.scene import Scene2D

ROOT = Path(__file__).resolve().parents[1]


def _median_ms(fn, rounds):
    ts = []
    for _ in range(rounds):
        a = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - a)
    return 1e3 * statistics.median(ts)


def _profile(path, feed, runs=20):
    """onnxruntime's kernel time per op type (ms per call), largest first."""
    import onnxruntime as ort  # optional dependency, as in bflightning.runtime

    so = ort.SessionOptions()
    so.intra_op_num_threads, so.inter_op_num_threads = 1, 1
    so.enable_profiling = True
    with tempfile.TemporaryDirectory() as tmp:
        so.profile_file_prefix = str(Path(tmp) / "ort")
        sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
        for _ in range(runs):
            sess.run(None, feed)
        events = json.loads(Path(sess.end_profiling()).read_text())
    agg = collections.Counter()
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            agg[e["args"]["op_name"]] += e["dur"]
    return {k: round(v / runs / 1e3, 3) for k, v in agg.most_common()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", default=str(ROOT / "fixtures/checkpoints/pointmass2d-long.pt"))
    ap.add_argument("--candidates", type=int, default=40)
    ap.add_argument("--steps", type=int, nargs="+", default=[2, 5])
    ap.add_argument("--tasks", type=int, default=8)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--interleave", choices=("round", "task"), default="round",
                    help="round: each planner plans every task in turn, per round (each runs "
                         "with its own weights in cache, as a process that uses one does); "
                         "task: the two alternate task by task (each plan starts with caches "
                         "the other one filled)")
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    planner = load(args.checkpoint)
    rng = np.random.default_rng(args.seed)
    scenes = [Scene2D.load(ROOT / "fixtures/scenes/demo.json")]
    sc, s, g = random_tasks(scenes, args.tasks, rng)
    eps = rng.standard_normal((args.tasks, 1, args.candidates, planner.n_waypoints, 2))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "planner.onnx"
        ex = export_onnx(planner, out.name, source=args.checkpoint)
        out.write_bytes(ex.onnx)
        out.with_suffix(".manifest.json").write_text(json.dumps(ex.manifest))
        runtime = onnx_planner.load(out, threads=1)
        st, gt = torch.from_numpy(s), torch.from_numpy(g)
        et = torch.from_numpy(eps)

        def torch_plan(j, steps):
            with torch.no_grad():
                return planner.plan(st[j:j + 1], gt[j:j + 1], [sc[j]], et[j], steps).numpy()

        def ort_plan(j, steps):
            return runtime.plan(s[j:j + 1], g[j:j + 1], [sc[j]], eps[j], steps)

        rows = []
        for steps in args.steps:
            torch_plan(0, steps), ort_plan(0, steps)  # warm-up
            t_torch, t_ort, diff = [], [], 0.0
            for _ in range(args.rounds):
                if args.interleave == "task":  # torch, onnxruntime, torch, ... task by task
                    for j in range(args.tasks):
                        a = time.perf_counter()
                        xt = torch_plan(j, steps)
                        b = time.perf_counter()
                        xo = ort_plan(j, steps)
                        c = time.perf_counter()
                        t_torch.append(b - a)
                        t_ort.append(c - b)
                        diff = max(diff, float(np.abs(xt - xo).max()))
                    continue
                xs = {}  # "round": every task by torch, then every task by onnxruntime
                for name, fn, ts in (("torch", torch_plan, t_torch), ("ort", ort_plan, t_ort)):
                    for j in range(args.tasks):
                        a = time.perf_counter()
                        xs[name, j] = fn(j, steps)
                        ts.append(time.perf_counter() - a)
                diff = max([diff] + [float(np.abs(xs["torch", j] - xs["ort", j]).max())
                                     for j in range(args.tasks)])
            mt, mo = 1e3 * statistics.median(t_torch), 1e3 * statistics.median(t_ort)
            rows.append({"steps": steps, "K": args.candidates, "torch_ms": round(mt, 3),
                         "onnxruntime_ms": round(mo, 3), "ratio": round(mo / mt, 3),
                         "max_plan_difference": diff})
        # where the time goes: the maps on each side and one network call (B = 1, K)
        task = planner.task(st[:1], gt[:1], [sc[0]])
        maps_np = runtime.maps([sc[0]], s[:1], g[:1])
        x_net = torch.zeros(1, args.candidates, planner.n_waypoints, 2, dtype=torch.float64)
        field = planner.velocity(task)
        dist = np.array([np.hypot(*(g[0] - s[0]))])
        x_np = x_net.numpy()
        with torch.no_grad():
            parts = {
                "torch_maps_ms": _median_ms(lambda: planner.space.maps([sc[0]], *task.frame[:2]),
                                            args.rounds * 4),
                "onnxruntime_maps_ms": _median_ms(lambda: runtime.maps([sc[0]], s[:1], g[:1]),
                                                  args.rounds * 4),
                "torch_field_ms": _median_ms(lambda: field(x_net, 0.5), args.rounds * 4),
                "onnxruntime_field_ms": _median_ms(
                    lambda: runtime.velocity(x_np, 0.5, dist, maps_np, 2.0), args.rounds * 4),
            }
        parts = {k: round(v, 3) for k, v in parts.items()}
        profile = None
        if args.profile:
            feed = {"x_t": np.zeros((args.candidates, planner.n_waypoints, 2), np.float32),
                    "t": np.array(0.5, np.float32), "goal_distance": dist.astype(np.float32),
                    "map": maps_np.astype(np.float32), "omega": np.array(2.0, np.float32)}
            profile = _profile(out, feed)
    report = {"checkpoint": args.checkpoint, "tasks": args.tasks, "rounds": args.rounds,
              "interleave": args.interleave,
              "threads": 1, "load_average": os.getloadavg(), "rows": rows, "parts": parts,
              "onnxruntime_profile_ms": profile}
    if args.json:
        print(json.dumps(report))
        return
    print(f"{args.checkpoint}: B = 1, K = {args.candidates}, {args.tasks} tasks x {args.rounds} "
          f"rounds ({args.interleave}), 1 thread, load average {report['load_average'][0]:.2f}")
    print(f"{'steps':>5} {'torch ms':>9} {'ort ms':>8} {'ort/torch':>9} {'max |diff|':>10}")
    for r in rows:
        print(f"{r['steps']:>5} {r['torch_ms']:>9.2f} {r['onnxruntime_ms']:>8.2f} "
              f"{r['ratio']:>9.3f} {r['max_plan_difference']:>10.2g}")
    print("parts (median ms): " + ", ".join(f"{k} {v}" for k, v in parts.items()))
    if profile:
        total = sum(profile.values())
        print(f"onnxruntime per call {total:.2f} ms: " + ", ".join(
            f"{k} {v:.2f}" for k, v in list(profile.items())[:8]))


if __name__ == "__main__":
    main()
