"""The Franka Emika Panda of ``pybullet_data/franka_panda/panda.urdf`` as a robot description.

The link tuples, the self-collision groups and the unchecked pairs were measured for the Panda
before descriptions existed (docs/franka.md, "Collision"); they are the same values, so every
shipped Panda planner, dataset and ``franka/panda_spheres.json`` reads back bit-identically.
"""

from __future__ import annotations

from bflightning.robots.description import RobotDescription

__all__ = ["PANDA", "LINKS", "COLLISION_LINKS", "SELF_COLLISION_GROUPS", "UNCHECKED_PAIRS",
           "ADJACENT_PAIRS", "SPHERE_COUNTS", "READY"]

#: The links with a pose, in kinematic order; index ``i`` of ``Panda.fk``'s link axis.
LINKS = (
    "panda_link0",
    "panda_link1",
    "panda_link2",
    "panda_link3",
    "panda_link4",
    "panda_link5",
    "panda_link6",
    "panda_link7",
    "panda_link8",
    "panda_hand",
    "panda_leftfinger",
    "panda_rightfinger",
    "panda_grasptarget",
)

#: Links with collision geometry, in kinematic order: every posed link but the flange
#: (``panda_link8``) and the grasp point, which have none.
COLLISION_LINKS = tuple(n for n in LINKS if n not in ("panda_link8", "panda_grasptarget"))

#: Self-collision is checked between these two groups of links (every pair across them): 22 pairs.
SELF_COLLISION_GROUPS = (
    (
        ("panda_link0", "panda_link1", "panda_link2"),
        (
            "panda_link5",
            "panda_link6",
            "panda_link7",
            "panda_hand",
            "panda_leftfinger",
            "panda_rightfinger",
        ),
    ),
    (("panda_link5",), ("panda_link7", "panda_hand", "panda_leftfinger", "panda_rightfinger")),
)

#: Pairs of links more than one joint apart that are **not** checked, with the reason.
#: ``rigid``: the hand, both fingers and link 7 are one rigid gripper (link 8 is a fixed joint,
#: the fingers are held at a fixed opening). ``never close``: in 5,000 uniform random
#: configurations within the joint limits the pair's hulls stayed at least this far apart
#: (metres), because the links between them keep them apart (measured by
#: ``benchmarks/bench_franka_collision.py --pairs``).
UNCHECKED_PAIRS = {
    ("panda_link7", "panda_leftfinger"): "rigid",
    ("panda_link7", "panda_rightfinger"): "rigid",
    ("panda_leftfinger", "panda_rightfinger"): "rigid",
    ("panda_link0", "panda_link2"): "never close (0.117)",
    ("panda_link0", "panda_link3"): "never close (0.130)",
    ("panda_link0", "panda_link4"): "never close (0.043)",
    ("panda_link1", "panda_link3"): "never close (0.119)",
    ("panda_link1", "panda_link4"): "never close (0.096)",
    ("panda_link2", "panda_link4"): "never close (0.042)",
    ("panda_link3", "panda_link5"): "never close (0.045)",
    ("panda_link3", "panda_link6"): "never close (0.153)",
    ("panda_link3", "panda_link7"): "never close (0.157)",
    ("panda_link3", "panda_hand"): "never close (0.091)",
    ("panda_link3", "panda_leftfinger"): "never close (0.055)",
    ("panda_link3", "panda_rightfinger"): "never close (0.045)",
    ("panda_link4", "panda_link6"): "never close (0.133)",
    ("panda_link4", "panda_link7"): "never close (0.148)",
    ("panda_link4", "panda_hand"): "never close (0.082)",
    ("panda_link4", "panda_leftfinger"): "never close (0.037)",
    ("panda_link4", "panda_rightfinger"): "never close (0.036)",
    ("panda_link6", "panda_hand"): "never close (0.030)",
    ("panda_link6", "panda_leftfinger"): "never close (0.114)",
    ("panda_link6", "panda_rightfinger"): "never close (0.114)",
}

#: Adjacent pairs (parent and child, through fixed joints too): always in contact, never checked.
ADJACENT_PAIRS = (
    ("panda_link0", "panda_link1"),
    ("panda_link1", "panda_link2"),
    ("panda_link2", "panda_link3"),
    ("panda_link3", "panda_link4"),
    ("panda_link4", "panda_link5"),
    ("panda_link5", "panda_link6"),
    ("panda_link6", "panda_link7"),
    ("panda_link7", "panda_hand"),
    ("panda_hand", "panda_leftfinger"),
    ("panda_hand", "panda_rightfinger"),
)

#: Spheres per collision link: about one per 5 cm of a link's length (links 1-6 are capsules
#: 11 cm across), fewer on the short wrist (link 7) and the 2 cm fingers.
SPHERE_COUNTS = {
    "panda_link0": 4,
    "panda_link1": 6,
    "panda_link2": 6,
    "panda_link3": 6,
    "panda_link4": 6,
    "panda_link5": 8,
    "panda_link6": 6,
    "panda_link7": 4,
    "panda_hand": 6,
    "panda_leftfinger": 2,
    "panda_rightfinger": 2,
}

#: MoveIt's "ready" pose of the Panda.
READY = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)

PANDA = RobotDescription(
    name="panda",
    title="Panda",
    urdf="pybullet_data:franka_panda/panda.urdf",
    links=LINKS,
    dof=7,
    ee_link="panda_grasptarget",
    collision_links=COLLISION_LINKS,
    self_collision_groups=SELF_COLLISION_GROUPS,
    unchecked_pairs=UNCHECKED_PAIRS,
    adjacent_pairs=ADJACENT_PAIRS,
    spheres="franka/panda_spheres.json",
    sphere_counts=SPHERE_COUNTS,
    ready=READY,
    finger=0.04,
    ik_seed=(0.0, 0.3, 0.0, -2.0, 0.0, 2.3, 0.785),  # elbow up, facing the target
    check_pair=((0.7, -0.3, 0.1, -2.2, 0.05, 1.9, 0.8), (-1.2, 0.2, -0.1, -1.8, -0.1, 2.1, 0.3)),
    tool_down=True,
    tool_height=0.0,
)
