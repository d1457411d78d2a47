"""The learning-curve instrument (bflightning.evaluation.learning_curve) on the tiny fixture: rows
and clocks,
agreement with bf evaluate's planner on the same tasks and noise, resume, the PNG, bad input."""

from pathlib import Path

import numpy as np
import pytest
import torch
from lightning.pytorch import Trainer
from lightning.pytorch.callbacks import ModelCheckpoint
from make_modules import TINY_2D as TINY
from make_modules import build_planar

from bflightning.evaluation import evaluate_planner, make_tasks
from bflightning.evaluation.learning_curve import (
    COLUMNS,
    LearningCurveCallback,
    module_planner,
    read_curve,
)
from bflightning.training import FlowMatchingModule, PlannerDataModule
from cli.learning_curve import PlottedLearningCurve
from cli.plotting import plot_learning_curve

ROOT = Path(__file__).resolve().parents[1]

B, M = 4, 4  # tasks x trajectories per training batch
STEPS = (1, 2)  # Euler steps of the instrument (small for speed)


def _module():
    torch.manual_seed(0)  # the module's initial weights (the test asserts no value of them)
    return build_planar(FlowMatchingModule, base_width=8, multipliers=(1, 2), map_width=8,
                  map_features=4, cond_dim=32, warmup_steps=1, ema_decay=0.9)


def _fit(tmp_path, callback, max_steps, *, ckpt_path=None, module=None, checkpoint=None):
    dm = PlannerDataModule(str(TINY), tasks_per_batch=B, trajectories_per_task=M,
                           batches_per_epoch=100, val_train_tasks=2, val_unseen_tasks=2)
    cbs = [callback] + ([checkpoint] if checkpoint is not None else [])
    trainer = Trainer(accelerator="cpu", devices=1, max_steps=max_steps, logger=False,
                      enable_progress_bar=False, enable_model_summary=False,
                      enable_checkpointing=checkpoint is not None, limit_val_batches=0,
                      num_sanity_val_steps=0, callbacks=cbs, default_root_dir=str(tmp_path))
    module = module if module is not None else _module()
    trainer.fit(module, datamodule=dm, ckpt_path=ckpt_path)
    return module, trainer


def _callback(tmp_path, *, cls=LearningCurveCallback, **kw):
    args = dict(out=str(tmp_path / "curve.csv"), interval_s=1e-6, tasks=2, candidates=4,
                steps=STEPS, seed=3)
    return cls(**{**args, **kw})


def _points(rows):
    """One row per point (the first of its split x steps rows)."""
    return [r for r in rows if r["split"] == "train" and r["steps"] == STEPS[0]]


def test_rows_clocks_and_samples(tmp_path):
    cb = _callback(tmp_path)
    _fit(tmp_path, cb, 3)
    rows = read_curve(tmp_path / "curve.csv")
    assert list(rows[0]) == list(COLUMNS)
    # a point at the start, before every later step (interval ~0) and at the end, each with
    # 2 splits x 2 step counts
    assert len(rows) == 4 * 2 * len(STEPS)
    pts = _points(rows)
    assert [p["global_step"] for p in pts] == [0, 1, 2, 3]
    assert [p["event"] for p in pts] == ["start", "interval", "interval", "end"]
    assert [p["samples"] for p in pts] == [0, B * M, 2 * B * M, 3 * B * M]
    for key in ("train_wall_s", "train_cpu_s", "instrument_wall_s", "instrument_cpu_s"):
        assert np.all(np.diff([p[key] for p in pts]) >= 0), key
    assert pts[-1]["instrument_cpu_s"] > 0 and pts[-1]["train_cpu_s"] > 0
    for r in rows:
        assert 0.0 <= r["valid_rate"] <= 1.0 and 0.0 <= r["success_rate"] <= 1.0
        assert 0.0 <= r["collision_intensity"] <= 100.0
        assert (r["tasks"], r["candidates"]) == (2, 4)
    # the in-memory rows are the file's
    assert [(r["point"], r["split"], r["steps"]) for r in cb.rows] == [
        (r["point"], r["split"], r["steps"]) for r in rows]


