"""The validation split of a dataset's tasks, written once: which training tasks are held out of
training and which unseen tasks are validated.

:class:`bflightning.training.PlannerDataModule` trains on the rest and validates on these;
the Franka table (:func:`bflightning.evaluation.franka.task_sets`) evaluates its ``in-dist`` set
on the same held-out tasks, so the two cannot drift apart. Torch-free.
"""

from __future__ import annotations

import numpy as np

__all__ = ["validation_split"]


def validation_split(split, val_train_tasks: int, val_unseen_tasks: int, seed: int, *,
                     unseen: str = "unseen"):
    """Training tasks, held-out training tasks and validated unseen tasks of a dataset.

    Parameters
    ----------
    split : (T,) str array, one label per task: ``"train"`` for the training distribution,
        ``unseen`` for tasks outside it
    val_train_tasks : int >= 0, training tasks held out (at most all but one of them)
    val_unseen_tasks : int >= 0, unseen tasks validated (the first of a seeded permutation)
    seed : int, seeds ``np.random.default_rng`` (the DataModule's ``seed``)
    unseen : str, the label of the unseen tasks, default ``"unseen"`` (Franka dataset files
        store ``"eval"``)

    Returns
    -------
    train_idx, val_train_idx, val_unseen_idx : sorted int64 arrays of task indices
    """
    split = np.asarray(split)
    rng = np.random.default_rng(int(seed))
    held = rng.permutation(np.flatnonzero(split == "train"))
    n_held = min(int(val_train_tasks), max(len(held) - 1, 0))
    shown = rng.permutation(np.flatnonzero(split == unseen))[: int(val_unseen_tasks)]
    return np.sort(held[n_held:]), np.sort(held[:n_held]), np.sort(shown)
