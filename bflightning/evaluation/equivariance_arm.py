"""q1-shift equivariance of the whole joint-space planner.

The Franka rows of ``bf check-equivariance``.

Turning the scene by ``alpha`` about the base axis acts on joint space as ``q1 -> q1 + alpha``.
:func:`check` plans a task and the same task with the scene turned by ``alpha`` and ``q1_start``,
``q1_goal`` shifted by ``alpha`` (same noise, canonical maps recomputed from the turned geometry,
never a rotated raster) and measures how far the second plan is from the first plan shifted by
``alpha``. The planner is Canonicalize-Infer-Decanonicalize, so this holds for any network:

- float64 field: to ``F64_TOL = 1e-9`` (canonical inputs agree to ~1e-15);
- float32 field: to ``F32_TOL = 1e-5`` (a canonical input that differs by ~1e-15 may round to the
  neighbouring float32, which the field's Lipschitz constant and the Euler steps amplify; the
  same reasoning and bound as the 2D ``F32_EQUIVARIANCE`` in tests/tolerances.py).

A network with ``condition_on_limits`` is conditioned on the canonical joint-1 limit interval,
which the physical robot does not shift with the scene. :func:`check` then shifts the limits by
``alpha`` too (``shift_limits=True``, the full joint action: exact as above); with
``shift_limits=False`` it measures how much the fixed limits break the symmetry (not a failure).

The scene may be a :class:`~bflightning.franka.world.World` (turned by
:meth:`World.rotated <bflightning.franka.world.World.rotated>`: every yaw grows by ``alpha``, the
tilts stay): :func:`equivariance_world` is a small one with a tilted box, a tilted cylinder and a
sphere on the table, the world rows of ``bf check-equivariance``.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import NamedTuple

import numpy as np
import torch

from bflightning.franka.scene import TabletopScene, canonical_map, default_scene
from bflightning.franka.world import World
from bflightning.planners import FlowPlanner, FlowSettings, Planner
from bflightning.spaces import JointSpace
from bflightning.twins import joint
from bfref.joint import shift_q1

__all__ = ["check", "equivariance_world", "EquivarianceResult", "F64_TOL", "F32_TOL"]

F64_TOL = 1e-9
F32_TOL = 1e-5


def equivariance_world() -> World:
    """A small World within the Panda's reach (0.4 to 0.6 m from the base axis): a box tilted
    about a horizontal axis, a cylinder tilted off the vertical, a sphere, and the tabletop's
    table as the support."""
    s, c = math.sin(0.2), math.cos(0.2)
    return World.from_primitives([
        {"type": "box", "name": "tilted_box", "position": [0.45, 0.25, 0.25],
         "dimensions": [0.1, 0.16, 0.3], "orientation": [0.6 * s, 0.8 * s, 0.0, c]},
        {"type": "cylinder", "name": "tilted_cylinder", "position": [-0.2, 0.5, 0.3],
         "dimensions": [0.3, 0.05], "yaw": 0.5, "tilt": [math.sin(0.3), 0.0, 0.0, math.cos(0.3)]},
        {"type": "sphere", "name": "sphere", "position": [0.2, -0.5, 0.4], "dimensions": [0.08]},
    ]) + TabletopScene(np.zeros((0, 7))).world


class EquivarianceResult(NamedTuple):
    """Outcome of :func:`check`.

    Fields
    ------
    max_error : float, max over alphas of ``max |plan(shifted task) - shift(plan(task))|`` (rad)
    errors : tuple of float, per alpha
    alphas : tuple of float (rad)
    maps_equal : bool, the canonical maps of the task and of every turned task are equal arrays
    tolerance : float, the tolerance of the network's dtype
    passed : bool, ``maps_equal and max_error <= tolerance``
    dtype : str
    """

    max_error: float
    errors: tuple
    alphas: tuple
    maps_equal: bool
    tolerance: float
    passed: bool
    dtype: str


def check(
    planner,
    *,
    scene=None,
    q_start=None,
    q_goal=None,
    alphas=(0.3, -1.1, np.pi / 2, 2.5),
    candidates: int = 4,
    sigma: float = 0.3,
    steps: int = 3,
    omega: float | None = 1.0,
    shift_limits: bool = True,
    map_size: float | None = None,
    map_resolution: int | None = None,
    map_heights=None,
    dtype: torch.dtype | None = None,
    seed: int = 0,
) -> EquivarianceResult:
    """Check that planning commutes with turning the scene and shifting q1 by ``alpha``.

    Parameters
    ----------
    planner : Panda flow Planner (:func:`bflightning.planners.load`), or a bare FrankaNet
        (planned on the default :class:`~bflightning.spaces.JointSpace`); a copy of its network
        runs on the CPU
    scene : TabletopScene or World, default :func:`bflightning.franka.scene.default_scene`
    q_start, q_goal : (d,) float arrays (radians); default the robot's ``check_pair``
    alphas : sequence of float (radians)
    candidates : int, K; sigma, steps, omega : the bridge-prior flow settings of the check's plans
    shift_limits : bool, shift the joint-1 limits with the scene (see the module docstring)
    map_size, map_resolution, map_heights : the canonical map, default the planner's task space
        (a bare network: the default JointSpace and the network's resolution)
    dtype : torch.float32 or torch.float64, the network's dtype (default: as it is)
    seed : int, seeds the noise (an explicit ``torch.Generator``)

    Returns
    -------
    EquivarianceResult
    """
    if not isinstance(planner, Planner):
        space = JointSpace(map_resolution=planner.map_resolution)
        planner = FlowPlanner(space, planner, FlowSettings(), name="network")
    space = planner.space
    if space.arm is None or planner.method != "flow":
        raise ValueError(f"the q1-shift check needs a Panda flow planner, got {planner.name}")
    net = copy.deepcopy(planner.net).cpu().eval()
    if dtype is not None:
        net = net.to(dtype)
    dtype = next(net.parameters()).dtype
    if dtype not in (torch.float32, torch.float64):
        raise ValueError(f"net must be float32 or float64, got {dtype}")
    planner = dataclasses.replace(planner, net=net).with_settings(
        prior="bridge", sigma=sigma, steps=steps, omega=omega, pin_endpoints=True
    )
    map_size = space.map_size if map_size is None else float(map_size)
    res = space.map_resolution if map_resolution is None else int(map_resolution)
    map_heights = space.map_heights if map_heights is None else tuple(map_heights)
    scene = default_scene() if scene is None else scene
    pair = space.arm.description.check_pair  # the robot's fixed task inside its limits
    q_start = np.array(pair[0] if q_start is None else q_start, float)
    q_goal = np.array(pair[1] if q_goal is None else q_goal, float)
    d = space.d
    if q_start.shape != (d,) or q_goal.shape != (d,):
        raise ValueError(
            f"q_start and q_goal must have {d} joint values, got {q_start.shape} and {q_goal.shape}"
        )
    g = torch.Generator().manual_seed(int(seed))
    eps = torch.randn(1, int(candidates), net.n_waypoints, d, generator=g, dtype=torch.float64)
    lower, upper = space.lower, space.upper

    def plan(sc, qs, qg, shift):
        m = canonical_map(sc, qs, size=map_size, resolution=res, heights=map_heights)
        p = planner.with_space(lower=(lower[0] + shift,) + lower[1:],
                               upper=(upper[0] + shift,) + upper[1:])
        # a network with per-waypoint features reads the (turned) scene itself
        scenes = [sc] if getattr(p.net, "waypoint_features", 0) else None
        x = p.plan(torch.from_numpy(qs[None]), torch.from_numpy(qg[None]), scenes, eps,
                   maps=torch.from_numpy(m[None]))
        return m, x

    m0, x0 = plan(scene, q_start, q_goal, 0.0)
    errors, maps_equal = [], True
    for a in alphas:
        a = float(a)
        qs, qg = joint_shift(q_start, a), joint_shift(q_goal, a)
        m1, x1 = plan(scene.rotated(a), qs, qg, a if shift_limits else 0.0)
        maps_equal &= bool(np.array_equal(m0, m1))
        expected = joint.shift_q1(x0, a)
        errors.append(float((x1 - expected).abs().max()))
    tol = F64_TOL if dtype == torch.float64 else F32_TOL
    max_error = max(errors) if errors else 0.0
    return EquivarianceResult(
        max_error=max_error,
        errors=tuple(errors),
        alphas=tuple(float(a) for a in alphas),
        maps_equal=maps_equal,
        tolerance=tol,
        passed=bool(maps_equal and max_error <= tol),
        dtype=str(dtype).replace("torch.", ""),
    )


def joint_shift(q, alpha: float) -> np.ndarray:
    """``q`` with ``q1 + alpha`` (:func:`bfref.joint.shift_q1`), as a float64 array."""
    return np.asarray(shift_q1(np.asarray(q, dtype=np.float64), alpha), dtype=np.float64)
