"""``bf franka-render``: a TinyRenderer PNG, and one-line errors for bad trajectories."""

import numpy as np
import pytest

from bflightning.franka.render import render_trajectory, straight_line
from cli.main import main

READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


def test_render_draws_the_arm():
    q = straight_line(READY, READY + np.array([1.0, 0, 0, 0, 0, 0, 0]), 8)
    np.testing.assert_array_equal(q[0], READY)
    np.testing.assert_array_equal(q[-1], READY + np.array([1.0, 0, 0, 0, 0, 0, 0]))
    img = render_trajectory(q, None, poses=2, width=96, height=72)
    assert img.shape == (72, 96, 3) and img.dtype == np.uint8
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 20  # not a blank frame


def test_cli_writes_a_png(tmp_path):
    traj = tmp_path / "t.npz"
    np.savez(traj, q=straight_line(READY, READY * 0.5, 5))
    out = tmp_path / "r.png"
    main(
        [
            "franka-render",
            "--traj",
            str(traj),
            "--width",
            "64",
            "--height",
            "48",
            "--poses",
            "2",
            "--out",
            str(out),
        ]
    )
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "q, message",
    [
        (np.zeros((4, 6)), "7 Panda joints"),
        (np.tile(np.array([0, 0, 0, 1.0, 0, 1, 0]), (4, 1)), "joint 4 = 1.0000 rad is outside"),
    ],
)
def test_cli_bad_trajectories_exit_2_with_one_line(tmp_path, capsys, q, message):
    traj = tmp_path / "bad.npz"
    np.savez(traj, q=q)
    with pytest.raises(SystemExit) as exc:
        main(["franka-render", "--traj", str(traj), "--out", str(tmp_path / "x.png")])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err


def test_cli_without_a_trajectory_renders_an_ik_line(tmp_path):
    out = tmp_path / "ik.png"
    main(
        [
            "franka-render",
            "--start-region",
            "B",
            "--goal-region",
            "D",
            "--width",
            "48",
            "--height",
            "32",
            "--poses",
            "1",
            "--out",
            str(out),
        ]
    )
    assert out.stat().st_size > 100