def test_point_matches_evaluate_planner(tmp_path):
    """The last point is bf evaluate's measurement of the same planner, tasks and noise."""
    cb = _callback(tmp_path)
    module, trainer = _fit(tmp_path, cb, 2)
    last = [r for r in cb.rows if r["point"] == cb.rows[-1]["point"]]
    data = trainer.datamodule.data
    for split in ("train", "unseen"):
        tasks = make_tasks(data, split, tasks=2, seed=3)
        ev = evaluate_planner(module_planner(module), tasks, steps=STEPS, candidates=4, seed=3,
                              n_boot=10, progress=False)
        for row in ev:
            mine = next(r for r in last if r["split"] == split and r["steps"] == row["steps"])
            np.testing.assert_allclose(mine["valid_rate"], row["valid_rate"] / 100.0, atol=1e-12)
            np.testing.assert_allclose(mine["success_rate"], row["success_rate"] / 100.0,
                                       atol=1e-12)
            # batched and per-task float32 planning may differ in rounding: a few points at most
            np.testing.assert_allclose(mine["collision_intensity"], row["collision_intensity"],
                                       atol=0.5)


def test_resume_keeps_rows_up_to_the_checkpoint(tmp_path):
    ckpt_dir = tmp_path / "ckpt"
    cb = _callback(tmp_path)
    _fit(tmp_path, cb, 3, checkpoint=ModelCheckpoint(dirpath=str(ckpt_dir), save_last=True,
                                                     every_n_train_steps=2, save_top_k=-1))
    first = read_curve(tmp_path / "curve.csv")
    assert [p["global_step"] for p in _points(first)] == [0, 1, 2, 3]
    ckpt = next(ckpt_dir.glob("*step=2*.ckpt"))
    cb2 = _callback(tmp_path)
    _fit(tmp_path, cb2, 5, ckpt_path=str(ckpt), module=_module())
    rows = read_curve(tmp_path / "curve.csv")
    pts = _points(rows)
    # the checkpoint of step 2 is written at the end of that step, before its point: the rows
    # of steps 0-1 are kept verbatim, steps 2-3 are measured again after the resume
    assert [p["global_step"] for p in pts] == [0, 1, 2, 3, 4, 5]
    assert [p["point"] for p in pts] == list(range(6))
    assert rows[: 2 * 2 * len(STEPS)] == first[: 2 * 2 * len(STEPS)]
    assert rows[2 * 2 * len(STEPS)] != first[2 * 2 * len(STEPS)]  # new clocks at step 2
    assert [p["samples"] for p in pts] == [s * B * M for s in range(6)]
    for key in ("train_wall_s", "train_cpu_s", "instrument_cpu_s"):
        assert np.all(np.diff([p[key] for p in pts]) >= 0), key


def test_resume_of_a_moved_run_keeps_its_clocks(tmp_path):
    """A run folder copied elsewhere (a new ``out``, so a new state key) continues the clocks and
    rows of the checkpoint's curve instead of restarting them at zero."""
    import shutil

    ckpt_dir = tmp_path / "a" / "ckpt"
    _fit(tmp_path, _callback(tmp_path / "a", interval_s=1e9), 3,
         checkpoint=ModelCheckpoint(dirpath=str(ckpt_dir), save_last=True,
                                    every_n_train_steps=3, save_top_k=-1))
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    first = read_curve(tmp_path / "b" / "curve.csv")
    assert [p["global_step"] for p in _points(first)] == [0, 3]  # the start and the end point
    cb = _callback(tmp_path / "b", interval_s=1e9)
    with pytest.warns(UserWarning, match="continuing its clocks"):
        _fit(tmp_path, cb, 5, ckpt_path=str(tmp_path / "b" / "ckpt" / "last.ckpt"),
             module=_module())
    pts = _points(read_curve(tmp_path / "b" / "curve.csv"))
    # the step-3 checkpoint is written before that step's point: the start row is kept, and the
    # samples and clocks of the end point count from step 0, not from the resume
    assert [p["global_step"] for p in pts] == [0, 5]
    assert [p["samples"] for p in pts] == [0, 5 * B * M]
    assert pts[1]["train_cpu_s"] > first[-1]["train_cpu_s"] * 0.5 > 0


