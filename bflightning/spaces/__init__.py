"""Task spaces: the only robot difference that planners (and the trainer) see.

One class per robot, each in its own module: :class:`~bflightning.spaces.planar.PlanarSpace`
(the point mass, SE(2) canonicalization) and :class:`~bflightning.spaces.joint.JointSpace` (the
Panda, the q1 shift), both on :class:`~bflightning.spaces.base.TaskSpace`. A saved space is read
back by :func:`space_from_dict` (keyed on ``kind``). The trainer's side of a robot (datasets,
augmentation, validation scores) is :mod:`bflightning.training.spaces`.
"""

from bflightning.spaces.base import (
    SPACES,
    TaskBatch,
    TaskSpace,
    inpaint,
    register_space,
    segment_points,
    smoothness_cost,
    space_from_dict,
)
from bflightning.spaces.joint import (
    JointSpace,
    joint_collision_cost,
    joint_inputs,
    joint_limit_cost,
    sphere_collision,
    waypoint_feature_channels,
    waypoint_features,
)
from bflightning.spaces.planar import PlanarSpace, collision_cost

__all__ = [
    "TaskSpace",
    "PlanarSpace",
    "JointSpace",
    "TaskBatch",
    "SPACES",
    "register_space",
    "space_from_dict",
    "inpaint",
    "segment_points",
    "smoothness_cost",
    "collision_cost",
    "joint_collision_cost",
    "joint_limit_cost",
    "joint_inputs",
    "sphere_collision",
    "waypoint_features",
    "waypoint_feature_channels",
]
