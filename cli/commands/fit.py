"""``bf fit``: train a planner with LightningCLI -- the project's only training launcher.

Every argument is handed unchanged to LightningCLI's ``fit`` subcommand, so ``--config``,
``--print_config``, ``--trainer.*``, ``--model.*``, ``--data.*`` and ``--ckpt_path`` behave as for
any Lightning project; the additions are ``--resume DIR``, which resumes from the newest
``last.ckpt`` under ``DIR`` (a run directory or its parent holding one run), and ``--finetune``
(with ``--ckpt_path`` or ``--resume``: the checkpoint's weights only, the config's everything
else). A resume continues the checkpoint's run: a config whose method, model settings or data
differ from the checkpoint's, or whose ``max_steps`` lies below its step, is refused before
LightningCLI replaces the ``model`` section by the checkpoint's hyper-parameters
(:func:`check_same_run`, docs/training.md "Resume"). The model is named by
``model.class_path`` (:class:`bflightning.training.FlowMatchingModule` or
:class:`bflightning.training.DiffusionModule`) and carries the task space
(``model.init_args.space``: planar or joint); the DataModule is always
:class:`bflightning.training.PlannerDataModule` and receives the model's space, so the robot,
its maps and the frame (``canonicalize``) are written once in a config.

``sys.argv`` is left as it is: Lightning's DDP launcher starts ranks 1.. by re-running it
(``bf fit ... --trainer.strategy ddp --trainer.devices 2``). Under ``torchrun`` every rank is
started by torchrun instead (docs/training.md). A configuration error (an unknown key, a bad
value, an unreadable ``--ckpt_path``, a log directory that cannot be written) is one line
``bf: error: ...``, exit status 2; so is a full disk during training (:func:`disk_full_message`,
naming the last good ``last.ckpt``). Ctrl-C is one line with exit status 130 (Lightning itself
exits 1 after its graceful shutdown).
"""

from __future__ import annotations

import errno
import importlib
import os
import re
import sys
import warnings
from pathlib import Path

import click
import yaml

from bflightning.scenes.config import DuplicateKeyError, load_yaml_data
from cli.options import check_regular_file

__all__ = ["check_same_run", "disk_full_message", "fit", "run_cli", "resolve_resume"]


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


#: largest ``--config`` file read by ``bf fit`` (bytes); the shipped ones are under 4 KiB
MAX_FIT_CONFIG_BYTES = 1 << 20


def _check_config_files(args: list[str]) -> None:
    """Refuse a ``--config`` that names a FIFO, device or directory (jsonargparse would block
    on a FIFO), a file over :data:`MAX_FIT_CONFIG_BYTES`, or one that writes a key twice in one
    mapping (YAML keeps the last one silently, so the config would not say what runs); a value
    that is no path is left to jsonargparse (it also takes inline YAML), and so are YAML syntax
    errors (it names them)."""
    for i, a in enumerate(args):
        value = args[i + 1] if a == "--config" and i + 1 < len(args) else (
            a.split("=", 1)[1] if a.startswith("--config=") else None)
        if value is not None and os.path.exists(value):
            check_regular_file(value, "--config", MAX_FIT_CONFIG_BYTES)
            try:
                load_yaml_data(Path(value).read_text(encoding="utf-8", errors="replace"))
            except DuplicateKeyError as exc:
                raise ValueError(f"--config {value}: {exc}") from None
            except yaml.YAMLError:
                pass


def _run_root(last: Path) -> Path:
    """The run a ``last.ckpt`` belongs to: its log directory without Lightning's
    ``[NAME/]version_N`` levels (a resumed run logs into a new version of the same run)."""
    log = last.parent.parent  # <log dir>/checkpoints/last.ckpt
    if re.fullmatch(r"version_\d+", log.name):
        log = log.parent  # <save dir>/<NAME>/version_N
        if not (log / "config.yaml").exists() and (log.parent / "config.yaml").exists():
            log = log.parent
    return log


