"""The validation split of a dataset's tasks, written once: which training tasks are held out of
training and which unseen tasks are validated.

:class:`bflightning.training.PlannerDataModule` trains on the rest and validates on these;
the Franka table (:func:`bflightning.evaluation.franka.task_sets`) evaluates its ``in-dist`` set
on the same held-out tasks, so the two cannot drift apart. A dataset that stores held-out tasks
(split ``"heldout"``, e.g. ``heldout_tasks_per_pair`` of the Franka generator) fixes them itself:
no seed chooses them, training never sees them and validation draws from them. Torch-free.
"""

from __future__ import annotations

import numpy as np

__all__ = ["validation_split"]


def validation_split(split, val_train_tasks: int, val_unseen_tasks: int, seed: int, *,
                     unseen: str = "unseen", heldout: str = "heldout"):
    """Training tasks, held-out training tasks and validated unseen tasks of a dataset.

    Parameters
    ----------
    split : (T,) str array, one label per task: ``"train"`` for the training distribution,
        ``unseen`` for tasks outside it, ``heldout`` for tasks of the training distribution that
        the dataset keeps out of training
    val_train_tasks : int >= 0, training tasks held out (at most all but one of them); when the
        dataset has ``heldout`` tasks, the validated ones are the first ``val_train_tasks`` of a
        seeded permutation of them and every ``"train"`` task is trained on
    val_unseen_tasks : int >= 0, unseen tasks validated (the first of a seeded permutation)
    seed : int, seeds ``np.random.default_rng`` (the DataModule's ``seed``)
    unseen : str, the label of the unseen tasks, default ``"unseen"`` (Franka dataset files
        store ``"eval"``)
    heldout : str, the label of the dataset's held-out tasks, default ``"heldout"``

    Returns
    -------
    train_idx, val_train_idx, val_unseen_idx : sorted int64 arrays of task indices
    """
    split = np.asarray(split)
    rng = np.random.default_rng(int(seed))
    fixed = np.flatnonzero(split == heldout)
    if fixed.size:  # the dataset's own held-out tasks: never trained on, validated from
        val = rng.permutation(fixed)[: int(val_train_tasks)]
        shown = rng.permutation(np.flatnonzero(split == unseen))[: int(val_unseen_tasks)]
        return np.flatnonzero(split == "train"), np.sort(val), np.sort(shown)
    held = rng.permutation(np.flatnonzero(split == "train"))
    n_held = min(int(val_train_tasks), max(len(held) - 1, 0))
    shown = rng.permutation(np.flatnonzero(split == unseen))[: int(val_unseen_tasks)]
    return np.sort(held[n_held:]), np.sort(held[:n_held]), np.sort(shown)
