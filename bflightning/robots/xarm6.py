"""The UFACTORY xArm6 of ``pybullet_data/xarm/xarm6_robot.urdf`` as a robot description.

Six revolute joints (joint 1, 4 and 6 turn +-2 pi), no gripper: the tool is the flange
(``link6``). The unchecked pairs were found by sampling (``bf robot pairs --robot xarm6``,
:func:`bflightning.franka.collision.pair_distances`: 5,000 uniform configurations within the
limits, seed 0; a pair never within 3 cm is not checked, the Panda's rule); the sphere model
``robots/xarm6_spheres.json`` by ``bf robot spheres --robot xarm6 --out
bflightning/robots/xarm6_spheres.json``, its manifest beside it.
"""

from __future__ import annotations

from bflightning.robots.description import RobotDescription

__all__ = ["XARM6"]

LINKS = ("link_base", "link1", "link2", "link3", "link4", "link5", "link6")

XARM6 = RobotDescription(
    name="xarm6",
    title="xArm6",
    urdf="pybullet_data:xarm/xarm6_robot.urdf",
    links=LINKS,
    dof=6,
    ee_link="link6",
    collision_links=LINKS,
    self_collision_groups=(
        (("link_base",), ("link2", "link3", "link4", "link5", "link6")),
        (("link1",), ("link3", "link4", "link5", "link6")),
        (("link2",), ("link4", "link5", "link6")),
        (("link4",), ("link6",)),
    ),
    # smallest hull distance in 5,000 uniform configurations (seed 0); every other pair more
    # than one link apart came within 3 cm (base-link2 0.016, link1-link3 0.015) or touched
    unchecked_pairs={
        ("link3", "link5"): "never close (0.052)",
        ("link3", "link6"): "never close (0.042)",
    },
    adjacent_pairs=tuple(zip(LINKS[:-1], LINKS[1:], strict=True)),
    spheres="robots/xarm6_spheres.json",
    sphere_counts={"link_base": 4, "link1": 5, "link2": 7, "link3": 5, "link4": 6, "link5": 4,
                   "link6": 3},
    ready=(0.0, -0.5, -1.2, 0.0, 1.7, 0.0),
    check_pair=((0.7, -0.4, -1.1, 0.1, 1.6, 0.8), (-1.2, -0.2, -1.4, -0.1, 1.8, 0.3)),
    tool_down=True,
    tool_height=0.1,
)
