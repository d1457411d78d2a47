"""Collision-checker speed on PointMass2D scenes: FCL (bflightning.planar.collision2d) vs the
analytic
bfref ``Scene2D.occupied``.

    python benchmarks/bench_collision2d.py [--points 20000] [--json]

Reports queries per second for: FCL one point per call (``is_free``, what OMPL calls), FCL
``occupied`` on a batch, FCL swept-disc segment queries (``segment_free``), and
``Scene2D.occupied`` one point per call and on a batch. Times are CPU seconds of this process
(``time.process_time``), so a busy shared machine inflates them less than wall time; wall
times are reported too.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from bflightning.planar.collision2d import FCLChecker2D
from bflightning.scenes.planar.data import load_dataset

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures/data/pointmass2d-tiny"


def _timed(fn, n_queries):
    c0, w0 = time.process_time(), time.perf_counter()
    fn()
    c, w = time.process_time() - c0, time.perf_counter() - w0
    return {"queries": n_queries, "cpu_s": c, "wall_s": w, "queries_per_cpu_s": n_queries / c}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=20000, help="query points per scene")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    scenes = load_dataset(FIXTURE).scenes
    rng = np.random.default_rng(0)
    rows = {}
    n = args.points
    for name in (
        "fcl_is_free",
        "fcl_occupied_batch",
        "fcl_segment_free",
        "analytic_one_by_one",
        "analytic_batch",
    ):
        rows[name] = {"queries": 0, "cpu_s": 0.0, "wall_s": 0.0}
    for scene in scenes:
        chk = FCLChecker2D(scene, 0.01)
        pts = rng.uniform(-1, 1, (n, 2))
        seg_b = pts + rng.normal(scale=0.1, size=pts.shape)
        few = pts[: n // 10]
        runs = {  # each lambda runs at once, inside this iteration
            "fcl_is_free": (lambda: [chk.is_free(x, y) for x, y in pts.tolist()], n),  # noqa: B023
            "fcl_occupied_batch": (lambda: chk.occupied(pts), n),  # noqa: B023
            "fcl_segment_free": (
                lambda: [chk.segment_free(a, b) for a, b in zip(pts, seg_b, strict=True)],  # noqa: B023
                n,
            ),
            "analytic_one_by_one": (lambda: [scene.occupied(p, 0.01) for p in few], len(few)),  # noqa: B023
            "analytic_batch": (lambda: scene.occupied(pts, 0.01), n),  # noqa: B023
        }
        for name, (fn, q) in runs.items():
            r = _timed(fn, q)
            for k in ("queries", "cpu_s", "wall_s"):
                rows[name][k] += r[k]
    obstacles = np.mean([len(s.circles) + len(s.boxes) for s in scenes])
    for r in rows.values():
        r["queries_per_cpu_s"] = r["queries"] / r["cpu_s"]
        r["us_per_query_cpu"] = 1e6 * r["cpu_s"] / r["queries"]
    if args.json:
        print(json.dumps({"scenes": len(scenes), "mean_obstacles": obstacles, "results": rows}))
        return
    print(
        f"{len(scenes)} scenes of fixtures/data/pointmass2d-tiny, {obstacles:.1f} obstacles "
        f"+ 4 walls each, margin 0.01"
    )
    print(f"{'checker':<22}{'queries':>10}{'queries/s (CPU)':>18}{'us/query':>10}{'wall s':>9}")
    for name, r in rows.items():
        print(
            f"{name:<22}{r['queries']:>10}{r['queries_per_cpu_s']:>18,.0f}"
            f"{r['us_per_query_cpu']:>10.2f}{r['wall_s']:>9.2f}"
        )


if __name__ == "__main__":
    main()
