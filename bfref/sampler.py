"""Euler integration of the flow, the average-velocity sampler and the
Canonicalize-Infer-Decanonicalize planner (Algorithm 2 and Eqs. (7), (13), (17), (20) of
docs/method.md)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from bfref import canon, cfg
from bfref._validate import (
    as_float_array,
    check_int,
    check_number,
    check_sigma,
    check_steps,
    check_time_power,
)
from bfref.prior import bridge_from_noise
from bfref.scene import DEFAULT_MAP_RESOLUTION, DEFAULT_MAP_SIZE, Scene2D

__all__ = ["euler", "euler_grid", "euler_times", "plan", "average_euler", "average_velocity"]


def euler_times(steps, time_power=1.0):
    """The times of the Euler steps, ``t_k = (k / steps) ** time_power`` for ``k = 0..steps``.

    ``time_power = 1`` is Eq. (7)'s uniform grid. A power below 1 makes the first steps longer and
    the last ones shorter (with 2 steps the middle time is ``0.5 ** time_power``: 0.707 at 0.5).

    Parameters
    ----------
    steps : int >= 1
    time_power : float > 0, default 1.0

    Returns
    -------
    t : (steps + 1,) float64 array, ``t[0] = 0``, ``t[-1] = 1``, increasing

    Examples
    --------
    >>> euler_times(2)
    array([0. , 0.5, 1. ])
    >>> euler_times(2, 0.5).round(4)
    array([0.    , 0.7071, 1.    ])
    """
    steps = check_steps(steps)
    time_power = check_time_power(time_power)
    return np.array([(k / steps) ** time_power for k in range(steps + 1)], dtype=np.float64)


def euler(field: Callable, x0, steps, *, time_power: float = 1.0, return_path: bool = False):
    """Integrate ``dx/dt = field(x, t)`` from ``t = 0`` to ``1`` in ``steps`` Euler steps,
    Eq. (7): ``x_{k+1} = x_k + (1/steps) field(x_k, k/steps)``; with ``time_power`` other than 1
    on the grid of :func:`euler_times`, ``x_{k+1} = x_k + (t_{k+1} - t_k) field(x_k, t_k)``.

    Parameters
    ----------
    field : callable ``(x, t) -> v`` with ``x, v`` of the shape of ``x0`` and ``t`` a Python float
    x0 : (..., N, d) float array
    steps : int >= 1
    time_power : float > 0, default 1.0 (the uniform grid of Eq. (7), bit for bit)
    return_path : bool, default False; if True return every state ``(steps + 1, ...)``, ``[0]`` is
        ``x0`` and ``[-1]`` the result

    Returns
    -------
    x1 : (..., N, d) float array, or the path ``(steps + 1, ..., N, d)``

    Examples
    --------
    >>> euler(lambda x, t: np.ones_like(x), np.zeros((1, 2)), 4)
    array([[1., 1.]])
    >>> euler(lambda x, t: np.full_like(x, t), np.zeros((1, 1)), 2, time_power=0.5).round(4)
    array([[0.2071]])
    """
    steps = check_steps(steps)
    x = as_float_array(x0, "x0")
    ts, dts = euler_grid(steps, time_power)
    path = [x]
    for k in range(steps):
        v = np.asarray(field(x, ts[k]), dtype=np.float64)
        if v.shape != x.shape:
            raise ValueError(f"field returned shape {v.shape}, expected {x.shape}")
        x = x + dts[k] * v
        path.append(x)
    return np.stack(path) if return_path else x


def euler_grid(steps, time_power=1.0) -> tuple[list[float], list[float]]:
    """The start time and length of each Euler step, as Python floats: ``(t_k, t_{k+1} - t_k)``
    for ``k = 0..steps-1`` on the grid of :func:`euler_times`. At ``time_power = 1`` they are
    ``k / steps`` and ``1 / steps`` exactly, as Eq. (7) writes them.

    Examples
    --------
    >>> euler_grid(4)
    ([0.0, 0.25, 0.5, 0.75], [0.25, 0.25, 0.25, 0.25])
    """
    steps = check_steps(steps)
    if check_time_power(time_power) == 1.0:
        return [k / steps for k in range(steps)], [1.0 / steps] * steps
    t = euler_times(steps, time_power).tolist()
    return t[:-1], [t[k + 1] - t[k] for k in range(steps)]


def average_euler(field: Callable, x0, steps, *, time_power: float = 1.0,
                  return_path: bool = False):
    """Integrate the flow in ``steps`` steps of its average velocity, Eq. (20):
    ``x_{k+1} = x_k + h_k u(x_k, t_k, h_k)`` with ``h_k = t_{k+1} - t_k`` on the grid of
    :func:`euler_times` (the grid of :func:`euler`). With the exact average velocity of a field
    (Eq. (17)) every step lands on that field's ODE solution, whatever ``steps`` and the grid;
    with ``u(x, t, h) = v(x, t)`` it is :func:`euler` bit for bit.

    Parameters
    ----------
    field : callable ``(x, t, h) -> u``, ``x, u`` of the shape of ``x0``, ``t`` the step's start
        and ``h`` its length, Python floats with ``0 <= t < t + h <= 1``
    x0 : (..., N, d) float array, the prior sample (``t = 0``)
    steps : int >= 1
    time_power : float > 0, default 1.0 (uniform steps ``t_k = k / steps``)
    return_path : bool, default False; if True return every state ``(steps + 1, ...)``

    Returns
    -------
    x1 : (..., N, d) float array (``t = 1``), or the path ``(steps + 1, ..., N, d)``

    Examples
    --------
    The exact average velocity of ``v = x`` is ``u = (e^h - 1) / h x``: one step gives ``e x0``.

    >>> u = lambda x, t, h: np.expm1(h) / h * x
    >>> average_euler(u, np.ones((1, 1)), 1).round(6)
    array([[2.718282]])
    >>> average_euler(u, np.ones((1, 1)), 3, time_power=0.5).round(6)
    array([[2.718282]])
    """
    steps = check_steps(steps)
    x = as_float_array(x0, "x0")
    ts, dts = euler_grid(steps, time_power)
    path = [x]
    for k in range(steps):
        u = np.asarray(field(x, ts[k], dts[k]), dtype=np.float64)
        if u.shape != x.shape:
            raise ValueError(f"field returned shape {u.shape}, expected {x.shape}")
        x = x + dts[k] * u
        path.append(x)
    return np.stack(path) if return_path else x


def average_velocity(field: Callable, x, t, h, *, substeps: int = 64):
    """The average velocity of a field over one step, Eq. (17), by quadrature:
    ``u(x, t, h) = (x(t + h) - x) / h`` with ``x(s)`` the solution of ``dx/ds = field(x, s)``
    from ``x(t) = x``, integrated by the classical Runge-Kutta method (RK4) in ``substeps``
    substeps (error ``O((h / substeps)^4)``). ``h = 0`` returns ``field(x, t)``.

    The reference the trained average velocity approximates, for tests and oracles; the
    planner never calls it.

    Parameters
    ----------
    field : callable ``(x, t) -> v`` as :func:`euler` takes it
    x : (..., N, d) float array, the state at ``t``
    t : float in [0, 1], the step's start
    h : float >= 0, the step's length (``t + h <= 1`` for a flow's field)
    substeps : int >= 1, RK4 substeps, default 64

    Returns
    -------
    u : (..., N, d) float array

    Examples
    --------
    >>> average_velocity(lambda x, t: x, np.ones((1, 1)), 0.0, 1.0).round(6)
    array([[1.718282]])
    """
    x = as_float_array(x, "x")
    t = check_number(t, "t", minimum=0.0)
    h = check_number(h, "h", minimum=0.0)
    substeps = check_int(substeps, "substeps", minimum=1)

    def f(y, s):
        return np.asarray(field(y, s), dtype=np.float64)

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


def plan(field: Callable, start, goal, eps, *, sigma, steps, omega=None,
         scene: Scene2D | None = None, map_size: float = DEFAULT_MAP_SIZE,
         map_resolution: int = DEFAULT_MAP_RESOLUTION, map_fn: Callable | None = None,
         pin_endpoints: bool = False, return_path: bool = False, frame: str = "world",
         prior: str = "bridge", time_power: float = 1.0, average_velocity: bool = False):
    """Plan one task with a canonical vector field: Canonicalize, Infer, Decanonicalize.

    1. the canonical goal ``goal_canon = (||goal - start||, 0)`` and, with a scene, the canonical
       map (sampled from the geometry once per task, never per step);
    2. the bridge prior in the canonical frame from ``eps``, Eq. (1);
    3. Euler integration of the canonical field, guided by Eq. (6) when ``omega`` is given;
    4. the result mapped back to the world, Eq. (11).

    Parameters
    ----------
    field : callable ``(x_canon, t, goal_canon, map_canon) -> v_canon``
        ``x_canon`` of the shape of ``eps``, ``t`` a Python float, ``goal_canon`` ``(2,)``,
        ``map_canon`` the canonical map or ``None`` for the unconditional (null-map) branch.
    start, goal : (2,) float arrays, world frame
    eps : (K, N, 2) float array (or any ``(..., N, 2)``), standard normal noise, canonical frame
    sigma : float >= 0, bridge prior scale
    steps : int >= 1, Euler steps
    omega : float, optional; guidance weight. ``None`` calls the field once per step with the map
        (or with ``None`` when there is no scene); a value needs a scene and evaluates both
        branches.
    scene : Scene2D, optional
    map_size, map_resolution : window side (default 3.0) and cells per side (default 64)
    map_fn : callable ``(scene, start, goal) -> array``, optional; replaces the default map
        ``scene.canonical_occupancy(start, goal, size=map_size, resolution=map_resolution)``
        as float64 ``(H, W)``
    pin_endpoints : bool, default False; zero the velocity of the first and last waypoint
    return_path : bool, default False; return every state ``(steps + 1, ..., N, 2)``
    frame : {"world", "canon"}, default "world"; "canon" returns the result in the task's canonical
        frame, before decanonicalization (bit-identical for a quarter-turned task)
    prior : {"bridge", "gaussian"}, default "bridge". "gaussian" is plain flow matching's prior (the
        FlowMP-style baseline): ``x0 = eps`` in the canonical frame with its first and last
        waypoints in-painted to the canonical start and goal (``sigma`` is then unused); with
        ``pin_endpoints=True`` they stay in-painted at every step.
    time_power : float > 0, default 1.0; the Euler grid ``t_k = (k / steps) ** time_power``
        (:func:`euler_times`; 1 is Eq. (7)'s uniform grid)
    average_velocity : bool, default False; True: ``field`` is an average-velocity field
        ``(x_canon, t, goal_canon, map_canon, h) -> u_canon`` (Eq. (17), a fifth argument, the
        step length) and the steps are :func:`average_euler`'s (Eq. (20)); guidance mixes the
        two branches' average velocities by Eq. (6)

    Returns
    -------
    x : (..., N, 2) float array (or the path), in ``frame``
    """
    if frame not in ("world", "canon"):
        raise ValueError(f"frame must be 'world' or 'canon', got {frame!r}")
    if prior not in ("bridge", "gaussian"):
        raise ValueError(f"prior must be 'bridge' or 'gaussian', got {prior!r}")
    steps = check_steps(steps)
    sigma = check_sigma(sigma)
    start = as_float_array(start, "start", last_dim=2)
    goal = as_float_array(goal, "goal", last_dim=2)
    eps = as_float_array(eps, "eps", last_dim=2, min_ndim=2)
    if start.shape != (2,) or goal.shape != (2,):
        raise ValueError(
            "plan takes one task: start and goal of shape (2,), "
            f"got {start.shape}, {goal.shape}"
        )
    g_canon = canon.goal_canon(start, goal)
    if omega is not None:
        omega = float(as_float_array(omega, "omega"))
        if scene is None:
            raise ValueError("omega (guidance) needs a scene: there is no map to guide with")
    if scene is None:
        map_canon = None
    elif map_fn is not None:
        map_canon = map_fn(scene, start, goal)
    else:
        map_canon = scene.canonical_occupancy(start, goal, size=map_size,
                                              resolution=map_resolution).astype(np.float64)

    def canonical_field(x, t, *h):  # h: the step length of an average-velocity field
        if omega is None:
            v = field(x, t, g_canon, map_canon, *h)
        else:
            v = cfg.guided_velocity(
                field(x, t, g_canon, map_canon, *h), field(x, t, g_canon, None, *h), omega
            )
        v = np.array(v, dtype=np.float64)
        if pin_endpoints:
            v[..., 0, :] = 0.0
            v[..., -1, :] = 0.0
        return v

    if prior == "bridge":
        x0_canon = bridge_from_noise(np.zeros(2), g_canon, eps, sigma)
    else:
        x0_canon = eps.copy()
        x0_canon[..., 0, :] = 0.0
        x0_canon[..., -1, :] = g_canon
    integrate = average_euler if average_velocity else euler
    x_canon = integrate(canonical_field, x0_canon, steps, time_power=time_power,
                        return_path=return_path)
    return x_canon if frame == "canon" else canon.decanonicalize(x_canon, start, goal)
