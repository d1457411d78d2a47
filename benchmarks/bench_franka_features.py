"""The arm's per-waypoint features: their time per call and the all-pairs sphere-box distance they
start from, the in-place matrix-product form (``box_signed_distance_all_pairs``) against the
differentiable broadcast one (``box_signed_distance``), interleaved in one process.

Run (under a minute, one thread)::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_franka_features.py [--candidates 16] \\
        [--json]

The configurations are the tiny fixture's first task's start plus Gaussian noise (0.3 rad) at
``--candidates`` x 64 waypoints, in float32 as the network reads them. Numbers are printed, never
asserted; docs/franka.md quotes them with this command.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--candidates", type=int, default=16)
    ap.add_argument("--rounds", type=int, default=20)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)

    import torch

    from bflightning.evaluation.bench import arm_tasks
    from bflightning.franka.features import (
        WaypointFeatures,
        packed_canonical_boxes,
        unpack_boxes,
    )
    from bflightning.franka.spheres import box_signed_distance, box_signed_distance_all_pairs

    torch.set_num_threads(1)
    s, _, scenes = arm_tasks(ROOT / "fixtures" / "data" / "franka-tiny", 1)
    q0 = torch.as_tensor(s[:1])
    packed = packed_canonical_boxes(scenes, q0).float()
    g = torch.Generator().manual_seed(0)
    q = (q0[:, None, None] + 0.3 * torch.randn(1, a.candidates, 64, 7, generator=g,
                                                dtype=torch.float64)).float()
    feats = WaypointFeatures()
    model = feats._model(torch.float32, None)
    boxes = unpack_boxes(packed).boxes
    centres = model.sphere_centres(q.reshape(1, -1, 7))

    def dense():
        with torch.no_grad():
            return box_signed_distance(centres, boxes[:, None, None])

    calls = {"features": lambda: feats(q, packed), "all pairs, broadcast": dense,
             "all pairs, matrix product": lambda: box_signed_distance_all_pairs(centres, boxes)}
    times = {k: [] for k in calls}
    for fn in calls.values():  # warm-up
        fn()
    for _ in range(a.rounds):
        for k, fn in calls.items():
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in times.items()}
    same = float((dense() - box_signed_distance_all_pairs(centres, boxes)).abs().max())
    out = {"candidates": a.candidates, "waypoints": 64, "spheres": int(centres.shape[-2]),
           "boxes": int(boxes.shape[-2]), "rounds": a.rounds, "median_ms":
           {k: 1e3 * v for k, v in med.items()},
           "ratio_broadcast_to_matrix_product": med["all pairs, broadcast"]
           / med["all pairs, matrix product"], "max_abs_difference_m": same,
           "torch": torch.__version__}
    if a.json:
        print(json.dumps(out, indent=1))
        return
    print(f"{a.candidates} candidates x 64 waypoints, {out['spheres']} spheres, {out['boxes']} "
          f"boxes, float32, one thread, median of {a.rounds} interleaved rounds")
    for k, v in out["median_ms"].items():
        print(f"  {k:28s} {v:8.1f} ms")
    print(f"  broadcast / matrix product   {out['ratio_broadcast_to_matrix_product']:8.2f}x "
          f"(largest difference {same:.1e} m)")


if __name__ == "__main__":
    main()
