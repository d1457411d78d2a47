"""``bf fit``: train a planner with LightningCLI -- the project's only training launcher.

Every argument is handed unchanged to LightningCLI's ``fit`` subcommand, so ``--config``,
``--print_config``, ``--trainer.*``, ``--model.*``, ``--data.*`` and ``--ckpt_path`` behave as for
any Lightning project; the one addition is ``--resume DIR``, which resumes from the newest
``last.ckpt`` under ``DIR`` (a run directory or its parent). The model is named by
``model.class_path`` (:class:`bflightning.training.FlowMatchingModule` or
:class:`bflightning.training.DiffusionModule`) and carries the task space
(``model.init_args.space``: planar or joint); the DataModule is always
:class:`bflightning.training.PlannerDataModule` and receives the model's space, so the robot,
its maps and the frame (``canonicalize``) are written once in a config.

``sys.argv`` is left as it is: Lightning's DDP launcher starts ranks 1.. by re-running it
(``bf fit ... --trainer.strategy ddp --trainer.devices 2``). Under ``torchrun`` every rank is
started by torchrun instead (docs/training.md). A configuration error (an unknown key, a bad
value, an unreadable ``--ckpt_path``, a log directory that cannot be written) is one line
``bf: error: ...``, exit status 2.
"""

from __future__ import annotations

import os
import re
import sys
import warnings
from pathlib import Path

import click

__all__ = ["fit", "run_cli", "resolve_resume"]


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip()
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    if not lines:
        return type(exc).__name__
    if any("Union subtypes" in ln for ln in lines):  # subclass mode: the errors are bullets
        key = re.match(r'Parser key "([^"]+)"', lines[0])
        errors = []
        for i, ln in enumerate(lines):
            if not ln.startswith("- ") or "NoneType" in ln:
                continue
            msg = ln[2:]
            if msg.startswith("Problem with given class_path") and i + 1 < len(lines):
                cls = re.search(r"'([^']+)'", msg)
                msg = f"{cls.group(1) if cls else 'class_path'}: {lines[i + 1]}"
            errors.append(msg)
        if errors:
            return ((f"{key.group(1)}: " if key else "") + "; ".join(errors))[:300]
    # jsonargparse: "Validation failed: Key "x" is not expected" / "Unrecognized arguments: ..."
    msg = lines[0]
    for ln in lines[1:]:
        if len(msg) > 160:
            break
        if (ln.lower().startswith(("key", "unrecognized", "does not", "expected", "problem"))
                or "not expected" in ln):
            msg = f"{msg} {ln}"
    return msg[:300]


def _option(args: list[str], name: str) -> tuple[str | None, list[str]]:
    """The value of ``--name V`` / ``--name=V`` in ``args`` (the last one) and ``args`` without
    it."""
    value, rest, i = None, [], 0
    while i < len(args):
        a = args[i]
        if a == name:
            if i + 1 >= len(args):
                raise ValueError(f"{name} needs a value")
            value, i = args[i + 1], i + 2
            continue
        if a.startswith(name + "="):
            value = a.split("=", 1)[1]
        else:
            rest.append(a)
        i += 1
    return value, rest


def resolve_resume(path) -> Path:
    """The checkpoint ``bf fit --resume PATH`` resumes from: ``PATH`` itself when it is a file,
    else the most recently written ``last.ckpt`` below the directory ``PATH``."""
    path = Path(path)
    if path.is_file():
        return path
    if not path.is_dir():
        raise ValueError(f"--resume {path}: no such file or directory")
    found = sorted(path.rglob("last.ckpt"), key=lambda p: p.stat().st_mtime)
    if not found:
        raise ValueError(f"--resume {path}: no last.ckpt below it (is it a bf fit run "
                         f"directory?)")
    return found[-1]


def check_checkpoint(path) -> None:
    """A one-line ValueError unless ``path`` is a readable Lightning checkpoint of ``bf fit``."""
    import torch  # noqa: PLC0415 - bf --help must not import torch

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"--ckpt_path {path}: no such file")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - unpickling errors of any kind -> one line
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ValueError(f"--ckpt_path {path} is not a readable checkpoint "
                         f"({type(exc).__name__}: {first[:120]})") from None
    need = ("state_dict", "hyper_parameters", "loops", "optimizer_states")
    if not isinstance(ckpt, dict) or any(k not in ckpt for k in need):
        raise ValueError(f"--ckpt_path {path} is not a training checkpoint of bf fit (a "
                         f"Lightning .ckpt with {', '.join(need)}); an exported planner file "
                         "cannot be resumed")


def _writable(folder: Path, what: str) -> None:
    probe = None
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".bf-write-test-{os.getpid()}"
        probe.write_bytes(b"")
    except OSError as exc:
        raise ValueError(f"{what} {folder} is not writable ({exc.strerror or exc})") from None
    finally:
        if probe is not None:
            probe.unlink(missing_ok=True)