def resolve_resume(path) -> Path:
    """The checkpoint ``bf fit --resume PATH`` resumes from: ``PATH`` itself when it is a file,
    else the most recently written ``last.ckpt`` below the directory ``PATH``, which must hold
    one run (the versions of a run count as one; two runs are refused: name one)."""
    path = Path(path)
    if path.is_file():
        return path
    if not path.is_dir():
        raise ValueError(f"--resume {path}: no such file or directory")
    found = list(path.rglob("last.ckpt"))
    if not found:
        raise ValueError(f"--resume {path}: no last.ckpt below it (is it a bf fit run "
                         f"directory?)")
    runs = sorted({str(_run_root(p)) for p in found})
    if len(runs) > 1:
        shown = ", ".join(runs[:3]) + (f" and {len(runs) - 3} more" if len(runs) > 3 else "")
        raise ValueError(f"--resume {path} holds {len(runs)} runs ({shown}): name the run "
                         "directory to continue")
    # the newest by the step recorded when it was written (a file rewritten, copied or
    # touched later keeps its step), checked against its record; unrecorded ones by mtime
    return max(found, key=lambda p: (_recorded_step(p), p.stat().st_mtime))


def _recorded_step(path: Path) -> int:
    from bflightning.training.callbacks import checkpoint_step  # noqa: PLC0415 - lightning

    try:
        step = checkpoint_step(path)
    except ValueError as exc:
        raise ValueError(f"--resume: {exc}") from None
    return -1 if step is None else step


def check_checkpoint(path) -> dict:
    """The checkpoint ``path`` (a dict of tensors and plain types); a one-line ValueError unless
    it is a readable Lightning checkpoint of ``bf fit``."""
    import torch  # noqa: PLC0415 - bf --help must not import torch

    from bflightning.planners.checkpoint import MAX_CHECKPOINT_BYTES  # noqa: PLC0415 - as torch
    from bflightning.training.callbacks import checkpoint_step  # noqa: PLC0415 - as torch

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"--ckpt_path {path}: no such file")
    check_regular_file(path, "--ckpt_path", MAX_CHECKPOINT_BYTES)
    try:
        checkpoint_step(path)  # the record written beside it, when there is one
    except ValueError as exc:
        raise ValueError(f"--ckpt_path {exc}") from None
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
    return ckpt


#: model hyper-parameters a resume may differ in: ``init_from`` only starts a run's weights (a
#: resumed run takes its weights from the checkpoint)
RESUME_FREE = {"init_from"}


def _plain(value):
    """Config values as plain comparable types: Namespaces as dicts, tuples as lists, a
    class_path as the object it names (``bflightning.training.PlanarSpace`` is
    ``bflightning.training.spaces.PlanarSpace``)."""
    if hasattr(value, "as_dict"):
        value = value.as_dict()
    if isinstance(value, dict):
        return {k: (_resolve(v) if k == "class_path" else _plain(v)) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _resolve(class_path):
    module, _, name = str(class_path).rpartition(".")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError, ValueError):
        return str(class_path)


def _first_difference(mine, theirs, where: str):
    """``(key, mine, theirs)`` of the first setting of ``mine`` that ``theirs`` holds with
    another value (keys ``theirs`` lacks are settings newer than the checkpoint: skipped)."""
    if isinstance(mine, dict) and isinstance(theirs, dict):
        for k, v in mine.items():
            if k in theirs and k not in RESUME_FREE:
                found = _first_difference(v, theirs[k], f"{where}.{k}")
                if found:
                    return found
        return None
    if isinstance(mine, dict) != isinstance(theirs, dict):
        return where, mine, theirs
    return None if mine == theirs else (where, mine, theirs)


def _shown(v) -> str:
    if isinstance(v, type):
        return f"{v.__module__}.{v.__qualname__}"
    return repr(v)


