"""How much context OT lowers the transport cost, per bridge-prior correlation (issue 11, item 3).

Every task of a 2D data set (default: the tiny fixture), its M experts in the canonical frame
(the training space's :meth:`~bflightning.spaces.TaskSpace.frame`), ``R`` noise draws:
the prior samples ``x0`` of each correlation from the same noise, the mean squared transport cost
``mean ||x0 - x1||^2`` with the identity pairing and after the Hungarian assignment inside each
task (:func:`bflightning.twins.coupling.context_ot_permutation`, as
``FlowMatchingModule.flow_batch``).

    python benchmarks/prior_ot_cost.py [--data fixtures/data/pointmass2d-tiny] [--sigma 0.5]
        [--draws 50] [--length 0.1] [--json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from bflightning.planners.flow import prior_from_noise
from bflightning.training import PlanarSpace
from bflightning.twins import coupling
from bflightning.twins.prior import CORRELATIONS

ROOT = Path(__file__).resolve().parents[1]


def load_experts(data: Path):
    """``(x1_world (T, M, N, 2), start (T, 2), goal (T, 2))`` float64 of every shard."""
    xs, ss, gs = [], [], []
    for shard in sorted(data.glob("shard-*.npz")):
        with np.load(shard, allow_pickle=False) as z:
            xs.append(z["trajectories"].astype(np.float64))
            ss.append(z["starts"])
            gs.append(z["goals"])
    return (torch.tensor(np.concatenate(xs)), torch.tensor(np.concatenate(ss)),
            torch.tensor(np.concatenate(gs)))


def measure(data: Path, sigma: float, draws: int, length: float) -> dict:
    x1_world, start, goal = load_experts(data)
    T, M, N, d = x1_world.shape
    framed = PlanarSpace().frame(x1_world, start, goal)
    b = framed.x1.reshape(T * M, N, d)
    groups = torch.arange(T).repeat_interleave(M)
    gen = torch.Generator().manual_seed(0)
    eps_all = [torch.randn(T, M, N, d, generator=gen, dtype=torch.float64) for _ in range(draws)]
    out = {}
    for corr in CORRELATIONS:
        before, after = [], []
        for eps in eps_all:
            x0 = prior_from_noise("bridge", framed.start, framed.goal, eps, sigma, corr, length)
            a = x0.reshape(T * M, N, d)
            before.append(coupling.transport_cost(a, b))
            after.append(coupling.transport_cost(a, b[coupling.context_ot_permutation(a, b,
                                                                                       groups)]))
        before, after = float(np.mean(before)), float(np.mean(after))
        out[corr] = {"cost_before": before, "cost_after": after,
                     "reduction": 1.0 - after / before}
    return {"data": str(data), "tasks": T, "M": M, "N": N, "sigma": sigma, "draws": draws,
            "length": length, "results": out}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=ROOT / "fixtures" / "data" / "pointmass2d-tiny")
    ap.add_argument("--sigma", type=float, default=0.5)
    ap.add_argument("--draws", type=int, default=50)
    ap.add_argument("--length", type=float, default=0.1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    res = measure(args.data, args.sigma, args.draws, args.length)
    if args.json:
        print(json.dumps(res, indent=1))
        return
    print(f"{res['tasks']} tasks x M={res['M']}, sigma={res['sigma']}, {res['draws']} draws, "
          f"smooth length {res['length']}")
    print(f"{'correlation':12s} {'cost before':>12s} {'after OT':>10s} {'reduction':>10s}")
    for corr, r in res["results"].items():
        print(f"{corr:12s} {r['cost_before']:12.4f} {r['cost_after']:10.4f} "
              f"{100 * r['reduction']:9.1f}%")


if __name__ == "__main__":
    main()