def _cli_class():
    from lightning.pytorch.cli import LightningCLI  # noqa: PLC0415 - heavy, only for bf fit

    class BridgeFlowCLI(LightningCLI):
        """LightningCLI whose DataModule receives the model's task space, and which checks the
        trainer's settings and output locations before training starts."""

        def add_arguments_to_parser(self, parser):
            parser.link_arguments("model.space", "data.space", apply_on="instantiate")
            # one place for a run's files: the logger's directory follows default_root_dir
            parser.link_arguments("trainer.default_root_dir", "trainer.logger.init_args.save_dir",
                                  apply_on="parse")

        def before_fit(self):
            t = self.trainer
            if t.max_steps < -1 or t.max_steps == 0:
                raise ValueError(f"--trainer.max_steps must be a positive number of steps or -1 "
                                 f"(no limit), got {t.max_steps}")
            if t.is_global_zero:
                _writable(Path(t.default_root_dir), "--trainer.default_root_dir")
                if t.logger is not None and getattr(t.logger, "save_dir", None):
                    _writable(Path(t.logger.save_dir), "the logger's save_dir")

    return BridgeFlowCLI


SAVE_DIR = "--trainer.logger.init_args.save_dir"
ROOT_DIR = "--trainer.default_root_dir"


def _follow_root_dir(args: list[str]) -> list[str]:
    """The logger's ``save_dir`` is linked to ``--trainer.default_root_dir`` (so that
    ``--trainer.default_root_dir D`` puts the logs, ``last.ckpt`` and the planner file under
    ``D``). An explicit ``--trainer.logger.init_args.save_dir S`` is accepted when it names the
    same directory (the form older scripts use) or stands alone (it then sets
    ``default_root_dir``); naming another directory is a one-line error."""
    save_dir, rest = _option(args, SAVE_DIR)
    if save_dir is None:
        return args
    root, _ = _option(rest, ROOT_DIR)
    if root is None:
        return [*rest, ROOT_DIR, save_dir]
    if Path(root).resolve() != Path(save_dir).resolve():
        raise ValueError(f"{SAVE_DIR} {save_dir}: the logger's save_dir follows {ROOT_DIR} "
                         f"({root}); give {ROOT_DIR} alone")
    return rest


def run_cli(args):
    """Run LightningCLI ``fit`` with ``args`` (a list of strings, e.g. ``["--config", "c.yaml"]``).

    Returns the LightningCLI object (its ``trainer`` and ``model``), or None after ``--help`` /
    ``--print_config``. Raises ``ValueError`` (one line) for configuration errors.
    """
    from lightning.fabric.utilities.exceptions import (  # noqa: PLC0415 - heavy, only for bf fit
        MisconfigurationException,
    )

    from bflightning.training import PlannerDataModule, PlannerModule  # noqa: PLC0415 - torch

    warnings.filterwarnings("ignore", message="LightningCLI's args parameter is intended")
    args = list(args)
    args = _follow_root_dir(args)
    resume, args = _option(args, "--resume")
    if resume is not None:
        args += ["--ckpt_path", str(resolve_resume(resume))]
    ckpt, _ = _option(args, "--ckpt_path")
    if ckpt not in (None, "", "null", "None"):
        check_checkpoint(ckpt)
        # Lightning's own load of the resume point: tensors and plain types only, never code
        # (Trainer.fit(weights_only=...); left unset it unpickles with weights_only=False)
        only, _ = _option(args, "--weights_only")
        if only is None:
            args += ["--weights_only", "true"]
        elif only.lower() not in ("true", "1", "yes"):
            raise ValueError(f"--weights_only {only}: bf fit resumes with weights_only true "
                             "only (loading never executes code)")
    try:
        return _cli_class()(PlannerModule, PlannerDataModule, subclass_mode_model=True,
                     args=["fit", *args], save_config_kwargs={"overwrite": True},
                     parser_kwargs={"exit_on_error": False},
                     trainer_defaults={"use_distributed_sampler": False})
    except SystemExit as exc:  # --help / --print_config exit 0; argparse errors exit 2
        if exc.code not in (0, None):
            raise ValueError(f"bf fit: invalid arguments (exit {exc.code})") from None
        return None
    except MisconfigurationException as exc:
        raise ValueError(_one_line(exc)) from None
    except Exception as exc:
        if (type(exc).__name__ in ("ArgumentError", "NSKeyError")
                or "jsonargparse" in type(exc).__module__ or "Union subtypes" in str(exc)):
            raise ValueError(_one_line(exc)) from None
        raise


@click.command("fit", context_settings={"ignore_unknown_options": True, "allow_extra_args": True,
                                        "help_option_names": []})
@click.argument("args", nargs=-1, type=click.UNPROCESSED)
def fit(args):
    """Train a planner: every argument goes to LightningCLI ``fit`` unchanged (plus
    ``--resume DIR``: continue from the newest last.ckpt below DIR).

    Examples: ``bf fit --config configs/pointmass2d.yaml``,
    ``bf fit --config configs/pointmass2d.yaml --print_config``,
    ``bf fit --config configs/pointmass2d.yaml --trainer.max_steps 100``,
    ``bf fit --config configs/pointmass2d.yaml --resume runs/pointmass2d``,
    ``bf fit --config configs/pointmass2d-tiny.yaml --trainer.strategy ddp --trainer.devices 2``.

    ``--trainer.default_root_dir D`` puts everything the run writes under ``D`` (the logger's
    ``save_dir`` follows it); at the end the path of the exported planner file is printed.
    """
    sys.stdout.flush()
    cli = run_cli(list(args))
    if cli is None or not cli.trainer.is_global_zero:
        return
    from bflightning.training import ExportPlanner  # noqa: PLC0415 - torch, only for bf fit

    for cb in cli.trainer.callbacks:
        if isinstance(cb, ExportPlanner) and cb.path is not None:
            click.echo(f"planner file: {cb.path}")
