"""SE(2) equivariance of the torch planner with a fixed random torch field that reads the map at
each waypoint (:class:`bflightning.evaluation.equivariance.TinyField`), in two tiers:

- continuous random SE(2), translations up to 10: ``F64_EQUIVARIANCE`` in float64 and
  ``F32_EQUIVARIANCE`` with a float32 field (tests/tolerances.py);
- quarter turns with dyadic translations: canonical inputs and canonical outputs bit-identical.
"""

from types import SimpleNamespace

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from make_modules import TINY_2D as TINY
from make_modules import build_planar
from tolerances import F32_EQUIVARIANCE, F64_EQUIVARIANCE

from bflightning.evaluation.callbacks import EquivarianceCheckCallback
from bflightning.evaluation.equivariance import TOLERANCES, TinyField, check_equivariance
from bflightning.training import FlowMatchingModule, PlannerDataModule
from bflightning.twins import sampler, scene
from bfref.scene import Scene2D
from bfref.se2 import SE2
from bfref.testing import assert_se2_equivariant

pytestmark = pytest.mark.usefixtures("one_torch_thread_module")


SCENE = Scene2D(
    [[0.1, 0.2, 0.15], [-0.5, -0.3, 0.1], [0.55, -0.4, 0.12]],
    [[-0.2, 0.55, 0.1, 0.05, 0.3], [0.4, 0.3, 0.06, 0.12, -0.7]],
)
# every coordinate dyadic, so a quarter turn with a dyadic translation moves it exactly
DYADIC_SCENE = Scene2D(
    [[0.125, 0.25, 0.15625], [-0.5, -0.3125, 0.09375], [0.5625, -0.375, 0.125]],
    [[-0.1875, 0.5625, 0.09375, 0.046875, 0.3], [0.375, 0.3125, 0.0625, 0.125, -0.7]],
)
dyadic = st.integers(-256, 256).map(lambda k: k / 256)
S, G = np.array([-0.8, -0.7]), np.array([0.75, 0.6])


def tiny(seed, dtype=torch.float64, channels=2):
    return TinyField(channels, generator=torch.Generator().manual_seed(seed)).to(dtype)


def exact_quarter_turn(sc: Scene2D, Q: SE2) -> Scene2D:
    """``sc`` moved by a quarter turn ``Q`` without rounding: a box of angle a turned by 90 degrees
    is the box of the same angle with its half sizes swapped (Scene2D.transformed would compute
    cos(a + pi/2), which is not exactly -sin(a))."""
    odd = abs(Q.sin) == 1.0

    def move(rows):
        out = np.array(rows, dtype=np.float64).reshape(-1, rows.shape[-1])
        out[:, :2] = Q.apply(out[:, :2])
        if out.shape[1] == 5 and odd:
            out[:, [2, 3]] = out[:, [3, 2]]
        return out

    return Scene2D(move(sc.circles), move(sc.boxes), move(sc.workspace[None])[0])


def plan_one(f, sc, s, g, eps, dtype, frame="world", **kw):
    out = sampler.plan(
        f,
        torch.as_tensor(s)[None],
        torch.as_tensor(g)[None],
        torch.as_tensor(eps)[None],
        scenes=[sc],
        dtype=dtype,
        frame=frame,
        **kw,
    )
    return out[0]


@pytest.mark.parametrize(
    "dtype,atol", [(torch.float64, F64_EQUIVARIANCE), (torch.float32, F32_EQUIVARIANCE)]
)
@settings(max_examples=5)
@given(seed=st.integers(0, 2**32 - 1), omega=st.sampled_from([None, 1.0, 2.5]))
def test_plan_equivariant_continuous(dtype, atol, seed, omega):
    rng = np.random.default_rng(seed)
    f = tiny(seed, dtype).field
    eps = rng.standard_normal((3, 16, 2))

    def plan_fn(sc, start, goal):
        return plan_one(f, sc, start, goal, eps, dtype, sigma=0.3, steps=3, omega=omega)

    err = assert_se2_equivariant(
        plan_fn, SCENE, S, G, transforms=3, rng=rng, atol=atol, max_translation=10.0
    )
    assert err < atol


