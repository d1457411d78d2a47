"""``bf benchmark``: plan a directory of MoveIt problems (MotionBenchMaker's layout) with
BridgeFlow and the expert pipeline; per-family table (bflightning.evaluation.benchmark)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import click

from cli.limits import MAX_CANDIDATES, MAX_REFINE, MAX_STEPS, MAX_WORKERS
from cli.options import SEED, FiniteFloat, check_output_dir, write_atomic

#: the arm planner shipped with the project, used for bridgeflow when --checkpoint is not given
SHIPPED_ARM = (Path(__file__).resolve().parents[2] / "fixtures" / "checkpoints"
               / "franka-long.pt")
PLANNER_NAMES = ("bridgeflow", "expert")


def _planners(text: str) -> list:
    names = [t.strip() for t in text.split(",") if t.strip()]
    if not names:
        raise ValueError(f"--planners {text!r}: name at least one of {', '.join(PLANNER_NAMES)}")
    for n in names:
        if n not in PLANNER_NAMES:
            raise ValueError(f"--planners {text}: unknown planner {n!r}; planners are "
                             f"{', '.join(PLANNER_NAMES)}")
    return list(dict.fromkeys(names))


def _inside(a: Path, b: Path) -> bool:
    """``a`` is ``b`` or lies under it (both resolved)."""
    a, b = a.resolve(), b.resolve()
    return a == b or b in a.parents


@click.command("benchmark")
@click.option("--problems", "problems_dir", required=True, type=click.Path(file_okay=False),
              help="Directory of family folders, each with sceneNNNN.yaml and requestNNNN.yaml "
                   "(MoveIt planning scenes and joint-goal requests, e.g. ../shared/mbm/panda).")
@click.option("--checkpoint", default=None, type=click.Path(dir_okay=False),
              help="Arm planner file for bridgeflow [default: fixtures/checkpoints/"
                   "franka-long.pt]. Not read when only the expert runs.")
@click.option("--out", required=True, type=click.Path(file_okay=False),
              help="Directory for one result JSON per problem and planner (results/<family>/"
                   "NNNN.<planner>.json), results.json and table.md. A rerun skips the records "
                   "already done (refused when they were solved with other settings); a planner "
                   "can be added to a finished run.")
@click.option("--planners", "planner_text", default="bridgeflow,expert", show_default=True,
              help="Comma-separated: bridgeflow, expert.")
@click.option("--workers", default=1, show_default=True, type=click.IntRange(1, MAX_WORKERS),
              help="Processes solving problems at once (timings are per process; use 1 for "
                   "times you report).")
@click.option("--candidates", default=40, show_default=True,
              type=click.IntRange(1, MAX_CANDIDATES),
              help="K sampled per problem for success and the valid rate; the timed early exit "
                   "samples min(K, 16).")
@click.option("--steps", default=2, show_default=True, type=click.IntRange(1, MAX_STEPS),
              help="Euler steps of BridgeFlow.")
@click.option("--refine", "refine_iterations", default=30, show_default=True,
              type=click.IntRange(0, MAX_REFINE),
              help="Refinement iterations (as bf plan); 0: the raw samples.")
@click.option("--problems-per-family", default=None, type=click.IntRange(min=1),
              help="Only the first N problems of each family (by number).")
@click.option("--margin", default=0.0, show_default=True, type=FiniteFloat(min=0),
              help="Clearance of the checker (metres), the same for every planner.")
@click.option("--waypoints", default=64, show_default=True, type=click.IntRange(3, 1024),
              help="The expert's waypoints N when bridgeflow does not run (else the network's).")
@click.option("--seed", default=0, show_default=True, type=SEED)
@click.option("--pybullet", is_flag=True,
              help="Also judge BridgeFlow's refined candidates with pybullet's own Panda (10 "
                   "points per segment) and report the agreement with the project's verdict.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def benchmark(problems_dir, checkpoint, out, planner_text, workers, candidates, steps,
              refine_iterations, problems_per_family, margin, waypoints, seed, pybullet, as_json,
              quiet):
    """Plan every problem of every family under --problems with each planner and report, per
    family: problems, ends valid (problems whose start or goal is outside the limits or in
    collision under the project's model are counted and named, not planned), success after
    refinement, the valid rate as sampled, the time to a first valid plan (median, p95;
    BridgeFlow with the early exit over min(K, 16) candidates, the expert pipeline to its first
    valid path), and that plan's joint-space length and second difference."""
    planners = _planners(planner_text)
    problems_path, out_path = Path(problems_dir), Path(out)
    if not problems_path.is_dir():
        raise ValueError(f"--problems {problems_dir}: not a directory")
    check_output_dir(out_path, "--out")
    if _inside(out_path, problems_path) or _inside(problems_path, out_path):
        raise ValueError(f"--out {out}: is or overlaps the input --problems {problems_dir}; "
                         "write the results elsewhere")
    if "bridgeflow" in planners:
        checkpoint = str(SHIPPED_ARM) if checkpoint is None else checkpoint
        if not Path(checkpoint).is_file():
            raise ValueError(f"--checkpoint {checkpoint}: checkpoint not found")
    else:
        checkpoint = None  # only the expert: no torch, no planner file

    # the library (torch, FCL, OMPL): loaded when the command runs, so bf --help stays light
    from bflightning.evaluation.benchmark import (
        BenchmarkConfig,
        OtherSettings,
        find_problems,
        markdown_table,
        run,
        summarize,
    )

    try:
        problems = find_problems(problems_path, problems_per_family)
    except ValueError as exc:
        raise ValueError(f"--problems {exc}") from None
    from bflightning.scenes.franka.moveit import (  # the readers: as above, when it runs
        read_moveit_request,
        read_moveit_scene,
    )

    for p in problems:  # every file read and checked before any work (one line naming it)
        read_moveit_scene(p.scene)
        read_moveit_request(p.request)
    planner = None
    n_waypoints = waypoints
    if checkpoint is not None:
        import torch  # torch and the planner: only when BridgeFlow runs

        from bflightning.planners import load  # as torch above

        torch.set_num_threads(1)
        planner = load(checkpoint)
        if planner.space.arm is None:
            raise ValueError(f"--checkpoint {checkpoint}: a {planner.space.kind} planner; "
                             "bf benchmark plans an arm")
        n_waypoints = planner.n_waypoints
    config = BenchmarkConfig(candidates=candidates, steps=steps, refine=refine_iterations,
                             seed=seed, margin=float(margin), waypoints=n_waypoints,
                             checkpoint=str(Path(checkpoint).resolve()) if checkpoint else "",
                             pybullet=bool(pybullet and "bridgeflow" in planners))
    settings_path = out_path / "settings.json"  # this run's; each record keeps its own
    out_path.mkdir(parents=True, exist_ok=True)
    write_atomic(settings_path, (json.dumps(config.to_dict(), indent=1) + "\n").encode())

    bar = None
    if not quiet:
        from tqdm import tqdm  # only when a bar is shown

        bar = tqdm(total=len(problems) * len(planners), desc="benchmark", unit="plan",
                   leave=False, dynamic_ncols=True)
    resumed = [0]

    def on_result(rec, was_resumed):
        resumed[0] += bool(was_resumed)
        if bar is not None:
            bar.set_postfix_str(f"{rec['problem']} {rec['planner']}")
            bar.update(1)

    try:
        records = run(problems, planners, out_path, config, planner=planner, workers=workers,
                      on_result=on_result)
    except OtherSettings as exc:
        raise ValueError(f"--out {out}: {exc}") from None
    finally:
        if bar is not None:
            bar.close()
    summary = summarize(records, planners)
    summary.update(settings=config.to_dict(), problems_dir=str(problems_path),
                   resumed=resumed[0], solved=len(records) - resumed[0],
                   load_average=list(os.getloadavg()), cpu_count=os.cpu_count())
    table = markdown_table(summary)
    write_atomic(out_path / "results.json",
                 (json.dumps({"summary": summary, "records": records}, indent=1) + "\n").encode())
    write_atomic(out_path / "table.md", table.encode())
    if as_json:
        click.echo(json.dumps(summary))
        return
    click.echo(table, nl=False)
    click.echo(f"{len(records)} results ({resumed[0]} resumed from {out_path / 'results'}); "
               f"wrote {out_path / 'results.json'}, {out_path / 'table.md'}")
