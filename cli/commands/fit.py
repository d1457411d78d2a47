"""``bf fit``: train a BridgeFlow planner with LightningCLI.

Every argument is handed unchanged to LightningCLI's ``fit`` subcommand, so ``--config``,
``--print_config``, ``--trainer.*``, ``--model.*``, ``--data.*`` and ``--ckpt_path`` (resume)
behave as for any Lightning project. A configuration error (an unknown key, a bad value) is one
line ``bf: error: ...``, exit status 2.
"""

from __future__ import annotations

import sys

import click

__all__ = ["fit", "BridgeFlowCLI", "run_cli"]


def _cli_class():
    from lightning.pytorch.cli import LightningCLI

    class BridgeFlowCLI(LightningCLI):
        """LightningCLI with the map settings and the frame of the data linked into the model
        (also in subclass mode, where the model is any BridgeFlowModule subclass named by
        ``model.class_path``, e.g. bflightning.diffusion.DiffusionModule)."""

        def add_arguments_to_parser(self, parser):
            prefix = "model.init_args" if self.subclass_mode_model else "model"
            for key in ("map_channels", "map_size", "map_resolution", "canonicalize"):
                parser.link_arguments(f"data.{key}", f"{prefix}.{key}")

    return BridgeFlowCLI


def BridgeFlowCLI(*args, **kwargs):  # noqa: N802 - a factory that reads like the class
    return _cli_class()(*args, **kwargs)


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip()
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    if not lines:
        return type(exc).__name__
    # jsonargparse: "Validation failed: Key "x" is not expected" / "Unrecognized arguments: ..."
    msg = lines[0]
    for ln in lines[1:]:
        if len(msg) > 160:
            break
        if ln.lower().startswith(("key", "unrecognized", "does not", "expected", "problem")) or "not expected" in ln:
            msg = f"{msg} {ln}"
    return msg[:300]


def _config_paths(args) -> list[str]:
    """The values of every ``--config PATH`` / ``--config=PATH`` in ``args``."""
    paths = []
    for i, a in enumerate(args):
        if a == "--config" and i + 1 < len(args):
            paths.append(args[i + 1])
        elif a.startswith("--config="):
            paths.append(a.split("=", 1)[1])
    return paths


def _class_paths(args) -> tuple[bool, bool]:
    """Whether a ``--config`` names its model / its data by ``class_path``."""
    import yaml

    model = data = False
    for path in _config_paths(args):
        try:
            with open(path) as fh:
                cfg = yaml.safe_load(fh)
        except FileNotFoundError:
            raise ValueError(f"config file not found: {path}") from None
        except yaml.YAMLError as exc:
            raise ValueError(f"config file {path} is not valid YAML: {str(exc).splitlines()[0]}") from None
        if isinstance(cfg, dict):
            model |= isinstance(cfg.get("model"), dict) and "class_path" in cfg["model"]
            data |= isinstance(cfg.get("data"), dict) and "class_path" in cfg["data"]
    return model, data


def run_cli(args) -> None:
    """Run LightningCLI ``fit`` with ``args`` (a list of strings, e.g. ``["--config", "c.yaml"]``).

    A config whose ``data`` has a ``class_path`` (the Franka configs) runs LightningCLI in subclass
    mode for model and data; otherwise the data is PlannerDataModule and the model
    BridgeFlowModule, or the subclass of it that ``model.class_path`` names (the MPD configs:
    bflightning.diffusion.DiffusionModule). Raises ``ValueError`` (one line) for configuration errors.
    """
    from lightning.pytorch.cli import LightningCLI

    common = dict(args=["fit", *args], save_config_kwargs={"overwrite": True},
                  parser_kwargs={"exit_on_error": False})
    argv, sys.argv = sys.argv, sys.argv[:1]  # the arguments come from ``args`` only
    try:
        model_class, data_class = _class_paths(args)
        if data_class:  # the Franka configs: model and data both named by class_path
            from lightning.pytorch import LightningDataModule, LightningModule

            LightningCLI(LightningModule, LightningDataModule, subclass_mode_model=True,
                         subclass_mode_data=True, **common)
        else:  # the 2D configs: PlannerDataModule and BridgeFlowModule or a subclass of it
            from bflightning.datamodule import PlannerDataModule
            from bflightning.module import BridgeFlowModule

            BridgeFlowCLI(BridgeFlowModule, PlannerDataModule, subclass_mode_model=model_class, **common)
    except SystemExit as exc:  # --help / --print_config exit 0; argparse errors exit 2
        if exc.code not in (0, None):
            raise ValueError(f"bf fit: invalid arguments (exit {exc.code})") from None
        return
    except Exception as exc:
        if type(exc).__name__ in ("ArgumentError", "NSKeyError") or "jsonargparse" in type(exc).__module__:
            raise ValueError(_one_line(exc)) from None
        raise
    finally:
        sys.argv = argv


@click.command("fit", context_settings={"ignore_unknown_options": True, "allow_extra_args": True,
                                        "help_option_names": []})
@click.argument("args", nargs=-1, type=click.UNPROCESSED)
def fit(args):
    """Train a planner: every argument goes to LightningCLI ``fit`` unchanged.

    Examples: ``bf fit --config configs/pointmass2d.yaml``,
    ``bf fit --config configs/pointmass2d.yaml --print_config``,
    ``bf fit --config configs/pointmass2d.yaml --trainer.max_steps 100``,
    ``bf fit --config configs/pointmass2d.yaml --ckpt_path last.ckpt``.
    """
    sys.stdout.flush()
    run_cli(list(args))