def test_field_really_reads_the_map():
    # otherwise the equivariance tests would not exercise the map path
    f = tiny(0).field
    eps = np.random.default_rng(1).standard_normal((2, 16, 2))
    a = plan_one(f, SCENE, S, G, eps, torch.float64, sigma=0.3, steps=3)
    b = plan_one(
        f, Scene2D(np.zeros((0, 3)), np.zeros((0, 5))), S, G, eps, torch.float64, sigma=0.3, steps=3
    )
    assert (a - b).abs().max() > 1e-3


def recording(f):
    calls = []

    def field(x, t, d, m, null_mask):
        calls.append((x.clone(), t, d.clone(), m.clone(), null_mask.clone()))
        return f(x, t, d, m, null_mask)

    return field, calls


def assert_same_calls(a, b):
    assert len(a) == len(b)
    for ca, cb in zip(a, b, strict=True):
        for u, v in zip(ca, cb, strict=True):
            assert (u == v) if isinstance(u, float) else torch.equal(u, v)


@pytest.mark.parametrize("k", [1, 2, 3])
@pytest.mark.parametrize("exact_scene", [False, True])
@settings(max_examples=4)
@given(
    s=st.tuples(dyadic, dyadic),
    g=st.tuples(dyadic, dyadic),
    seed=st.integers(0, 2**32 - 1),
    d=st.tuples(st.integers(-40, 40), st.integers(-40, 40)),
)
def test_quarter_turn_bit_exact(k, exact_scene, s, g, seed, d):
    """exact_scene=False: SCENE.transformed (boxes turned by pi/2 in floating point) with the
    occupancy channel only, which is bit-identical as in bfref. exact_scene=True: a dyadic scene
    turned exactly, with both channels: the signed distance is computed in the canonical frame
    from the same numbers in permuted order, so it is bit-identical too."""
    s, g = np.array(s), np.array(g)
    if np.hypot(*(g - s)) < 0.25:
        g = np.array([0.75, 0.5]) if np.hypot(*(s - [0.75, 0.5])) > 0.5 else np.array([-0.75, -0.5])
    Q = SE2.quarter_turn(k, np.array(d) / 4)  # translations up to 10, dyadic
    base = DYADIC_SCENE if exact_scene else SCENE
    moved = exact_quarter_turn(base, Q) if exact_scene else base.transformed(Q.theta, Q.translation)
    channels = ("occupancy", "sdf") if exact_scene else ("occupancy",)
    map_fn = lambda sc, a, b: scene.canonical_map(sc, a, b, channels=channels)  # noqa: E731
    eps = np.random.default_rng(seed).standard_normal((2, 16, 2))
    for dtype in (torch.float64, torch.float32):
        net = tiny(seed, dtype, len(channels))
        kw = dict(sigma=0.3, steps=2, omega=1.5, map_fn=map_fn)
        fa, calls_a = recording(net.field)
        fb, calls_b = recording(net.field)
        a = plan_one(fa, base, s, g, eps, dtype, frame="canon", **kw)
        b = plan_one(fb, moved, Q.apply(s), Q.apply(g), eps, dtype, frame="canon", **kw)
        # canonical inputs (waypoints, t, goal distance, map, null mask) are bit-identical ...
        assert_same_calls(calls_a, calls_b)
        assert calls_a[0][3].std() > 0  # a non-trivial map
        # ... hence so are the canonical outputs
        assert torch.equal(a, b)
        # without translation the world plan is the exact quarter turn of the original
        Q0 = SE2.quarter_turn(k)
        moved0 = (
            exact_quarter_turn(base, Q0) if exact_scene else base.transformed(Q0.theta, [0.0, 0.0])
        )
        w = plan_one(net.field, base, s, g, eps, dtype, **kw).numpy()
        w0 = plan_one(net.field, moved0, Q0.apply(s), Q0.apply(g), eps, dtype, **kw).numpy()
        assert np.array_equal(w0, Q0.apply(w))


def test_check_equivariance_passes_on_a_random_field():
    report = check_equivariance(
        tiny(3, torch.float32), [SCENE], transforms=3, candidates=2, steps=2, reference_tasks=1
    )
    assert report.passed, report.table()
    names = {(c.name, c.dtype) for c in report.checks}
    assert names == set(TOLERANCES)
    assert all(c.max_error < 1e-9 for c in report.checks if c.dtype == "float64")


