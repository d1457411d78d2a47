"""Entry point of the ``bf`` command.

Subcommands are registered by import path in ``COMMANDS`` and imported only when invoked, so
``bf --help`` stays fast and never imports torch or lightning.
"""

from __future__ import annotations

import importlib
import os
import re
import sys
from typing import NoReturn

import click

#: name -> "module:attribute" of a click command
COMMANDS: dict[str, str] = {
    "plan": "cli.commands.plan:plan",
    "check-equivariance": "cli.commands.check_equivariance:check_equivariance",
    "franka-render": "cli.commands.franka_render:franka_render",
    "franka-generate": "cli.commands.franka_generate:franka_generate",
    "franka-check": "cli.commands.franka_check:franka_check",
    "generate": "cli.commands.generate:generate",
    "show-scene": "cli.commands.show_scene:show_scene",
    "fit": "cli.commands.fit:fit",
    "evaluate": "cli.commands.evaluate:evaluate",
    "bench": "cli.commands.bench:bench",
    "benchmark": "cli.commands.benchmark:benchmark",
    "export": "cli.commands.export:export",
    "robot": "cli.commands.robot:robot",
}

#: one-line help shown by ``bf --help`` without importing the command modules
HELP: dict[str, str] = {
    "plan": "Plan one task on a scene and write candidates, a PNG and metrics.",
    "check-equivariance": "Measure SE(2) equivariance of a planner network (maps, velocities, "
                          "plans, torch vs bfref).",
    "franka-render": "PNG of a Panda trajectory (pybullet TinyRenderer): arm poses and "
                     "end-effector path.",
    "franka-generate": "Generate a Franka tabletop joint-space expert dataset (IK tasks, "
                       "OMPL experts).",
    "franka-check": "Confusion matrix of the arm's validity verdicts against pybullet's own "
                    "Panda model.",
    "generate": "Generate a PointMass2D expert dataset (scenes, tasks, OMPL trajectories).",
    "show-scene": "Draw a dataset scene with its tasks' expert trajectories as a PNG.",
    "fit": "Train a planner with LightningCLI (--config, --print_config, --trainer.*, "
           "--ckpt_path).",
    "evaluate": "Evaluate planner checkpoints on dataset tasks (SR, VR, intensity, ...).",
    "bench": "Latency of every method and step count, ratios to BridgeFlow at 2 steps.",
    "benchmark": "Plan a directory of MoveIt problems (BridgeFlow, expert); per-family table.",
    "export": "Export a 2D planner's guided field to ONNX (opset 17) with a manifest, for "
              "planning without torch.",
    "robot": "Robot descriptions from a URDF: fit the sphere model, sample the link pairs.",
}


class LazyGroup(click.Group):
    def list_commands(self, ctx):
        return sorted(set(COMMANDS) | set(super().list_commands(ctx)))

    def get_command(self, ctx, name):
        if name in COMMANDS:
            module, attr = COMMANDS[name].split(":")
            return getattr(importlib.import_module(module), attr)
        return super().get_command(ctx, name)

    def format_commands(self, ctx, formatter):
        rows = [(name, HELP.get(name, "")) for name in self.list_commands(ctx)]
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="bridgeflow")
def bf():
    """BridgeFlow: fast, strictly SE(2)-equivariant generative motion planning."""


#: ``np.float64(0.85)``, ``np.int64(3)``, ``np.True_``: NumPy scalar reprs inside a message
_NUMPY_REPR = re.compile(r"\bnp\.(?:float|int|uint|complex)\d*\(([^()]*)\)|\bnp\.(True|False)_")


def one_line(text: str) -> str:
    """``text`` as one line: whitespace runs (newlines included) become one space, NumPy scalar
    reprs become plain numbers (``np.float64(0.85)`` -> ``0.85``)."""
    text = _NUMPY_REPR.sub(lambda m: m.group(1) if m.group(1) is not None else m.group(2), text)
    return " ".join(text.split())


def describe(exc: BaseException) -> str:
    """The one-line message for an input error ``exc``: what is wrong and with which file or key.

    ``OSError`` gives ``PATH: reason`` (not its errno), ``UnicodeDecodeError`` says the input is
    not UTF-8 text, ``KeyError`` names the missing key, anything else is ``str(exc)``.
    """
    if isinstance(exc, UnicodeDecodeError):
        return f"input is not {exc.encoding} text (byte {exc.start}: {exc.reason})"
    if isinstance(exc, OSError) and (exc.filename is not None or exc.strerror):
        reason = exc.strerror or type(exc).__name__
        if exc.filename is None:
            return one_line(reason)
        names = os.fsdecode(exc.filename)
        if exc.filename2 is not None:
            names = f"{names} -> {os.fsdecode(exc.filename2)}"
        return one_line(f"{names}: {reason}")
    if isinstance(exc, KeyError):
        key = exc.args[0] if exc.args else None
        return one_line(f"missing key {key!r}" if key is not None else "missing key")
    text = str(exc).strip()
    return one_line(text) if text else type(exc).__name__


def usage_message(exc: click.UsageError) -> str:
    """A click usage error (unknown option, missing option, bad value) as one line that names the
    option and, when known, the command to ask for help."""
    msg = one_line(exc.format_message())
    ctx = exc.ctx
    if ctx is not None and ctx.command_path:
        msg = f"{msg} (see '{ctx.command_path} --help')"
    return msg


