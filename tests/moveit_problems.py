"""Tiny MoveIt problem sets written by the tests themselves (never the benchmark's data): a World
of a few primitives well away from the Panda's ready pose, the ready pose as the start and a
nearby valid goal, written with moveit_scene / moveit_request + write_yaml."""

from pathlib import Path

import numpy as np

from bflightning.franka.world import World
from bflightning.scenes.franka.moveit import moveit_request, moveit_scene, write_yaml

READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
#: the ready pose turned 0.3 rad about the base axis and bent a little: collision-free here
NEAR_GOAL = READY + np.array([0.3, 0.1, 0.0, 0.1, 0.0, 0.0, 0.0])
#: MotionBenchMaker's requests open the fingers to 0.065 (over the URDF's 0.04)
MBM_FINGER = 0.065


def simple_world(extra=()) -> World:
    """Two primitives far from the arm's motion (behind and beside the base) plus ``extra``
    records, and an allowed pair as MotionBenchMaker's scenes have."""
    return World.from_primitives(
        [{"type": "box", "name": "wall", "position": [-0.6, 0.0, 0.4],
          "dimensions": [0.05, 0.8, 0.8]},
         {"type": "cylinder", "name": "can", "position": [0.0, -0.6, 0.1],
          "dimensions": [0.2, 0.04], "orientation": [0.0, 0.0, 0.3826834, 0.9238795]},
         *extra],
        allowed_pairs=(("panda_hand", "panda_link5"),))


def hand_blocker(q=READY) -> dict:
    """A sphere on the hand at ``q``: the arm touches it there."""
    from bflightning.franka.robot import LINKS, load_panda

    T = load_panda().fk(np.asarray(q, float)[None])[0, LINKS.index("panda_hand")]
    return {"type": "sphere", "name": "blocker", "position": [float(v) for v in T[:3, 3]],
            "dimensions": [0.05]}


def write_problem(folder: Path, number: int, *, world=None, start=READY, goal=NEAR_GOAL,
                  finger=MBM_FINGER, request=None):
    """``folder/sceneNNNN.yaml`` and ``folder/requestNNNN.yaml``; returns both paths."""
    folder.mkdir(parents=True, exist_ok=True)
    scene = folder / f"scene{number:04d}.yaml"
    req = folder / f"request{number:04d}.yaml"
    write_yaml(scene, moveit_scene(world if world is not None else simple_world()))
    write_yaml(req, request if request is not None
               else moveit_request(start, goal, finger=finger))
    return scene, req
