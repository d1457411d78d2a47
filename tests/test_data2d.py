"""PointMass2D dataset: committed fixture, reproducibility, resume, corrupt shards, bad input."""

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bflightning.planar.collision2d import FCLChecker2D
from bflightning.scenes.experts import import_ompl
from bflightning.scenes.planar.data import (
    Dataset2D,
    generate_dataset,
    load_config,
    load_dataset,
    validate_config,
)
from bflightning.scenes.planar.experts import (
    count_homotopy_classes,
    expert_trajectory,
    rrt_connect,
)
from bflightning.scenes.planar.scenes import (
    check_task,
    generate_scene,
    occupied_fraction,
    sample_task,
)
from bfref import metrics
from bfref.scene import Scene2D

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "fixtures/data/pointmass2d-tiny"
TINY = ROOT / "configs/data/pointmass2d-tiny.yaml"

# a very small config for the sharding test (2 scenes, 1 task, 2 experts)
MINI = {
    "name": "mini",
    "seed": 3,
    "scenes": {"train": 1, "unseen": 1},
    "tasks_per_scene": 1,
    "experts_per_task": 2,
}


@pytest.fixture(scope="module")
def ds() -> Dataset2D:
    return load_dataset(FIXTURE)


def test_fixture_follows_the_contract(ds):
    T, K, N, d = ds.trajectories.shape
    assert (N, d) == (64, 2) and K >= 8
    assert ds.trajectories.dtype == np.float32
    assert ds.starts.dtype == ds.goals.dtype == np.float64
    assert ds.starts.shape == ds.goals.shape == (T, 2)
    assert ds.scene_index.dtype == ds.task_id.dtype == np.int64
    assert np.sum(ds.scene_split == "train") >= 4 and np.sum(ds.scene_split == "unseen") >= 2
    assert len(ds.scenes) == len(ds.scene_split)
    assert len(np.unique(ds.task_id)) == T
    np.testing.assert_array_equal(
        ds.trajectories[:, :, 0], np.broadcast_to(ds.starts[:, None], (T, K, 2))
    )
    np.testing.assert_array_equal(
        ds.trajectories[:, :, -1], np.broadcast_to(ds.goals[:, None], (T, K, 2))
    )
    assert np.all(np.linalg.norm(ds.goals - ds.starts, axis=1) >= 1.0)
    assert set(ds.config) >= {"seed", "scenes", "experts_per_task", "waypoints", "margin"}
    size = sum(f.stat().st_size for f in FIXTURE.iterdir())
    assert size < 2_000_000


def test_fixture_trajectories_are_valid_by_the_analytic_metric(ds):
    """Independent oracle: bfref's analytic checker at the benchmark's check density."""
    for t in range(len(ds.task_id)):
        scene = ds.scenes[ds.scene_index[t]]
        m = metrics.evaluate(
            ds.trajectories[t].astype(np.float64),
            scene,
            margin=0.01,
            checks_per_segment=10,
            start=ds.starts[t],
            goal=ds.goals[t],
            endpoint_tolerance=0.0,
        )
        assert m.n_valid == ds.trajectories.shape[1], f"task {ds.task_id[t]}"


def test_time_reversal_pairs(ds):
    by_id = {int(i): t for t, i in enumerate(ds.task_id)}
    pairs = 0
    for i, t in by_id.items():
        if i % 2 == 0:
            r = by_id[i + 1]
            np.testing.assert_array_equal(ds.starts[r], ds.goals[t])
            np.testing.assert_array_equal(ds.trajectories[r], ds.trajectories[t][:, ::-1])
            assert ds.scene_index[r] == ds.scene_index[t]
            pairs += 1
    assert 2 * pairs == len(ds.task_id)


