"""``bf robot``: a robot description's cached data, made from its URDF.

``bf robot spheres --robot xarm6`` (or ``--urdf PATH`` for an arm without a description yet)
fits the sphere model to the collision meshes and writes the JSON with its manifest;
``bf robot pairs`` samples configurations and prints each link pair's smallest distance (the
pairs never within ``--close`` metres need no self-collision check); ``bf robot show`` prints a
description.
"""

from __future__ import annotations

import json

import click

from bflightning.robots import ROBOTS, Arm, describe_urdf, get_robot, load_robot, resolve_urdf


def _arm(robot, urdf) -> Arm:
    """The registered robot, the registered robot read from another URDF, or the URDF's own."""
    if urdf is None:
        return load_robot(robot or "panda")
    if robot:
        return Arm(get_robot(robot), path=resolve_urdf(urdf))
    return Arm(describe_urdf(urdf))


_ROBOT = click.option("--robot", type=click.Choice(sorted(ROBOTS)), default=None,
                      help="A registered robot (default panda, or the --urdf's own description).")
_URDF = click.option("--urdf", type=str, default=None,
                     help="A URDF path (or pybullet_data:<path>); without --robot its chain, "
                          "collision links and limits are read from it.")


@click.group()
def robot():
    """Robot descriptions: sphere models, self-collision pairs."""


@robot.command()
@_ROBOT
@_URDF
@click.option("--out", type=click.Path(dir_okay=False), required=True,
              help="The sphere model JSON to write (its manifest goes beside it).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--points", "n_points", type=click.IntRange(100, 10**6), default=20000,
              show_default=True, help="Points drawn in each hull for k-means.")
@click.option("--restarts", type=click.IntRange(1, 100), default=4, show_default=True)
@click.option("--refine-iters", type=click.IntRange(0, 10**6), default=1500, show_default=True)
def spheres(robot, urdf, out, seed, n_points, restarts, refine_iters):
    """Fit the sphere model of a robot to its collision meshes (covering each convex hull)."""
    from bflightning.franka.sphere_fit import write_sphere_model  # scipy and trimesh: only here

    arm = _arm(robot, urdf)
    m = write_sphere_model(arm, out, seed=seed, n_points=n_points, restarts=restarts,
                           refine_iters=refine_iters)
    click.echo(f"wrote {out} ({m['spheres_total']} spheres on {len(m['links'])} links, "
               f"{m['fit_seconds']} s; URDF sha256 {m['urdf_sha256'][:12]})")


@robot.command()
@_ROBOT
@_URDF
@click.option("--samples", type=click.IntRange(1, 10**7), default=5000, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--close", type=click.FloatRange(0.0, 1.0), default=0.03, show_default=True,
              help="Metres: a pair never this close is reported as never needing a check.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def pairs(robot, urdf, samples, seed, close, as_json):
    """Smallest distance of each non-adjacent link pair over random configurations."""
    from bflightning.franka.collision import pair_distances  # fcl: only here

    d = pair_distances(_arm(robot, urdf), samples=samples, seed=seed)
    rows = [{"a": a, "b": b, "min_distance_m": v, "check": v < close} for (a, b), v in d.items()]
    if as_json:
        click.echo(json.dumps(rows, indent=1))
        return
    for r in rows:
        verdict = "check" if r["check"] else f"never close ({r['min_distance_m']:.3f})"
        click.echo(f"{r['a']:>20s} {r['b']:<20s} {r['min_distance_m']:.3f}  {verdict}")


@robot.command()
@_ROBOT
def show(robot):
    """Print a robot description (links, joints and limits, pairs, ready pose)."""
    arm = load_robot(robot or "panda")
    d = arm.description
    click.echo(f"{d.title} ({d.name}): {d.dof} joints, URDF {arm.path}")
    for n, lo, hi in zip(arm.joint_names, *arm.limits, strict=True):
        click.echo(f"  {n:<20s} [{lo:+.4f}, {hi:+.4f}] rad")
    click.echo(f"  tool {d.ee_link}; collision links {', '.join(d.collision_links)}")
    click.echo(f"  {len(d.self_collision_pairs)} self-collision pairs checked, "
               f"{len(d.unchecked_pairs)} never, {len(d.adjacent_pairs)} adjacent")
    click.echo(f"  ready {list(d.ready)}; spheres {d.spheres_path}")
