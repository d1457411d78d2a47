"""``bf franka-render``: a PNG of a Panda trajectory (pybullet TinyRenderer, no display)."""

from __future__ import annotations

import click
import numpy as np

from bflightning.franka.ik import sample_task
from bflightning.franka.render import render_trajectory, save_png, straight_line
from bflightning.franka.scene import default_scene
from cli.inputs import load_tabletop_scene
from cli.limits import MAX_IMAGE_SIDE, MAX_POSES
from cli.options import SEED, check_output_file, check_outputs_apart, check_regular_file


def load_trajectory(path):
    """``(N, 7)`` configurations from a .npz: key ``q``, else the only array; a ``(K, N, 7)``
    array gives its first candidate."""
    check_regular_file(path, "--traj")
    try:
        data = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise ValueError(f"trajectory file not found: {path}") from None
    except Exception as exc:  # a corrupt or non-npz file
        raise ValueError(f"cannot read trajectory file {path}: {exc}") from None
    if not hasattr(data, "keys"):  # a bare .npy array
        raise ValueError(f"--traj {path}: not a .npz archive (key 'q')")
    keys = list(data.keys())
    if "q" in keys:
        q = data["q"]
    elif len(keys) == 1:
        q = data[keys[0]]
    else:
        raise ValueError(f"{path} holds arrays {keys}: name the trajectory 'q'")
    if q.dtype.kind not in "fiu":
        raise ValueError(f"--traj {path}: the trajectory must be numbers, got dtype {q.dtype}")
    q = np.asarray(q, dtype=np.float64)
    if q.ndim == 3 and q.shape[0] >= 1:
        q = q[0]
    if q.ndim != 2 or q.shape[1] != 7 or q.shape[0] < 2:
        raise ValueError(
            f"--traj {path}: the trajectory must have shape (N, 7) with N >= 2 (7 Panda joints), "
            f"got {q.shape}"
        )
    if not np.isfinite(q).all():
        raise ValueError(f"--traj {path}: the trajectory contains NaN or inf")
    return q


@click.command("franka-render")
@click.option(
    "--traj",
    "traj_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="A .npz of configurations (N, 7) (key 'q'); default: a straight joint-space "
    "line between IK'd configurations of two regions.",
)
@click.option(
    "--scene",
    "scene_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Franka scene JSON (default: the bundled 4-fold-symmetric scene).",
)
@click.option("--start-region", default="A", show_default=True, type=click.Choice(list("ABCD")))
@click.option("--goal-region", default="C", show_default=True, type=click.Choice(list("ABCD")))
@click.option("--seed", default=0, show_default=True, type=SEED, help="Seed of the IK targets.")
@click.option("--poses", default=4, show_default=True, type=click.IntRange(min=1, max=MAX_POSES),
              help="Arm poses drawn (at most the trajectory's waypoints).")
@click.option("--width", default=640, show_default=True,
              type=click.IntRange(min=16, max=MAX_IMAGE_SIDE))
@click.option("--height", default=480, show_default=True,
              type=click.IntRange(min=16, max=MAX_IMAGE_SIDE))
@click.option(
    "--out",
    default="out/franka/render.png",
    show_default=True,
    type=click.Path(dir_okay=False),
    help="PNG to write.",
)
def franka_render(
    traj_path, scene_path, start_region, goal_region, seed, poses, width, height, out
):
    """Render a Panda trajectory: a few arm poses and the end-effector path."""
    check_output_file(out, "--out")
    check_outputs_apart({"--out": out}, {"--traj": traj_path, "--scene": scene_path})
    scene = default_scene() if scene_path is None else load_tabletop_scene(scene_path, "--scene")
    if traj_path is not None:
        q = load_trajectory(traj_path)
    else:
        task = sample_task(scene, start_region, goal_region, np.random.default_rng(seed))
        q = straight_line(task.q_start, task.q_goal)
    if poses > len(q):
        raise ValueError(f"--poses {poses}: the trajectory has only {len(q)} waypoints")
    image = render_trajectory(q, scene, poses=poses, width=width, height=height)
    path = save_png(image, out)
    click.echo(f"wrote {path} ({width}x{height}, {len(q)} waypoints, {poses} poses)")
