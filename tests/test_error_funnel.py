"""The error funnel of cli/main.py: every input error is one line that names what is wrong
(issue 13, item 4: no more `bf: error: utf-8`, `bf: error: net`, `bf: error: 2`)."""

import errno

import click
import numpy as np
import pytest

from cli.main import describe, main, one_line


@pytest.mark.parametrize("exc, want", [
    (FileNotFoundError(errno.ENOENT, "No such file or directory", "data/x/shard-1.npz.tmp"),
     "data/x/shard-1.npz.tmp: No such file or directory"),
    (PermissionError(errno.EACCES, "Permission denied", "out/plan/plan.png"),
     "out/plan/plan.png: Permission denied"),
    (OSError(errno.EXDEV, "Invalid cross-device link", "a.tmp", None, "b"),
     "a.tmp -> b: Invalid cross-device link"),
    (KeyError("net"), "missing key 'net'"),
    (UnicodeDecodeError("utf-8", b"ab\xff", 2, 3, "invalid start byte"),
     "input is not utf-8 text (byte 2: invalid start byte)"),
    (ValueError(f"start equals goal {(np.float64(0.85), np.float64(0.8))}"),
     "start equals goal (0.85, 0.8)"),
    (ValueError("two\nlines"), "two lines"),
    (ValueError(), "ValueError"),
])
def test_describe_names_the_problem(exc, want):
    assert describe(exc) == want


def test_one_line_plain_numbers():
    assert one_line("got np.int64(3) and np.True_, np.float32(1.5)") == "got 3 and True, 1.5"


def _cmd(exc):
    @click.command("boom")
    def boom():
        raise exc

    return boom


@pytest.mark.parametrize("argv, want", [
    (["plan", "--nope"], "bf: error: No such option '--nope'"),
    (["plan", "--steps", "x"], "bf: error: Invalid value for '--steps'"),
    (["nosuch"], "bf: error: No such command 'nosuch'"),
])
def test_usage_errors_are_one_line(argv, want, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.startswith(want) and len(err.strip().splitlines()) == 1, err


def test_library_errors_are_one_line(monkeypatch, capsys):
    from cli import main as cli_main

    for exc, want in [(KeyError("shards"), "bf: error: missing key 'shards'"),
                      (FileNotFoundError(2, "No such file or directory", "m.json"),
                       "bf: error: m.json: No such file or directory")]:
        monkeypatch.setattr(cli_main.LazyGroup, "get_command",
                            lambda self, ctx, name, exc=exc: _cmd(exc))
        with pytest.raises(SystemExit) as e:
            main(["boom"])
        assert e.value.code == 2
        assert capsys.readouterr().err == want + "\n"
