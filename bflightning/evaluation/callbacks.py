"""The callbacks that run evaluation during training (evaluation may import training's
modules' planners; training never imports evaluation, so these live here).

:class:`EquivarianceCheckCallback` runs
:func:`bflightning.evaluation.equivariance.check_equivariance` on the module's planner network at
the end of validation and logs every max error. The learning-curve instrument is
:class:`bflightning.evaluation.learning_curve.LearningCurveCallback`; the planning-metrics
callback, which only scores plans, is :class:`bflightning.training.PlanningMetricsCallback`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from lightning.pytorch.callbacks import Callback

from bflightning.evaluation.equivariance import as_planner, check_equivariance
from bflightning.scenes.planar.scenes import bundled_scenes
from bfref.scene import Scene2D

__all__ = ["EquivarianceCheckCallback"]


def _load_scenes(scenes) -> list[Scene2D]:
    if scenes is None:
        return bundled_scenes()
    if isinstance(scenes, str | Path | Scene2D):
        scenes = [scenes]
    out = []
    for s in scenes:
        if isinstance(s, Scene2D):
            out.append(s)
        elif Path(s).is_dir():
            out.extend(Scene2D.load(p) for p in sorted(Path(s).glob("*.json")))
        else:
            out.append(Scene2D.load(s))
    if not out:
        raise ValueError("EquivarianceCheckCallback has no scenes to check on")
    return out


class EquivarianceCheckCallback(Callback):
    """Check SE(2) equivariance of the planner network at the end of validation.

    Logs ``equivariance/<check>/<dtype>`` (max errors) and ``equivariance/passed`` (1.0 or 0.0).
    The planner is ``pl_module.planner()`` (the EMA weights when the module has them; else the
    bare ``pl_module.planner_net`` or ``pl_module.net``); its network is deep-copied, never
    modified. Skipped during Lightning's
    sanity check.

    Parameters
    ----------
    scenes : sequence of Scene2D, scene JSON paths or folders, optional; default the scenes
        shipped with the package (:func:`bflightning.scenes.planar.scenes.bundled_scenes`)
    transforms, candidates, steps, omega, reference_tasks : see
        :func:`bflightning.evaluation.equivariance.check_equivariance` (defaults kept small: a few
        seconds)
    dtypes : network dtypes to check, default ("float64", "float32")
    every_n_epochs : int, run on every n-th validation epoch (default 1)
    raise_on_failure : bool, default False; raise ``ValueError`` naming the failed checks
    seed : int, seeds tasks, transforms and noise (a local generator)
    """

    def __init__(
        self,
        scenes: Sequence | None = None,
        *,
        transforms: int = 2,
        candidates: int = 2,
        steps: int = 2,
        omega: float = 2.0,
        reference_tasks: int = 1,
        dtypes: Sequence[str] = ("float64", "float32"),
        every_n_epochs: int = 1,
        raise_on_failure: bool = False,
        seed: int = 0,
    ):
        super().__init__()
        if every_n_epochs < 1:
            raise ValueError(f"every_n_epochs must be >= 1, got {every_n_epochs}")
        self.scenes = _load_scenes(scenes)
        self.kwargs = dict(
            transforms=transforms,
            candidates=candidates,
            steps=steps,
            omega=omega,
            reference_tasks=reference_tasks,
            dtypes=tuple(dtypes),
            seed=seed,
        )
        self.every_n_epochs = int(every_n_epochs)
        self.raise_on_failure = bool(raise_on_failure)
        self.last_report = None

    @staticmethod
    def _planner(pl_module):
        """The module's planner (``pl_module.planner()``); a diffusion planner's network, or a
        module without ``planner()``, is checked as a bare field (:func:`as_planner`)."""
        if hasattr(pl_module, "planner"):
            planner = pl_module.planner()
            if planner.method == "flow":
                return planner
            return as_planner(planner.net, channels=planner.space.map_channels)
        net = getattr(pl_module, "planner_net", None)
        if net is None:
            net = getattr(pl_module, "net", None)
        if net is None or not hasattr(net, "field"):
            raise ValueError(
                "EquivarianceCheckCallback needs pl_module.planner(), pl_module.planner_net or "
                "pl_module.net with a field(x_canon, t, goal_distance, map_canon, null_mask) method"
            )
        hp = getattr(pl_module, "hparams", {}) or {}
        return as_planner(net, channels=hp.get("map_channels") or None)

    def on_validation_epoch_end(self, trainer, pl_module):
        if trainer.sanity_checking or trainer.current_epoch % self.every_n_epochs:
            return
        report = check_equivariance(self._planner(pl_module), self.scenes, **self.kwargs)
        self.last_report = report
        for c in report.checks:
            pl_module.log(f"equivariance/{c.name}/{c.dtype}", c.max_error, rank_zero_only=True)
        pl_module.log("equivariance/passed", float(report.passed), rank_zero_only=True)
        if self.raise_on_failure and not report.passed:
            failed = ", ".join(
                f"{c.name} ({c.dtype}) {c.max_error:.3g} > {c.tolerance:.3g}" for c in report.failed
            )
            raise ValueError(f"SE(2) equivariance check failed: {failed}")
