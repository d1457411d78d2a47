"""``bf fit --trainer.default_root_dir D`` writes everything under ``D`` (the logger's save_dir
follows it) and prints where the planner file went; the arm's config reproduces the shipped file's
settings (issue 22, item 9)."""

import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from cli.main import main

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "fixtures" / "data" / "franka-tiny"
CONFIGS = sorted((ROOT / "configs").rglob("*.yaml"))


def _tiny_fit(root, *extra):
    return ["fit", "--config", str(ROOT / "configs" / "franka-tiny.yaml"),
            "--trainer.max_steps", "1", "--trainer.val_check_interval", "1",
            "--trainer.enable_progress_bar", "false", "--data.path", str(TINY),
            "--model.init_args.val_candidates", "2", "--model.init_args.val_steps", "1",
            "--trainer.default_root_dir", str(root), *extra]


def test_every_config_leaves_the_log_directory_to_default_root_dir():
    for path in CONFIGS:
        cfg = yaml.safe_load(path.read_text()) or {}
        logger = (cfg.get("trainer") or {}).get("logger")
        if isinstance(logger, dict):
            assert "save_dir" not in (logger.get("init_args") or {}), path


def test_default_root_dir_holds_everything_and_the_planner_path_is_printed(
        tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # a relative path written by mistake would land here
    root = tmp_path / "D"
    main(_tiny_fit(root))
    run = root / "csv" / "version_0"
    planner = run / "franka-planner.pt"
    assert planner.is_file() and (run / "checkpoints" / "last.ckpt").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["D"]
    assert capsys.readouterr().out.strip().splitlines()[-1] == f"planner file: {planner}"


def test_an_explicit_save_dir_elsewhere_is_one_line(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "cli.main",
         *_tiny_fit(tmp_path / "D", "--trainer.logger.init_args.save_dir", str(tmp_path / "E"))],
        cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert line.startswith("bf: error: --trainer.logger.init_args.save_dir") and "E" in line
    assert not (tmp_path / "D").exists() and not (tmp_path / "E").exists()


@pytest.mark.parametrize("key", ["n_waypoints", "base_width", "multipliers", "map_width",
                                 "cond_dim", "map_resolution", "condition_on_limits"])
def test_franka_config_reproduces_the_shipped_file(key):
    """configs/franka-small.yaml made fixtures/checkpoints/franka-small.pt: same network, map and
    sampler settings, limit-aware (the file's net_kwargs and planner settings)."""
    shipped = torch.load(ROOT / "fixtures" / "checkpoints" / "franka-small.pt", weights_only=True)
    cfg = yaml.safe_load((ROOT / "configs" / "franka-small.yaml").read_text())
    model = cfg["model"]["init_args"]
    space = model["space"]["init_args"]
    mine = {**model, **space, "n_waypoints": 64}
    assert mine[key] == shipped["net_kwargs"][key]
    settings = shipped["planner"]
    assert (model["sigma"], model["val_steps"], model["val_omega"]) == (
        settings["sigma"], settings["steps"], settings["omega"])
    assert (space["map_heights"], space["map_size"]) == (settings["map_heights"],
                                                         settings["map_size"])
    assert cfg["trainer"]["max_steps"] == shipped["info"]["global_step"]
