"""Planning a batch of tasks with a :class:`bflightning.nets.PlannerNet`: :func:`plan_with_net`.

The network classes live in :mod:`bflightning.nets`; this module keeps only the planning helper
until the planner object replaces it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # annotation only: the classes are not re-exported from here
    from bflightning.nets import PlannerNet

__all__ = ["plan_with_net"]


def plan_with_net(net: PlannerNet, start, goal, eps, scenes, *, sigma, steps, omega=None,
                  pin_endpoints=False, prior_kind="bridge", map_channels=("occupancy", "sdf"),
                  map_size=3.0, map_resolution=64, canonicalize=True):
    """Plan a batch of tasks with a :class:`PlannerNet` through :func:`bflightning.sampler.plan`.

    Parameters
    ----------
    net : PlannerNet; its dtype is the dtype fed to the field
    start, goal : (B, 2) tensors, world frame
    eps : (B, K, N, 2) tensor, standard normal noise, canonical frame
    scenes : list of B Scene2D
    sigma, steps, omega, pin_endpoints : as :func:`bflightning.sampler.plan`
    prior_kind : "bridge" (default) or "gaussian" (plain flow matching: ``x0 = eps`` with the end
        waypoints in-painted; ``pin_endpoints`` keeps them in-painted), the ``prior`` of
        :func:`bflightning.sampler.plan`
    map_channels, map_size, map_resolution : the canonical map the network was trained on
    canonicalize : bool, default True; False plans in the fixed world frame (a network built
        with ``endpoint_cond=True``, see :mod:`bflightning.frames`)

    Returns
    -------
    x_world : (B, K, N, 2) float64 tensor, world frame
    """
    from bflightning import sampler
    from bflightning.scene import canonical_map

    dtype = next(net.parameters()).dtype
    channels = tuple(map_channels)

    def map_fn(scene, s, g):
        return canonical_map(scene, s, g, size=map_size, resolution=map_resolution, channels=channels)

    def field(x_canon, t, goal_distance, map_canon, null_mask, endpoints=None):
        return net.field(x_canon, t, goal_distance, map_canon, null_mask, endpoints)

    if prior_kind not in ("bridge", "gaussian"):
        raise ValueError(f"prior_kind must be 'bridge' or 'gaussian', got {prior_kind!r}")
    return sampler.plan(field, start, goal, eps, sigma=sigma, steps=steps, omega=omega,
                        scenes=list(scenes), map_size=map_size, map_resolution=map_resolution,
                        map_fn=map_fn, pin_endpoints=pin_endpoints, dtype=dtype, prior=prior_kind,
                        canonicalize=canonicalize)
