"""``bf check-equivariance``: measure the SE(2) equivariance of a planner network."""

from __future__ import annotations

import json
from pathlib import Path

import click
import torch

from bflightning.evaluation.equivariance import Check, as_planner
from bflightning.evaluation.equivariance import check_equivariance as run_check
from bflightning.evaluation.equivariance_arm import check as franka_check
from bflightning.evaluation.equivariance_arm import equivariance_world
from bflightning.evaluation.equivariance_onnx import check_onnx
from bflightning.evaluation.refine_check import refine_checks
from bflightning.nets import FrankaNet, PlannerNet
from bflightning.planners import load
from bflightning.planners.export_onnx import sha256_file
from bflightning.runtime import onnx_planner
from bflightning.scenes.planar.scenes import BUNDLED_SCENES
from bflightning.spaces import JointSpace
from cli.inputs import load_scene_2d
from cli.limits import (
    MAX_CANDIDATES,
    MAX_OMEGA,
    MAX_STEPS,
    MAX_THREADS,
    MAX_TRANSFORMS,
    MAX_TRANSLATION,
)
from cli.options import SEED, FiniteFloat


def _scene_paths(scenes) -> list[Path]:
    """Scene JSON files from ``--scenes`` (files or folders of ``*.json``), default the bundled."""
    paths = []
    for p in scenes or (str(BUNDLED_SCENES),):
        p = Path(p)
        if p.is_dir():
            found = sorted(p.glob("*.json"))
            if not found:
                raise ValueError(f"no scene files (*.json) in {p}")
            paths.extend(found)
        elif p.exists():
            paths.append(p)
        else:
            raise ValueError(f"scene file not found: {p}")
    return paths


def _load_planner(checkpoint, seed):
    """The 2D planner: from a checkpoint, or a random PlannerNet (reproducible from ``seed``)
    planned as a bare field (:func:`bflightning.evaluation.equivariance.as_planner`)."""
    if checkpoint is None:
        # a random network, reproducible from --seed without touching the caller's RNG state
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            net = PlannerNet()
        return as_planner(net.eval())
    planner = load(checkpoint)
    _refuse(checkpoint, planner, False)
    return planner


def _load_exported(path, checkpoint):
    """The exported planner of ``--onnx``; with ``--checkpoint``, it must be the file it was
    exported from (the manifest's source sha256), since the two are compared."""
    exported = onnx_planner.load(path)
    if checkpoint is not None:
        src = exported.manifest.get("source") or {}
        if src.get("sha256") != sha256_file(checkpoint):
            raise ValueError(f"--onnx {path} was exported from {src.get('file')!r}, not from "
                             f"--checkpoint {checkpoint} (sha256 differs)")
    return exported


def _refuse(path, planner, arm: bool) -> None:
    """A world-frame planner (a non-canonicalized baseline) is not equivariant by design, and this
    check feeds it canonical inputs: refuse it instead of measuring the wrong planner; ``arm``:
    whether an arm planner is expected here."""
    if (planner.space.arm is not None) != arm:
        raise ValueError(f"{path} is a {planner.space.kind} planner; expected "
                         f"{'an arm' if arm else 'a 2D'} one here")
    if not planner.space.canonicalize:
        raise ValueError(f"{path} is a world-frame planner (canonicalize=False): it is not "
                         "SE(2)-equivariant by design; measure it with bf evaluate --split se2")
    if planner.method == "diffusion":
        raise ValueError(f"{path} is a diffusion planner; bf check-equivariance checks flow "
                         "planners")


def _franka_checks(checkpoint, seed):
    """The Franka rows: plan(turned scene, q1-shifted task) == q1-shift(plan(task)), per dtype, and
    identical canonical maps (error 0 when equal, inf otherwise), on the default tabletop scene
    (``franka_*``) and on a World of a tilted box, a tilted cylinder and a sphere
    (``franka_world_*``, :func:`~bflightning.evaluation.equivariance_arm.equivariance_world`)."""
    if checkpoint:
        planner = load(checkpoint)
        _refuse(checkpoint, planner, True)
    else:
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            planner = FrankaNet(dof=JointSpace().d)  # an untrained Panda field
    rows = []
    for dtype in (torch.float64, torch.float32):
        r = franka_check(planner, dtype=dtype, seed=seed)
        name = str(dtype).replace("torch.", "")
        rows.append(Check("franka_plan_q1", name, float(r.max_error), float(r.tolerance)))
        rows.append(Check("franka_map", name, 0.0 if r.maps_equal else float("inf"), 0.0))
        r = franka_check(planner, scene=equivariance_world(), dtype=dtype, seed=seed)
        rows.append(Check("franka_world_plan_q1", name, float(r.max_error), float(r.tolerance)))
        rows.append(Check("franka_world_map", name, 0.0 if r.maps_equal else float("inf"), 0.0))
    return rows