def test_scenes_are_pure_functions_of_seed_and_index(ds):
    cfg = ds.config
    sc = cfg["scene"]
    kwargs = dict(
        occupancy=sc["occupancy"],
        size_range=tuple(sc["size_range"]),
        box_fraction=sc["box_fraction"],
        occupancy_grid=sc["occupancy_grid"],
    )
    n_train = cfg["scenes"]["train"]
    for g, scene in enumerate(ds.scenes):
        split, i = ("train", g) if g < n_train else ("unseen", g - n_train)
        assert ds.scene_split[g] == split
        assert generate_scene(cfg["seed"], split, i, **kwargs) == scene
        assert 0.28 < occupied_fraction(scene, 256) < 0.36
        sizes = np.concatenate([scene.circles[:, 2], scene.boxes[:, 2:4].ravel()])
        assert sizes.min() >= 0.05 and sizes.max() <= 0.15
    assert generate_scene(0, "train", 0) != generate_scene(0, "train", 1)
    assert generate_scene(0, "train", 0) != generate_scene(0, "unseen", 0)
    assert generate_scene(0, "train", 0) != generate_scene(1, "train", 0)


def _manifest(path):
    return json.loads((Path(path) / "manifest.json").read_text())


def test_regenerating_tiny_reproduces_the_fixture(tmp_path):
    """Done-when criterion of issue 3: same manifest checksums, here with 2 worker processes."""
    s = generate_dataset(load_config(TINY), tmp_path, workers=2)
    assert s.manifest is not None
    assert _manifest(tmp_path) == _manifest(FIXTURE)
    assert (tmp_path / "manifest.json").read_bytes() == (FIXTURE / "manifest.json").read_bytes()


HOLD_AFTER_TWO_SHARDS = """
import sys, time
from pathlib import Path
from bflightning.scenes import shards
from cli.main import main

write, written, marker = shards.write_npz, [], Path(sys.argv.pop(1))


def write_then_hold(path, arrays):
    write(path, arrays)
    written.append(path)
    if len(written) == 2:  # two whole shards on disk, then the run stands still until killed
        marker.write_text("2")
        while True:
            time.sleep(1)


shards.write_npz = write_then_hold
main()
"""


def test_interrupted_generation_resumes_to_the_same_dataset(tmp_path):
    out, marker = tmp_path / "tiny", tmp_path / "held"
    # ``bf generate`` with its second shard write held, so the kill lands after exactly two
    # shards on any machine
    cmd = [sys.executable, "-c", HOLD_AFTER_TWO_SHARDS, str(marker),
           "generate", "--config", str(TINY), "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 240
        while not marker.exists() and time.monotonic() < deadline:
            assert proc.poll() is None, "generation ended before it could be interrupted"
            time.sleep(0.02)
        assert marker.exists(), "generation wrote no second shard in 240 s"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    shards = sorted(p.name for p in out.glob("shard-*.npz"))
    assert len(shards) == 2, shards
    assert not (out / "manifest.json").exists()
    for name in shards:  # every shard present is whole
        assert (out / name).read_bytes() == (FIXTURE / name).read_bytes()
    (out / ".shard-00005.npz.tmp-1").write_bytes(b"half a shard")  # as left by a kill mid-write
    s = generate_dataset(load_config(TINY), out)
    assert s.scenes_reused == len(shards) and s.scenes_generated == 6 - len(shards)
    assert not list(out.glob(".*tmp*"))
    assert (out / "manifest.json").read_bytes() == (FIXTURE / "manifest.json").read_bytes()


def test_shards_across_machines_merge_to_the_unsharded_dataset(tmp_path):
    cfg = validate_config(MINI)
    a, b, full = tmp_path / "a", tmp_path / "b", tmp_path / "full"
    assert generate_dataset(cfg, a, shard=(0, 2)).manifest is None
    assert generate_dataset(cfg, b, shard=(1, 2)).manifest is None
    assert [p.name for p in a.glob("*.npz")] == ["shard-00000.npz"]
    shutil.copy(b / "shard-00001.npz", a)
    s = generate_dataset(cfg, a)
    assert s.scenes_generated == 0 and s.manifest is not None
    generate_dataset(cfg, full)
    assert (a / "manifest.json").read_bytes() == (full / "manifest.json").read_bytes()


def test_resume_refuses_shards_of_another_config(tmp_path):
    shutil.copytree(FIXTURE, tmp_path / "d")
    with pytest.raises(ValueError, match="different config"):
        generate_dataset(validate_config(MINI), tmp_path / "d")


@pytest.fixture()
def copy(tmp_path):
    shutil.copytree(FIXTURE, tmp_path / "d")
    return tmp_path / "d"


def test_corrupt_shard_is_named(copy):
    p = copy / "shard-00002.npz"
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0xFF
    p.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"shard-00002\.npz is corrupt"):
        load_dataset(copy)


