"""``bf generate``: generate (or resume) a PointMass2D expert dataset from a YAML config."""

from __future__ import annotations

import json

import click


def parse_shard(value: str):
    """``"i/n"`` -> ``(i, n)`` with ``0 <= i < n``; a one-line ValueError otherwise."""
    try:
        i, n = (int(v) for v in str(value).split("/"))
    except ValueError:
        raise ValueError(f"--shard must be i/n (e.g. 0/4), got {value!r}") from None
    if not 0 <= i < n:
        raise ValueError(f"--shard i/n needs 0 <= i < n, got {value!r}")
    return i, n


@click.command("generate")
@click.option(
    "--config",
    "config_path",
    required=True,
    type=click.Path(dir_okay=False),
    help="Generator config, e.g. configs/data/pointmass2d-small.yaml.",
)
@click.option(
    "--out",
    default=None,
    type=click.Path(file_okay=False),
    help="Output directory [default: data/<config name>].",
)
@click.option(
    "--workers",
    default=1,
    show_default=True,
    type=click.IntRange(min=1),
    help="Worker processes (one scene per job).",
)
@click.option(
    "--shard",
    "shard",
    default="0/1",
    show_default=True,
    help="Generate only scenes with index = i mod n (split a run across machines).",
)
@click.option("--no-progress", is_flag=True, help="Hide the progress bar.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def generate(config_path, out, workers, shard, no_progress, as_json):
    """Generate dense 2D scenes, tasks and OMPL RRT-Connect expert trajectories.

    Each scene is written as one shard, atomically; rerunning the same command resumes an
    interrupted run. manifest.json is written once every shard of the config is present.
    """
    from dataclasses import asdict

    from bflightning.data2d import generate_dataset, load_config

    cfg = load_config(config_path)
    i, n = parse_shard(shard)
    out = out or f"data/{cfg['name']}"
    s = generate_dataset(cfg, out, workers=workers, shard=(i, n), progress=not no_progress)
    if as_json:
        click.echo(json.dumps(asdict(s)))
        return
    click.echo(
        f"{out}: {s.scenes_generated} scenes generated, {s.scenes_reused} reused; "
        f"{s.tasks} directed tasks, {s.trajectories} trajectories written "
        f"({s.planned} planned, time reversal gives the rest); failures: "
        f"{s.failed_tasks} tasks, {s.failed_trajectories} trajectories; "
        f"mean homotopy classes per task {s.homotopy_classes_mean:.2f}; "
        f"{s.seconds:.1f} s, {s.planned_per_second:.1f} planned trajectories/s"
    )
    click.echo(
        f"manifest: {s.manifest}"
        if s.manifest
        else "manifest not written yet: other shards of this config are missing"
    )
