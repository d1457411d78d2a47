"""The PointMass2D tables of docs/results.md from the JSON that ``benchmarks/table2d.sh`` writes.

    python benchmarks/table2d_report.py [runs/table2d]

Prints markdown: the main table (methods x steps on the training and unseen scenes), the SE(2)
table (each method's valid rate on the training tasks and on the same tasks moved by a random
rigid motion), the ablations, the repair rows, the guidance sweep and the latency ratios; then
each target with the measured figures and whether it was met. Nothing is computed
here that the JSON does not hold, except differences and ratios of its numbers.

``ROOT/recipe/`` (``bash benchmarks/table2d.sh recipe``: the recipe on every method, equal training
CPU, two seeds) gets its own table, per seed, and issue 11's targets checked on each seed.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from bflightning.evaluation import markdown_table

MAIN = ["bridgeflow", "flowmp", "mpd", "mpd-prior"]
SE2 = ["bridgeflow", "bridgeflow-no-canon", "flowmp", "flowmp-ot", "flowmp-bb", "mpd", "mpd-prior"]
ABLATIONS = [
    "bridgeflow",
    "bridgeflow-no-canon",
    "bridgeflow-no-ot",
    "bridgeflow-global-ot",
    "bridgeflow-global-map",
    "flowmp",
    "flowmp-ot",
    "flowmp-bb",
]


def load(root: Path) -> list[dict]:
    rows = []
    for f in sorted(root.glob("*.json")):
        if f.name.startswith(("omega-", "bench")):
            continue
        name = f.stem.rsplit("-", 1)[0]
        for r in json.loads(f.read_text()):
            if name == "bridgeflow-repair" and not r["method"].endswith("+repair"):
                continue  # the pure rows of the repair run repeat bridgeflow's
            rows.append(r)
    return rows


def load_recipe(root: Path) -> list[dict]:
    """The rows of ``recipe-<method>-s<seed>-<split>.json``, each with its ``seed``."""
    rows = []
    for f in sorted(root.glob("recipe-*.json")):
        run = f.stem[len("recipe-"):].rsplit("-", 1)[0]
        method, seed = run.rsplit("-s", 1)
        for r in json.loads(f.read_text()):
            rows.append({**r, "method": method, "seed": int(seed)})
    return rows


def recipe_report(rows) -> list[str]:
    """The recipe table (one row per method, seed, split, steps) and issue 11's targets per seed."""
    out = ["### The recipe on every method: equal training CPU, two seeds\n"]
    order = {"bridgeflow": 0, "flowmp": 1, "mpd": 2}
    rows = sorted(rows, key=lambda r: (r["split"] != "train", order.get(r["method"], 9),
                                       r["method"], r["seed"], r["steps"]))
    out.append(markdown_table([{**r, "method": f"{r['method']} s{r['seed']}"} for r in rows]))
    out.append("\n### Targets of issue 11 on the recipe table (each seed; as measured)\n")

    def get(method, seed, split, steps):
        return next((r for r in rows if (r["method"], r["seed"], r["split"], r["steps"])
                     == (method, seed, split, steps)), None)

    goals = {"train": (60.0, 95.0), "unseen": (30.0, 85.0)}
    for seed in sorted({r["seed"] for r in rows}):
        for split, (vr_goal, sr_goal) in goals.items():
            b2, b5 = get("bridgeflow", seed, split, 2), get("bridgeflow", seed, split, 5)
            if b5 is None:
                out.append(f"- seed {seed}, {split}: BridgeFlow rows missing")
                continue
            line = (f"- seed {seed}, {split}: BridgeFlow VR@5 {fmt(b5['valid_rate'])} >= "
                    f"{vr_goal:g}: {'met' if b5['valid_rate'] >= vr_goal else 'missed'}; "
                    f"SR@5 {fmt(b5['success_rate'], 0)} >= {sr_goal:g}: "
                    f"{'met' if b5['success_rate'] >= sr_goal else 'missed'}")
            if b2 is not None and b5["valid_rate"] > 0:
                ratio = b2["valid_rate"] / b5["valid_rate"]
                line += (f"; VR@2 / VR@5 = {ratio:.2f} >= 0.85: "
                         f"{'met' if ratio >= 0.85 else 'missed'}")
            for other, k in (("flowmp", 5), ("mpd", 15)):
                o = get(other, seed, split, k)
                if b2 is None or o is None:
                    continue
                apart = b2["valid_rate_ci"][0] > o["valid_rate_ci"][1]
                line += (f"; VR@2 {fmt(b2['valid_rate'])} {list(map(fmt, b2['valid_rate_ci']))} "
                         f"above {other}@{k} {fmt(o['valid_rate'])} "
                         f"{list(map(fmt, o['valid_rate_ci']))} with intervals apart: "
                         f"{'met' if apart else 'missed'}")
            out.append(line.replace("'", ""))
    return out


def pick(rows, methods, splits, steps=None):
    order = {m: i for i, m in enumerate(methods)}
    sel = [
        r
        for r in rows
        if r["method"] in order and r["split"] in splits and (steps is None or r["steps"] in steps)
    ]
    return sorted(sel, key=lambda r: (splits.index(r["split"]), order[r["method"]], r["steps"]))


def vr(rows, method, split, steps):
    for r in rows:
        if r["method"] == method and r["split"] == split and r["steps"] == steps:
            return r["valid_rate"]
    return None


