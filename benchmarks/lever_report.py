"""Report the recipe-lever runs of issue 11 (benchmarks/levers.sh) at equal training CPU time.

    python benchmarks/lever_report.py RUNS NAME... [--grid 480,720,960,1200] [--png levers.png]

RUNS is the folder of the runs (``RUNS/NAME/curve.csv``, the learning-curve instrument's CSV).
Prints one markdown row per run and CPU grid point (the point within 30 CPU seconds of it):
VR@2 / VR@5 on the training-scene and unseen-scene tasks and the 5-step collision intensity.
With ``--png``, draws VR against training CPU minutes for every run (4 panels).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from bflightning.evaluation.learning_curve import read_curve

KEYS = (("train", 2), ("train", 5), ("unseen", 2), ("unseen", 5))


def points(csv_path) -> list[dict]:
    """The curve's points in order: ``cpu``, ``step`` and ``(split, steps) -> (VR %, CI %)``."""
    pts: dict[int, dict] = {}
    for r in read_curve(csv_path):
        p = pts.setdefault(int(r["point"]), {"cpu": float(r["train_cpu_s"]),
                                             "step": int(r["global_step"])})
        p[(r["split"], int(r["steps"]))] = (100 * float(r["valid_rate"]),
                                           float(r["collision_intensity"]))
    return [pts[k] for k in sorted(pts)]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs")
    ap.add_argument("names", nargs="+")
    ap.add_argument("--grid", default="480,720,960,1200")
    ap.add_argument("--png", default=None)
    a = ap.parse_args(argv)
    grid = [float(g) for g in a.grid.split(",")]
    curves = {n: points(Path(a.runs) / n / "curve.csv") for n in a.names}
    print("| run | CPU s (step) | VR@2 train | VR@5 train | VR@2 unseen | VR@5 unseen "
          "| CI@5 train/unseen |")
    print("|---|---|---|---|---|---|---|")
    for name, pts in curves.items():
        for g in grid:
            p = next((p for p in pts if abs(p["cpu"] - g) < 30), None)
            if p is None:
                continue
            vr = " | ".join(f"{p[k][0]:.1f}" for k in KEYS)
            print(f"| {name} | {p['cpu']:.0f} ({p['step']}) | {vr} "
                  f"| {p[('train', 5)][1]:.1f}/{p[('unseen', 5)][1]:.1f} |")
    if a.png:
        import matplotlib  # optional heavy dependency (the "train" extra), only for the figure

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 4, figsize=(16, 3.6), dpi=90, sharey=True)
        for ax, key in zip(axes, KEYS, strict=True):
            for name, pts in curves.items():
                ax.plot([p["cpu"] / 60 for p in pts], [p[key][0] for p in pts], marker="o",
                        ms=3, label=name)
            ax.set_title(f"VR@{key[1]} {key[0]} (%)")
            ax.set_xlabel("training CPU minutes")
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(a.png)
        print(a.png)


if __name__ == "__main__":
    main()
