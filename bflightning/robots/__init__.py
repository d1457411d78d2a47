"""Robot descriptions: a robot is data (docs/architecture.md, "Adding a robot").

:data:`ROBOTS` maps a name to its :class:`RobotDescription`; :func:`load_robot` gives its
:class:`Arm` (the URDF read once, cached). Task spaces, planners, evaluation and the CLI ask the
robot of a planner's space (``space.robot``) and never name one.
"""

from __future__ import annotations

from functools import lru_cache

from bflightning.robots.description import (
    PYBULLET_DATA,
    Arm,
    JointLimits,
    RobotDescription,
    describe_urdf,
    resolve_urdf,
    urdf_sha256,
)
from bflightning.robots.panda import PANDA
from bflightning.robots.xarm6 import XARM6

__all__ = ["ROBOTS", "DEFAULT_ROBOT", "RobotDescription", "Arm", "JointLimits", "get_robot",
           "load_robot", "register_robot", "describe_urdf", "resolve_urdf",
           "urdf_sha256", "PYBULLET_DATA"]

#: The robot a planner file without a robot name is read as (every file before descriptions).
DEFAULT_ROBOT = "panda"

#: The registered descriptions by name.
ROBOTS: dict[str, RobotDescription] = {}


def register_robot(description: RobotDescription) -> RobotDescription:
    """Register a description under its name (one-line ValueError for a duplicate)."""
    if not description.name or description.name in ROBOTS:
        raise ValueError(f"robot {description.name!r} is empty or registered twice")
    ROBOTS[description.name] = description
    return description


register_robot(PANDA)
register_robot(XARM6)


def get_robot(name) -> RobotDescription:
    """The description of a registered robot (a description is returned as is)."""
    if isinstance(name, RobotDescription):
        return name
    if name not in ROBOTS:
        raise ValueError(f"unknown robot {name!r}; robots are {', '.join(sorted(ROBOTS))}")
    return ROBOTS[name]


@lru_cache(maxsize=8)
def load_robot(name: str = DEFAULT_ROBOT) -> Arm:
    """The (cached) :class:`Arm` of a registered robot, its prismatic joints at the
    description's opening."""
    return Arm(get_robot(name))
