"""`bf fit` as a real subprocess: exact resume after `kill -9`, DDP on CPU (gloo), and the
one-line errors of bad training inputs (issue 13, items 1, 3 and 8)."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml
from make_modules import TINY_2D as TINY

ROOT = Path(__file__).resolve().parents[1]
# ``python -m cli.main`` is ``bf``; Lightning's DDP launcher re-runs it for rank 1
BF = [sys.executable, "-m", "cli.main"]


def _env():
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    env.pop("LOCAL_RANK", None)
    return env


def _config(tmp_path: Path, *, max_steps: int, every: int) -> Path:
    """The tiny config, made smaller still: a narrow network, 5 batches per epoch (a resume
    crosses epoch boundaries), validation every 4 steps, last.ckpt every ``every`` steps."""
    cfg = yaml.safe_load((ROOT / "configs" / "pointmass2d-tiny.yaml").read_text())
    t = cfg["trainer"]
    t.update(max_steps=max_steps, val_check_interval=4, log_every_n_steps=1,
             enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0)
    t["logger"] = False
    t["callbacks"] = [{"class_path": "bflightning.training.LastCheckpoint",
                       "init_args": {"every_n_steps": every}},
                      {"class_path": "bflightning.training.ExportPlanner"}]
    m = cfg["model"]["init_args"]
    m.update(base_width=8, map_width=8, cond_dim=16, val_candidates=2, val_steps=1,
             warmup_steps=2)
    m["space"]["init_args"]["map_features"] = 4
    cfg["data"].update(path=str(TINY), tasks_per_batch=2, trajectories_per_task=4,
                       batches_per_epoch=5, val_train_tasks=1, val_unseen_tasks=1)
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def _weights_hash(ckpt: Path) -> str:
    sd = torch.load(ckpt, map_location="cpu", weights_only=True)["state_dict"]
    h = hashlib.sha256()
    for k in sorted(sd):
        h.update(k.encode())
        h.update(sd[k].contiguous().numpy().tobytes())
    return h.hexdigest()


def _step(ckpt: Path) -> int:
    try:
        return int(torch.load(ckpt, map_location="cpu", weights_only=True)["global_step"])
    except Exception:  # noqa: BLE001 - absent (an atomic write never shows a partial file)
        return -1


HOLD = """
import time
from pathlib import Path

from lightning.pytorch.callbacks import Callback


class HoldAt(Callback):
    \"\"\"Stops the run in place once ``step`` steps are done and their checkpoint is written.\"\"\"

    def __init__(self, step: int, marker: str):
        self.step, self.marker = step, marker

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if trainer.global_step == self.step:
            Path(self.marker).write_text(str(self.step))
            while True:
                time.sleep(1)
