"""`bf fit`: every YAML under configs/ validates, fast_dev_run per config, errors, overwrite,
resume."""

from pathlib import Path

import pytest
import yaml
from make_modules import TINY_2D as TINY

from cli.commands.fit import run_cli

ROOT = Path(__file__).resolve().parents[1]
YAMLS = sorted((ROOT / "configs").rglob("*.yaml"))


def _is_lightning_config(path: Path) -> bool:
    d = yaml.safe_load(path.read_text())
    return isinstance(d, dict) and {"trainer", "model", "data"} <= set(d)


def _runner(path: Path):
    """The LightningCLI entry point every config documents: ``bf fit`` (run_cli)."""
    assert "bf fit --config" in path.read_text().split("seed_everything")[0], path
    return run_cli


LIGHTNING = [p for p in YAMLS if _is_lightning_config(p)]
OWN = [p for p in LIGHTNING if p.parent.name == "configs" and p.name.startswith("pointmass2d")]


def test_the_three_configs_exist():
    names = {p.name for p in OWN}
    assert {"pointmass2d.yaml", "pointmass2d-tiny.yaml", "pointmass2d-paper.yaml"} <= names


@pytest.mark.parametrize("path", YAMLS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_yaml_validates(path, capsys):
    if not _is_lightning_config(path):
        # Not a LightningCLI config: the data generator configs under configs/data/, which are
        # validated by their own loader instead (explicitly, not silently skipped).
        assert path.parent.name == "data", f"{path} is neither a LightningCLI nor a data config"
        from bflightning.scenes.config import read_yaml
        from bflightning.scenes.franka import worlds_data

        if worlds_data.is_worlds_config(read_yaml(path)):  # as bf franka-generate dispatches
            load_config = worlds_data.load_config
        elif path.name.startswith("franka") or "robot" in read_yaml(path):  # an arm's tabletop
            from bflightning.scenes.franka.data import load_config
        else:
            from bflightning.scenes.planar.data import load_config
        load_config(path)
        return
    try:
        _runner(path)(["--config", str(path), "--print_config"])
    except SystemExit as exc:  # a plain LightningCLI exits 0 after printing
        assert exc.code in (0, None)
    printed = yaml.safe_load(capsys.readouterr().out)
    given = yaml.safe_load(path.read_text())
    for section in ("model", "data"):
        _assert_given_values_kept(printed[section], given[section], section)
    assert printed["trainer"]["max_steps"] == given["trainer"]["max_steps"]


def _assert_given_values_kept(printed, given, where):
    """Every value the YAML sets survives validation (printed configs add the defaults; with
    ``class_path`` configs the values sit under ``init_args``)."""
    for key, value in given.items():
        assert key in printed, (where, key)
        if isinstance(value, dict) and isinstance(printed[key], dict):
            _assert_given_values_kept(printed[key], value, f"{where}.{key}")
        else:
            assert printed[key] == value, (where, key)


def _dev_args(path, tmp_path):
    return ["--config", str(path), "--trainer.fast_dev_run", "true", "--trainer.accelerator", "cpu",
            "--trainer.devices", "1", "--trainer.num_nodes", "1", "--trainer.strategy", "auto",
            "--trainer.default_root_dir", str(tmp_path), "--trainer.logger.init_args.save_dir",
            str(tmp_path), "--data.path", str(TINY), "--data.val_train_tasks", "2",
            "--data.val_unseen_tasks", "2", "--data.num_workers", "0",
            "--model.val_candidates", "4",
            "--model.val_steps", "1"]


BASELINES = [ROOT / "configs" / "baselines" / f"{n}.yaml"
             for n in ("flowmp", "mpd", "bridgeflow-no-canon")]


@pytest.mark.parametrize("path", OWN + BASELINES, ids=lambda p: p.name)
def test_fast_dev_run_every_config(path, tmp_path):
    run_cli(_dev_args(path, tmp_path))
    written = list(tmp_path.rglob("planner.pt"))
    assert written, "the exported planner is written at the end of fit"
    from bflightning.planners import load

    p = load(written[0])
    # the map channels the config names (default occupancy and sdf) reach the exported planner
    space = yaml.safe_load(path.read_text())["model"]["init_args"].get("space", {})
    channels = space.get("init_args", {}).get("map_channels", ["occupancy", "sdf"])
    assert p.space.map_channels == tuple(channels)
    # the frame is a data setting linked into the model, and it reaches the exported planner
    world = path in BASELINES
    assert p.space.canonicalize is (not world) and p.net.endpoint_cond is world
    assert (p.method == "diffusion") is (path.name == "mpd.yaml")


def test_unknown_key_is_one_line_error(capsys):
    from cli.main import main

    with pytest.raises(SystemExit) as e:
        main(["fit", "--config", str(ROOT / "configs" / "pointmass2d-tiny.yaml"),
              "--model.sigmaa", "1",
              "--print_config"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("bf: error:") and "sigmaa" in err and len(err.splitlines()) == 1


def test_bad_value_is_one_line_error(capsys):
    from cli.main import main

    with pytest.raises(SystemExit) as e:
        main(["fit", "--config", str(ROOT / "configs" / "pointmass2d-tiny.yaml"),
              "--model.ot", "nope",
              "--data.path", str(TINY), "--trainer.fast_dev_run", "true"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("bf: error:") and len(err.splitlines()) == 1


def test_fit_overwrites_config_and_resumes(tmp_path):
    import torch

    from bflightning.planners import load

    base = ["--config", str(ROOT / "configs" / "pointmass2d-tiny.yaml"), "--data.path", str(TINY),
            "--trainer.default_root_dir", str(tmp_path), "--trainer.logger", "false",
            "--trainer.val_check_interval", "2", "--trainer.log_every_n_steps", "1",
            "--model.val_candidates", "2", "--model.val_steps", "1", "--data.val_train_tasks", "1",
            "--data.val_unseen_tasks", "1", "--data.batches_per_epoch", "2",
            "--data.tasks_per_batch", "2", "--data.trajectories_per_task", "4"]
    run_cli(base + ["--trainer.max_steps", "2"])
    last = tmp_path / "checkpoints" / "last.ckpt"
    assert last.exists() and (tmp_path / "config.yaml").exists()
    # a second run in the same directory: SaveConfigCallback overwrites config.yaml; resume to 4
    calls = []
    real = torch.load

    def spy(*a, **k):
        calls.append(k.get("weights_only"))
        return real(*a, **k)

    import lightning.fabric.utilities.cloud_io as cloud_io
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(cloud_io.torch, "load", spy)
        run_cli(base + ["--trainer.max_steps", "4", "--ckpt_path", str(last)])
    # every load of the resume point, Lightning's included, is weights-only (never runs code)
    assert calls and all(w is True for w in calls), calls
    ckpt = torch.load(last, weights_only=True)
    assert ckpt["global_step"] == 4
    p = load(last)  # a Lightning checkpoint loads without any config file
    assert p.info["global_step"] == 4 and p.info["weights"] == "net_ema"
    assert load(tmp_path / "planner.pt").info["global_step"] == 4


def test_resume_refuses_weights_only_false(tmp_path):
    base = ["--config", str(ROOT / "configs" / "pointmass2d-tiny.yaml"), "--data.path", str(TINY),
            "--trainer.default_root_dir", str(tmp_path), "--trainer.logger", "false",
            "--trainer.max_steps", "1", "--data.batches_per_epoch", "1",
            "--data.tasks_per_batch", "2", "--data.trajectories_per_task", "4",
            "--trainer.limit_val_batches", "0"]
    run_cli(base)
    last = tmp_path / "checkpoints" / "last.ckpt"
    with pytest.raises(ValueError, match=r"^--weights_only false: bf fit resumes with "
                                         r"weights_only true only") as e:
        run_cli(base + ["--ckpt_path", str(last), "--weights_only", "false"])
    assert "\n" not in str(e.value)