def check_same_run(config, ckpt: dict, path) -> None:
    """A resume continues the checkpoint's run: a one-line ValueError naming the first setting of
    the parsed ``config`` (a LightningCLI ``fit`` Namespace) whose method (``model.class_path``),
    network, task space, training settings or data differ from ``ckpt``'s, or whose
    ``trainer.max_steps`` lies below the checkpoint's step."""
    hp = dict(ckpt.get("hyper_parameters") or {})
    hp.pop("_instantiator", None)
    theirs = {"class_path": _resolve(hp.pop("_class_path", None)), "init_args": _plain(hp)}
    found = _first_difference(_plain(config.model), theirs, "model")
    data = (ckpt.get("PlannerDataModule") or {}).get("data")
    if not found and isinstance(data, dict):  # checkpoints of older bf fit lack it
        from bflightning.training.data import data_identity  # noqa: PLC0415 - torch

        d = config.data
        mine = data_identity(d.path, d.tasks_per_batch, d.trajectories_per_task,
                             d.batches_per_epoch, d.seed)
        found = _first_difference(mine, data, "data")
        if found and found[0] == "data.path":
            found = ("data.path", str(d.path), "another dataset (its manifest.json differs)")
    if found:
        key, mine_v, their_v = found
        their_s = their_v if key == "data.path" else _shown(their_v)
        raise ValueError(f"{key} is {_shown(mine_v)} here but {their_s} in the checkpoint "
                         f"{path}: a resume continues that run unchanged (add --finetune to "
                         f"train this config from its weights)")
    step, max_steps = int(ckpt.get("global_step", 0)), config.trainer.max_steps
    if max_steps is not None and max_steps != -1 and max_steps < step:
        raise ValueError(f"--trainer.max_steps {max_steps} is below step {step} of the checkpoint "
                         f"{path}: a resume cannot go back (use an earlier checkpoint, or "
                         f"--finetune to start a new run from its weights)")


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

        #: (path, checkpoint) of --ckpt_path / --resume, set by run_cli
        resume_from: tuple | None = None
        #: (path, checkpoint) of --finetune
        finetune_from: tuple | None = None
        #: the Trainer once fit starts (run_cli reports an interrupt or a full disk with it)
        fitting = None
        #: (the run's log directory, the set of it and its parents that existed before fit)
        run_dirs = None

        def add_arguments_to_parser(self, parser):
            parser.link_arguments("model.space", "data.space", apply_on="instantiate")
            # one place for a run's files: the logger's directory follows default_root_dir
            parser.link_arguments("trainer.default_root_dir", "trainer.logger.init_args.save_dir",
                                  apply_on="parse")

        def parse_arguments(self, parser, args):
            # Lightning replaces the parsed `model` section by the checkpoint's hyper-parameters
            # right after this (LightningCLI._parse_ckpt_path): compare before it can
            super().parse_arguments(parser, args)
            if self.resume_from is not None:
                check_same_run(self.config["fit"], self.resume_from[1], self.resume_from[0])

        def _load_finetune_weights(self):
            import torch  # noqa: PLC0415 - bf --help must not import torch

            path, ckpt = self.finetune_from
            state = ckpt["state_dict"]
            mine = self.model.state_dict()
            bad = next((k for k in mine if k not in state or state[k].shape != mine[k].shape),
                       None) or next((k for k in state if k not in mine), None)
            if bad is not None:
                theirs = tuple(state[bad].shape) if bad in state else "absent"
                here = tuple(mine[bad].shape) if bad in mine else "absent"
                raise ValueError(f"--finetune {path}: its weights do not fit this config's "
                                 f"network ({bad}: {theirs} in the checkpoint, {here} here)")
            with torch.no_grad():
                self.model.load_state_dict(state, strict=True)
            if self.trainer.is_global_zero:
                hp = ckpt.get("hyper_parameters") or {}
                click.echo(f"bf fit: fine-tuning from {path} (a {hp.get('_class_path', '?')} at "
                           f"step {ckpt.get('global_step', '?')}): its weights only; method, "
                           "settings, data and optimiser from this config, from step 0",
                           err=True)

        def before_fit(self):
            # the directories of this run that already exist (an error before any file is
            # written removes the empty ones the run made, and only those)
            try:
                where = Path(self.trainer.log_dir or self.trainer.default_root_dir).absolute()
            except Exception:  # noqa: BLE001 - no log directory to clean up then
                where = None
            if where is not None:
                type(self).run_dirs = (where, {p for p in (where, *where.parents)
                                               if p.exists()})
            self.trainer.callbacks.append(_release_logs_callback())
            self._check_trainer()
            if self.finetune_from is not None:
                self._load_finetune_weights()
            if self.resume_from is not None and self.trainer.is_global_zero:
                # a write killed in the run resumed left .last.ckpt.partial beside it; remove
                # that one file by its exact name (the run's own clean-up looks in its new log
                # directory only)
                stale = Path(self.resume_from[0])
                stale.with_name(f".{stale.name}.partial").unlink(missing_ok=True)
            type(self).fitting = self.trainer

        def _check_trainer(self):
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
    _check_config_files(args)
    finetune = "--finetune" in args
    args = [a for a in args if a != "--finetune"]
    args = _follow_root_dir(args)
    resume, args = _option(args, "--resume")
    if resume is not None:
        args += ["--ckpt_path", str(resolve_resume(resume))]
    ckpt, rest = _option(args, "--ckpt_path")
    cls = _cli_class()
    if finetune:
        if ckpt in (None, "", "null", "None"):
            raise ValueError("--finetune needs the checkpoint to start from: --ckpt_path FILE or "
                             "--resume DIR")
        if any(a.startswith(("--model.init_args.init_from", "--model.init_from")) for a in rest):
            raise ValueError("--finetune and --model.init_args.init_from both name initial "
                             "weights: give one")
        cls.finetune_from = (ckpt, check_checkpoint(ckpt))
        args = rest  # the weights only: Lightning neither restores the run nor reads its hparams
    elif ckpt not in (None, "", "null", "None"):
        cls.resume_from = (ckpt, check_checkpoint(ckpt))
        # Lightning's own load of the resume point: tensors and plain types only, never code
        # (Trainer.fit(weights_only=...); left unset it unpickles with weights_only=False)
        only, _ = _option(args, "--weights_only")
        if only is None:
            args += ["--weights_only", "true"]
        elif only.lower() not in ("true", "1", "yes"):
            raise ValueError(f"--weights_only {only}: bf fit resumes with weights_only true "
                             "only (loading never executes code)")
    held = _HeldLogs()
    try:
        with held:
            return _launch(cls, args, MisconfigurationException, PlannerModule,
                           PlannerDataModule)
    except BaseException:
        _remove_empty_run_dirs(cls.run_dirs)
        raise


