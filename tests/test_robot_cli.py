"""``bf robot``: the pairs sampled, a sphere model fitted from a URDF with its manifest."""

import json

from click.testing import CliRunner

from bflightning.franka.spheres import load_sphere_model
from bflightning.robots import get_robot, urdf_sha256
from cli.main import bf


def test_pairs_json_names_every_non_adjacent_pair():
    r = CliRunner().invoke(bf, ["robot", "pairs", "--robot", "xarm6", "--samples", "50",
                                "--json"])
    assert r.exit_code == 0, r.output
    rows = json.loads(r.output)
    d = get_robot("xarm6")
    n = len(d.collision_links)
    assert len(rows) == n * (n - 1) // 2 - len(d.adjacent_pairs)
    assert all(row["min_distance_m"] >= 0 for row in rows)


def test_spheres_from_a_urdf_with_manifest(tmp_path):
    out = tmp_path / "arm_spheres.json"
    r = CliRunner().invoke(bf, ["robot", "spheres", "--urdf", "pybullet_data:xarm/xarm6_robot.urdf",
                                "--out", str(out), "--points", "500", "--restarts", "1",
                                "--refine-iters", "0"])
    assert r.exit_code == 0, r.output
    manifest = json.loads(out.with_name("arm_spheres.manifest.json").read_text())
    assert manifest["urdf_sha256"] == urdf_sha256("pybullet_data:xarm/xarm6_robot.urdf")
    assert manifest["fit_options"] == {"n_points": 500, "restarts": 1, "refine_iters": 0}
    model = load_sphere_model(out, robot=get_robot("xarm6"))
    assert len(model) == manifest["spheres_total"] == 7 * 4  # describe_urdf: 4 per link


def test_show():
    r = CliRunner().invoke(bf, ["robot", "show", "--robot", "xarm6"])
    assert r.exit_code == 0 and "6 joints" in r.output
