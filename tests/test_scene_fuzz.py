"""Seeded fuzz of the scene readers (issue 34, item 6): random mutations of every shipped scene
file (a number replaced by NaN, an infinity, a huge or negative value, a wrong type; a key
dropped or renamed; a list emptied or its item repeated) thrown at the reader of its kind.
Every outcome is a one-line ``ValueError`` or a scene that reads back to itself with every
number finite: never another exception, a hang or a silently non-finite scene."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from bflightning.franka.world import World, as_world
from bflightning.scenes.franka.moveit import read_moveit_request, read_moveit_scene
from cli.inputs import load_scene_2d, load_tabletop_scene

ROOT = Path(__file__).resolve().parents[1]
BAD_VALUES = [float("nan"), float("inf"), -float("inf"), 1e300, -1e300, 1e19, -1.0, 0.0, -0.0,
              10**400, "0.5", None, True, [], [1.0], {"a": 1}, 3e-320]


def _paths(d, prefix=()):
    """Every (path, value) of a nested JSON-like value."""
    yield prefix, d
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield from _paths(v, prefix + (i,))


def _set(d, path, value):
    for p in path[:-1]:
        d = d[p]
    d[path[-1]] = value


def _mutate(doc, rng):
    doc = copy.deepcopy(doc)
    paths = [p for p, _ in _paths(doc) if p]
    path = paths[int(rng.integers(len(paths)))]
    parent = doc
    for p in path[:-1]:
        parent = parent[p]
    kind = int(rng.integers(4))
    if kind == 0 or not isinstance(parent, (dict, list)):
        _set(doc, path, BAD_VALUES[int(rng.integers(len(BAD_VALUES)))])
    elif kind == 1:  # drop it
        del parent[path[-1]]
    elif kind == 2 and isinstance(parent, dict):  # rename the key
        parent[f"{path[-1]}_x"] = parent.pop(path[-1])
    elif kind == 2:  # repeat a list item
        parent.append(copy.deepcopy(parent[path[-1]]))
    else:  # scale a number far out, or empty a list
        v = parent[path[-1]]
        if isinstance(v, list):
            parent[path[-1]] = []
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            parent[path[-1]] = v * float(10.0 ** rng.integers(3, 300))
        else:
            parent[path[-1]] = BAD_VALUES[int(rng.integers(len(BAD_VALUES)))]
    return doc


def _finite(obj) -> bool:
    return all(np.all(np.isfinite(np.asarray(v, dtype=float))) for v in obj)


def _check_2d(path):
    s = load_scene_2d(path)
    assert _finite([s.circles, s.boxes])


def _check_tabletop(path):
    s = load_tabletop_scene(path)
    w = as_world(s)
    assert _finite([w.position, w.size, w.yaw, s.table_half, s.region_radius])
    assert type(s).from_dict(s.to_dict()).to_dict() == s.to_dict()


def _check_moveit_scene(path):
    w = read_moveit_scene(path)
    assert _finite([w.position, w.size, w.yaw, w.tilt])
    back = World.from_dict(w.to_dict())
    assert np.array_equal(back.position, w.position) and np.array_equal(back.size, w.size)


def _check_request(path):
    r = read_moveit_request(path)
    assert _finite([r.start, r.goal]) and (r.finger is None or math.isfinite(r.finger))


CASES = [
    (ROOT / "fixtures" / "scenes" / "demo.json", "json", _check_2d),
    (ROOT / "fixtures" / "scenes" / "franka" / "tabletop.json", "json", _check_tabletop),
    *[(p, "yaml", _check_moveit_scene)
      for p in sorted((ROOT / "fixtures" / "problems").glob("*/scene*.yaml"))],
    *[(p, "yaml", _check_request)
      for p in sorted((ROOT / "fixtures" / "problems").glob("*/request*.yaml"))],
]


@pytest.mark.parametrize("src, fmt, check", CASES, ids=[str(c[0].relative_to(ROOT)) for c in CASES])
def test_mutated_scenes_are_refused_in_one_line_or_read_cleanly(tmp_path, src, fmt, check):
    text = src.read_text()
    doc = json.loads(text) if fmt == "json" else yaml.safe_load(text)
    check(src)  # the file itself reads
    rng = np.random.default_rng([20261224, len(text)])
    outcomes = {"refused": 0, "read": 0}
    path = tmp_path / src.name
    for _ in range(150):
        bad = _mutate(doc, rng)
        if fmt == "json":
            try:
                path.write_text(json.dumps(bad))
            except ValueError:  # an integer of more digits than Python writes
                continue
        else:
            path.write_text(yaml.safe_dump(bad))
        try:
            check(path)
        except ValueError as exc:
            assert "\n" not in str(exc), str(exc)
            outcomes["refused"] += 1
        else:
            outcomes["read"] += 1
    assert outcomes["refused"] > 0