def _launch(cls, args, MisconfigurationException, PlannerModule, PlannerDataModule):
    """The LightningCLI run of :func:`run_cli`, its failures as one-line errors."""
    try:
        return cls(PlannerModule, PlannerDataModule, subclass_mode_model=True,
                   args=["fit", *args], save_config_kwargs={"overwrite": True},
                   parser_kwargs={"exit_on_error": False},
                   trainer_defaults={"use_distributed_sampler": False})
    except SystemExit as exc:  # --help / --print_config exit 0; argparse errors exit 2
        if cls.fitting is not None and cls.fitting.interrupted:  # Lightning's exit(1) on Ctrl-C
            raise KeyboardInterrupt(f"bf fit interrupted (Ctrl-C){_resume_hint(cls.fitting)}") \
                from None
        if exc.code not in (0, None):
            raise ValueError(f"bf fit: invalid arguments (exit {exc.code})") from None
        return None
    except (OSError, RuntimeError) as exc:
        message = disk_full_message(exc, cls.fitting)
        if message is None:
            raise
        raise ValueError(message) from None
    except MisconfigurationException as exc:
        raise ValueError(_one_line(exc)) from None
    except Exception as exc:
        if (type(exc).__name__ in ("ArgumentError", "NSKeyError")
                or "jsonargparse" in type(exc).__module__ or "Union subtypes" in str(exc)):
            raise ValueError(_one_line(exc)) from None
        raise


#: Lightning's own log lines that are advertisements, never shown
_ADVERTISEMENTS = ("litlogger",)
_LIGHTNING_LOGGERS = ("lightning.pytorch", "lightning.fabric")


