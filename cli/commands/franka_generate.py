"""``bf franka-generate``: generate (or resume) a Franka joint-space expert dataset."""

from __future__ import annotations

import click

from bflightning.scenes.franka import data as franka_data
from cli.commands.generate import generation_options, run_generation


@click.command("franka-generate")
@click.option(
    "--config",
    "config_path",
    required=True,
    type=click.Path(dir_okay=False),
    help="Generator config, e.g. configs/data/franka-small.yaml.",
)
@generation_options
def franka_generate(config_path, out, workers, shard, no_progress, as_json):
    """Generate tabletop tasks (IK) and OMPL RRT-Connect joint-space expert trajectories.

    Training tasks start in region A, evaluation tasks in B, C, D. Each scene is one shard,
    written atomically; rerunning the same command resumes (shards are verified against the
    manifest's sha256 before reuse). One run at a time per output directory.
    """
    run_generation(franka_data, config_path, out, workers, shard, no_progress, as_json)
