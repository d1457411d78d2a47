"""``bf show-scene``: a PNG of one dataset scene with its tasks' expert trajectories."""

from __future__ import annotations

import click
import numpy as np

from bflightning.scenes.planar.data import load_dataset
from cli.limits import MAX_TASKS
from cli.options import check_output_file, check_outputs_apart
from cli.plotting import draw_scene_tasks


@click.command("show-scene")
@click.option(
    "--data",
    "data_dir",
    required=True,
    type=click.Path(file_okay=False),
    help="Dataset directory (manifest.json + shards), e.g. fixtures/data/pointmass2d-tiny.",
)
@click.option(
    "--scene",
    "scene_index",
    default=0,
    show_default=True,
    type=click.IntRange(min=0),
    help="Global scene index (train scenes first, then unseen).",
)
@click.option(
    "--tasks",
    "max_tasks",
    default=6,
    show_default=True,
    type=click.IntRange(min=1, max=MAX_TASKS),
    help="Draw at most this many tasks (forward tasks only; reversed copies overlap them).",
)
@click.option(
    "--out",
    default=None,
    type=click.Path(dir_okay=False),
    help="PNG path [default: out/show-scene/scene-<index>.png].",
)
def show_scene(data_dir, scene_index, max_tasks, out):
    """Draw scene INDEX of a dataset with the expert trajectories of its first tasks."""
    out = out or f"out/show-scene/scene-{scene_index}.png"
    check_output_file(out, "--out")  # before any work
    check_outputs_apart({"--out": out}, {"--data": data_dir})
    ds = load_dataset(data_dir)
    if scene_index >= len(ds.scenes):
        raise ValueError(
            f"--scene {scene_index} is out of range: the dataset has {len(ds.scenes)} scenes"
        )
    rows = np.flatnonzero((ds.scene_index == scene_index) & (ds.task_id % 2 == 0))[:max_tasks]
    scene = ds.scenes[scene_index]
    K = ds.trajectories.shape[1]
    title = (
        f"{ds.config.get('name', '')} scene {scene_index} ({ds.scene_split[scene_index]}): "
        f"{len(rows)} tasks x {K} experts"
    )
    png = draw_scene_tasks(
        out, scene, ds.starts[rows], ds.goals[rows], ds.trajectories[rows], title=title
    )
    click.echo(f"wrote {png}")
