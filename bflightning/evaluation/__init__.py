"""Evaluation of trained planners: the PointMass2D benchmark (the paper's Tables I and II), the
arm's table, latency, equivariance checks and the learning curve.

One module per concern:

- :mod:`~bflightning.evaluation.tasks`: the task splits and their seeded noise;
- :mod:`~bflightning.evaluation.stats`: bootstrap intervals and the order of candidates;
- :mod:`~bflightning.evaluation.rows`: :func:`evaluate_planner`, the one entry point that
  scores a planner of either robot (dispatched on ``planner.space.kind``), and the 2D rows
  (planning every task and aggregating the table rows);
- :mod:`~bflightning.evaluation.repair`: the cheap gradient repair of near-valid candidates;
- :mod:`~bflightning.evaluation.report`: the rows as a markdown table;
- :mod:`~bflightning.evaluation.franka`: the Panda's joint-space rows
  (:func:`~bflightning.evaluation.franka.joint_task_rows`, per task) and its comparison table
  (``from bflightning.evaluation.franka import evaluate_table``);
- :mod:`~bflightning.evaluation.figure`: the states of the paper's Fig. 3;
- :mod:`~bflightning.evaluation.bench`: latency and quality of planners on the same tasks;
- :mod:`~bflightning.evaluation.equivariance` (2D) and
  :mod:`~bflightning.evaluation.equivariance_arm`: the equivariance checks of a planner;
- :mod:`~bflightning.evaluation.refine_check`: equivariance of plan + refinement;
- :mod:`~bflightning.evaluation.learning_curve` and :mod:`~bflightning.evaluation.callbacks`:
  the evaluation that runs during training, as Lightning callbacks (training itself never
  imports this package).

Three task splits, all drawn from a :class:`bflightning.scenes.planar.data.Dataset2D`:

- ``"train"``: tasks on the training scenes (the training distribution);
- ``"unseen"``: tasks on the unseen scenes (new obstacle layouts and new start-goal pairs);
- ``"se2"``: tasks on the training scenes with the whole scene and task moved by a random rigid
  motion (angle uniform in [-pi, pi), translation uniform in a square of half-side
  ``max_translation``), seeded; a task may be drawn several times under different motions.

Every planner generates ``K`` candidates per task from the same seeded noise (the noise of task
``i`` depends only on ``(seed, i)``, so every method and step count sees the same draws). One task
is planned per call, so ``time_s`` is the mean latency of one task's candidate set (canonical
map included, after one untimed warm-up call per step count), as in the paper. Metrics are those
of :func:`bfref.metrics.evaluate` (exact analytic collision check, margin 0.01, endpoints within
1e-3); each rate carries a percentile bootstrap interval over tasks (``n_boot`` resamples, seeded).

The paper's Fig. 3 (the flow's state after each step) is drawn by the CLI
(:func:`cli.plotting.draw_flow_steps`): the library never draws.
"""

from bflightning.evaluation.repair import repair
from bflightning.evaluation.report import markdown_table
from bflightning.evaluation.rows import ROW_KEYS, evaluate_planner
from bflightning.evaluation.stats import bootstrap_ci, rank_candidates
from bflightning.evaluation.tasks import (
    SPLITS,
    EvalTasks,
    make_tasks,
    task_noise,
)

__all__ = [
    "SPLITS",
    "EvalTasks",
    "make_tasks",
    "task_noise",
    "bootstrap_ci",
    "evaluate_planner",
    "repair",
    "rank_candidates",
    "markdown_table",
    "ROW_KEYS",
]