class _HeldLogs:
    """Lightning's log lines (``GPU available: ...``) held back while a run is set up: released
    to Lightning's own handlers when fit starts (:class:`_ReleaseLogs`), dropped when the run
    fails before, so an error is the one line on stderr."""

    current = None

    def __init__(self):
        import logging  # noqa: PLC0415 - standard library, only for bf fit

        self._logging = logging
        self.records: list = []
        self.released = False
        self._saved: dict = {}

    def emit(self, record) -> None:
        if any(a in str(record.getMessage()) for a in _ADVERTISEMENTS):
            return
        if self.released:
            for h in self._saved.get(record.name.split(".utilities")[0], ()):
                h.handle(record)
        else:
            self.records.append(record)

    def release(self) -> None:
        if self.released:
            return
        self.released = True
        for rec in self.records:
            for name, handlers in self._saved.items():
                if rec.name == name or rec.name.startswith(name + "."):
                    for h in handlers:
                        h.handle(rec)
        self.records.clear()
        self._restore()

    def _restore(self) -> None:
        for name, handlers in self._saved.items():
            logger = self._logging.getLogger(name)
            logger.handlers = list(handlers)
        self._saved = {}

    def __enter__(self):
        outer = self

        class _Handler(self._logging.Handler):
            def emit(self, record):
                outer.emit(record)

        for name in _LIGHTNING_LOGGERS:
            logger = self._logging.getLogger(name)
            self._saved[name] = list(logger.handlers)
            logger.handlers = [_Handler()]
        type(self).current = self
        return self

    def __exit__(self, *exc):
        self.records.clear()
        self._restore()
        type(self).current = None
        return False


def _release_logs_callback():
    from lightning.pytorch import Callback  # noqa: PLC0415 - heavy, only for bf fit

    class _Release(Callback):
        def on_fit_start(self, trainer, pl_module) -> None:
            if _HeldLogs.current is not None:
                _HeldLogs.current.release()

    return _Release()


def _remove_empty_run_dirs(run_dirs) -> None:
    """After a failed run: remove the run's log directory and the parents it created, while they
    hold no file (so no work is ever removed)."""
    if not run_dirs:
        return
    where, existed = run_dirs
    for p in (where, *where.parents):
        if p in existed or not p.is_dir():
            break
        if any(q.is_file() or q.is_symlink() for q in p.rglob("*")):
            break
        for q in sorted(p.rglob("*"), key=lambda q: len(q.parts), reverse=True):
            q.rmdir()
        p.rmdir()


def _last_checkpoint(trainer) -> Path | None:
    """The run's last good ``last.ckpt`` (:class:`bflightning.training.LastCheckpoint`), if
    one was written."""
    if trainer is None:
        return None
    for cb in trainer.callbacks:
        path = getattr(cb, "path", None)
        if callable(path) and type(cb).__name__ == "LastCheckpoint":
            try:
                last = Path(path(trainer))
            except Exception:  # noqa: BLE001 - a hint only; the trainer may be torn down
                return None
            return last if last.is_file() else None
    return None


def _resume_hint(trainer) -> str:
    last = _last_checkpoint(trainer)
    return f"; the last checkpoint {last} is kept: resume with --ckpt_path {last}" if last else ""


#: errno values of a full disk or quota
_FULL = (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC))


def disk_full_message(exc: BaseException, trainer=None) -> str | None:
    """One line for a write that failed because the disk is full (``OSError`` ENOSPC/EDQUOT,
    or torch's ``RuntimeError`` from its zip writer: ``... file write failed``), naming the last
    good checkpoint (writes are atomic: a failed one leaves the previous file); None for any
    other error."""
    if isinstance(exc, OSError):
        if exc.errno not in _FULL:
            return None
        where = f" writing {exc.filename}" if exc.filename else ""
    elif isinstance(exc, RuntimeError):
        text = str(exc)
        if not ("write failed" in text or "No space left" in text or "unexpected pos" in text):
            return None
        where = ""
    else:
        return None
    return f"bf fit: the disk is full (no space left{where}){_resume_hint(trainer)}"


@click.command("fit", context_settings={"ignore_unknown_options": True, "allow_extra_args": True,
                                        "help_option_names": []})
@click.argument("args", nargs=-1, type=click.UNPROCESSED)
def fit(args):
    """Train a planner: every argument goes to LightningCLI ``fit`` unchanged (plus
    ``--resume DIR``: continue the run in DIR from its newest last.ckpt; ``--finetune``: with
    --ckpt_path or --resume, start a new run of this config from the checkpoint's weights).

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
