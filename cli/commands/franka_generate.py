"""``bf franka-generate``: generate (or resume) a Franka joint-space expert dataset."""

from __future__ import annotations

from pathlib import Path

import click

from bflightning.scenes.config import read_yaml
from bflightning.scenes.franka import data as franka_data
from bflightning.scenes.franka import worlds_data
from bflightning.scenes.shards import MANIFEST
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

    A config with ``generator: worlds`` (configs/data/franka-worlds-*.yaml) generates
    MotionBenchMaker-like worlds instead (one world per shard, split by world), and once the
    manifest is written every task also as MoveIt YAML under OUT/moveit/<family>/.
    """
    if worlds_data.is_worlds_config(read_yaml(config_path)):
        cfg = worlds_data.load_config(config_path)
        out = out or f"data/{cfg['name']}"
        run_generation(worlds_data, config_path, out, workers, shard, no_progress, as_json)
        if (Path(out) / MANIFEST).exists():
            written = worlds_data.write_moveit(out)
            if not as_json:
                click.echo(f"moveit: {len(written)} problems under {Path(out) / 'moveit'}")
        return
    run_generation(franka_data, config_path, out, workers, shard, no_progress, as_json)