def test_truncated_shard_is_named_without_verification(copy):
    p = copy / "shard-00003.npz"
    p.write_bytes(p.read_bytes()[:1000])
    with pytest.raises(ValueError, match=r"shard-00003\.npz cannot be read"):
        load_dataset(copy, verify=False)


def test_missing_shard_and_manifest_are_named(copy):
    (copy / "shard-00004.npz").unlink()
    with pytest.raises(ValueError, match=r"shard-00004\.npz is missing"):
        load_dataset(copy)
    (copy / "manifest.json").unlink()
    with pytest.raises(ValueError, match="manifest not found"):
        load_dataset(copy)


def test_shards_hold_no_pickles():
    for p in FIXTURE.glob("*.npz"):
        with np.load(p, allow_pickle=False) as z:
            assert all(z[k].dtype != object for k in z.files)


# -- bad input -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "given, match",
    [
        ({"tasks": 3}, "tasks: unknown config key"),
        ({"expert": {"resolution": 0.1}}, r"expert\.resolution: unknown config key"),
        ({"scene": {"occupancy": 0.95}}, "occupancy"),
        ({"experts_per_task": 0}, "experts_per_task"),
        ({"margin": -1}, "margin"),
        ({"expert": {"smoothing": []}}, "smoothing"),
    ],
)
def test_bad_config(given, match):
    with pytest.raises(ValueError, match=match):
        validate_config(given)


def test_cli_reports_unknown_key_in_one_line(tmp_path):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("name: x\nwaypoint: 64\n")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "cli.main",
            "generate",
            "--config",
            str(cfg),
            "--out",
            str(tmp_path / "o"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        f"bf: error: {cfg}: waypoint: unknown config key (allowed: "
        + r.stderr.split("(allowed: ")[1].strip()
    ]
    assert "Traceback" not in r.stderr


def _scene_and_checker():
    scene = Scene2D([[0.0, 0.0, 0.3]], np.zeros((0, 5)))
    return scene, FCLChecker2D(scene, 0.01)


def test_impossible_tasks():
    _, chk = _scene_and_checker()
    with pytest.raises(ValueError, match="start .* inside an obstacle"):
        check_task(chk, [0.1, 0.0], [0.8, 0.8])
    with pytest.raises(ValueError, match="goal .* inside an obstacle"):
        rrt_connect(chk, [0.8, 0.8], [1.5, 0.0], seed=1)
    with pytest.raises(ValueError, match="start equals goal"):
        rrt_connect(chk, [0.8, 0.8], [0.8, 0.8], seed=1)
    with pytest.raises(ValueError, match="minimum task distance"):
        check_task(chk, [0.8, 0.8], [0.8, 0.5], min_distance=1.0)


def test_scene_with_no_free_space():
    chk = FCLChecker2D(Scene2D([[0.0, 0.0, 2.0]], np.zeros((0, 5))), 0.01)
    with pytest.raises(ValueError, match="no free space"):
        sample_task(chk, np.random.default_rng(0), max_draws=500)


def test_missing_ompl(monkeypatch):
    for name in ("ompl", "ompl.base", "ompl.geometric", "ompl.util"):
        monkeypatch.setitem(sys.modules, name, None)
    with pytest.raises(ValueError, match="OMPL is not installed"):
        import_ompl()
    with pytest.raises(ValueError, match="OMPL is not installed"):
        generate_dataset(validate_config(MINI), "/nonexistent-never-created")