@click.command("check-equivariance")
@click.option(
    "--checkpoint",
    type=click.Path(dir_okay=False),
    default=None,
    help="Planner checkpoint; default a randomly initialised network.",
)
@click.option(
    "--scenes",
    multiple=True,
    type=click.Path(),
    help="Scene JSON file or folder of them (repeatable); default the bundled demo scene.",
)
@click.option(
    "--transforms",
    default=16,
    show_default=True,
    type=click.IntRange(min=1, max=MAX_TRANSFORMS),
    help="Random tasks, each under its own random SE(2) transform.",
)
@click.option(
    "--candidates",
    default=4,
    show_default=True,
    type=click.IntRange(min=1, max=MAX_CANDIDATES),
    help="Candidates K per task.",
)
@click.option(
    "--steps", default=2, show_default=True, type=click.IntRange(min=1, max=MAX_STEPS),
    help="Euler steps."
)
@click.option(
    "--omega",
    default=2.0,
    show_default=True,
    type=FiniteFloat(min=-MAX_OMEGA, max=MAX_OMEGA),
    help="Guidance weight of the guided checks.",
)
@click.option("--max-translation", default=10.0, show_default=True,
              type=FiniteFloat(min=0, max=MAX_TRANSLATION),
              help=f"Half-side of the random translations (world units, at most "
                   f"{MAX_TRANSLATION:g}: float32 rounding grows with it).")
@click.option(
    "--reference-tasks",
    default=2,
    show_default=True,
    type=click.IntRange(min=0, max=MAX_TRANSFORMS),
    help="Tasks also planned by bfref (torch vs bfref on the same weights).",
)
@click.option(
    "--seed",
    default=0,
    show_default=True,
    type=SEED,
    help="Seeds tasks, transforms, noise and the random network.",
)
@click.option(
    "--threads",
    default=1,
    show_default=True,
    type=click.IntRange(min=1, max=MAX_THREADS),
    help="torch CPU threads (restored afterwards); one is fastest for these small batches.",
)
@click.option(
    "--franka/--no-franka",
    default=True,
    show_default=True,
    help="Also check the Franka planner: scene turned by alpha about the base axis, q1 shifted "
    "by alpha.",
)
@click.option(
    "--franka-checkpoint",
    type=click.Path(dir_okay=False),
    default=None,
    help="Franka planner file; default a randomly initialised FrankaNet.",
)
@click.option(
    "--onnx",
    "onnx_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Also check an exported planner (bf export): its plans under SE(2) (onnx_plan) and, "
    "with the --checkpoint it was exported from, against the torch planner (onnx_vs_torch).",
)
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def check_equivariance(
    checkpoint,
    scenes,
    transforms,
    candidates,
    steps,
    omega,
    max_translation,
    reference_tasks,
    seed,
    threads,
    franka,
    franka_checkpoint,
    onnx_path,
    as_json,
):
    """Check that plan(T task) == T plan(task) for random SE(2) transforms T.

    Reports the largest error of the canonical map, the network's world-frame velocity
    (unguided and guided), the whole plan with the same noise, plan + refine
    (bflightning.twins.refine,
    30 iterations), and torch against bfref on the same
    weights, with the network in float64 and float32. Exits with status 1 naming every check
    above its tolerance.
    """
    scene_list = [load_scene_2d(p, "--scenes") for p in _scene_paths(scenes)]
    planner = _load_planner(checkpoint, seed)
    exported = None if onnx_path is None else _load_exported(onnx_path, checkpoint)
    # Small batches: one thread avoids OpenMP spinning on a shared CPU (measured on 2 busy cores:
    # 0.8 s with one thread, 21 s with two, for the same check).
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        report = run_check(
            planner,
            scene_list,
            transforms=transforms,
            candidates=candidates,
            steps=steps,
            omega=omega,
            max_translation=max_translation,
            reference_tasks=reference_tasks,
            seed=seed,
        )
        report.checks.extend(refine_checks(planner, scene_list, transforms=transforms,
                                           candidates=candidates, steps=steps,
                                           max_translation=max_translation, seed=seed))
        if exported is not None:
            report.checks.extend(check_onnx(exported, scene_list, transforms=transforms,
                                            candidates=candidates, steps=steps,
                                            max_translation=max_translation, seed=seed,
                                            planner=planner if checkpoint else None))
        if franka:
            report.checks.extend(_franka_checks(franka_checkpoint, seed))
    finally:
        torch.set_num_threads(before)
    if as_json:
        click.echo(json.dumps(report.to_dict()))
    else:
        what = checkpoint or f"random network (seed {seed})"
        click.echo(
            f"{what}: {transforms} transforms on {len(scene_list)} scene(s), K={candidates}, "
            f"{steps} steps, omega={omega:g}"
        )
        click.echo(report.table())
    for c in report.failed:
        click.echo(
            f"bf: check failed: {c.name} ({c.dtype}) max error {c.max_error:.3g} > "
            f"tolerance {c.tolerance:.3g}",
            err=True,
        )
    if not report.passed:
        # SystemExit, not ctx.exit: cli.main runs click with standalone_mode=False, where click
        # returns ctx.exit's code instead of exiting
        raise SystemExit(1)
