"""The independent pybullet verdict (bflightning.franka.pybullet_check) and the project's check
spacing (bflightning.franka.metrics.check_configurations).

Verdicts are discrete: the fixed trajectories below are chosen far from contact (a self-collision
21 mm deep, a segment whose middle is 12 mm inside a pillar, the table crossed), so they do not
depend on float rounding; the agreement test allows 1 disagreement in 120 candidates (>= 99%),
the rate of sub-millimetre grazes measured in docs/franka.md, because the plans come from a
float32 network whose last bits differ between CPUs.
"""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bflightning.evaluation.franka import pybullet_agreement
from bflightning.franka.collision import FrankaCollisionChecker
from bflightning.franka.metrics import check_configurations, evaluate
from bflightning.franka.pybullet_check import (
    PybulletChecker,
    confusion,
    pybullet_verdicts,
)
from bflightning.franka.render import straight_line
from bflightning.franka.scene import TabletopScene, default_scene
from bflightning.scenes.franka.data import load_dataset
from bflightning.scenes.franka.experts import motion_points
from bfref.metrics import dense_points

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "fixtures" / "data" / "franka-tiny"
CKPT = ROOT / "fixtures" / "checkpoints" / "franka-small.pt"

#: the wrist folded back onto link 5, everything else 0.33 m above the table (pybullet: -21 mm)
SELF_COLLIDING = np.array([1.08, 1.17, -0.42, -0.76, 2.25, 0.31, 2.08])
#: two collision-free configurations of the default scene whose straight segment (0.65 rad in
#: joint 3) passes 12 mm into an obstacle between the 5 evenly spaced points of the old check
SEGMENT = np.array([[1.479, -0.308, -0.091, -2.097, 0.214, 2.497, 1.323],
                    [1.65, 0.12, 0.562, -2.123, -0.395, 1.905, 1.032]])


@pytest.fixture(scope="module")
def data():
    return load_dataset(TINY)


@pytest.fixture(scope="module")
def scene():
    return default_scene()


@pytest.fixture(scope="module")
def pyb(scene):
    with PybulletChecker(scene) as c:
        yield c


def test_experts_are_free_for_pybullet_too(data, pyb):
    v = pyb.verdicts(data.trajectories.reshape(-1, 64, 7))
    assert v.valid.all() and v.within_limits.all()
    # at least 10 configurations inside each of the 63 segments, plus the waypoints
    assert v.configurations >= 24 * (64 + 63 * 10)


def test_known_colliding_configurations(data, scene, pyb):
    fcl = FrankaCollisionChecker(scene, margin=0.0)
    empty = TabletopScene(obstacles=np.zeros((0, 7)))
    # self-collision, in the default scene and in an empty one (pybullet's own self-collision)
    assert fcl.in_collision(SELF_COLLIDING[None])[0]
    x = np.repeat(SELF_COLLIDING[None, None], 2, axis=1)
    assert not pyb.verdicts(x).valid[0]
    assert not pybullet_verdicts(x, empty).valid[0]
    assert pybullet_verdicts(x, empty, stop_at_first=False).min_distance[0] < -0.01
    # a straight line through the table
    down = np.array([0.0, 1.6, 0.0, -0.1, 0.0, 1.571, 0.785])
    v = pyb.verdicts(straight_line(data.starts[0], down, 64)[None])
    assert not v.valid[0] and v.within_limits[0] and not v.collision_free[0]
    # outside the URDF's limits (joint 4 above 0): invalid without a collision query
    q = data.trajectories[0, :1].astype(np.float64).copy()
    q[0, 30, 3] = 0.3
    v = pyb.verdicts(q)
    assert not v.valid[0] and not v.within_limits[0]


def test_a_collision_between_the_old_check_points_is_caught(scene, pyb):
    fcl = FrankaCollisionChecker(scene, margin=0.0)
    x = SEGMENT[None]
    assert not fcl.in_collision(SEGMENT).any()  # both ends are free
    old = dense_points(x, 5)[0]  # the fixed count used before: 5 per segment
    assert not fcl.in_collision(old).any()
    assert not evaluate(x, fcl).valid[0]  # every 0.02 rad: caught
    v = pyb.verdicts(x, stop_at_first=False)
    assert not v.valid[0] and v.min_distance[0] < -0.01


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 4), st.integers(1, 6), st.floats(0.005, 0.3), st.integers(0, 2**31 - 1))
def test_check_spacing_follows_the_trajectory(K, N, max_step, seed):
    x = np.random.default_rng(seed).uniform(-1, 1, (K, N, 7))
    pts, owner = check_configurations(x, max_step)
    assert np.all(np.diff(owner) >= 0) and np.bincount(owner, minlength=K).min() >= 1
    for k in range(K):
        p = pts[owner == k]
        assert np.abs(np.diff(p, axis=0)).max(initial=0) <= max_step * (1 + 1e-12)
        # the expert generator's motion points (an independent construction), ends included
        want = np.concatenate([x[k, :1]] + [motion_points(a, b, max_step, ends=True)[1:]
                                            for a, b in zip(x[k, :-1], x[k, 1:], strict=True)])
        np.testing.assert_allclose(p, want, rtol=0, atol=1e-15)  # same formula, same rounding