# -- the expert pipeline ---------------------------------------------------------------------
def test_expert_is_deterministic_and_seed_dependent():
    scene, chk = _scene_and_checker()
    wide = FCLChecker2D(scene, 0.03)
    s, g = np.array([-0.8, 0.05]), np.array([0.8, -0.05])
    a, ok_a = expert_trajectory(chk, wide, s, g, 11, 64)
    b, ok_b = expert_trajectory(chk, wide, s, g, 11, 64)
    assert ok_a and ok_b and a is not None
    np.testing.assert_array_equal(a, b)
    others = [expert_trajectory(chk, wide, s, g, seed, 64)[0] for seed in range(20, 26)]
    assert any(o is not None and not np.array_equal(o, a) for o in others)
    # both sides of the disc appear among seeds: two homotopy classes
    xs = np.stack([a] + [o for o in others if o is not None])
    assert count_homotopy_classes(xs, s, g, scene.circles[:, :2]) == 2


def test_homotopy_classes_oracle():
    """Hand-built polylines around a disc at the origin: above, below, and a full loop."""
    s, g = np.array([-1.0, 0.0]), np.array([1.0, 0.0])
    above = np.array([[-1.0, 0.0], [0.0, 0.5], [1.0, 0.0]])
    above2 = np.array([[-1.0, 0.0], [-0.5, 0.8], [0.5, 0.7], [1.0, 0.0]])
    below = above * [1.0, -1.0]
    loop = np.array(
        [[-1.0, 0.0], [0.0, 0.5], [0.6, 0.0], [0.0, -0.5], [-0.6, 0.0], [0.0, 0.6], [1.0, 0.0]]
    )

    def resample(poly, n=200):  # same N for all, fine enough that no vertex is cut
        u = np.linspace(0, len(poly) - 1, n)
        return np.stack([np.interp(u, np.arange(len(poly)), poly[:, i]) for i in range(2)], -1)

    x = np.stack([resample(p) for p in (above, above2, below, loop)])
    c = np.array([[0.0, 0.0]])
    assert count_homotopy_classes(x[:2], s, g, c) == 1
    assert count_homotopy_classes(x[:3], s, g, c) == 2
    assert count_homotopy_classes(x, s, g, c) == 3


def test_show_scene_writes_a_png(tmp_path):
    from cli.main import main

    out = tmp_path / "s.png"
    main(["show-scene", "--data", str(FIXTURE), "--scene", "4", "--out", str(out)])
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
    with pytest.raises(SystemExit) as exc:
        main(["show-scene", "--data", str(FIXTURE), "--scene", "99", "--out", str(out)])
    assert exc.value.code == 2


def test_small_and_paper_configs_are_valid():
    small = load_config(ROOT / "configs/data/pointmass2d-small.yaml")
    paper = load_config(ROOT / "configs/data/pointmass2d-paper.yaml")
    assert small["scenes"] == {"train": 40, "unseen": 10} and small["experts_per_task"] == 20
    assert paper["scenes"] == {"train": 150, "unseen": 50} and paper["tasks_per_scene"] == 500
    assert small["waypoints"] == paper["waypoints"] == 64


def test_cli_generate_summary_json(tmp_path, capsys):
    from cli.main import main

    cfg = tmp_path / "mini.yaml"
    cfg.write_text(json.dumps(MINI))  # JSON is YAML
    main(
        ["generate", "--config", str(cfg), "--out", str(tmp_path / "o"), "--json", "--no-progress"]
    )
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert s["tasks"] == 4 and s["trajectories"] == 8 and s["planned"] == 4
    assert s["scenes_generated"] == 2 and s["manifest"].endswith("manifest.json")
    assert s["planned_per_second"] > 0 and s["failed_tasks"] >= 0
    ds = load_dataset(tmp_path / "o")
    assert ds.trajectories.shape == (4, 2, 64, 2) and list(ds.scene_split) == ["train", "unseen"]
    with pytest.raises(SystemExit) as exc:
        main(["generate", "--config", str(cfg), "--out", str(tmp_path / "o"), "--shard", "2/2"])
    assert exc.value.code == 2
    assert "--shard i/n needs 0 <= i < n" in capsys.readouterr().err


def test_generation_reports_a_scene_without_free_space(tmp_path):
    cfg = validate_config({**MINI, "scene": {"occupancy": 0.9, "size_range": [1.5, 1.5]}})
    with pytest.raises(ValueError, match=r"scene 0 \(train 0\): the scene has no free space"):
        generate_dataset(cfg, tmp_path)
