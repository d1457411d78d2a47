"""The SE(2)-equivariance check of a canonical planner network (``bf check-equivariance``).

For random tasks on scenes and random rigid motions ``T`` (angle uniform, translation up to
``max_translation``) it reports the largest error of

- ``canonical_map``: the canonical map of the moved task against the original (float64 as
  computed, and float32 as the network sees it); the occupancy channel must be identical;
- ``velocity_unguided`` / ``velocity_guided``: the network's world-frame velocity
  ``v(T x | T task)`` against ``R v(x | task)``, map-conditioned and classifier-free guided;
- ``plan_unguided`` / ``plan_guided``: the whole plan with the same canonical noise,
  ``plan(T task)`` against ``T plan(task)``;
- ``torch_vs_bfref``: the torch planner against :func:`bfref.sampler.plan` driving the same
  weights through :func:`bflightning.twins.sampler.bfref_field_from_torch` (first
  ``reference_tasks``
  tasks; bfref plans one task at a time);

each with the network in float64 and in float32 (canonicalization, prior, Euler state and
decanonicalization are float64 in both; only the network's inputs differ). Tolerances are in
:data:`TOLERANCES` with their reasons.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from bflightning.planners import FlowPlanner, FlowSettings, Planner
from bflightning.spaces import PlanarSpace
from bflightning.twins import canon, cfg, prior, sampler
from bflightning.twins.scene import (
    MAP_CHANNEL_NAMES,
    MAP_CHANNELS,
    canonical_map,
    sample_canonical_map,
)
from bfref import sampler as ref_sampler
from bfref.scene import Scene2D
from bfref.testing import random_se2

__all__ = [
    "TOLERANCES",
    "Check",
    "EquivarianceReport",
    "TinyField",
    "bfref_map_fn",
    "random_tasks",
    "check_equivariance",
    "as_planner",
    "NET_SIGMA",
]

#: (check name, dtype) -> tolerance on the max absolute error (world units; velocities in world
#: units per unit flow time). Measured errors on the demo scene with a random PlannerNet are in the
#: docstring of :func:`check_equivariance`; each tolerance leaves room above them, and a real
#: equivariance bug (a map read in the world frame, a missing rotation) gives errors of order 0.1-1.
TOLERANCES: dict[tuple[str, str], float] = {
    # occupancy is sampled from the analytic geometry: a cell flips only if its centre lies within
    # ~1e-15 of an obstacle boundary; the sdf channel differs by the rounding of the transform
    # (~1e-15 for translations up to 10), so 1e-12 for float64 ...
    ("canonical_map", "float64"): 1e-12,
    # ... and one float32 rounding step of |sdf| <= 4 (2^-21) when cast for the network
    ("canonical_map", "float32"): 2.0**-21,
    # float64 network: canonical inputs agree to ~1e-15, amplified by the network's Lipschitz
    # constant and by |T| <= 10 in the world frame
    ("velocity_unguided", "float64"): 1e-9,
    ("velocity_guided", "float64"): 1e-9,
    ("plan_unguided", "float64"): 1e-9,
    ("plan_guided", "float64"): 1e-9,
    ("torch_vs_bfref", "float64"): 1e-9,
    # float32 network: a canonical input may round to the neighbouring float32 (relative 6e-8);
    # the network amplifies it (Lipschitz ~10-100 for a random U-Net), omega = 2 doubles it,
    # Euler steps accumulate it
    ("velocity_unguided", "float32"): 1e-4,
    ("velocity_guided", "float32"): 1e-4,
    ("plan_unguided", "float32"): 1e-4,
    ("plan_guided", "float32"): 1e-4,
    # batched (torch, 2B tasks) against one-task (bfref) network calls: float32 matmul/conv
    # blocking differs with the batch size
    ("torch_vs_bfref", "float32"): 1e-4,
}


@dataclass(frozen=True)
class Check:
    """One line of the report: the largest error of a check in one dtype, and its tolerance."""

    name: str
    dtype: str
    max_error: float
    tolerance: float

    @property
    def passed(self) -> bool:
        return math.isfinite(self.max_error) and self.max_error <= self.tolerance


@dataclass
class EquivarianceReport:
    """All checks; ``passed`` when every check is within its tolerance."""

    checks: list[Check] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    @property
    def failed(self) -> list[Check]:
        return [c for c in self.checks if not c.passed]

    def to_dict(self) -> dict:
        """``{"passed": bool, "checks": [{"name", "dtype", "max_error", "tolerance"}, ...]}``."""
        return {"passed": self.passed, "checks": [asdict(c) for c in self.checks]}

    def table(self) -> str:
        rows = [f"{'check':<20} {'dtype':<8} {'max error':>11} {'tolerance':>11}  result"]
        for c in self.checks:
            rows.append(
                f"{c.name:<20} {c.dtype:<8} {c.max_error:>11.3g} {c.tolerance:>11.3g}  "
                f"{'ok' if c.passed else 'FAIL'}"
            )
        return "\n".join(rows)


class TinyField(nn.Module):
    """A small random canonical field with the planner-network signature, for tests and quick
    checks: a per-waypoint tanh MLP over the canonical position, ``t``, the goal distance,
    ``gamma_i``, the map read at the waypoint
    (:func:`bflightning.twins.scene.sample_canonical_map`) and
    the map's channel means; where ``null_mask`` is True the map features are a learned null vector.

    Parameters
    ----------
    map_channels : int, C of ``map_canon``, default 2
    hidden : int, hidden width, default 32
    n_waypoints : int, N it is checked with (not a constraint), default 16
    map_size : float, map window side, default 3.0
    map_resolution : int, default 64
    scale : float, output scale, default 0.5
    generator : torch.Generator, optional; draws the weights
    """

    def __init__(
        self,
        map_channels: int = 2,
        hidden: int = 32,
        *,
        n_waypoints: int = 16,
        map_size: float = 3.0,
        map_resolution: int = 64,
        scale: float = 0.5,
        generator: torch.Generator | None = None,
    ):
        super().__init__()
        self.map_channels, self.n_waypoints = int(map_channels), int(n_waypoints)
        self.map_size, self.map_resolution = float(map_size), int(map_resolution)
        f = 5 + 2 * self.map_channels
        g = generator
        self.W1 = nn.Parameter(torch.randn(f, hidden, generator=g) / math.sqrt(f))
        self.b1 = nn.Parameter(0.1 * torch.randn(hidden, generator=g))
        self.W2 = nn.Parameter(torch.randn(hidden, 2, generator=g) * scale / math.sqrt(hidden))
        self.null = nn.Parameter(torch.randn(2 * self.map_channels, generator=g))

    def field(self, x_canon, t, goal_distance, map_canon, null_mask=None):
        """``(B, K, N, 2), float, (B,), (B, C, H, W) or None, (B,) bool -> (B, K, N, 2)``."""
        B, K, N, _ = x_canon.shape
        dtype = x_canon.dtype
        lead = (B, K, N)
        d = torch.as_tensor(goal_distance, dtype=dtype, device=x_canon.device).reshape(B)
        null = self.null.to(dtype).expand(lead + (2 * self.map_channels,))
        if map_canon is None:
            m_feats = null
        else:
            at = sample_canonical_map(map_canon, x_canon, d, size=self.map_size)  # (B, C, K, N)
            at = at.permute(0, 2, 3, 1)
            mean = map_canon.mean(dim=(-2, -1))[:, None, None, :].expand(
                lead + (self.map_channels,)
            )
            m_feats = torch.cat([at, mean], dim=-1)
            if null_mask is not None:
                mask = torch.as_tensor(null_mask).reshape(B, 1, 1, 1)
                m_feats = torch.where(mask, null, m_feats)
        gamma = prior.bridge_gamma(N, dtype=dtype, device=x_canon.device)
        feats = torch.cat(
            [
                x_canon,
                torch.full(lead + (1,), float(t), dtype=dtype, device=x_canon.device),
                d[:, None, None, None].expand(lead + (1,)),
                gamma[None, None, :, None].expand(lead + (1,)),
                m_feats,
            ],
            dim=-1,
        )
        return torch.tanh(feats @ self.W1 + self.b1) @ self.W2

    forward = field


def _channels(net, channels):
    if channels is not None:
        return tuple(channels)
    C = int(getattr(net, "map_channels", len(MAP_CHANNELS)))
    return MAP_CHANNEL_NAMES[:C] if C <= len(MAP_CHANNEL_NAMES) else MAP_CHANNELS


def bfref_map_fn(channels=MAP_CHANNELS, *, size: float = 3.0, resolution: int = 64) -> Callable:
    """The bfref (NumPy, world-frame) counterpart of :func:`bflightning.twins.scene.canonical_map`,
    as a
    ``map_fn(scene, start, goal) -> (C, H, W)`` float64 array for :func:`bfref.sampler.plan`."""
    channels = tuple(channels)

    def map_fn(scene, start, goal):
        sdf = scene.canonical_signed_distance(start, goal, size=size, resolution=resolution)
        planes = {"occupancy": (sdf < 0).astype(np.float64), "sdf": sdf}
        if "sdf_dx" in channels or "sdf_dy" in channels:
            grad = scene.canonical_sdf_gradient(start, goal, size=size, resolution=resolution)
            planes["sdf_dx"], planes["sdf_dy"] = grad[..., 0], grad[..., 1]
        return np.stack([planes[c] for c in channels])

    return map_fn


def random_tasks(
    scenes: Sequence[Scene2D],
    count: int,
    rng: np.random.Generator,
    *,
    margin: float = 0.02,
    min_distance: float = 0.3,
    max_tries: int = 10000,
):
    """``count`` random free tasks, task ``j`` on ``scenes[j % len(scenes)]``.

    Start and goal are uniform in the workspace, at least ``margin`` from every obstacle and wall
    and at least ``min_distance`` apart.

    Returns
    -------
    (task_scenes, start (count, 2), goal (count, 2))
    """
    if not scenes:
        raise ValueError("no scenes to check on")
    task_scenes, starts, goals = [], [], []
    for j in range(count):
        sc = scenes[j % len(scenes)]
        cx, cy, hw, hh, a = sc.workspace
        for _ in range(max_tries):
            local = rng.uniform(-1, 1, (2, 2)) * [hw, hh]
            c, s = np.cos(a), np.sin(a)
            p = np.stack(
                [c * local[:, 0] - s * local[:, 1] + cx, s * local[:, 0] + c * local[:, 1] + cy], -1
            )
            if np.all(sc.signed_distance(p) >= margin) and np.hypot(*(p[1] - p[0])) >= min_distance:
                break
        else:
            raise ValueError(f"found no free task on scene {j % len(scenes)} in {max_tries} tries")
        task_scenes.append(sc)
        starts.append(p[0])
        goals.append(p[1])
    return task_scenes, np.array(starts), np.array(goals)


def _world_velocity(net_field, x_world, start, goal, maps, t, omega, dtype):
    """World-frame velocity of the canonical field at world points (B, K, N, 2), float64."""
    B = start.shape[0]
    x_canon = canon.canonicalize(x_world, start, goal).to(dtype)
    d = canon.goal_canon(start, goal)[:, 0].to(dtype)
    m = maps.to(dtype)
    with torch.no_grad():
        if omega is None:
            v = net_field(x_canon, t, d, m, torch.zeros(B, dtype=torch.bool)).to(torch.float64)
        else:
            mask = torch.cat([torch.zeros(B, dtype=torch.bool), torch.ones(B, dtype=torch.bool)])
            v2 = net_field(
                torch.cat([x_canon, x_canon]), t, torch.cat([d, d]), torch.cat([m, m]), mask
            ).to(torch.float64)
            v = cfg.guided_velocity(v2[:B], v2[B:], omega)
    return canon.velocity_to_world(v, start, goal)


#: prior scale of the check's plans when it is given a bare network (no planner settings)
NET_SIGMA = 0.3


def as_planner(net, *, channels: Sequence[str] | None = None) -> Planner:
    """A Planner around a bare canonical field (e.g. :class:`TinyField`): the 2D task space of
    the net's map attributes, a bridge prior of scale :data:`NET_SIGMA`, unpinned ends, and the
    doubled guidance batch encoded per call (the network needs no ``encode_map``)."""
    space = PlanarSpace(map_channels=_channels(net, channels),
                        map_size=float(getattr(net, "map_size", 3.0)),
                        map_resolution=int(getattr(net, "map_resolution", 64)))
    settings = FlowSettings(sigma=NET_SIGMA, pin_endpoints=False, encode_map_once=False)
    return FlowPlanner(space, net, settings, name="network")


class _Drawn(NamedTuple):
    """The random tasks of one check and their moved copies (world frame)."""

    scenes: list
    moved_scenes: list
    Ts: list
    s: np.ndarray
    g: np.ndarray
    st: torch.Tensor
    gt: torch.Tensor
    mst: torch.Tensor
    mgt: torch.Tensor
    eps: torch.Tensor
    maps: torch.Tensor
    maps_moved: torch.Tensor


def _check_batch(planner, nets, drawn, lo: int, hi: int, *, sigma, steps, omega, t_probe,
                 reference_tasks, ref_map, note) -> None:
    """The velocity, plan and torch-vs-bfref checks of tasks ``lo:hi`` (``note(name, dtype,
    error)`` keeps each check's largest error)."""
    Ts, c = drawn.Ts, slice(lo, hi)
    Tc = Ts[c]

    def T_apply(x, rotate_only=False, Tc=Tc):  # per-task transform of (b, ...) arrays
        x = np.asarray(x)
        return np.stack(
            [(T.rotate(x[i]) if rotate_only else T.apply(x[i])) for i, T in enumerate(Tc)]
        )

    sc_c, mv_c = drawn.scenes[c], drawn.moved_scenes[c]
    st_c, gt_c, ms_c, mg_c = drawn.st[c], drawn.gt[c], drawn.mst[c], drawn.mgt[c]
    eps_c, maps_c, maps_moved_c = drawn.eps[c], drawn.maps[c], drawn.maps_moved[c]
    x_probe = canon.decanonicalize(
        prior.bridge_from_noise(
            torch.zeros(st_c.shape[0], 1, 2, dtype=torch.float64),
            canon.goal_canon(st_c, gt_c)[:, None, :],
            eps_c,
            sigma,
        ),
        st_c,
        gt_c,
    )
    x_probe_moved = torch.as_tensor(T_apply(x_probe.numpy()))
    for dt, net_d in nets.items():
        dtype = next(net_d.parameters()).dtype
        f = net_d.field
        planner_d = dataclasses.replace(planner, net=net_d)
        for name, om in (("unguided", None), ("guided", omega)):
            v = _world_velocity(f, x_probe, st_c, gt_c, maps_c, t_probe, om, dtype)
            v_moved = _world_velocity(
                f, x_probe_moved, ms_c, mg_c, maps_moved_c, t_probe, om, dtype
            )
            note(
                f"velocity_{name}", dt, np.abs(v_moved.numpy() - T_apply(v.numpy(), True)).max()
            )
        plans = {}
        for name, om in (("unguided", None), ("guided", omega)):
            p = planner_d.with_settings(omega=om)
            a = p.plan(st_c, gt_c, sc_c, eps_c, maps=maps_c)
            b = p.plan(ms_c, mg_c, mv_c, eps_c, maps=maps_moved_c)
            plans[name] = a
            note(f"plan_{name}", dt, np.abs(b.numpy() - T_apply(a.numpy())).max())
        ref_field = sampler.bfref_field_from_torch(f, dtype=dtype, null_map=maps_c[0].numpy())
        note("torch_vs_bfref", dt, 0.0)
        for i in range(max(0, min(int(reference_tasks) - lo, st_c.shape[0]))):
            j = lo + i
            r = ref_sampler.plan(
                ref_field,
                drawn.s[j],
                drawn.g[j],
                drawn.eps[j].numpy(),
                sigma=sigma,
                steps=steps,
                omega=omega,
                scene=drawn.scenes[j],
                map_fn=ref_map,
                time_power=planner.settings.time_power,
                average_velocity=planner.settings.average_velocity,
            )
            note("torch_vs_bfref", dt, np.abs(r - plans["guided"][i].numpy()).max())


def check_equivariance(
    planner,
    scenes: Sequence[Scene2D],
    *,
    transforms: int = 16,
    candidates: int = 4,
    steps: int = 2,
    sigma: float | None = None,
    omega: float = 2.0,
    max_translation: float = 10.0,
    reference_tasks: int = 2,
    channels: Sequence[str] | None = None,
    n_waypoints: int | None = None,
    dtypes: Sequence[str] = ("float64", "float32"),
    seed: int = 0,
    batch_size: int = 16,
    map_fn: Callable | None = None,
    tolerances: dict | None = None,
) -> EquivarianceReport:
    """Run every check of the module docstring on ``planner`` (left unchanged; copies of its
    network are cast).

    Runs on the CPU (the network copies are moved there); bfref's side is NumPy. The plans are
    ``planner.plan`` with the bridge prior of Eq. (1) (independent noise per waypoint, whatever
    the planner's ``prior_correlation``), unpinned ends, the check's ``sigma``, ``steps`` and
    ``omega`` and the planner's Euler grid (``time_power``).

    Parameters
    ----------
    planner : 2D flow Planner, or a bare nn.Module with ``field(x_canon, t, goal_distance,
        map_canon, null_mask)`` (e.g. :class:`TinyField`; wrapped by :func:`as_planner`)
    scenes : bfref.scene.Scene2D scenes; task ``j`` lies on ``scenes[j % len(scenes)]``
    transforms : int, number of random tasks, each with its own random SE(2) transform
    candidates, steps, omega : K, Euler steps and guidance weight of the plans
    sigma : float, prior scale of the plans; default the planner's
    max_translation : float, translations uniform in ``[-max_translation, max_translation]^2``
    reference_tasks : int, tasks also planned by bfref for ``torch_vs_bfref``
    channels : map channel names of a bare network, default from ``net.map_channels``
        (the first C of ``("occupancy", "sdf", "sdf_dx", "sdf_dy")``); a Planner's are its task
        space's
    n_waypoints : N, default ``net.n_waypoints`` (or 16)
    dtypes : network dtypes to check, default both
    seed : int, seeds the tasks, transforms, noise and ``t`` (a local generator; nothing global)
    batch_size : int, tasks per batched network call (bounds memory for many transforms)
    map_fn : callable ``(scene, start, goal) -> (C, H, W)`` tensor, optional; default
        :func:`bflightning.twins.scene.canonical_map` (replace it only to test the check itself)
    tolerances : dict, overrides of :data:`TOLERANCES`

    Returns
    -------
    EquivarianceReport
    """
    if not isinstance(planner, Planner):
        planner = as_planner(planner, channels=channels)
    if planner.method != "flow" or not isinstance(planner.space, PlanarSpace):
        raise ValueError(f"check_equivariance checks 2D flow planners, got {planner.name} "
                         f"({planner.method}, {planner.space.kind})")
    net = planner.net
    sigma = planner.settings.sigma if sigma is None else float(sigma)
    # the plans bfref also makes: Eq. (1)'s independent bridge noise (bfref.sampler.plan has no
    # correlated prior), on the planner's own Euler grid
    planner = planner.with_settings(prior="bridge", prior_correlation="independent",
                                    pin_endpoints=False, sigma=sigma, steps=steps)
    tol = {**TOLERANCES, **(tolerances or {})}
    rng = np.random.default_rng(seed)
    channels = planner.space.map_channels
    size, res = planner.space.map_size, planner.space.map_resolution
    N = int(n_waypoints or getattr(net, "n_waypoints", 16))
    B, K, batch_size = int(transforms), int(candidates), int(batch_size)
    if B < 1 or K < 1 or batch_size < 1:
        raise ValueError(
            f"transforms, candidates and batch_size must be >= 1, got {transforms}, "
            f"{candidates}, {batch_size}"
        )
    dtypes = tuple(dtypes)
    if not dtypes or any(dt not in ("float64", "float32") for dt in dtypes):
        raise ValueError(
            f"dtypes must be a non-empty subset of ('float64', 'float32'), got {dtypes}"
        )

    task_scenes, s, g = random_tasks(scenes, B, rng)
    Ts = [random_se2(rng, max_translation=max_translation) for _ in range(B)]
    moved_scenes = [
        sc.transformed(T.theta, T.translation) for sc, T in zip(task_scenes, Ts, strict=True)
    ]
    Ms = np.array([T.apply(p) for T, p in zip(Ts, s, strict=True)])
    Mg = np.array([T.apply(p) for T, p in zip(Ts, g, strict=True)])
    eps = torch.as_tensor(rng.standard_normal((B, K, N, 2)))
    t_probe = float(rng.uniform(0.0, 1.0))

    if map_fn is None:

        def map_fn(sc, st, gl):
            return canonical_map(sc, st, gl, size=size, resolution=res, channels=channels)

    st, gt, mst, mgt = (torch.as_tensor(a) for a in (s, g, Ms, Mg))
    maps = sampler.canonical_maps(task_scenes, st, gt, map_fn=map_fn)
    maps_moved = sampler.canonical_maps(moved_scenes, mst, mgt, map_fn=map_fn)
    report = EquivarianceReport()
    add = lambda name, dt, err: report.checks.append(  # noqa: E731
        Check(name, dt, float(err), float(tol[(name, dt)]))
    )
    err64 = (maps_moved - maps).abs().max()
    if "occupancy" in channels:  # must be identical: count it as infinite error otherwise
        occ = channels.index("occupancy")
        if not torch.equal(maps_moved[:, occ], maps[:, occ]):
            err64 = torch.tensor(float("inf"))
    add("canonical_map", "float64", err64)
    if "float32" in dtypes:
        add("canonical_map", "float32", (maps_moved.float() - maps.float()).abs().max())

    torch_dtypes = {"float64": torch.float64, "float32": torch.float32}
    nets = {dt: copy.deepcopy(net).to("cpu", torch_dtypes[dt]).eval() for dt in dtypes}
    errors: dict[tuple[str, str], float] = {}

    def note(name, dt, err):
        errors[(name, dt)] = max(errors.get((name, dt), 0.0), float(err))

    ref_map = bfref_map_fn(channels, size=size, resolution=res)
    drawn = _Drawn(task_scenes, moved_scenes, Ts, s, g, st, gt, mst, mgt, eps, maps, maps_moved)
    for lo in range(0, B, batch_size):
        _check_batch(planner, nets, drawn, lo, min(lo + batch_size, B), sigma=sigma, steps=steps,
                     omega=omega, t_probe=t_probe, reference_tasks=reference_tasks,
                     ref_map=ref_map, note=note)
    names = ("velocity_unguided", "velocity_guided", "plan_unguided", "plan_guided",
             "torch_vs_bfref")
    for dt in dtypes:
        for name in names:
            add(name, dt, errors[(name, dt)])
    return report
