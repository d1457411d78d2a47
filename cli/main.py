"""Entry point of the ``bf`` command.

Subcommands are registered by import path in ``COMMANDS`` and imported only when invoked, so
``bf --help`` stays fast and never imports torch or lightning.
"""

from __future__ import annotations

import importlib
import sys

import click

#: name -> "module:attribute" of a click command
COMMANDS: dict[str, str] = {
    "plan": "cli.commands.plan:plan",
    "check-equivariance": "cli.commands.check_equivariance:check_equivariance",
    "franka-render": "cli.commands.franka_render:franka_render",
    "franka-generate": "cli.commands.franka_generate:franka_generate",
    "generate": "cli.commands.generate:generate",
    "show-scene": "cli.commands.show_scene:show_scene",
    "fit": "cli.commands.fit:fit",
    "evaluate": "cli.commands.evaluate:evaluate",
    "bench": "cli.commands.bench:bench",
}

#: one-line help shown by ``bf --help`` without importing the command modules
HELP: dict[str, str] = {
    "plan": "Plan one task on a scene and write candidates, a PNG and metrics.",
    "check-equivariance": "Measure SE(2) equivariance of a planner network (maps, velocities, plans, torch vs bfref).",
    "franka-render": "PNG of a Panda trajectory (pybullet TinyRenderer): arm poses and end-effector path.",
    "franka-generate": "Generate a Franka tabletop joint-space expert dataset (IK tasks, OMPL experts).",
    "generate": "Generate a PointMass2D expert dataset (scenes, tasks, OMPL trajectories).",
    "show-scene": "Draw a dataset scene with its tasks' expert trajectories as a PNG.",
    "fit": "Train a planner with LightningCLI (--config, --print_config, --trainer.*, --ckpt_path).",
    "evaluate": "Evaluate planner checkpoints on dataset tasks (SR, VR, intensity, ...).",
    "bench": "Latency of every method and step count, ratios to BridgeFlow at 2 steps.",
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


def main(argv=None):
    """Run ``bf``; a ``ValueError`` from the library becomes a one-line error, exit status 2."""
    try:
        rc = bf.main(args=argv, standalone_mode=False)
        # with standalone_mode=False click returns ctx.exit(n)'s code instead of exiting
        if isinstance(rc, int) and rc:
            sys.exit(rc)
    except click.exceptions.Abort:
        click.echo("aborted", err=True)
        sys.exit(130)
    except click.ClickException as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except (ValueError, FileNotFoundError, KeyError) as exc:
        msg = exc.args[0] if exc.args else type(exc).__name__
        click.echo(f"bf: error: {msg}", err=True)
        sys.exit(2)


if __name__ == "__main__":
    main()
