"""`bf fit --ckpt_path` / `--resume` continue the checkpoint's run, through ``bf``'s entry point
(:func:`cli.main.main`, in-process: the refusals come before any training, so a subprocess would
only add its start-up).

LightningCLI replaces the parsed ``model`` section by the checkpoint's hyper-parameters, so a
config of another method, network or setting would be dropped without a word (docs/training.md,
"Resume"). ``bf fit`` compares first: a differing ``model.class_path``, network, space, model
setting or data is refused in one line naming the first differing key (exit 2); ``max_steps``
below the checkpoint's step is refused; ``--resume DIR`` refuses a DIR that holds two runs;
``--finetune`` takes the weights only, lets the new config win and says so.

Two 2-step runs (BridgeFlow without a logger, MPD with its CSV logger) are trained once per
module; every refusal happens while the arguments are checked, before any training step.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

from cli.commands.fit import resolve_resume
from cli.main import main

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "fixtures" / "data" / "pointmass2d-tiny"
FLOW = ROOT / "configs" / "pointmass2d-tiny.yaml"
MPD = ROOT / "configs" / "baselines" / "mpd.yaml"
#: the smallest run of either config: 2 steps of 2 tasks x 4 trajectories, no validation
SMALL = ["--data.path", str(TINY), "--trainer.max_steps", "2", "--trainer.limit_val_batches", "0",
         "--data.batches_per_epoch", "2", "--data.tasks_per_batch", "2",
         "--data.trajectories_per_task", "4", "--trainer.enable_progress_bar", "false"]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _bf(*args, capsys) -> SimpleNamespace:
    """``bf fit ARGS``: its exit status and stderr."""
    capsys.readouterr()
    try:
        main(["fit", *map(str, args)])
        code = 0
    except SystemExit as exc:
        code = exc.code or 0
    return SimpleNamespace(returncode=code, stderr=capsys.readouterr().err)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """``runs/flow`` (checkpoints/last.ckpt) and ``runs/mpd`` (csv/version_0/...), step 2."""
    top = tmp_path_factory.mktemp("runs")
    flow, mpd = top / "flow", top / "mpd"
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        main(["fit", "--config", str(FLOW), *SMALL, "--trainer.default_root_dir", str(flow),
              "--trainer.logger", "false"])
        main(["fit", "--config", str(MPD), *SMALL, "--trainer.default_root_dir", str(mpd),
              "--trainer.logger.init_args.save_dir", str(mpd)])
    finally:
        torch.set_num_threads(n)
    return {"top": top, "flow": flow / "checkpoints" / "last.ckpt",
            "mpd": mpd / "csv" / "version_0" / "checkpoints" / "last.ckpt"}


def _refused(r, *names):
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bf: error: "), r.stderr[-2000:]  # whole stderr
    assert "Traceback" not in r.stderr
    for name in names:
        assert name in err[-1], (name, err[-1])
    return err[-1]


#: (id, config, extra arguments, names the error line must hold)
MISMATCHES = [
    ("method", MPD, [], ["model.class_path", "DiffusionModule", "FlowMatchingModule"]),
    ("lr", FLOW, ["--model.init_args.lr", "0.5"], ["model.init_args.lr", "0.5", "0.001"]),
    ("network", FLOW, ["--model.init_args.base_width", "8"], ["model.init_args.base_width"]),
    ("space", FLOW, ["--model.init_args.space.init_args.map_mode", "global"],
     ["model.init_args.space.init_args.map_mode"]),
    ("data", FLOW, ["--data.seed", "3"], ["data.seed"]),
    ("max_steps", FLOW, ["--trainer.max_steps", "1"], ["--trainer.max_steps 1", "step 2"]),
]


@pytest.mark.parametrize("name, config, extra, names", MISMATCHES, ids=[m[0] for m in MISMATCHES])
def test_a_resume_that_differs_from_the_checkpoint_is_refused(runs, tmp_path, capsys, name,
                                                              config, extra, names):
    out = tmp_path / "out"
    r = _bf("--config", config, *SMALL, "--trainer.default_root_dir", out,
            "--trainer.logger", "false", "--ckpt_path", runs["flow"], *extra, capsys=capsys)
    line = _refused(r, *names, str(runs["flow"]))
    assert "--finetune" in line
    assert not out.exists()  # refused before anything was written


def test_resume_of_a_parent_of_two_runs_is_refused(runs, tmp_path, capsys):
    r = _bf("--config", FLOW, *SMALL, "--trainer.logger", "false", "--resume", runs["top"],
            capsys=capsys)
    _refused(r, f"--resume {runs['top']}", "2 runs", str(runs["top"] / "flow"),
             str(runs["top"] / "mpd"))
    # a run's own versions are one run: resuming the MPD run by its directory continues it
    mpd = runs["top"] / "mpd"
    copy = tmp_path / "mpd"
    shutil.copytree(mpd, copy)
    r = _bf("--config", MPD, *SMALL, "--trainer.max_steps", "3", "--trainer.default_root_dir",
            copy, "--trainer.logger.init_args.save_dir", copy, "--resume", copy, capsys=capsys)
    assert r.returncode == 0, r.stderr[-2000:]
    newest = max(copy.rglob("last.ckpt"), key=lambda p: p.stat().st_mtime)
    assert newest.parent.parent.name == "version_1"
    assert torch.load(newest, weights_only=True)["global_step"] == 3
    r = _bf("--config", MPD, *SMALL, "--trainer.max_steps", "4", "--trainer.default_root_dir",
            copy, "--trainer.logger.init_args.save_dir", copy, "--resume", copy, capsys=capsys)
    assert r.returncode == 0, r.stderr[-2000:]  # two versions of one run: the newest, step 3


def test_finetune_takes_the_weights_only_and_says_so(runs, tmp_path, capsys):
    out = tmp_path / "ft"
    r = _bf("--config", FLOW, *SMALL, "--trainer.max_steps", "1", "--trainer.default_root_dir",
            out, "--trainer.logger", "false", "--model.init_args.lr", "0.5", "--ckpt_path",
            runs["flow"], "--finetune", capsys=capsys)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (f"bf fit: fine-tuning from {runs['flow']} (a bflightning.training.FlowMatchingModule "
            "at step 2): its weights only") in r.stderr
    ckpt = torch.load(out / "checkpoints" / "last.ckpt", weights_only=True)
    # the new config's settings, a new step count (1 < the checkpoint's 2)
    assert ckpt["hyper_parameters"]["lr"] == 0.5 and ckpt["global_step"] == 1
    assert "lr: 0.5" in (out / "config.yaml").read_text()
    # another method's weights do not fit: refused in one line, before training
    r = _bf("--config", MPD, *SMALL, "--trainer.default_root_dir", tmp_path / "ft-mpd",
            "--trainer.logger.init_args.save_dir", tmp_path / "ft-mpd", "--ckpt_path",
            runs["flow"], "--finetune", capsys=capsys)
    _refused(r, f"--finetune {runs['flow']}", "do not fit")
    r = _bf("--config", FLOW, *SMALL, "--finetune", capsys=capsys)
    _refused(r, "--finetune", "--ckpt_path")


# -- interrupts, a full disk and a killed write's leftover (issue 24, items 6 and 7) -----------
def _copy_run(runs, tmp_path, name):
    copy = tmp_path / name
    shutil.copytree(runs["top"] / name, copy)
    return copy


def test_resume_removes_the_killed_writes_partial_file(runs, tmp_path, capsys):
    copy = _copy_run(runs, tmp_path, "mpd")
    last = copy / "csv" / "version_0" / "checkpoints" / "last.ckpt"
    stale = last.with_name(".last.ckpt.partial")  # what a kill during a checkpoint write leaves
    stale.write_bytes(b"half a checkpoint")
    notes = last.with_name(".last.ckpt.partial-notes")  # not the run's: stays
    notes.write_text("mine")
    r = _bf("--config", MPD, *SMALL, "--trainer.max_steps", "3", "--trainer.default_root_dir",
            copy, "--trainer.logger.init_args.save_dir", copy, "--ckpt_path", last,
            capsys=capsys)
    assert r.returncode == 0, r.stderr[-2000:]
    assert not stale.exists() and notes.read_text() == "mine"


def test_ctrl_c_in_fit_is_one_line_exit_130(runs, tmp_path, capsys, monkeypatch):
    import signal

    from bflightning.training import LastCheckpoint

    copy = _copy_run(runs, tmp_path, "flow")
    last = copy / "checkpoints" / "last.ckpt"

    def ctrl_c(self, *args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(LastCheckpoint, "on_train_batch_end", ctrl_c)
    handler = signal.getsignal(signal.SIGINT)  # Lightning ignores SIGINT after an interrupt
    try:
        r = _bf("--config", FLOW, *SMALL, "--trainer.max_steps", "4",
                "--trainer.default_root_dir", copy, "--trainer.logger", "false", "--ckpt_path",
                last, capsys=capsys)
    finally:
        signal.signal(signal.SIGINT, handler)
    assert r.returncode == 130, r.stderr[-2000:]
    line = r.stderr.strip().splitlines()[-1]
    assert line.startswith("bf: error: bf fit interrupted (Ctrl-C)"), r.stderr[-2000:]
    assert str(last) in line and "Traceback" not in r.stderr
    assert "invalid arguments" not in r.stderr


def test_a_full_disk_in_fit_is_one_line_and_keeps_the_last_checkpoint(runs, tmp_path, capsys,
                                                                       monkeypatch):
    import errno

    copy = _copy_run(runs, tmp_path, "flow")
    last = copy / "checkpoints" / "last.ckpt"
    before = last.read_bytes()
    real = torch.save

    def full(obj, f, *args, **kwargs):  # the disk fills during the write
        if hasattr(f, "write"):
            f.write(b"\0" * 100)
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(obj, f, *args, **kwargs)

    monkeypatch.setattr(torch, "save", full)
    r = _bf("--config", FLOW, *SMALL, "--trainer.max_steps", "3", "--trainer.default_root_dir",
            copy, "--trainer.logger", "false", "--ckpt_path", last, capsys=capsys)
    line = _refused(r, "disk is full", str(last))
    assert "Traceback" not in r.stderr, line
    assert last.read_bytes() == before  # the last good checkpoint, untouched
    assert not list(last.parent.glob(".*partial*"))  # and no half-written file beside it


def test_a_checkpoint_carries_its_checksum_and_a_damaged_one_is_refused(runs, tmp_path, capsys):
    """Issue 34, item 2: ``last.ckpt.sha256`` (the file's sha256 and step) is written beside
    every checkpoint; a resume from a copy with one flipped byte is refused in one line."""
    record = json.loads((runs["flow"].parent / "last.ckpt.sha256").read_text())
    assert record["global_step"] == 2 and record["file"] == "last.ckpt"
    assert record["sha256"] == hashlib.sha256(runs["flow"].read_bytes()).hexdigest()
    run = tmp_path / "run"
    shutil.copytree(runs["flow"].parent.parent, run)
    ck = run / "checkpoints" / "last.ckpt"
    data = bytearray(ck.read_bytes())
    data[len(data) // 2] ^= 0x10  # inside a tensor's bytes
    ck.write_bytes(bytes(data))
    for option in ("--resume", "--ckpt_path"):
        target = run if option == "--resume" else ck
        r = _bf("--config", FLOW, *SMALL, "--trainer.max_steps", "3", "--trainer.logger",
                "false", "--trainer.default_root_dir", tmp_path / "out", option, target,
                capsys=capsys)
        line = _refused(r, str(ck), "is damaged")
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert line


def test_resume_picks_the_newest_by_recorded_step_not_by_mtime(runs, tmp_path, capsys):
    """A run with versions at step 2 and 3: the step-2 file rewritten last (newest mtime) is not
    the one a resume continues."""
    copy = tmp_path / "mpd"
    shutil.copytree(runs["top"] / "mpd", copy)
    r = _bf("--config", MPD, *SMALL, "--trainer.max_steps", "3", "--trainer.default_root_dir",
            copy, "--trainer.logger.init_args.save_dir", copy, "--resume", copy, capsys=capsys)
    assert r.returncode == 0, r.stderr[-2000:]
    old = copy / "csv" / "version_0" / "checkpoints" / "last.ckpt"
    os.utime(old)  # touched after the step-3 file was written
    picked = resolve_resume(copy)
    assert picked.parent.parent.name == "version_1"
    assert torch.load(picked, weights_only=True)["global_step"] == 3
