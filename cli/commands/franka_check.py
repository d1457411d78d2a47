"""``bf franka-check``: the project's validity verdicts against pybullet's own Panda model."""

from __future__ import annotations

import json
from pathlib import Path

import click
from tqdm import tqdm

from cli.limits import MAX_CANDIDATES, MAX_STEPS, MAX_TASKS
from cli.options import SEED, default_data

DEFAULT_DATA = "fixtures/data/franka-tiny"
SPLITS = {"train": "in-dist", "unseen": "unseen", "seen": "seen"}


def _matrix(name: str, c: dict) -> list[str]:
    return [
        f"{name}: {c['total']} candidates, agreement {100.0 * c['agreement']:.2f}%",
        "| | pybullet valid | pybullet invalid |",
        "|---|---|---|",
        f"| project valid | {c['both_valid']} | {c['project_valid_pybullet_invalid']} |",
        f"| project invalid | {c['project_invalid_pybullet_valid']} | {c['both_invalid']} |",
    ]


@click.command("franka-check")
@click.option("--checkpoint", default=None, type=click.Path(dir_okay=False),
              help="Arm planner file (any robot) whose plans are checked "
                   "[default: only the experts].")
@click.option("--data", default=DEFAULT_DATA, show_default=True, type=click.Path(file_okay=False),
              help="Franka dataset directory.")
@click.option("--split", "splits", default="train,unseen", show_default=True,
              help="Comma-separated task sets: train (held-out region-A tasks), unseen (B, C, D "
              "starts), seen (the A training tasks); as bf evaluate.")
@click.option("--tasks", default=None, type=click.IntRange(min=1, max=MAX_TASKS),
              help="Tasks per split, a random subset seeded by --seed [default: every task].")
@click.option("--candidates", default=16, show_default=True,
              type=click.IntRange(min=1, max=MAX_CANDIDATES),
              help="Candidates K per task.")
@click.option("--steps", default=None, type=click.IntRange(min=1, max=MAX_STEPS),
              help="Sampling steps [default: the planner's].")
@click.option("--seed", default=0, show_default=True, type=SEED,
              help="Seeds the noise (as bf evaluate) and the --tasks subset.")
@click.option("--experts/--no-experts", default=True, show_default=True,
              help="Also check the tasks' expert trajectories.")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def franka_check(checkpoint, data, splits, tasks, candidates, steps, seed, experts, as_json,
                 quiet):
    """Confusion matrix of the project's validity verdict (FCL, every 0.02 rad) against
    pybullet's own Panda model (robot vs obstacles, table and itself at distance 0, joint
    limits from the URDF, at least 10 configurations per segment), candidate by candidate."""

    # torch, pybullet and the arm's models: loaded when the command runs, not for --help
    from bflightning.evaluation.franka import pybullet_agreement, split_source, task_sets
    from bflightning.planners import load

    data = default_data(data, DEFAULT_DATA)
    if not (Path(data) / "manifest.json").exists():
        raise ValueError(f"--data {data}: not a dataset directory (no manifest.json)")
    split_list = [s.strip() for s in splits.split(",") if s.strip()]
    bad = [s for s in split_list if s not in SPLITS]
    if bad or not split_list:
        raise ValueError(f"--split must be a comma-separated subset of {', '.join(SPLITS)}, "
                         f"got {splits!r}")
    if checkpoint is None and not experts:
        raise ValueError("--no-experts without --checkpoint leaves nothing to check")
    planner = None
    if checkpoint is not None:
        if not Path(checkpoint).exists():
            raise ValueError(f"--checkpoint {checkpoint}: file not found")
        planner = load(checkpoint)
        if planner.space.arm is None:
            raise ValueError(f"--checkpoint {checkpoint} is a {planner.space.kind} planner, not "
                             "an arm planner")
    every = task_sets(data, seen="seen" in split_list, tasks=tasks, subset_seed=seed,
                      planners=[planner] if planner is not None else None)
    idx = [i for s in split_list for i in every[SPLITS[s]]]
    bar = tqdm(total=len(idx), desc="franka-check", unit="task", disable=quiet, leave=False)
    result = pybullet_agreement(planner, data, task_indices=idx, candidates=candidates,
                                seed=seed, steps=steps, experts=experts,
                                on_task=lambda: bar.update(1))
    bar.close()
    result.update(tasks=len(idx), splits=split_list, data=str(data),
                  in_dist=split_source(data, planners=[planner] if planner else None))
    if as_json:
        click.echo(json.dumps(result))
        return
    lines = []
    for kind in ("plans", "experts"):
        if kind in result:
            lines += _matrix(kind, result[kind]["confusion"]) + [""]
            for dis in result[kind]["disagreements"][:10]:
                lines.append(f"  task {dis['index']} candidate {dis['candidate']}: project "
                             f"{'valid' if dis['project_valid'] else 'invalid'}, pybullet "
                             f"{'valid' if dis['pybullet_valid'] else 'invalid'} (pybullet's "
                             f"closest contact {1e3 * dis['pybullet_min_distance']:.2f} mm)")
            lines.append("")
    lines.append(f"{len(idx)} tasks ({', '.join(split_list)}) of {data}; "
                 f"{result['configurations']} configurations checked by pybullet.")
    click.echo("\n".join(lines))
