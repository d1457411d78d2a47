"""``bf generate``: generate (or resume) a PointMass2D expert dataset from a YAML config.

:func:`run_generation` is shared with ``bf franka-generate``: the same output checks, lock,
resume, verification, progress bar and summary for every robot.
"""

from __future__ import annotations

import json
from dataclasses import asdict

import click

from bflightning.scenes.planar import data as planar_data
from cli.limits import MAX_WORKERS


def parse_shard(value: str):
    """``"i/n"`` -> ``(i, n)`` with ``0 <= i < n``; a one-line ValueError otherwise."""
    try:
        i, n = (int(v) for v in str(value).split("/"))
    except ValueError:
        raise ValueError(f"--shard must be i/n (e.g. 0/4), got {value!r}") from None
    if not 0 <= i < n:
        raise ValueError(f"--shard i/n needs 0 <= i < n, got {value!r}")
    return i, n


class ProgressBar:
    """A tqdm bar on stderr fed by :class:`bflightning.scenes.dataset.GenerationProgress`; it
    appears at the first report, so an error raised before any work prints only its line."""

    def __init__(self, desc: str, enabled: bool):
        self._desc, self._enabled, self._bar = desc, enabled, None

    def __call__(self, p) -> None:
        if not self._enabled:
            return
        if self._bar is None:
            from tqdm import tqdm  # only when a bar is shown; `bf --help` never imports it

            self._bar = tqdm(total=p.tasks_total, unit="task", desc=self._desc, dynamic_ncols=True)
        self._bar.total = p.tasks_total
        self._bar.n = p.tasks_done
        self._bar.set_postfix(traj=p.trajectories, failed=p.failed_trajectories, refresh=False)
        self._bar.refresh()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def summary_lines(out, s) -> list[str]:
    """The two lines ``bf generate`` prints for a :class:`GenerationSummary`."""
    reversal = (
        f" ({s.planned} planned, time reversal gives the rest)"
        if s.planned != s.trajectories
        else ""
    )
    replaced = f" ({s.scenes_replaced} replaced: sha256 differed)" if s.scenes_replaced else ""
    classes = (
        f"; mean homotopy classes per task {s.homotopy_classes_mean:.2f}"
        if s.homotopy_classes_mean is not None
        else ""
    )
    first = (
        f"{out}: {s.scenes_generated} scenes generated{replaced}, {s.scenes_reused} reused; "
        f"{s.tasks} {'directed ' if reversal else ''}tasks, {s.trajectories} trajectories "
        f"written{reversal}; failures: "
        f"{s.failed_tasks} tasks, {s.failed_trajectories} trajectories{classes}; "
        f"{s.seconds:.1f} s, {s.planned_per_second:.1f} planned trajectories/s"
    )
    second = (
        f"manifest: {s.manifest}"
        if s.manifest
        else "manifest not written yet: other shards of this config are missing"
    )
    return [first, second]


def run_generation(robot, config_path, out, workers, shard, no_progress, as_json) -> None:
    """Load and check the config, generate into ``out`` with a progress bar, print the summary.

    Parameters
    ----------
    robot : module with ``load_config`` and ``generate_dataset``
        (:mod:`bflightning.scenes.planar.data` or :mod:`bflightning.scenes.franka.data`)
    """
    cfg = robot.load_config(config_path)
    i, n = parse_shard(shard)
    out = out or f"data/{cfg['name']}"
    bar = ProgressBar(f"generate {cfg['name']}", not no_progress)
    try:
        s = robot.generate_dataset(cfg, out, workers=workers, shard=(i, n), progress=bar)
    finally:
        bar.close()
    if as_json:
        click.echo(json.dumps({"out": str(out), **asdict(s)}))
        return
    for line in summary_lines(out, s):
        click.echo(line)


def generation_options(fn):
    """The options ``bf generate`` and ``bf franka-generate`` share."""
    for option in reversed(
        [
            click.option(
                "--out",
                default=None,
                type=click.Path(file_okay=False),
                help="Output directory [default: data/<config name>].",
            ),
            click.option(
                "--workers",
                default=1,
                show_default=True,
                type=click.IntRange(min=1, max=MAX_WORKERS),
                help=f"Worker processes (one scene per job; at most {MAX_WORKERS}, never more "
                     "than the scenes left to generate).",
            ),
            click.option(
                "--shard",
                "shard",
                default="0/1",
                show_default=True,
                help="Generate only scenes with index = i mod n (split a run across machines).",
            ),
            click.option("--no-progress", is_flag=True, help="Hide the progress bar."),
            click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON."),
        ]
    ):
        fn = option(fn)
    return fn


@click.command("generate")
@click.option(
    "--config",
    "config_path",
    required=True,
    type=click.Path(dir_okay=False),
    help="Generator config, e.g. configs/data/pointmass2d-small.yaml.",
)
@generation_options
def generate(config_path, out, workers, shard, no_progress, as_json):
    """Generate dense 2D scenes, tasks and OMPL RRT-Connect expert trajectories.

    Each scene is written as one shard, atomically; rerunning the same command resumes an
    interrupted run (shards are verified against the manifest's sha256 before reuse; a modified
    one is regenerated). manifest.json is written once every shard of the config is present.
    One run at a time per output directory (a lock file holds the pid).
    """
    run_generation(planar_data, config_path, out, workers, shard, no_progress, as_json)
