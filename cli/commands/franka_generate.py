"""``bf franka-generate``: generate (or resume) a Franka joint-space expert dataset."""

from __future__ import annotations

import json

import click


@click.command("franka-generate")
@click.option(
    "--config",
    "config_path",
    required=True,
    type=click.Path(dir_okay=False),
    help="Generator config, e.g. configs/data/franka-small.yaml.",
)
@click.option(
    "--out",
    default=None,
    type=click.Path(file_okay=False),
    help="Output directory [default: data/<config name>].",
)
@click.option("--no-progress", is_flag=True, help="Do not print one line per scene.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def franka_generate(config_path, out, no_progress, as_json):
    """Generate tabletop tasks (IK) and OMPL RRT-Connect joint-space expert trajectories.

    Training tasks start in region A, evaluation tasks in B, C, D. Each scene is one shard;
    rerunning the same command keeps the shards already written (resume).
    """
    from bflightning.franka.data import generate_dataset, load_config

    cfg = load_config(config_path)
    out = out or f"data/{cfg['name']}"
    stats = generate_dataset(cfg, out, progress=not no_progress)
    if as_json:
        click.echo(json.dumps({"out": str(out), **stats}))
    else:
        click.echo(
            f"wrote {out}: {stats['tasks']} new tasks, {stats['trajectories']} trajectories "
            f"in {stats['seconds']:.1f} s ({stats['failed_tasks']} tasks and "
            f"{stats['failed_trajectories']} trajectories retried)"
        )
