"""``bf plan``: plan one task on a scene."""

from __future__ import annotations

import json
from pathlib import Path

import click

from cli.options import POINT


def check_task(scene, start, goal, margin):
    """One-line errors for an impossible task."""
    import numpy as np

    for name, p in (("start", start), ("goal", goal)):
        if not np.all(np.isfinite(p)):
            raise ValueError(f"{name} {p} contains NaN or inf")
        sd = float(scene.signed_distance(np.asarray(p)))
        if sd < margin:
            where = "outside the workspace or inside an obstacle" if sd < 0 else "too close to an obstacle or wall"
            raise ValueError(f"{name} {tuple(p)} is {where} (signed distance {sd:.3g} < margin {margin:g})")
    if np.allclose(start, goal):
        raise ValueError(f"start equals goal {tuple(start)}")


@click.command("plan")
@click.option("--scene", "scene_path", required=True, type=click.Path(dir_okay=False),
              help="Scene JSON (e.g. fixtures/scenes/demo.json).")
@click.option("--start", required=True, type=POINT, help="Start x,y (world frame).")
@click.option("--goal", required=True, type=POINT, help="Goal x,y (world frame).")
@click.option("--steps", default=5, show_default=True, type=click.IntRange(min=1))
@click.option("--candidates", default=40, show_default=True, type=click.IntRange(min=1))
@click.option("--sigma", default=0.1, show_default=True, type=click.FloatRange(min=0))
@click.option("--seed", default=0, show_default=True, type=int, help="Seed of the prior noise.")
@click.option("--waypoints", default=64, show_default=True, type=click.IntRange(min=2))
@click.option("--margin", default=0.01, show_default=True, type=float,
              help="Point-mass radius used for validity.")
@click.option("--out", default="out/plan", show_default=True, type=click.Path(file_okay=False),
              help="Directory for candidates.npz, plan.json and plan.png.")
@click.option("--json", "as_json", is_flag=True, help="Print the metrics as JSON.")
@click.option("--reference", is_flag=True,
              help="Use the reference planner (bfref's fixed analytic field, no network).")
def plan(scene_path, start, goal, steps, candidates, sigma, seed, waypoints, margin, out, as_json,
         reference):
    """Plan one task with the reference planner (fixed analytic field) and report metrics.

    Candidates are returned ranked: valid first, then by length.
    """
    import numpy as np

    from bfref import fields, metrics, sampler
    from bfref.scene import Scene2D
    from cli.plotting import draw_plan

    scene = Scene2D.load(scene_path)
    start, goal = np.asarray(start), np.asarray(goal)
    check_task(scene, start, goal, margin)
    eps = np.random.default_rng(seed).standard_normal((candidates, waypoints, 2))
    x = sampler.plan(fields.repulsion_field(), start, goal, eps, sigma=sigma, steps=steps,
                     scene=scene)
    m = metrics.evaluate(x, scene, margin=margin, start=start, goal=goal)
    order = np.lexsort((metrics.path_length(x), ~m.valid))
    x, valid = x[order], m.valid[order]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    np.savez(out / "candidates.npz", trajectories=x, valid=valid, start=start, goal=goal)
    result = {
        "planner": "reference (repulsion field)", "steps": steps, "candidates": candidates,
        "success": m.success, "valid_rate": m.valid_rate,
        "collision_intensity": m.collision_intensity, "path_length": m.path_length,
        "diversity": m.diversity,
    }
    (out / "plan.json").write_text(json.dumps(result, indent=1) + "\n")
    png = draw_plan(out / "plan.png", scene, x, valid, start, goal,
                    title=f"reference planner, {steps} steps: {m.n_valid}/{candidates} valid")
    if as_json:
        click.echo(json.dumps(result))
    else:
        click.echo(f"valid {m.n_valid}/{candidates} (rate {m.valid_rate:.2f}), "
                   f"collision intensity {m.collision_intensity:.2f}%, "
                   f"mean length {m.path_length:.3f}, diversity {m.diversity:.4f}")
        click.echo(f"wrote {out / 'candidates.npz'}, {out / 'plan.json'}, {png}")
