"""A long step of ``bf plan`` shows a heartbeat on stderr; a short one prints nothing
(issue 34, item 10: ``--candidates 1000 --steps 1000`` ran for minutes without a word)."""

from __future__ import annotations

import time

from cli.progress import LONG_WORK, stage


def test_a_long_stage_shows_its_label_and_a_short_one_nothing(capsys):
    with stage("bf plan: sampling", LONG_WORK - 1):
        time.sleep(0.01)
    assert capsys.readouterr().err == ""
    with stage("bf plan: sampling 1000 candidates (1000 steps)", LONG_WORK):
        time.sleep(0.6)  # at least one beat (every 0.5 s)
    err = capsys.readouterr().err
    assert "bf plan: sampling 1000 candidates (1000 steps): 00:0" in err
