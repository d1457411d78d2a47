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


def run_cli(args) -> None:
    """Run LightningCLI ``fit`` with ``args`` (a list of strings, e.g. ``["--config", "c.yaml"]``).

    Raises ``ValueError`` (one line) for configuration errors.
    """
    from lightning.pytorch.cli import ArgsType  # noqa: F401 - lightning present
    from bflightning.datamodule import PlannerDataModule
    from bflightning.module import BridgeFlowModule

    argv, sys.argv = sys.argv, sys.argv[:1]  # the arguments come from ``args`` only
    try:
        BridgeFlowCLI(BridgeFlowModule, PlannerDataModule, args=["fit", *args],
                      save_config_kwargs={"overwrite": True},
                      parser_kwargs={"exit_on_error": False})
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
