"""The learning-curve callback with its figure: the library's
:class:`~bflightning.evaluation.learning_curve.LearningCurveCallback` (CSV only) plus a PNG
redrawn after every point (:func:`cli.plotting.plot_learning_curve`).
``benchmarks/learning_curve.py`` adds it to ``bf fit`` as
``--trainer.callbacks+=cli.learning_curve.PlottedLearningCurve``."""

from __future__ import annotations

from pathlib import Path

from bflightning.evaluation.learning_curve import LearningCurveCallback
from cli.plotting import plot_learning_curve

__all__ = ["PlottedLearningCurve"]


class PlottedLearningCurve(LearningCurveCallback):
    """:class:`LearningCurveCallback` that redraws ``png`` after every point.

    Parameters
    ----------
    out : str, the CSV file
    png : str, optional; the PNG redrawn after every point; default None (none drawn)
    **kwargs : the other arguments of :class:`LearningCurveCallback`, unchanged (its checkpoint
        state is saved under the same name, so a run resumes whichever of the two records it)
    """

    def __init__(self, out: str, png: str | None = None, **kwargs):
        super().__init__(out, **kwargs)
        self.png = Path(png) if png else None

    def on_point(self, rows: list[dict]) -> None:
        if self.png is not None:
            plot_learning_curve(rows, self.png)
