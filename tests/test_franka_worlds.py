"""The MotionBenchMaker-like world samplers and their dataset (bflightning/scenes/franka/worlds.py,
worlds_data.py): determinism, validity, MoveIt round trip, the tiny tier end to end."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from bflightning.franka.collision import FrankaCollisionChecker
from bflightning.franka.ik import IKSolver
from bflightning.franka.world import World
from bflightning.scenes import shards
from bflightning.scenes.franka import moveit
from bflightning.scenes.franka import worlds_data as wd
from bflightning.scenes.franka.worlds import (
    FAMILIES,
    READY,
    grasp_configuration,
    grasp_targets,
    sample_world,
)

pytest.importorskip("pybullet")
pytest.importorskip("fcl")

TINY = "configs/data/franka-worlds-tiny.yaml"


def _same(a: World, b: World) -> bool:
    return a.names == b.names and all(
        np.array_equal(getattr(a, f), getattr(b, f))
        for f in ("kind", "position", "size", "yaw", "tilt"))


@pytest.mark.parametrize("family", FAMILIES)
def test_sampler_deterministic_and_seed_dependent(family):
    a = sample_world(family, np.random.default_rng([3, 1]))
    b = sample_world(family, np.random.default_rng([3, 1]))
    c = sample_world(family, np.random.default_rng([3, 2]))
    assert _same(a, b)
    assert not _same(a, c)
    assert _same(World.from_dict(json.loads(json.dumps(a.to_dict()))), a)


def test_box_lid_is_tilted_and_tables_have_their_objects():
    box = sample_world("box", np.random.default_rng(0))
    lid = box.names.index("side_cap")
    assert not box.upright[lid] and box.upright.sum() == len(box) - 1
    table = sample_world("table_pick", np.random.default_rng(0))
    assert len(table) == 12 and sum(n.startswith("Object") for n in table.names) == 5
    tall = sample_world("bookshelf_tall", np.random.default_rng(0))
    assert sum(n.startswith("Can") for n in tall.names) == 9


@pytest.fixture(scope="module")
def solver():
    s = IKSolver()
    yield s
    s.close()


@pytest.mark.parametrize("family", FAMILIES)
def test_sampled_worlds_are_plannable(family, solver):
    """Of a few seeds, some world has a free ready pose and a valid IK grasp (the generator
    redraws the others); every grasp found is within limits and free at the margin."""
    found = 0
    for s in range(6):
        rng = np.random.default_rng([7, s])
        world = sample_world(family, rng)
        checker = FrankaCollisionChecker(world, margin=0.01)
        if checker.in_collision(READY[None])[0]:
            continue
        for g in grasp_targets(family, world, rng)[:2]:
            got = grasp_configuration(solver, checker, g, rng)
            if got is not None:
                q, p = got
                assert checker.is_valid(q)
                np.testing.assert_allclose(checker.robot.ee_position(q), p, atol=2e-3)
                found += 1
                break
        if found:
            break
    assert found


def test_moveit_round_trip(tmp_path):
    world = sample_world("box", np.random.default_rng(5))
    goal = READY + 0.1
    moveit.write_yaml(tmp_path / "scene0001.yaml", moveit.moveit_scene(world, name="box"))
    moveit.write_yaml(tmp_path / "request0001.yaml",
                      moveit.moveit_request(READY, goal, finger=0.04))
    back = moveit.read_moveit_scene(tmp_path / "scene0001.yaml")
    assert back.names == world.names
    np.testing.assert_allclose(back.position, world.position, atol=1e-12)
    np.testing.assert_allclose(back.rotations(), world.rotations(), atol=1e-12)
    np.testing.assert_allclose(back.size, world.size, atol=1e-12)
    req = moveit.read_moveit_request(tmp_path / "request0001.yaml")
    np.testing.assert_array_equal(req.start, READY)
    np.testing.assert_array_equal(req.goal, goal)


def test_config_errors_are_one_line():
    with pytest.raises(ValueError, match="heldout_worlds_per_family"):
        wd.validate_config({"worlds_per_family": 2, "heldout_worlds_per_family": 2})
    with pytest.raises(ValueError, match="tasks"):
        wd.validate_config({"tasks": ["bench-nowhere"]})
    with pytest.raises(ValueError, match="families"):
        wd.validate_config({"families": ["kitchen"]})


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("worlds") / "tiny"
    cfg = wd.load_config(TINY)
    summary = wd.generate_dataset(cfg, out)
    assert summary.manifest is not None
    return cfg, out


def test_tiny_generates_and_loads(tiny):
    cfg, out = tiny
    data = wd.load_arm_dataset(out)
    T = len(cfg["families"]) * len(cfg["tasks"])
    assert data.starts.shape == (T, 7) and data.goals.shape == (T, 7)
    assert data.trajectories.shape == (T, cfg["experts_per_task"], cfg["waypoints"], 7)
    assert all(isinstance(w, World) for w in data.scenes)
    assert sorted(set(data.start_region)) == sorted(cfg["families"])
    assert set(data.split) == {"train"}
    for t in range(T):
        world = data.scenes[int(data.scene_index[t])]
        checker = FrankaCollisionChecker(world, margin=cfg["margin"])
        for q in (data.starts[t], data.goals[t]):
            assert checker.is_valid(q)
            np.testing.assert_array_equal(q.astype(np.float32).astype(np.float64), q)
        K = data.trajectories.shape[1]
        np.testing.assert_array_equal(data.trajectories[t, :, 0],
                                      np.tile(np.float32(data.starts[t]), (K, 1)))
        np.testing.assert_array_equal(data.trajectories[t, :, -1],
                                      np.tile(np.float32(data.goals[t]), (K, 1)))
    bench = [t for t in range(T) if data.goal_region[t] == "bench-grasp"
             and data.start_region[t] != "table_under_pick"]
    for t in bench:
        np.testing.assert_array_equal(data.starts[t], READY.astype(np.float32).astype(float))


def test_tiny_moveit_export_is_a_benchmark_problem(tiny):
    cfg, out = tiny
    data = wd.load_dataset(out)
    wd.write_moveit(out)
    t = int(np.flatnonzero(data.start_region == "box")[0])
    world = moveit.read_moveit_scene(out / "moveit" / "box" / "scene0001.yaml")
    req = moveit.read_moveit_request(out / "moveit" / "box" / "request0001.yaml")
    np.testing.assert_array_equal(req.start, data.starts[t])
    np.testing.assert_array_equal(req.goal, data.goals[t])
    assert world.names == data.scenes[int(data.scene_index[t])].names
    assert not FrankaCollisionChecker(world, margin=0.0).in_collision(req.goal[None])[0]


def test_heldout_split_is_by_world():
    cfg = wd.validate_config({"families": ["box"], "worlds_per_family": 3,
                              "heldout_worlds_per_family": 1})
    assert [wd._world_of(cfg, i) for i in range(3)] == [
        ("box", 0, "train"), ("box", 1, "train"), ("box", 2, "eval")]


def test_resume_rewrites_identical_bytes(tiny, tmp_path):
    cfg, out = tiny
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    (copy / shards.shard_name(2)).unlink()
    before = (out / shards.shard_name(2)).read_bytes()
    s = wd.generate_dataset(cfg, copy)
    assert s.scenes_generated == 1 and s.scenes_reused == len(cfg["families"]) - 1
    assert (copy / shards.shard_name(2)).read_bytes() == before
    assert (copy / shards.MANIFEST).read_bytes() == (out / shards.MANIFEST).read_bytes()