def fail(message: str, code: int = 2) -> NoReturn:
    """Print ``bf: error: MESSAGE`` (one line) to stderr and exit with ``code``."""
    click.echo(f"bf: error: {one_line(message)}", err=True)
    sys.exit(code)


#: exceptions that mean bad input (a user's file, option or value), never a bug
INPUT_ERRORS = (ValueError, OSError, KeyError)


def _from_stdout(exc: BaseException) -> bool:
    """Whether ``exc`` was raised writing or flushing standard output: by click's ``echo`` to
    stdout, or by :func:`main`'s final flush."""
    tb = exc.__traceback__
    while tb is not None:
        frame = tb.tb_frame
        if frame.f_code.co_name == "echo" and "click" in frame.f_code.co_filename:
            file = frame.f_locals.get("file")
            return (file is None or file is sys.stdout or file is sys.__stdout__) and \
                not frame.f_locals.get("err", False)
        if frame.f_code.co_name == "_flush_stdout":
            return True
        tb = tb.tb_next
    return False


def _flush_stdout() -> None:
    sys.stdout.flush()


def stdout_failure(exc: BaseException) -> str | None:
    """The message for an ``OSError`` raised by writing to standard output (a full device, a
    closed pipe), else None: the error names the stream, which has no file name of its own.
    Standard output is then pointed at ``os.devnull`` so that the interpreter's last flush does
    not print a second error."""
    if not isinstance(exc, OSError) or exc.filename is not None:
        return None
    if not _from_stdout(exc):
        return None
    reason = exc.strerror or type(exc).__name__
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass
    what = ("was closed (the program reading it ended)" if isinstance(exc, BrokenPipeError)
            else f"could not be written ({reason})")
    return f"standard output {what}: the printed result is lost; files written under --out, " \
           "if any, are complete"

#: how torch (and its allocators) word an allocation that failed: a RuntimeError, not MemoryError
_OOM_TEXT = ("out of memory", "can't allocate memory", "bad_alloc", "not enough memory")


def out_of_memory(exc: BaseException) -> str | None:
    """The one-line message for an allocation that failed (``MemoryError``, NumPy's
    ``_ArrayMemoryError``, torch's ``OutOfMemoryError`` or a ``RuntimeError`` from its CPU
    allocator), else None."""
    if isinstance(exc, MemoryError):
        detail = str(exc).strip()
    elif isinstance(exc, RuntimeError) and (
        type(exc).__name__ == "OutOfMemoryError"
        or any(t in str(exc).lower() for t in _OOM_TEXT)
    ):
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        detail = re.sub(r"^\[enforce fail at [^\]]*\]\s*", "", detail)
    else:
        return None
    detail = f" ({detail[:200]})" if detail else ""
    return (f"out of memory{detail}: use smaller sizes (--candidates, --waypoints, --tasks, "
            "...; docs/cli.md, 'Bounds') or free memory")


def main(argv=None):
    """Run ``bf``. Bad input is one line ``bf: error: ...`` on stderr with exit status 2:

    - click's usage errors (unknown option or command, missing option, bad value) with the
      option's name and value, and a pointer to ``--help``;
    - a ``ValueError`` from the library (its message), an ``OSError`` as ``PATH: reason``, a
      ``KeyError`` as the missing key (see :func:`describe`);
    - an allocation that failed (``MemoryError``, torch's out-of-memory ``RuntimeError``) as
      ``out of memory (...)`` (:func:`out_of_memory`).

    Ctrl-C is one line ``bf: error: interrupted ...`` with exit status 130.

    Any other exception is a bug and keeps its traceback.
    """
    try:
        try:
            rc = bf.main(args=argv, standalone_mode=False)
        except SystemExit as exc:
            # click answers a closed standard output (EPIPE) with a silent exit 1, after
            # wrapping sys.stdout to swallow the interpreter's last flush: name it instead
            if exc.code == 1 and type(sys.stdout).__name__.endswith("PacifyFlushWrapper"):
                fail("standard output was closed (the program reading it ended): the printed "
                     "result is lost; files written under --out, if any, are complete")
            raise
        _flush_stdout()  # a closed pipe or a full device is reported here, not at exit
        # with standalone_mode=False click returns ctx.exit(n)'s code instead of exiting
        if isinstance(rc, int) and rc:
            sys.exit(rc)
    except click.exceptions.NoArgsIsHelpError as exc:  # plain `bf`: the help, as click shows it
        exc.show()
        sys.exit(exc.exit_code)
    except click.exceptions.Abort as exc:  # click turns Ctrl-C (KeyboardInterrupt) into Abort
        cause = exc.__cause__ or exc.__context__
        if isinstance(cause, KeyboardInterrupt):  # the conventional 128 + SIGINT
            fail(str(cause) or "interrupted (Ctrl-C)", 130)
        click.echo("aborted", err=True)
        sys.exit(130)
    except KeyboardInterrupt as exc:  # Ctrl-C outside click's own handler
        fail(str(exc) or "interrupted (Ctrl-C)", 130)
    except click.UsageError as exc:
        fail(usage_message(exc), exc.exit_code)
    except click.ClickException as exc:
        fail(exc.format_message(), 2)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except INPUT_ERRORS as exc:
        fail(stdout_failure(exc) or describe(exc))
    except (MemoryError, RuntimeError) as exc:
        message = out_of_memory(exc)
        if message is None:
            raise
        fail(message)


if __name__ == "__main__":
    main()
