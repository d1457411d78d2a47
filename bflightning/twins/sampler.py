"""Euler integration and the Canonicalize-Infer-Decanonicalize planner, torch twin of
:mod:`bfref.sampler` (Algorithm 2, Eqs. (7), (13) of docs/method.md).

Canonicalization, the prior, the Euler state and decanonicalization run in float64; only the
field is fed ``dtype`` (default float32), so the canonical inputs of a moved task are the same
numbers. The canonical map is computed once per task per :func:`plan` call, never per step.

Mirrors bfref.sampler.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch

from bflightning.twins import canon, cfg, frames, prior
from bflightning.twins._validate import as_float_tensor, check_sigma, check_steps
from bflightning.twins.scene import DEFAULT_MAP_RESOLUTION, DEFAULT_MAP_SIZE, Scene2D, canonical_map
from bfref import sampler as _ref_sampler

__all__ = ["euler", "euler_grid", "euler_times", "plan", "bfref_field_from_torch", "canonical_maps",
           "average_euler", "average_velocity"]


def euler_times(steps, time_power=1.0):
    """The Euler steps' times ``t_k = (k / steps) ** time_power``, ``(steps + 1,)`` float64
    tensor; twin of :func:`bfref.sampler.euler_times` (1 is Eq. (7)'s uniform grid)."""
    return torch.as_tensor(_ref_sampler.euler_times(steps, time_power))


#: the step times and lengths as Python floats, shared with the spec (no array type involved)
euler_grid = _ref_sampler.euler_grid


def euler(field: Callable, x0, steps, *, time_power: float = 1.0, return_path: bool = False):
    """Integrate ``dx/dt = field(x, t)`` from 0 to 1 in ``steps`` Euler steps, Eq. (7), on the
    grid of :func:`euler_times` (uniform at the default ``time_power = 1``).

    Mirrors bfref.sampler.euler; the state keeps the dtype/device of ``x0`` and the field's output
    is cast to it.

    Parameters
    ----------
    field : callable ``(x, t) -> v``, ``t`` a Python float
    x0 : (..., N, d) tensor
    steps : int >= 1
    time_power : float > 0, default 1.0
    return_path : bool, default False; return every state ``(steps + 1, ...)``

    Returns
    -------
    x1 : (..., N, d) tensor, or the path ``(steps + 1, ..., N, d)``
    """
    steps = check_steps(steps)
    x = as_float_tensor(x0, "x0")
    ts, dts = euler_grid(steps, time_power)
    path = [x]
    for k in range(steps):
        v = torch.as_tensor(field(x, ts[k])).to(dtype=x.dtype, device=x.device)
        if v.shape != x.shape:
            raise ValueError(f"field returned shape {tuple(v.shape)}, expected {tuple(x.shape)}")
        x = x + dts[k] * v
        path.append(x)
    return torch.stack(path) if return_path else x


def average_euler(field: Callable, x0, steps, *, time_power: float = 1.0,
                  return_path: bool = False):
    """Integrate the flow in ``steps`` steps of its average velocity, Eq. (20):
    ``x_{k+1} = x_k + h_k u(x_k, t_k, h_k)``, ``h_k = t_{k+1} - t_k`` on the grid of
    :func:`euler_times`.

    Mirrors bfref.sampler.average_euler; the state keeps the dtype/device of ``x0`` and the
    field's output is cast to it.

    Parameters
    ----------
    field : callable ``(x, t, h) -> u``, ``t`` and ``h`` Python floats
    x0 : (..., N, d) tensor
    steps : int >= 1
    time_power : float > 0, default 1.0
    return_path : bool, default False; return every state ``(steps + 1, ...)``

    Returns
    -------
    x1 : (..., N, d) tensor, or the path ``(steps + 1, ..., N, d)``
    """
    steps = check_steps(steps)
    x = as_float_tensor(x0, "x0")
    ts, dts = euler_grid(steps, time_power)
    path = [x]
    for k in range(steps):
        u = torch.as_tensor(field(x, ts[k], dts[k])).to(dtype=x.dtype, device=x.device)
        if u.shape != x.shape:
            raise ValueError(f"field returned shape {tuple(u.shape)}, expected {tuple(x.shape)}")
        x = x + dts[k] * u
        path.append(x)
    return torch.stack(path) if return_path else x


def average_velocity(field: Callable, x, t, h, *, substeps: int = 64):
    """The average velocity of ``field`` from ``t`` over ``h``, Eq. (17), by RK4 quadrature in
    ``substeps`` substeps (``h = 0``: ``field(x, t)``).

    Mirrors bfref.sampler.average_velocity; runs in the dtype/device of ``x``.

    Parameters
    ----------
    field : callable ``(x, t) -> v``, ``t`` a Python float
    x : (..., N, d) tensor; t : float in [0, 1]; h : float >= 0; substeps : int >= 1

    Returns
    -------
    u : (..., N, d) tensor
    """
    x = as_float_tensor(x, "x")
    t, h = float(t), float(h)
    if not (np.isfinite(t) and np.isfinite(h) and t >= 0 and h >= 0):
        raise ValueError(f"t and h must be finite numbers >= 0, got {t}, {h}")
    substeps = int(substeps)
    if substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got {substeps}")

    def f(y, s):
        return torch.as_tensor(field(y, s)).to(dtype=x.dtype, device=x.device)

    if h == 0.0:
        return f(x, t)
    dt = h / substeps
    y = x
    for i in range(substeps):
        s = t + i * dt
        k1 = f(y, s)
        k2 = f(y + 0.5 * dt * k1, s + 0.5 * dt)
        k3 = f(y + 0.5 * dt * k2, s + 0.5 * dt)
        k4 = f(y + dt * k3, s + dt)
        y = y + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return (y - x) / h


def canonical_maps(
    scenes: Sequence[Scene2D],
    start,
    goal,
    *,
    map_size: float = DEFAULT_MAP_SIZE,
    map_resolution: int = DEFAULT_MAP_RESOLUTION,
    map_fn: Callable | None = None,
):
    """The canonical maps of a task batch, once per task.

    Parameters
    ----------
    scenes : sequence of B bfref.scene.Scene2D
    start, goal : (B, 2) float64 tensors, world frame
    map_fn : callable ``(scene, start (2,), goal (2,)) -> (C, H, W)`` tensor, optional; default
        :func:`bflightning.twins.scene.canonical_map` with ``size=map_size``,
        ``resolution=map_resolution``

    Returns
    -------
    map_canon : (B, C, H, W) float64 tensor
    """
    start = as_float_tensor(start, "start", last_dim=2, dtype=torch.float64)
    goal = as_float_tensor(goal, "goal", last_dim=2, dtype=torch.float64, device=start.device)
    if start.ndim != 2 or len(scenes) != start.shape[0]:
        raise ValueError(
            f"scenes has {len(scenes)} entries for start of shape {tuple(start.shape)}"
        )
    fn = map_fn or (
        lambda sc, s, g: canonical_map(sc, s, g, size=map_size, resolution=map_resolution)
    )
    maps = [
        torch.as_tensor(fn(sc, start[b], goal[b])).to(device=start.device, dtype=torch.float64)
        for b, sc in enumerate(scenes)
    ]
    shapes = {tuple(m.shape) for m in maps}
    if len(shapes) != 1 or len(next(iter(shapes))) != 3:
        raise ValueError(f"map_fn must return (C, H, W) maps of one shape, got {sorted(shapes)}")
    return torch.stack(maps)


def _plan_canonical(
    field,
    start,
    goal,
    eps,
    *,
    sigma,
    steps,
    omega,
    scenes,
    map_size,
    map_resolution,
    map_fn,
    pin_endpoints,
    return_path,
    dtype,
    prior_name,
    canonicalize=True,
    time_power=1.0,
    average_velocity=False,
):
    """Steps 1-3 of :func:`plan`: returns ``(x_frame, frame_start, frame_goal)`` as float64
    tensors (the frame's reference segment is the task itself when ``canonicalize``)."""
    steps = check_steps(steps)
    sigma = check_sigma(sigma)
    start = as_float_tensor(start, "start", last_dim=2, dtype=torch.float64)
    goal = as_float_tensor(goal, "goal", last_dim=2, dtype=torch.float64, device=start.device)
    eps = as_float_tensor(eps, "eps", last_dim=2, dtype=torch.float64, device=start.device)
    if start.ndim != 2 or goal.shape != start.shape:
        raise ValueError(
            f"start and goal must have shape (B, 2), got {tuple(start.shape)}, {tuple(goal.shape)}"
        )
    B = start.shape[0]
    if eps.ndim != 4 or eps.shape[0] != B:
        raise ValueError(f"eps must have shape (B={B}, K, N, 2), got {tuple(eps.shape)}")
    g_canon = canon.goal_canon(start, goal)  # (B, 2); raises on start == goal
    fs, fg = frames.reference_segment(start, goal, canonicalize)
    ends = None
    if not canonicalize:  # the world frame: the task's endpoints in the fixed reference frame
        ends = frames.endpoints_in_frame(start, goal, fs, fg)
        g_canon = canon.goal_canon(fs, fg)
    distance = g_canon[:, 0]
    if omega is not None:
        omega = float(omega)
        if not np.isfinite(omega):
            raise ValueError(f"omega must be finite, got {omega}")
        if scenes is None:
            raise ValueError("omega (guidance) needs scenes: there is no map to guide with")
    if scenes is None:
        map_in = None
    else:
        if isinstance(scenes, Scene2D):
            raise ValueError("scenes must be a list of B Scene2D (one per task), got one Scene2D")
        map_in = canonical_maps(
            scenes, fs, fg, map_size=map_size, map_resolution=map_resolution, map_fn=map_fn
        ).to(dtype)
    d_in = distance.to(dtype)
    no_null = torch.zeros(B, dtype=torch.bool, device=start.device)
    extra = () if ends is None else (ends.to(dtype),)
    if omega is not None:
        map_in = torch.cat([map_in, map_in])
        d_in = torch.cat([d_in, d_in])
        null_mask = torch.cat([no_null, ~no_null])
        extra = tuple(torch.cat([e, e]) for e in extra)
    else:
        null_mask = no_null if scenes is not None else ~no_null

    def canonical_field(x, t, *h):  # h: the step length of an average-velocity field
        xin = x.to(dtype)
        kw = {"interval": h[0]} if h else {}
        if omega is None:
            v = field(xin, t, d_in, map_in, null_mask, *extra, **kw).to(torch.float64)
        else:
            v2 = field(torch.cat([xin, xin]), t, d_in, map_in, null_mask, *extra,
                       **kw).to(torch.float64)
            v = cfg.guided_velocity(v2[:B], v2[B:], omega)
        if pin_endpoints:
            v = v.clone()
            v[..., 0, :] = 0.0
            v[..., -1, :] = 0.0
        return v

    if ends is None:
        s_in, g_in = torch.zeros_like(g_canon), g_canon
    else:
        s_in, g_in = ends[:, :2], ends[:, 2:]
    if prior_name == "bridge":
        x0_canon = prior.bridge_from_noise(s_in[:, None, :], g_in[:, None, :], eps, sigma)
    else:  # plain flow matching: x0 = eps, endpoints in-painted
        x0_canon = eps.clone()
        x0_canon[..., 0, :] = s_in[:, None, :]
        x0_canon[..., -1, :] = g_in[:, None, :]
    integrate = average_euler if average_velocity else euler
    with torch.no_grad():
        return integrate(canonical_field, x0_canon, steps, time_power=time_power,
                         return_path=return_path), fs, fg


def plan(
    field: Callable,
    start,
    goal,
    eps,
    *,
    sigma,
    steps,
    omega=None,
    scenes: Sequence[Scene2D] | None = None,
    map_size: float = DEFAULT_MAP_SIZE,
    map_resolution: int = DEFAULT_MAP_RESOLUTION,
    map_fn: Callable | None = None,
    pin_endpoints: bool = False,
    return_path: bool = False,
    frame: str = "world",
    prior: str = "bridge",
    time_power: float = 1.0,
    average_velocity: bool = False,
    dtype: torch.dtype = torch.float32,
    canonicalize: bool = True,
):
    """Plan a batch of tasks with a canonical vector field: Canonicalize, Infer, Decanonicalize.

    Mirrors bfref.sampler.plan, generalised to a task batch: ``start``, ``goal`` are ``(B, 2)``,
    ``eps`` is ``(B, K, N, 2)``, ``scene`` becomes ``scenes`` (a list of B scenes) and the field is
    the batched torch field below. Torch-only keyword: ``dtype``. Runs under ``torch.no_grad()``.

    1. the canonical goal distance and, with scenes, the canonical maps (once per task);
    2. the bridge prior in the canonical frame from ``eps``, Eq. (1), in float64;
    3. Euler integration in float64 of the field (fed ``dtype``), guided by Eq. (6) when ``omega``
       is given, both branches in ONE batched field call;
    4. the result mapped back to the world, Eq. (11), in float64.

    Parameters
    ----------
    field : callable ``(x_canon, t, goal_distance, map_canon, null_mask) -> v_canon``
        ``x_canon`` (B', K, N, 2) in ``dtype``, ``t`` a Python float, ``goal_distance`` (B',),
        ``map_canon`` (B', C, H, W) in ``dtype`` or None (no scenes), ``null_mask`` (B',) bool
        (True: the unconditional branch). With ``omega``, ``B' = 2B``: the task batch concatenated
        with itself, maps ``[M, M]`` and ``null_mask`` ``[False]*B + [True]*B``; the output is
        split into ``v_cond, v_uncond``.
    start, goal : (B, 2) tensors, world frame (converted to float64)
    eps : (B, K, N, 2) tensor, standard normal noise, canonical frame (converted to float64)
    sigma : float >= 0, bridge prior scale
    steps : int >= 1, Euler steps
    omega : float, optional; guidance weight (needs scenes)
    scenes : list of B bfref.scene.Scene2D, optional; None feeds ``map_canon=None`` with
        ``null_mask`` all True
    map_size, map_resolution : map window side (default 3.0) and cells per side (default 64)
    map_fn : callable ``(scene, start (2,), goal (2,)) -> (C, H, W)`` tensor, optional; default
        :func:`bflightning.twins.scene.canonical_map` (occupancy and sdf channels)
    pin_endpoints : bool, default False; zero the velocity of the first and last waypoint
    return_path : bool, default False; return every state ``(steps + 1, B, K, N, 2)``
    frame : {"world", "canon"}, default "world"; "canon" returns the canonical result before
        decanonicalization (bit-identical for a quarter-turned task)
    prior : {"bridge", "gaussian"}, default "bridge"; "gaussian": ``x0 = eps`` with its end
        waypoints in-painted to the canonical start and goal (plain flow matching)
    time_power : float > 0, default 1.0; the Euler grid ``t_k = (k / steps) ** time_power``
        (:func:`euler_times`; 1 is Eq. (7)'s uniform grid)
    average_velocity : bool, default False; True: ``field`` is an average-velocity field, called
        with the step length as the keyword ``interval`` (a float), and the steps are
        :func:`average_euler`'s (Eq. (20))
    dtype : torch dtype fed to the field (default float32); its output is cast back to float64
    canonicalize : bool, default True. False (torch only; the non-canonicalized baselines) plans
        in the fixed world frame of :mod:`bflightning.twins.frames` instead of each task's canonical
        frame: the maps, the prior and the state live in that frame, ``frame="canon"`` returns
        the state in it, and ``field`` is called with a sixth argument, the task's endpoints in
        that frame ``(B', 4)`` (see :meth:`bflightning.nets.PlannerNet.field`). Not
        SE(2)-equivariant.

    Returns
    -------
    x : (B, K, N, 2) float64 tensor (or the path), in ``frame``
    """
    if frame not in ("world", "canon"):
        raise ValueError(f"frame must be 'world' or 'canon', got {frame!r}")
    if prior not in ("bridge", "gaussian"):
        raise ValueError(f"prior must be 'bridge' or 'gaussian', got {prior!r}")
    x_canon, start, goal = _plan_canonical(
        field,
        start,
        goal,
        eps,
        sigma=sigma,
        steps=steps,
        omega=omega,
        scenes=scenes,
        map_size=map_size,
        map_resolution=map_resolution,
        map_fn=map_fn,
        pin_endpoints=pin_endpoints,
        return_path=return_path,
        dtype=dtype,
        prior_name=prior,
        canonicalize=bool(canonicalize),
        time_power=time_power,
        average_velocity=bool(average_velocity),
    )
    if frame == "canon":
        return x_canon
    if return_path:
        return canon.decanonicalize(x_canon.movedim(0, 1), start, goal).movedim(1, 0)
    return canon.decanonicalize(x_canon, start, goal)


def bfref_field_from_torch(
    net_field: Callable, *, dtype: torch.dtype = torch.float32, null_map=None
):
    """Wrap a batched torch field as a bfref field, for torch-vs-bfref comparisons on the same
    weights.

    The result is ``field(x_canon, t, goal_canon, map_canon) -> v_canon`` (NumPy, float64) as
    :func:`bfref.sampler.plan` expects (with a fifth argument ``h``, passed to ``net_field`` as
    ``interval=h``, for ``average_velocity``): ``x_canon`` of any shape ``(..., N, 2)`` becomes
    one task ``(1, K, N, 2)`` in ``dtype``; ``map_canon`` ``(H, W)`` or ``(C, H, W)`` becomes
    ``(1, C, H, W)``;
    ``map_canon is None`` calls the torch field with ``null_mask = [True]`` and the map
    ``null_map`` (a ``(C, H, W)`` array; default None passes None, for fields that accept it;
    a network that ignores masked maps gives the same result for any stand-in).

    Parameters
    ----------
    net_field : callable, the batched torch field of :func:`plan` (on the CPU: the adapter makes
        CPU tensors)
    dtype : torch dtype fed to ``net_field``, default float32
    null_map : (C, H, W) array or tensor, optional
    """
    null = None if null_map is None else torch.as_tensor(np.asarray(null_map), dtype=dtype)[None]
    cache: dict = {}

    def field(x_canon, t, goal_canon, map_canon, *h):  # h: an average-velocity step length
        x = np.asarray(x_canon, dtype=np.float64)
        shape = x.shape
        xin = torch.as_tensor(x.reshape((1, -1) + shape[-2:])).to(dtype)
        d = torch.as_tensor(np.asarray(goal_canon, dtype=np.float64)[:1]).to(dtype)
        if map_canon is None:
            m, mask = null, torch.ones(1, dtype=torch.bool)
        else:
            if cache.get("array") is not map_canon:  # bfref passes the same map at every step:
                m = torch.as_tensor(np.asarray(map_canon, dtype=np.float64)).to(dtype)
                cache["array"], cache["tensor"] = (
                    map_canon,
                    (m[None, None] if m.ndim == 2 else m[None]),
                )
            m = cache["tensor"]  # one tensor per map, so a network may cache its map encoding
            mask = torch.zeros(1, dtype=torch.bool)
        kw = {"interval": float(h[0])} if h else {}
        with torch.no_grad():
            v = net_field(xin, float(t), d, m, mask, **kw)
        return v.to(torch.float64).numpy().reshape(shape)

    return field