def test_check_equivariance_catches_a_map_read_in_the_world_frame():
    def world_axes_map(sc, start, goal):  # the canonical window, but not rotated with the task
        grid = scene.canonical_grid(start, goal) + torch.as_tensor(start)
        return scene.signed_distance(sc, grid)[None].expand(2, -1, -1)

    report = check_equivariance(
        tiny(3, torch.float32),
        [SCENE],
        transforms=3,
        candidates=2,
        steps=2,
        reference_tasks=0,
        dtypes=("float64",),
        map_fn=world_axes_map,
    )
    failed = {c.name for c in report.failed}
    assert {"canonical_map", "velocity_unguided", "plan_guided"} <= failed
    assert report.to_dict()["passed"] is False


def test_equivariance_callback_logs_and_raises():
    logged = {}
    module = SimpleNamespace(
        planner_net=tiny(0, torch.float32),
        hparams={"sigma": 0.2},
        log=lambda k, v, **kw: logged.__setitem__(k, v),
    )
    trainer = SimpleNamespace(sanity_checking=False, current_epoch=0)
    cb = EquivarianceCheckCallback([SCENE], transforms=1, candidates=1, dtypes=("float32",))
    cb.on_validation_epoch_end(trainer, module)
    assert logged["equivariance/passed"] == 1.0
    assert logged["equivariance/plan_guided/float32"] < 1e-4
    strict = EquivarianceCheckCallback(
        [SCENE], transforms=1, candidates=1, dtypes=("float64",), raise_on_failure=True
    )
    strict.kwargs["tolerances"] = {("plan_guided", "float64"): -1.0}  # impossible: must raise
    with pytest.raises(ValueError, match="plan_guided"):
        strict.on_validation_epoch_end(trainer, module)
    logged.clear()
    cb.on_validation_epoch_end(SimpleNamespace(sanity_checking=True, current_epoch=0), module)
    assert not logged


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_quarter_turn_bit_exact_through_a_planner_net(dtype):
    """The same property with the real network (a small PlannerNet, random weights): canonical
    plans of a quarter-turned task with a dyadic translation are bit-identical."""
    from bflightning.nets import PlannerNet

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        net = (
            PlannerNet(
                n_waypoints=16,
                base_width=8,
                map_features=4,
                map_width=8,
                cond_dim=16,
                map_resolution=32,
            )
            .to(dtype)
            .eval()
        )
    s, g = np.array([-0.8125, -0.6875]), np.array([0.75, 0.5625])
    eps = np.random.default_rng(0).standard_normal((3, 16, 2))
    kw = dict(sigma=0.3, steps=2, omega=1.5, map_resolution=32)
    a = plan_one(net.field, DYADIC_SCENE, s, g, eps, dtype, frame="canon", **kw)
    for k, d in [(1, (2.5, -9.75)), (2, (-0.125, 4.0)), (3, (10.0, 10.0))]:
        Q = SE2.quarter_turn(k, d)
        b = plan_one(
            net.field,
            exact_quarter_turn(DYADIC_SCENE, Q),
            Q.apply(s),
            Q.apply(g),
            eps,
            dtype,
            frame="canon",
            **kw,
        )
        assert torch.equal(a, b), (k, d)


def test_equivariance_callback_in_a_lightning_trainer(tmp_path):
    from lightning.pytorch import Trainer

    dm = PlannerDataModule(
        str(TINY),
        tasks_per_batch=2,
        trajectories_per_task=2,
        batches_per_epoch=1,
        val_train_tasks=1,
        val_unseen_tasks=1,
    )
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        module = build_planar(
            FlowMatchingModule,
            base_width=8, map_features=4, map_width=8, cond_dim=16, val_candidates=2, val_steps=1
        )
    cb = EquivarianceCheckCallback(
        [SCENE], transforms=1, candidates=1, steps=1, raise_on_failure=True
    )
    trainer = Trainer(
        fast_dev_run=True,
        accelerator="cpu",
        callbacks=[cb],
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        default_root_dir=tmp_path,
    )
    trainer.fit(module, datamodule=dm)
    assert cb.last_report is not None and cb.last_report.passed
    assert trainer.callback_metrics["equivariance/passed"] == 1.0
    assert "equivariance/plan_guided/float32" in trainer.callback_metrics
