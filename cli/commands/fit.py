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
        """LightningCLI with the map settings of the data linked into the model."""

        def add_arguments_to_parser(self, parser):
            parser.link_arguments("data.map_channels", "model.map_channels")
            parser.link_arguments("data.map_size", "model.map_size")
            parser.link_arguments("data.map_resolution", "model.map_resolution")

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


def _uses_class_paths(args) -> bool:
    """True when a ``--config`` names its model by ``class_path`` (e.g. configs/franka.yaml): such
    configs run LightningCLI in subclass mode; the 2D configs use BridgeFlowModule directly."""
    import yaml

    for path in _config_paths(args):
        try:
            with open(path) as fh:
                cfg = yaml.safe_load(fh)
        except FileNotFoundError:
            raise ValueError(f"config file not found: {path}") from None
        except yaml.YAMLError as exc:
            raise ValueError(f"config file {path} is not valid YAML: {str(exc).splitlines()[0]}") from None
        if isinstance(cfg, dict) and isinstance(cfg.get("model"), dict) and "class_path" in cfg["model"]:
            return True
    return False


def run_cli(args) -> None:
    """Run LightningCLI ``fit`` with ``args`` (a list of strings, e.g. ``["--config", "c.yaml"]``).

    A config whose ``model`` has a ``class_path`` (the Franka configs) runs LightningCLI in subclass
    mode for model and data; otherwise the model is BridgeFlowModule and the data
    PlannerDataModule. Raises ``ValueError`` (one line) for configuration errors.
    """
    from lightning.pytorch.cli import LightningCLI

    common = dict(args=["fit", *args], save_config_kwargs={"overwrite": True},
                  parser_kwargs={"exit_on_error": False})
    argv, sys.argv = sys.argv, sys.argv[:1]  # the arguments come from ``args`` only
    try:
        if _uses_class_paths(args):
            from lightning.pytorch import LightningDataModule, LightningModule

            LightningCLI(LightningModule, LightningDataModule, subclass_mode_model=True,
                         subclass_mode_data=True, **common)
        else:
            from bflightning.datamodule import PlannerDataModule
            from bflightning.module import BridgeFlowModule

            BridgeFlowCLI(BridgeFlowModule, PlannerDataModule, **common)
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