def test_confusion_and_bad_input(pyb):
    c = confusion([True, True, False, False], [True, False, True, False])
    assert (c.both_valid, c.project_valid_pybullet_invalid, c.project_invalid_pybullet_valid,
            c.both_invalid, c.total, c.agreement) == (1, 1, 1, 1, 4, 0.5)
    with pytest.raises(ValueError, match="differ in size"):
        confusion([True], [True, False])
    with pytest.raises(ValueError, match=r"\(K, N, 7\)"):
        pyb.verdicts(np.zeros((2, 5, 6)))
    with pytest.raises(ValueError, match="points_per_segment"):
        PybulletChecker(default_scene(), points_per_segment=5)


@pytest.mark.parametrize("ckpt", [CKPT, CKPT.with_name("franka-long.pt")], ids=lambda p: p.stem)
def test_agreement_on_the_shipped_planners_plans(ckpt):
    """>= 99% agreement on 120 plans of each shipped arm planner (6 tasks x 20 candidates, fixed
    noise) and on the 24 experts: the issue's bound, one disagreement of 120. Measured: franka-small
    0 (7 both valid, 113 both invalid), franka-long 0 (84 both valid, 36 both invalid; the file
    before it had 1, a +0.25 mm graze within the two hull models' difference). Another CPU's
    float32 rounding moves a plan by about 1e-6 rad; a second flip would need two plans that
    close to contact."""
    res = pybullet_agreement(ckpt, TINY, task_indices=range(6), candidates=20, seed=0, steps=2)
    plans, experts = res["plans"]["confusion"], res["experts"]["confusion"]
    assert plans["total"] == 120 and experts["total"] == 24
    assert plans["agreement"] >= 0.99
    assert experts["agreement"] == 1.0 and experts["both_valid"] == 24


def test_bf_franka_check_prints_the_matrix_and_refuses_bad_input(capsys):
    from cli.main import main

    main(["franka-check", "--data", str(TINY), "--split", "unseen", "--tasks", "1", "--quiet"])
    out = capsys.readouterr().out
    assert "experts: 4 candidates, agreement 100.00%" in out and "| project valid | 4 | 0 |" in out
    for args, flag in ((["--data", "nope"], "--data"),
                       (["--checkpoint", "nope.pt"], "--checkpoint"),
                       (["--checkpoint", str(ROOT / "fixtures/checkpoints/pointmass2d-small.pt")],
                        "--checkpoint"),
                       (["--split", "se2"], "--split"),
                       (["--no-experts"], "--no-experts")):
        with pytest.raises(SystemExit) as exc:
            main(["franka-check", "--quiet", *args])
        err = capsys.readouterr().err
        assert exc.value.code == 2 and flag in err and err.startswith("bf: error:"), err
        assert err.count("\n") == 1


def test_contact_distances_equal_per_pair_closest_points():
    """The fast path (performCollisionDetection + getContactPoints, margins added back per link
    of each contact) gives the distances of per-pair getClosestPoints (PybulletOracle, which adds
    the same margins) on configurations in contact, self-contacts included: measured equal to
    1e-16 (the same float64 sums), asserted to 1e-12."""
    from bflightning.franka.collision import PybulletOracle

    empty = TabletopScene(obstacles=np.zeros((0, 7)))
    oracle, ours = PybulletOracle(empty), PybulletChecker(empty)
    try:
        lo, hi = oracle.robot.limits
        q = np.random.default_rng(0).uniform(lo, hi, (60, 7))
        a = oracle.distance(q)
        b = np.array([ours.distance(qq) for qq in q])
        hit = a < 0
        assert hit.sum() >= 10  # random configurations self-collide often (docs/franka.md)
        np.testing.assert_allclose(b[hit], a[hit], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(b < 0, hit)
    finally:
        oracle.close()
        ours.close()