def test_interval_and_plot(tmp_path):
    # a long interval: only the start and the end are measured
    cb = _callback(tmp_path, cls=PlottedLearningCurve, interval_s=1e6,
                   png=str(tmp_path / "curve.png"))
    assert cb.state_key == _callback(tmp_path).state_key  # resumes the library callback's state
    _fit(tmp_path, cb, 2)
    pts = _points(read_curve(tmp_path / "curve.csv"))
    assert [(p["event"], p["global_step"]) for p in pts] == [("start", 0), ("end", 2)]
    assert (tmp_path / "curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = read_curve(tmp_path / "curve.csv")
    out = plot_learning_curve(rows, tmp_path / "by_step.png", x="global_step")
    assert out.read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(ValueError, match="x must be"):
        plot_learning_curve(rows, tmp_path / "x.png", x="loss")


def test_cpu_clock_and_budget(tmp_path):
    """A CPU budget stops training after a last point at the first step past it; the CPU clock
    places the points."""
    cb = _callback(tmp_path, interval_s=1e6, clock="cpu", cpu_budget_s=1e-9)
    _, trainer = _fit(tmp_path, cb, 50)
    pts = _points(read_curve(tmp_path / "curve.csv"))
    # the start point (step 0), then the budget is already spent before step 1
    assert [(p["event"], p["global_step"]) for p in pts] == [("start", 0), ("budget", 1)]
    assert trainer.global_step == 1
    assert pts[-1]["train_cpu_s"] >= 1e-9


@pytest.mark.parametrize("kw", [dict(interval_s=0), dict(tasks=0), dict(steps=()),
                                dict(steps=(0,)), dict(clock="gpu"), dict(cpu_budget_s=0)])
def test_bad_arguments(tmp_path, kw):
    with pytest.raises(ValueError):
        _callback(tmp_path, **kw)


def _run_command(out, *options, fit=()):
    """benchmarks/learning_curve.py's main on the tiny config, loaded from its file; ``options``
    before the ``--``, ``fit`` (bf fit arguments) after the tiny run's own."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("lc_cmd",
                                                  ROOT / "benchmarks" / "learning_curve.py")
    cmd = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cmd)
    cmd.main(["--config", str(ROOT / "configs" / "pointmass2d-tiny.yaml"), "--out", str(out),
              *options, *(["--", *fit] if fit else [])])


TINY_RUN = ("--trainer.max_steps", "2", "--trainer.num_sanity_val_steps", "0",
            "--trainer.enable_progress_bar", "false", "--data.path", str(TINY))
ONE_POINT = ("--interval", "1e6", "--tasks", "1", "--candidates", "2", "--steps", "1")


def test_the_command_on_the_tiny_config(tmp_path):
    """benchmarks/learning_curve.py: bf fit with the callback appended to the config's."""
    out = tmp_path / "run"
    with pytest.raises(SystemExit, match="bf: error: --resume"):
        _run_command(out, "--resume")
    _run_command(out, *ONE_POINT, fit=TINY_RUN)
    pts = read_curve(out / "curve.csv")
    assert [(r["event"], r["global_step"], r["split"]) for r in pts] == [
        ("start", 0, "train"), ("start", 0, "unseen"), ("end", 2, "train"), ("end", 2, "unseen")]
    assert (out / "curve.png").exists() and list(out.glob("csv/version_*/planner.pt"))


def test_the_command_without_the_start_point(tmp_path):
    """--no-start: the curve has no point before the first optimiser step."""
    out = tmp_path / "run"
    _run_command(out, *ONE_POINT, "--no-start", fit=TINY_RUN)
    pts = read_curve(out / "curve.csv")
    assert [(r["event"], r["global_step"], r["split"]) for r in pts] == [
        ("end", 2, "train"), ("end", 2, "unseen")]
