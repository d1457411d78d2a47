"""Measure how far ``bf evaluate``'s numbers move under float rounding perturbations.

    python tools/float_drift.py MODE SPEC [SPEC ...] > rows.json

``MODE`` is ``f32`` (as shipped), ``f64`` (every planner's network in float64) or ``f32-ulp``
(float32, every weight moved by one ulp towards +inf: a stand-in for another CPU's rounding).
Run ``f32`` also under other environments (``OMP_NUM_THREADS=1`` / ``2``,
``ATEN_CPU_CAPABILITY=default``, ``MKL_ENABLE_INSTRUCTIONS=SSE4_2``) to see the thread schedule's
and the SIMD kernels' share. The rows are the arguments of tests/test_compat.py's evaluation
(``--split train,unseen,se2 --steps 2,5``); compare two outputs with ``--compare A.json B.json``.
The tolerances in tests/tolerances.py cite the numbers this prints.
"""

from __future__ import annotations

import contextlib
import functools
import io
import json
import sys

import numpy as np
import torch

from bflightning import planners
from cli.main import main as bf_main

ARGS = ["--split", "train,unseen,se2", "--steps", "2,5", "--json", "--quiet"]


def _nudged(load, *args, **kwargs):
    planner = load(*args, **kwargs)
    with torch.no_grad():
        for p in planner.net.parameters():
            p.copy_(torch.nextafter(p, torch.full_like(p, float("inf"))))
    return planner


def rows(mode: str, specs: list[str]) -> list[dict]:
    load = planners.load
    if mode == "f64":
        planners.load = functools.partial(load, dtype=torch.float64)
    elif mode == "f32-ulp":
        planners.load = functools.partial(_nudged, load)
    elif mode != "f32":
        raise SystemExit(f"unknown mode {mode!r}")
    out = []
    try:
        for spec in specs:
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf):
                try:
                    bf_main(["evaluate", "--checkpoint", spec, *ARGS])
                except SystemExit as exc:
                    if exc.code:
                        raise
            out += json.loads(buf.getvalue().strip().splitlines()[-1])
    finally:
        planners.load = load
    return out


#: row keys that are counts, rates of counts or their bootstrap intervals: compared exactly
DISCRETE = ("tasks", "steps", "candidates", "n_valid", "scenes")


def compare(a: list[dict], b: list[dict]) -> None:
    """Print, per method and continuous key, the worst relative difference of ``a`` from ``b``;
    and every discrete value (a count, a rate or its interval) that differs at all."""
    worst: dict = {}
    for ra, rb in zip(a, b, strict=True):
        for k, va in ra.items():
            vb = rb[k]
            if k == "time_s" or isinstance(va, str) or va is None or vb is None:
                if va != vb and k != "time_s":
                    print("differs:", ra["method"], ra.get("split"), ra.get("steps"), k, va, vb)
                continue
            xa, xb = np.asarray(va, dtype=float), np.asarray(vb, dtype=float)
            if k in DISCRETE or "rate" in k:
                if not np.array_equal(xa, xb, equal_nan=True):
                    print("discrete differs:", ra["method"], ra.get("split"), ra.get("steps"), k,
                          va, vb)
                continue
            rel = np.abs(xa - xb) / np.maximum(np.abs(xb), 1e-300)
            rel = float(np.max(np.where(np.isnan(rel), 0.0, rel)))
            worst[(ra["method"], k)] = max(worst.get((ra["method"], k), 0.0), rel)
    for (m, k), r in sorted(worst.items()):
        print(f"{m:12s} {k:24s} {r:.2e}")


if __name__ == "__main__":
    if sys.argv[1] == "--compare":
        compare(*(json.loads(open(p).read()) for p in sys.argv[2:4]))
    else:
        print(json.dumps(rows(sys.argv[1], sys.argv[2:])))
