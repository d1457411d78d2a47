"""Per-training-step CPU time of FlowMatchingModule on a dataset, for network / map options.

    OMP_NUM_THREADS=1 python tools/time_train_step.py --steps 20 \
        --option default --option activation=silu --option map_channels=occupancy,sdf,sdf_dx,sdf_dy

Each ``--option`` is ``default`` or comma-separated ``key=value`` pairs (``;`` between pairs),
given to the module or its PlanarSpace (``map_channels`` takes a comma list). One torch
thread. A step is the loss, its backward, AdamW and the EMA update (no Lightning loop), timed
in process CPU time (robust to other jobs on a shared machine); the first ``--warmup`` steps
are not timed. Prints CPU ms/step (median and mean) and the one-off wall time of the
DataModule's setup (the maps are computed there, once per task).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from bflightning.training import FlowMatchingModule, PlanarSpace, PlannerDataModule
from bflightning.training.base import ema_update

SPACE_KEYS = {"map_channels", "map_mode", "map_features", "waypoint_patch", "patch_spacing",
              "reflect", "map_resolution", "map_size", "canonicalize"}


def parse(option: str) -> tuple[dict, dict]:
    space, module = {}, {}
    if option == "default":
        return space, module
    for pair in option.split(";"):
        k, v = pair.split("=", 1)
        if k == "map_channels":
            val = tuple(v.split(","))
        elif k in ("activation", "map_mode"):
            val = v
        elif k == "multipliers":
            val = tuple(int(x) for x in v.split(","))
        else:
            val = float(v) if "." in v else int(v)
        (space if k in SPACE_KEYS else module)[k] = val
    return space, module


def time_option(option: str, path: str, steps: int, warmup: int, B: int, M: int):
    space_kw, module_kw = parse(option)
    space = PlanarSpace(**space_kw)
    t0 = time.perf_counter()
    dm = PlannerDataModule(path, tasks_per_batch=B, trajectories_per_task=M,
                           batches_per_epoch=steps + warmup, val_train_tasks=0,
                           val_unseen_tasks=0, space=space)
    dm.setup("fit")
    setup_s = time.perf_counter() - t0
    module = FlowMatchingModule(space=space, **module_kw)
    opt = torch.optim.AdamW(module.net.parameters(), lr=1e-3)
    gen = torch.Generator().manual_seed(0)
    times = []
    for i, batch in enumerate(dm.train_dataloader()):
        t = time.process_time()
        loss = module.loss(batch, gen)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        if module.net_ema is not None:
            ema_update(module.net_ema, module.net, module.hparams.ema_decay, i)
        if i >= warmup:
            times.append(time.process_time() - t)
    n_par = sum(p.numel() for p in module.net.parameters())
    return statistics.median(times) * 1e3, statistics.mean(times) * 1e3, setup_s, n_par


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="fixtures/data/pointmass2d-tiny")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--tasks", type=int, default=16, help="tasks per batch (B)")
    ap.add_argument("--trajectories", type=int, default=16, help="trajectories per task (M)")
    ap.add_argument("--option", action="append", default=None)
    a = ap.parse_args()
    torch.set_num_threads(1)
    print(f"{'option':<55} {'median ms':>10} {'mean ms':>9} {'setup s':>8} {'params':>9}")
    for option in a.option or ["default"]:
        med, mean, setup, n = time_option(option, a.data, a.steps, a.warmup, a.tasks,
                                          a.trajectories)
        print(f"{option:<55} {med:>10.1f} {mean:>9.1f} {setup:>8.2f} {n:>9d}")


if __name__ == "__main__":
    main()
