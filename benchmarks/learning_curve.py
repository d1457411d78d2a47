"""Train with ``bf fit`` and record the learning curve (bflightning.evaluation.learning_curve,
drawn by cli.learning_curve): VR / SR / collision intensity of fixed tasks with fixed noise
against training wall time, CPU time, optimiser steps and samples seen, as CSV plus a PNG.

    OMP_NUM_THREADS=1 python benchmarks/learning_curve.py --config configs/pointmass2d.yaml \\
        --out runs/curve/default [--interval 300] [--clock cpu] [--cpu-budget 1200] [--tasks 32] \\
        [--seed 0] [--no-start] [--resume] \\
        [-- any bf fit arguments, e.g. --trainer.max_steps 20000 --data.path data/pointmass2d-small]
    python benchmarks/learning_curve.py --plot runs/curve/default/curve.csv [--x train_wall_s]

Writes ``OUT/curve.csv`` (appended point by point, atomically), ``OUT/curve.png`` and the run
(``OUT/csv/version_*``: Lightning logs, checkpoints, ``planner.pt``). ``--resume`` continues from
the newest ``OUT/csv/version_*/checkpoints/last.ckpt``: the CSV keeps the rows written up to that
checkpoint and the clocks go on from there. The tasks are those of ``bf evaluate --split
train,unseen --tasks T --seed S`` on the training dataset (``--curve-data`` to use another).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def fit_args(a, extra: list[str]) -> list[str]:
    """The ``bf fit`` arguments: the config, the run folder, the callback, the resume point."""
    out = Path(a.out)
    args = ["--config", a.config, *extra,
            "--trainer.default_root_dir", str(out), "--trainer.logger.init_args.save_dir", str(out),
            "--trainer.callbacks+=cli.learning_curve.PlottedLearningCurve",
            f"--trainer.callbacks.out={out / 'curve.csv'}",
            f"--trainer.callbacks.png={out / 'curve.png'}",
            f"--trainer.callbacks.interval_s={a.interval}",
            f"--trainer.callbacks.tasks={a.tasks}",
            f"--trainer.callbacks.candidates={a.candidates}",
            f"--trainer.callbacks.steps=[{','.join(str(s) for s in a.steps)}]",
            f"--trainer.callbacks.seed={a.seed}",
            f"--trainer.callbacks.clock={a.clock}"]
    if a.no_start:
        args.append("--trainer.callbacks.at_start=false")
    if a.cpu_budget is not None:
        args.append(f"--trainer.callbacks.cpu_budget_s={a.cpu_budget}")
    if a.curve_data:
        args.append(f"--trainer.callbacks.data={a.curve_data}")
    if a.resume:
        ckpts = sorted(out.glob("csv/version_*/checkpoints/last.ckpt"),
                       key=lambda p: int(p.parts[-3].split("_")[1]))
        if not ckpts:
            raise SystemExit(f"bf: error: --resume: no csv/version_*/checkpoints/last.ckpt "
                             f"in {out}")
        args += ["--ckpt_path", str(ckpts[-1])]
    return args


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/pointmass2d.yaml")
    ap.add_argument("--out", default="runs/curve/default")
    ap.add_argument("--interval", type=float, default=300.0,
                    help="training seconds between points, on --clock (default 300)")
    ap.add_argument("--clock", choices=["wall", "cpu"], default="wall",
                    help="the clock of --interval: training wall or CPU seconds (default wall)")
    ap.add_argument("--cpu-budget", type=float, default=None, metavar="S",
                    help="stop training at S training CPU seconds, after a last point")
    ap.add_argument("--tasks", type=int, default=32, help="tasks per split (default 32)")
    ap.add_argument("--candidates", type=int, default=40)
    ap.add_argument("--steps", type=int, nargs="+", default=[2, 5])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--curve-data", default=None, help="dataset of the tasks (default: training's)")
    ap.add_argument("--no-start", action="store_true",
                    help="no point before the first step (an untrained planner's wild samples "
                         "can make the arm's dense collision check take many minutes)")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--plot", default=None, metavar="CSV", help="only redraw the PNG of a CSV")
    ap.add_argument("--x", default="train_cpu_s",
                    choices=["train_cpu_s", "train_wall_s", "global_step", "samples"])
    a = ap.parse_args(argv)
    if a.plot:
        from bflightning.evaluation.learning_curve import read_curve
        from cli.plotting import plot_learning_curve

        png = plot_learning_curve(read_curve(a.plot), Path(a.plot).with_suffix(".png"), x=a.x)
        print(png)
        return
    from cli.commands.fit import run_cli

    try:
        run_cli(fit_args(a, extra))
    except ValueError as exc:
        raise SystemExit(f"bf: error: {exc}") from None
    print(Path(a.out) / "curve.csv")


if __name__ == "__main__":
    main()
