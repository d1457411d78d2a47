"""``bf export``: a planner's guided field as an ONNX graph plus its manifest, for planning
without torch (:mod:`bflightning.runtime.onnx_planner`)."""

from __future__ import annotations

import json
from pathlib import Path

import click

from bflightning.planners import load
from bflightning.planners.export_onnx import OPSET, export_onnx, exportable, manifest_path
from cli.options import check_output_file, write_atomic


def _check_out(out: Path, checkpoint: Path) -> Path:
    """Refuse, before any work, an ``--out`` that is not ``*.onnx`` or whose files (the graph,
    its manifest) would overwrite the checkpoint or the checkpoint's manifest."""
    if out.suffix != ".onnx":
        raise ValueError(f"--out {out}: must end in .onnx")
    check_output_file(out, "--out")
    mpath = manifest_path(out)
    inputs = {checkpoint.resolve(): "--checkpoint",
              manifest_path(checkpoint).resolve(): "the checkpoint's manifest"}
    for p in (out, mpath):
        if p.resolve() in inputs:
            raise ValueError(f"--out {out}: {p.name} would overwrite {inputs[p.resolve()]} "
                             f"{p}")
    check_output_file(mpath, "--out")
    return mpath


@click.command("export")
@click.option("--checkpoint", required=True, type=click.Path(dir_okay=False),
              help="Planner file (.pt) or Lightning checkpoint (.ckpt) of a 2D flow planner.")
@click.option("--out", required=True, type=click.Path(dir_okay=False),
              help="The ONNX file to write (F.onnx); its manifest goes beside it "
                   "(F.manifest.json).")
@click.option("--json", "as_json", is_flag=True, help="Print the manifest as one JSON object.")
def export(checkpoint, out, as_json):
    """Export the planner's field network, with its map encoder and both branches of
    classifier-free guidance, as one ONNX graph (opset 17), and a manifest with the planner's
    settings (steps, sigma, omega, time grid, prior) and the sha256 of both files.

    Plan from it with bflightning.runtime.onnx_planner (onnxruntime and NumPy, no torch).
    The arm's planners are refused: their per-waypoint features are computed from the
    trajectory inside each step, outside what this export puts in the graph.
    """
    checkpoint, out = Path(checkpoint), Path(out)
    mpath = _check_out(out, checkpoint)
    planner = load(checkpoint)
    why = exportable(planner)
    if why is not None:
        raise ValueError(f"{checkpoint}: {why}")
    exported = export_onnx(planner, out.name, source=checkpoint)
    write_atomic(out, exported.onnx)
    write_atomic(mpath, (json.dumps(exported.manifest, indent=1) + "\n").encode())
    if as_json:
        click.echo(json.dumps(exported.manifest))
    else:
        m = exported.manifest
        click.echo(f"wrote {out} ({m['bytes']} bytes, opset {OPSET}, sha256 {m['sha256'][:12]}) "
                   f"and {mpath}: {m['name']}, {m['settings']['steps']} steps, "
                   f"omega {m['settings']['omega']}")
