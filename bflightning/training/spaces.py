"""The trainer's names of the task spaces: the robots' one classes, re-exported.

Each robot's task space is one class, in :mod:`bflightning.spaces` (:class:`PlanarSpace`,
:class:`JointSpace`, both on :class:`TaskSpace`): the planner's frames and maps and the
trainer's side (datasets, network construction, augmentation, validation scores) together. This
module keeps the names training configs and Lightning checkpoints use:
``class_path: bflightning.training.PlanarSpace`` in ``configs/*.yaml`` and
``{"class_path": "bflightning.training.spaces.JointSpace", "init_args": ...}`` in the
checkpoints written before the fold; :func:`space_from_config` reads either (by class name).
"""

from bflightning.spaces.base import SPLITS, Framed, TaskSpace, space_from_config
from bflightning.spaces.joint import JointSpace
from bflightning.spaces.planar import PlanarSpace

__all__ = ["TaskSpace", "PlanarSpace", "JointSpace", "Framed", "space_from_config", "SPLITS"]