def fmt(v, nd=2):
    return "n/a" if v is None else f"{v:.{nd}f}"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    root = Path(argv[0] if argv else "runs/table2d")
    rows = load(root)
    recipe = load_recipe(root / "recipe")
    if not rows and not recipe:
        print(f"no results under {root}: run bash benchmarks/table2d.sh first", file=sys.stderr)
        return 1
    if not rows:
        print("\n".join(recipe_report(recipe)))
        return 0
    out = []
    out.append("### Main table: training scenes (`train`) and unseen scenes (`unseen`)\n")
    out.append(markdown_table(pick(rows, MAIN, ["train", "unseen"])))
    out.append(
        "\n### SE(2): the `train` tasks, and the same tasks moved by random rigid motions (`se2`)\n"
    )
    out.append(
        "| Method | Steps | VR train (%) | VR se2 (%) | se2 - train (pp) | SR train (%) "
        "| SR se2 (%) |"
    )
    out.append("|---|---|---|---|---|---|---|")
    for m in SE2:
        for r in pick(rows, [m], ["train"]):
            s = next(
                (
                    q
                    for q in rows
                    if q["method"] == m and q["split"] == "se2" and q["steps"] == r["steps"]
                ),
                None,
            )
            if s is None:
                continue
            out.append(
                f"| {m} | {r['steps']} | {fmt(r['valid_rate'])} | {fmt(s['valid_rate'])} | "
                f"{fmt(s['valid_rate'] - r['valid_rate'])} | {fmt(r['success_rate'], 0)} | "
                f"{fmt(s['success_rate'], 0)} |"
            )
    out.append("\n### Ablations (2 and 5 steps)\n")
    out.append(markdown_table(pick(rows, ABLATIONS, ["train", "unseen"], steps=(2, 5))))
    long = pick(rows, ["bridgeflow", "bridgeflow-5000"], ["train", "unseen"], steps=(2, 5))
    if any(r["method"] == "bridgeflow-5000" for r in long):
        out.append(
            "\n### Reference: the shipped default planner, 5000 steps on fewer tasks "
            "(not equal budget)\n"
        )
        out.append(markdown_table(long))
    rep = [r for r in rows if r["method"].endswith("+repair")]
    if rep:
        out.append("\n### Repair (separate rows; the pure planner's rows are above)\n")
        base = pick(rows, ["bridgeflow"], ["train", "unseen"], steps=(2, 5))
        out.append(
            markdown_table(sorted(base + rep, key=lambda r: (r["split"], r["steps"], r["method"])))
        )
    sweep = []
    for f in sorted(root.glob("omega-*.json")):
        for r in json.loads(f.read_text()):
            sweep.append((float(f.stem.split("-", 1)[1]), r))
    if sweep:
        out.append(
            "\n### Guidance weight (unseen scenes, seed 1, 50 tasks, 2 steps: held-out choices)\n"
        )
        out.append("| omega | SR (%) | VR (%) [95% CI] | Intensity (%) |")
        out.append("|---|---|---|---|")
        for w, r in sorted(sweep, key=lambda t: t[0]):
            lo, hi = r["valid_rate_ci"]
            out.append(
                f"| {w:g} | {fmt(r['success_rate'], 0)} | {fmt(r['valid_rate'])} "
                f"[{fmt(lo)}, {fmt(hi)}] | {fmt(r['collision_intensity'])} |"
            )
    bench = root / "bench.json"
    b = json.loads(bench.read_text()) if bench.exists() else None
    out.append("\n### Targets (reported as measured; nothing was tuned to meet them)\n")
    for split in ("train", "unseen"):
        bf2, bf5 = vr(rows, "bridgeflow", split, 2), vr(rows, "bridgeflow", split, 5)
        fm5, mpd15 = vr(rows, "flowmp", split, 5), vr(rows, "mpd", split, 15)
        if None in (bf2, bf5, fm5, mpd15):
            out.append(f"- {split}: rows missing")
            continue
        out.append(
            f"- {split}: BridgeFlow VR@2 {fmt(bf2)} >= FlowMP VR@5 {fmt(fm5)}: "
            f"{'met' if bf2 >= fm5 else 'missed'}; >= MPD VR@15 {fmt(mpd15)}: "
            f"{'met' if bf2 >= mpd15 else 'missed'}; BridgeFlow VR@5 {fmt(bf5)} >= 1.5 x MPD@15 "
            f"= {fmt(1.5 * mpd15)}: {'met' if bf5 >= 1.5 * mpd15 else 'missed'}"
        )
    for m, k in (("bridgeflow", 2), ("flowmp", 5), ("mpd", 15)):
        a, s = vr(rows, m, "train", k), vr(rows, m, "se2", k)
        if a is not None and s is not None:
            verdict = (
                ("within 1 pp: met" if abs(s - a) <= 1 else "more than 1 pp: missed")
                if m == "bridgeflow"
                else ("drops" if s < a else "does not drop")
            )
            out.append(
                f"- se2 vs train, {m}@{k}: {fmt(a)} -> {fmt(s)} ({fmt(s - a)} pp), {verdict}"
            )
    if b:
        r = (
            {(x["method"], x["steps"]): x for x in b["rows"]}
            if isinstance(b, dict) and "rows" in b
            else {}
        )
        mpd = r.get(("mpd", 15))
        if mpd:
            ratio = mpd["ratio_to_bridgeflow_2"]
            out.append(
                f"- latency: MPD@15 / BridgeFlow@2 = {ratio:.2f} (target >= 10): "
                f"{'met' if ratio >= 10 else 'missed'}; overhead ratio by steps "
                + ", ".join(f"{k}: {v:.3f}" for k, v in sorted(b.get("overhead_ratio", {}).items()))
                + " (target <= 1.15)"
            )
    if recipe:
        out += ["", *recipe_report(recipe)]
    print("\n".join(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