"""


def test_kill_9_and_resume_gives_bit_identical_weights(tmp_path):
    cfg = _config(tmp_path, max_steps=14, every=2)
    run = lambda root, *extra, config=cfg: [  # noqa: E731
        *BF, "fit", "--config", str(config), "--trainer.default_root_dir", str(root), *extra]
    a, b = tmp_path / "a", tmp_path / "b"
    subprocess.run(run(a), env=_env(), check=True, capture_output=True, timeout=300)
    last_a = a / "checkpoints" / "last.ckpt"
    assert _step(last_a) == 14

    # the killed run holds still after step 6 (its checkpoint written), so the kill lands there
    # on every machine, however fast its steps are
    (tmp_path / "hold_at.py").write_text(HOLD)
    marker = tmp_path / "held"
    held = yaml.safe_load(cfg.read_text())
    held["trainer"]["callbacks"].append({"class_path": "hold_at.HoldAt",
                                         "init_args": {"step": 6, "marker": str(marker)}})
    cfg_held = tmp_path / "held.yaml"
    cfg_held.write_text(yaml.safe_dump(held, sort_keys=False))
    env = _env()
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(tmp_path)])
    proc = subprocess.Popen(run(b, config=cfg_held), env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    last_b = b / "checkpoints" / "last.ckpt"
    try:
        t0 = time.monotonic()
        while not marker.exists() and proc.poll() is None and time.monotonic() - t0 < 240:
            time.sleep(0.05)
        assert proc.poll() is None, "the run ended before it could be killed"
        assert marker.exists(), "the run did not reach step 6 in 240 s"
    finally:  # a held run never ends by itself
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert _step(last_b) == 6
    assert not list(Path(os.environ.get("TMPDIR", "/tmp")).glob("tmp*last.ckpt*"))

    # --resume finds last.ckpt itself and removes what a killed write left
    (b / "checkpoints" / ".last.ckpt.partial").write_bytes(b"half a checkpoint")
    subprocess.run(run(b, "--resume", str(b)), env=_env(), check=True, capture_output=True,
                   timeout=300)
    assert _step(last_b) == 14
    assert not (b / "checkpoints" / ".last.ckpt.partial").exists()
    assert _weights_hash(last_b) == _weights_hash(last_a)  # net and EMA weights, bit for bit
    pa = torch.load(a / "planner.pt", weights_only=True)["state_dict"]
    pb = torch.load(b / "planner.pt", weights_only=True)["state_dict"]
    assert all(torch.equal(pa[k], pb[k]) for k in pa)


def test_ddp_two_cpu_ranks_train_validate_and_export(tmp_path):
    cfg = _config(tmp_path, max_steps=4, every=2)
    out = tmp_path / "ddp"
    r = subprocess.run([*BF, "fit", "--config", str(cfg), "--trainer.default_root_dir", str(out),
                        "--trainer.strategy", "ddp", "--trainer.devices", "2",
                        "--trainer.accelerator", "cpu", "--trainer.logger", "true"],
                       env=_env(), capture_output=True, text=True, timeout=400)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "usage" not in r.stderr.lower()
    assert (out / "lightning_logs" / "version_0" / "planner.pt").exists()
    ckpt = torch.load(out / "lightning_logs" / "version_0" / "checkpoints" / "last.ckpt",
                      weights_only=True)
    assert ckpt["global_step"] == 4
    gens = ckpt["training_generator"]
    assert set(gens) == {"rank0", "rank1"} and not torch.equal(gens["rank0"], gens["rank1"])
    for state in gens.values():  # each rank's own tensor, which a generator takes back
        assert state.storage_offset() == 0 and state.untyped_storage().nbytes() == state.numel()
        torch.Generator().set_state(state)
    metrics = (out / "lightning_logs" / "version_0" / "metrics.csv").read_text()
    assert "val/valid_rate" in metrics and "val/unseen/valid_rate" in metrics

    # and the DDP run resumes: both ranks restore their generators and train on to step 6
    r = subprocess.run([*BF, "fit", "--config", str(cfg), "--trainer.default_root_dir", str(out),
                        "--trainer.strategy", "ddp", "--trainer.devices", "2",
                        "--trainer.accelerator", "cpu", "--trainer.max_steps", "6",
                        "--resume", str(out)],
                       env=_env(), capture_output=True, text=True, timeout=400)
    assert r.returncode == 0, r.stderr[-2000:]
    newest = max(out.rglob("last.ckpt"), key=lambda p: p.stat().st_mtime)  # the resumed run's
    resumed = torch.load(newest, weights_only=True)
    assert resumed["global_step"] == 6
    assert not any(torch.equal(resumed["training_generator"][k], gens[k]) for k in gens)


def test_a_generator_state_saved_as_an_offset_view_is_restored():
    """Checkpoints of 282cf0e's parent and earlier hold rank 1's generator state as a row of the
    gathered (world, n) tensor: a view at an offset, which Generator.set_state misreads. Loading
    copies it, and the module then draws what that rank's generator would have drawn."""
    from make_modules import build_planar

    from bflightning.training import FlowMatchingModule

    g0, g1 = torch.Generator().manual_seed(0), torch.Generator().manual_seed(1_000_003)
    torch.rand(7, generator=g1)  # a rank that has drawn already
    gathered = torch.stack([g0.get_state(), g1.get_state()])
    view = gathered[1]
    assert view.storage_offset() > 0
    module = build_planar(FlowMatchingModule, base_width=8, map_features=4, map_width=8,
                          cond_dim=16)
    module.on_load_checkpoint({"training_generator": {"rank0": view}})  # no trainer: rank 0
    assert torch.equal(torch.rand(5, generator=module.generator), torch.rand(5, generator=g1))


@pytest.mark.parametrize("extra, needle", [
    (["--trainer.max_steps", "-5"], "max_steps"),
    (["--ckpt_path", "{corrupt}"], "--ckpt_path"),
    (["--ckpt_path", "{truncated}"], "--ckpt_path"),
    (["--ckpt_path", "{planner}"], "not a training checkpoint"),
    (["--resume", "{empty}"], "no last.ckpt"),
    (["--trainer.default_root_dir", "{afile}/run"], "not writable"),
    (["--trainer.default_root_dir", "/proc/bf-fit-run"], "not writable"),  # read-only (root too)
])
def test_bad_training_inputs_are_one_line(tmp_path, extra, needle):
    corrupt = tmp_path / "corrupt.ckpt"
    corrupt.write_bytes(b"not a zip file at all")
    truncated = tmp_path / "truncated.ckpt"
    torch.save({"state_dict": {"w": torch.zeros(1000)}}, truncated)
    truncated.write_bytes(truncated.read_bytes()[:300])
    (tmp_path / "afile").write_text("a file, not a directory")
    (tmp_path / "empty").mkdir()
    subs = {"corrupt": corrupt, "truncated": truncated, "afile": tmp_path / "afile",
            "planner": ROOT / "fixtures" / "checkpoints" / "pointmass2d-small.pt",
            "empty": tmp_path / "empty"}
    args = [a.format(**subs) for a in extra]
    cfg = _config(tmp_path, max_steps=2, every=1)
    r = subprocess.run([*BF, "fit", "--config", str(cfg), *(
        [] if "--trainer.default_root_dir" in args else
        ["--trainer.default_root_dir", str(tmp_path / "out")]), *args],
        env=_env(), capture_output=True, text=True, timeout=300)
    err = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, r.stderr[-1500:]
    assert "Traceback" not in r.stderr
    assert len(err) == 1, err[-3:]  # the whole of stderr is the one error line
    assert err[-1].startswith("bf: error:") and needle in err[-1], err[-3:]
