"""The demo scene ships as package data; library code reads no repository path (issue 10)."""

import ast
from pathlib import Path

import numpy as np
import tomllib

from bflightning.evaluation.callbacks import EquivarianceCheckCallback
from bflightning.scenes.planar.scenes import BUNDLED_SCENES, bundled_scenes
from bfref.scene import Scene2D

ROOT = Path(__file__).resolve().parents[1]


def test_bundled_scene_is_the_fixture_byte_for_byte():
    bundled = sorted(p.name for p in BUNDLED_SCENES.glob("*.json"))
    assert bundled == ["demo.json"]
    fixture = ROOT / "fixtures" / "scenes" / "demo.json"
    assert (BUNDLED_SCENES / "demo.json").read_bytes() == fixture.read_bytes()
    (scene,) = bundled_scenes()
    ref = Scene2D.load(fixture)
    np.testing.assert_array_equal(scene.circles, ref.circles)
    np.testing.assert_array_equal(scene.boxes, ref.boxes)
    np.testing.assert_array_equal(scene.workspace, ref.workspace)


def test_bundled_scenes_are_declared_package_data():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    data = cfg["tool"]["setuptools"]["package-data"]
    assert "bundled/*.json" in data["bflightning.scenes.planar"]


def test_equivariance_callback_defaults_to_the_bundled_scenes():
    cb = EquivarianceCheckCallback()
    assert len(cb.scenes) == 1
    np.testing.assert_array_equal(cb.scenes[0].circles, bundled_scenes()[0].circles)
    one = EquivarianceCheckCallback(ROOT / "fixtures" / "scenes")
    np.testing.assert_array_equal(one.scenes[0].boxes, bundled_scenes()[0].boxes)


def test_library_builds_no_path_into_the_repository_fixtures():
    offenders = []
    for path in sorted((ROOT / "bflightning").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            # a path built from the repository: ``... / "fixtures"`` or Path(...,"fixtures")
            if isinstance(node, ast.Constant) and node.value == "fixtures":
                offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert offenders == []
