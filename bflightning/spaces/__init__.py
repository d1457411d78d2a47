"""Task spaces: the only robot difference that planners and the trainer see.

One class per robot, each in its own module: :class:`~bflightning.spaces.planar.PlanarSpace`
(the point mass, SE(2) canonicalization) and :class:`~bflightning.spaces.joint.JointSpace` (the
Panda, the q1 shift), both on :class:`~bflightning.spaces.base.TaskSpace`. Each holds the
planner's side (frames, maps, the network call with CFG, guidance costs) and the trainer's
(datasets and splits, network construction, augmentation, the collision loss, validation
scores and refinement). A planner file's space is read back by :func:`space_from_dict` (keyed on
``kind``; the planner's fields only), a Lightning checkpoint's by :func:`space_from_config`
(every field). ``bflightning.training.PlanarSpace`` / ``JointSpace`` are the same classes.
"""

from bflightning.spaces.base import (
    SPACES,
    SPLITS,
    Framed,
    TaskBatch,
    TaskSpace,
    inpaint,
    planner_fields,
    register_space,
    segment_points,
    smoothness_cost,
    space_from_config,
    space_from_dict,
    training_field,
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
    "Framed",
    "SPLITS",
    "SPACES",
    "register_space",
    "space_from_dict",
    "space_from_config",
    "planner_fields",
    "training_field",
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
