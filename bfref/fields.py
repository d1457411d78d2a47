"""Fixed canonical vector fields, for tests, oracles and the demo planner.

Each returns a callable ``field(x_canon, t, goal_canon, map_canon) -> v_canon`` as
:func:`bfref.sampler.plan` expects. None of them is trained; they exist so that the planning
pipeline (and its exact SE(2) equivariance) can be exercised without a network.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from bfref._validate import check_int, check_number
from bfref.prior import bridge_gamma
from bfref.scene import DEFAULT_MAP_SIZE, sample_canonical_map

__all__ = ["random_mlp_field", "repulsion_field"]


def random_mlp_field(rng: np.random.Generator, *, hidden: int = 16,
                     map_size: float = DEFAULT_MAP_SIZE, scale: float = 0.5):
    """A small random MLP applied per waypoint that reads the map at each waypoint.

    Features per waypoint: canonical position (2), ``t``, the goal distance, ``gamma_i``, the
    bilinear map value at the waypoint and the map mean (or two fixed "null" numbers when
    ``map_canon is None``). Smooth in every input, so a tiny perturbation of the inputs gives a
    tiny change of the output.

    Parameters
    ----------
    rng : numpy.random.Generator, draws the weights once
    hidden : int, hidden width
    map_size : float, the map window side used to locate waypoints on the map
    scale : float, output scale
    """
    hidden = check_int(hidden, "hidden", minimum=1)
    map_size = check_number(map_size, "map_size", minimum=0, strict=True)
    scale = check_number(scale, "scale")
    W1 = rng.standard_normal((7, hidden)) / np.sqrt(7)
    b1 = rng.standard_normal(hidden) * 0.1
    W2 = rng.standard_normal((hidden, 2)) * scale / np.sqrt(hidden)
    null = rng.standard_normal(2)

    def field(x, t, goal_canon, map_canon):
        x = np.asarray(x, dtype=np.float64)
        N = x.shape[-2]
        lead = x.shape[:-1]
        if map_canon is None:
            m_at = np.broadcast_to(null[0], lead)
            m_mean = np.broadcast_to(null[1], lead)
        else:
            m_at = sample_canonical_map(map_canon, x, goal_canon[0], size=map_size)
            m_mean = np.broadcast_to(np.mean(map_canon), lead)
        feats = np.stack([x[..., 0], x[..., 1], np.broadcast_to(float(t), lead),
                          np.broadcast_to(goal_canon[0], lead),
                          np.broadcast_to(bridge_gamma(N), lead), m_at, m_mean], axis=-1)
        return np.tanh(feats @ W1 + b1) @ W2

    return field


def repulsion_field(*, map_size: float = DEFAULT_MAP_SIZE, clearance: float = 0.2,
                    gain: float = 1.0, smoothing: float = 2.0, min_gradient: float = 1e-9):
    """A hand-made planner field: push waypoints up the distance-to-obstacle gradient of the
    canonical occupancy map until they are ``clearance`` away, pull each waypoint towards the
    mean of its neighbours with rate ``smoothing``, keep the ends fixed.

    Distances are computed on the map (``scipy.ndimage.distance_transform_edt``), once per map.
    With ``map_canon is None`` the field is zero (the prior is returned unchanged).
    ``min_gradient`` (default 1e-9, > 0) guards the normalisation of a vanishing gradient.
    ``map_size``, ``clearance`` and ``min_gradient`` must be finite and > 0, ``gain`` and
    ``smoothing`` finite and >= 0 (``ValueError`` otherwise).
    """
    map_size = check_number(map_size, "map_size", minimum=0, strict=True)
    clearance = check_number(clearance, "clearance", minimum=0, strict=True)
    gain = check_number(gain, "gain", minimum=0)
    smoothing = check_number(smoothing, "smoothing", minimum=0)
    min_gradient = check_number(min_gradient, "min_gradient", minimum=0, strict=True)
    cache: dict[int, tuple] = {}

    def field(x, t, goal_canon, map_canon):
        x = np.asarray(x, dtype=np.float64)
        if map_canon is None:
            return np.zeros_like(x)
        key = id(map_canon)
        if key not in cache:
            occ = np.asarray(map_canon) > 0.5
            h = map_size / occ.shape[-1]
            dist = ndimage.distance_transform_edt(~occ) * h
            dist = ndimage.gaussian_filter(dist, 1.0)
            gy, gx = np.gradient(dist, h)
            cache.clear()
            cache[key] = (map_canon, np.stack([dist, gx, gy]))
        d, gx, gy = sample_canonical_map(cache[key][1], x, goal_canon[0], size=map_size)
        push = gain * np.clip(clearance - d, 0.0, None) / clearance
        norm = np.maximum(np.hypot(gx, gy), min_gradient)
        v = np.stack([push * gx / norm, push * gy / norm], axis=-1)
        v[..., 1:-1, :] += smoothing * (0.5 * (x[..., :-2, :] + x[..., 2:, :]) - x[..., 1:-1, :])
        v[..., 0, :] = 0.0
        v[..., -1, :] = 0.0
        return v

    return field
