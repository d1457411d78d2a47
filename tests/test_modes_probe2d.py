"""benchmarks/modes_probe2d.py: the projection keeps the endpoints and every trajectory already
in the modes; the prior's rest is what the modes leave of a smooth-prior sample; the probe runs
end to end on the tiny fixture."""

import importlib.util
from pathlib import Path

import numpy as np

from bflightning.nets.blocks import sine_projection
from bfref.prior import bridge_from_noise, bridge_noise_factor

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("modes_probe2d",
                                               ROOT / "benchmarks" / "modes_probe2d.py")
probe = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(probe)


def _line(start, goal, N):
    gamma = np.linspace(0.0, 1.0, N)[:, None]
    return (1.0 - gamma) * start + gamma * goal


def test_projection_keeps_endpoints_and_trajectories_in_the_modes():
    rng = np.random.default_rng(0)
    N, M = 64, 8
    start, goal = np.array([-0.7, 0.2]), np.array([0.6, -0.4])
    gamma = np.linspace(0.0, 1.0, N)
    modes = np.sin(np.pi * gamma[:, None] * np.arange(1, M + 1)[None])  # (N, M)
    x = _line(start, goal, N)[None] + np.einsum("nm,kmd->knd", modes, rng.normal(size=(3, M, 2)))
    P = sine_projection(N, M).numpy()
    np.testing.assert_allclose(probe.project(x, start, goal, P), x, atol=1e-12)
    y = probe.project(x + rng.normal(size=x.shape), start, goal, P)
    # the endpoints up to the projection's round-off (its end rows are zero to ~1e-16)
    np.testing.assert_allclose(y[:, 0], np.broadcast_to(start, y[:, 0].shape), atol=1e-12)
    np.testing.assert_allclose(y[:, -1], np.broadcast_to(goal, y[:, -1].shape), atol=1e-12)


def test_prior_rest_is_the_part_of_a_prior_sample_outside_the_modes():
    N, M, sigma, length = 64, 12, 0.5, 0.2
    eps = np.random.default_rng(1).normal(size=(5, N, 2))
    start, goal = np.zeros(2), np.array([1.0, 0.0])
    x0 = np.stack([bridge_from_noise(start, goal, e, sigma, "smooth", length) for e in eps])
    P = sine_projection(N, M).numpy()
    F = bridge_noise_factor(N, "smooth", length)
    rest = probe.prior_rest(eps, P, F, sigma)
    np.testing.assert_allclose(probe.project(x0, start, goal, P) + rest, x0, atol=1e-12)


def test_the_probe_runs_on_the_tiny_fixture(capsys):
    probe.main(["--checkpoint", str(ROOT / "fixtures" / "checkpoints" / "pointmass2d-long.pt"),
                "--data", str(ROOT / "fixtures" / "data" / "pointmass2d-tiny"), "--tasks", "1",
                "--candidates", "4", "--steps", "1", "--modes", "8", "--splits", "train"])
    out = capsys.readouterr().out
    assert "| projected, M = 8 |" in out and "| M = 8 + prior rest |" in out
    assert out.count("| raw | 100.0% |") == 1  # the experts, raw
