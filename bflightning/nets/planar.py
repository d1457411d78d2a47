"""The planar vector field of BridgeFlow: a 1D temporal U-Net over the waypoints of the point
mass (``d = 2``), built from :mod:`bflightning.nets.blocks`.

The network sees canonical-frame inputs only (Sec. 3.5 of the paper): the waypoints ``x_canon``,
the flow time ``t``, the canonical goal distance ``||goal - start||`` and the canonical map
``map_canon`` laid out as :func:`bfref.scene.canonical_grid` (row = canonical y ascending,
column = canonical x ascending). Everything it computes is therefore exactly SE(2)-equivariant
once the planner decanonicalizes its output.

Map conditioning (``map_mode``):

- ``"global"``: the paper's design, a CNN embedding of the whole map added to the conditioning
  vector of every residual block;
- ``"waypoint"``: a CNN feature map read by bilinear ``grid_sample`` at each waypoint's canonical
  position, together with the raw map channels (e.g. occupancy and signed distance) at that point,
  fed per waypoint into the U-Net input;
- ``"both"`` (default): both of the above.

With ``waypoint_patch = p >= 1`` the raw map is read not only at each waypoint but on a ``p x p``
grid of canonical points around it (spacing ``patch_spacing``, default one map cell; the
waypoint itself for odd ``p``), all concatenated to the per-waypoint features: a local patch.
Its offsets are fixed in the canonical frame, so the field stays exactly equivariant.

Classifier-free guidance: where ``null_mask`` is True the map is replaced by learned null
embeddings (a global vector and a per-waypoint feature vector), so one batched forward evaluates
both branches of Eq. (6) of docs/method.md.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from bflightning.nets.blocks import (
    DEFAULT_ACTIVATION,
    CoordinateEmbedding,
    MapEncoder,
    SinusoidalEmbedding,
    WaypointUNet,
    activation_layer,
    broadcast_time,
    check_levels,
    check_map,
    embedding_mlp,
    keep_weights,
    mix_null,
    time_embedding,
)
from bflightning.twins.scene import MAP_CHANNELS, sample_canonical_map
from bfref.scene import DEFAULT_MAP_RESOLUTION, DEFAULT_MAP_SIZE

__all__ = ["PlannerNet", "MapCode", "MAP_MODES", "sample_feature_map"]

#: The values of ``PlannerNet(map_mode=...)``, see the module docstring.
MAP_MODES = ("global", "waypoint", "both")


class MapCode(NamedTuple):
    """The encoded canonical map of a batch of tasks (computed once per task by
    :meth:`PlannerNet.encode_map`).

    Fields
    ------
    raw : (B, C, H, W) tensor, the canonical map itself
    embedding : (B, cond_dim) tensor or None, global map embedding (``"global"``/``"both"``)
    features : (B, F, h, w) tensor or None, per-waypoint feature map (``"waypoint"``/``"both"``)
    """

    raw: torch.Tensor
    embedding: torch.Tensor | None
    features: torch.Tensor | None


def sample_feature_map(fmap, points_canon, distance, *, size: float = DEFAULT_MAP_SIZE):
    """Bilinear read of canonical feature maps at canonical waypoints, batched over tasks.

    Calls :func:`bflightning.twins.scene.sample_canonical_map` (the twin of
    :func:`bfref.scene.sample_canonical_map`): a map of any resolution covers the same window.

    Parameters
    ----------
    fmap : (B, C, h, w) tensor, canonical layout
    points_canon : (B, K, N, 2) tensor, canonical frame
    distance : (B,) tensor, goal distances (the window is centred on ``(distance / 2, 0)``)
    size : float, window side (default 3.0)

    Returns
    -------
    (B, C, K, N) tensor
    """
    return sample_canonical_map(fmap, points_canon, distance, size=size)


class PlannerNet(WaypointUNet):
    """The canonical field ``v_theta(x_t, t | goal distance, map)`` of BridgeFlow.

    Parameters
    ----------
    n_waypoints : int, N (a multiple of ``2 ** (len(multipliers) - 1)``), default 64
    base_width : int, default 32; level widths are ``base_width * multipliers``
    multipliers : tuple of int, default (1, 2, 4)
    map_channels : int, C of ``map_canon``, default 2 (occupancy and signed distance)
    map_resolution : int, H = W of ``map_canon``, default 64
    map_size : float, side of the canonical map window (world units), default 3.0
    map_mode : ``"global"``, ``"waypoint"`` or ``"both"`` (default), see the module docstring
    map_features : int, channels of the per-waypoint feature map, default 16
    map_width : int, CNN width, default 32
    cond_dim : int, width of the conditioning vector (time, goal distance, global map), default 128
    kernel : int, Conv1d kernel size, default 5
    groups : int, GroupNorm groups (reduced to a divisor of the channels), default 8
    endpoint_cond : bool, default False; also condition on the task's start and goal in the
        network's frame (``endpoints`` of :meth:`field`). Needed by the world-frame planners
        (:mod:`bflightning.twins.frames`), where the goal distance no longer says where the task is;
        in the canonical frame the endpoints are ``(0, 0), (d, 0)`` and carry nothing new.
    activation : str, the nonlinearity of every block, a key of
        :data:`bflightning.nets.blocks.ACTIVATIONS`, default ``"mish"``
    waypoint_patch : int >= 0, default 0 (off): ``p``, read the raw map on a ``p x p`` patch
        around each waypoint instead of at the waypoint alone (``"waypoint"``/``"both"`` only;
        ``C p^2`` channels instead of ``C``)
    patch_spacing : float > 0 or None, the patch's spacing in world units, default None: one
        map cell, ``map_size / map_resolution``
    interval_cond : bool, default False; also take the step length ``h`` of an average-velocity
        field (``interval`` of :meth:`field`; docs/method.md, Sec. 5.2), embedded and added to
        the time embedding, zero at initialisation
    output_modes : int >= 0, default 0 (off); > 0: the output velocity is projected onto the
        first ``output_modes`` sine modes along the waypoints
        (:func:`bflightning.nets.blocks.sine_projection`), so the field is smooth from waypoint
        to waypoint by construction and zero at the ends; pair it with a smooth prior, whose
        noise it cannot remove (docs/franka.md, "A smooth output")
    """

    def __init__(self, *, n_waypoints: int = 64, base_width: int = 32,
                 multipliers: tuple[int, ...] = (1, 2, 4), map_channels: int = len(MAP_CHANNELS),
                 map_resolution: int = DEFAULT_MAP_RESOLUTION, map_size: float = DEFAULT_MAP_SIZE,
                 map_mode: str = "both", map_features: int = 16, map_width: int = 32,
                 cond_dim: int = 128, kernel: int = 5, groups: int = 8,
                 endpoint_cond: bool = False, activation: str = DEFAULT_ACTIVATION,
                 waypoint_patch: int = 0, patch_spacing: float | None = None,
                 interval_cond: bool = False, output_modes: int = 0):
        super().__init__()
        if map_mode not in MAP_MODES:
            raise ValueError(f"map_mode must be one of {MAP_MODES}, got {map_mode!r}")
        activation_layer(activation)  # validate the name before building anything
        self.activation = str(activation)
        if isinstance(waypoint_patch, bool) or int(waypoint_patch) != waypoint_patch \
                or waypoint_patch < 0:
            raise ValueError(f"waypoint_patch must be an integer >= 0, got {waypoint_patch!r}")
        if waypoint_patch and map_mode == "global":
            raise ValueError("waypoint_patch needs map_mode 'waypoint' or 'both'")
        self.waypoint_patch = int(waypoint_patch)
        spacing = float(map_size) / int(map_resolution) if patch_spacing is None \
            else float(patch_spacing)
        if not (spacing > 0 and spacing != float("inf")):
            raise ValueError(f"patch_spacing must be a finite number > 0, got {patch_spacing}")
        self.patch_spacing = spacing
        multipliers = check_levels(n_waypoints, multipliers)
        self.n_waypoints, self.map_channels = n_waypoints, map_channels
        self.map_resolution = map_resolution
        self.map_size, self.map_mode = float(map_size), map_mode
        self.use_waypoint = map_mode in ("waypoint", "both")
        self.use_global = map_mode in ("global", "both")

        self.encoder = MapEncoder(map_channels, map_resolution, cond_dim, map_features, map_width,
                                  groups, self.use_waypoint, self.use_global, activation)
        self.null_embedding = nn.Parameter(torch.zeros(cond_dim)) if self.use_global else None
        raw_dim = map_channels * max(self.waypoint_patch, 1) ** 2
        wp_dim = map_features + raw_dim if self.use_waypoint else 0
        self.null_waypoint = nn.Parameter(torch.zeros(wp_dim)) if self.use_waypoint else None

        self.time_embed = time_embedding(cond_dim, activation)
        self.dist_embed = embedding_mlp(SinusoidalEmbedding(32, 10.0), 32, cond_dim, activation)
        self.endpoint_cond = bool(endpoint_cond)
        self.endpoint_embed = (embedding_mlp(CoordinateEmbedding(16, 10.0), 4 * 16, cond_dim,
                                             activation)
                               if self.endpoint_cond else None)
        self._build_unet(state_dim=2, extra_channels=wp_dim, n_waypoints=n_waypoints,
                         base_width=base_width, multipliers=multipliers, cond_dim=cond_dim,
                         kernel=kernel, groups=groups, activation=activation)
        self._build_interval(interval_cond, cond_dim, activation)
        self._build_output_modes(output_modes, n_waypoints)
        self._cache: tuple | None = None

    # ---------------------------------------------------------------------------------------
    def encode_map(self, map_canon) -> MapCode:
        """Encode canonical maps once per task.

        Parameters
        ----------
        map_canon : (B, C, H, W) tensor, canonical layout

        Returns
        -------
        MapCode
        """
        check_map(map_canon, self.map_channels, self.map_resolution)
        feats, emb = self.encoder(map_canon)
        return MapCode(map_canon, emb, feats)

    def _code(self, map_canon) -> MapCode:
        if isinstance(map_canon, MapCode):
            return map_canon
        if torch.is_grad_enabled():
            return self.encode_map(map_canon)
        # inference: the sampler passes the same map tensor at every Euler step -> encode once.
        # The cache holds the tensor itself (so its memory cannot be reused by another map) and
        # is valid only for that very object, unmodified, with unchanged weights.
        try:
            version = map_canon._version
        except RuntimeError:  # inference-mode tensors have no version counter
            version = None
        key = (version, self._param_version())
        cached = self._cache
        if cached is None or cached[0] is not map_canon or cached[1] != key:
            self._cache = (map_canon, key, self.encode_map(map_canon))
        return self._cache[2]

    def _param_version(self):
        try:
            return tuple(p._version for p in self.parameters()) + (next(self.parameters()).dtype,)
        except RuntimeError:  # parameters created under inference mode
            return (id(self), next(self.parameters()).dtype)

    def field(self, x_canon, t, goal_distance, map_canon, null_mask=None, endpoints=None, *,
              interval=None):
        """Canonical velocity ``v_theta(x_t, t | d, M)``.

        Parameters
        ----------
        x_canon : (B, K, N, 2) tensor, canonical frame
        t : float, 0-d tensor, (B,) or (B, K) tensor in [0, 1]
        goal_distance : (B,) tensor, ``||goal - start||``
        map_canon : (B, C, H, W) tensor (canonical layout) or a :class:`MapCode`
        null_mask : (B,) bool tensor or None; True replaces the map by the learned null embedding
            (the unconditional branch of classifier-free guidance)
        endpoints : (B, 4) tensor ``[start, goal]`` in the network's frame; required when the
            network was built with ``endpoint_cond=True``, ignored otherwise. ``goal_distance``
            is then the distance of the frame's reference segment (it places the map window).
        interval : float, (B,) or (B, K) tensor in [0, 1 - t], or None; the step length ``h`` of
            an average-velocity field, ``u(x_t, t, h)`` (None: 0, the instantaneous field); only
            for a network built with ``interval_cond=True``

        Returns
        -------
        v_canon : (B, K, N, 2) tensor, canonical frame
        """
        B, K, N, _ = self._unpack(x_canon)
        dtype, device = x_canon.dtype, x_canon.device
        t = broadcast_time(t, B, K, dtype=dtype, device=device)
        goal_distance = torch.as_tensor(goal_distance, dtype=dtype, device=device).reshape(B)
        keep = keep_weights(null_mask, B, dtype=dtype, device=device)
        code = self._code(map_canon)
        if code.raw.shape[0] != B:
            raise ValueError(f"map_canon has batch {code.raw.shape[0]}, x_canon has {B}")

        cond_dist = self.dist_embed(goal_distance).repeat_interleave(K, 0)
        cond = self.time_embed(t.reshape(B * K)) + cond_dist
        h_cond = self._interval_cond(interval, B, K, dtype=dtype, device=device)
        if h_cond is not None:
            cond = cond + h_cond
        if self.endpoint_cond:
            if endpoints is None:
                raise ValueError("this network conditions on the task's endpoints: "
                                 "pass endpoints (B, 4)")
            endpoints = torch.as_tensor(endpoints, dtype=dtype, device=device)
            if tuple(endpoints.shape) != (B, 4):
                raise ValueError(f"endpoints must have shape ({B}, 4), "
                                 f"got {tuple(endpoints.shape)}")
            cond = cond + self.endpoint_embed(endpoints).repeat_interleave(K, 0)
        if self.use_global:
            emb = mix_null(keep, code.embedding, self.null_embedding[None, :])
            cond = cond + emb.repeat_interleave(K, 0)

        wp = None
        if self.use_waypoint:
            feats = sample_feature_map(code.features, x_canon, goal_distance, size=self.map_size)
            raw = self._raw_reads(code.raw, x_canon, goal_distance)
            wp = torch.cat([feats, raw], dim=1).permute(0, 2, 1, 3)  # (B, K, F + C p^2, N)
            wp = mix_null(keep, wp, self.null_waypoint[None, None, :, None])
        return self._run_unet(x_canon, cond, wp)

    def patch_offsets(self, dtype=torch.float64, device=None) -> torch.Tensor:
        """The canonical offsets of the local patch, ``(p^2, 2)`` (x fastest), centred on 0."""
        p = self.waypoint_patch
        a = (torch.arange(p, dtype=torch.float64, device=device) - (p - 1) / 2) * self.patch_spacing
        Y, X = torch.meshgrid(a, a, indexing="ij")
        return torch.stack([X, Y], dim=-1).reshape(p * p, 2).to(dtype)

    def _raw_reads(self, raw, x_canon, goal_distance):
        """The raw map at each waypoint, or on its patch: ``(B, C p^2, K, N)`` (C fastest)."""
        if not self.waypoint_patch:
            return sample_feature_map(raw, x_canon, goal_distance, size=self.map_size)
        B, K, N, _ = x_canon.shape
        off = self.patch_offsets(x_canon.dtype, x_canon.device)  # (P, 2)
        pts = x_canon[:, :, :, None, :] + off  # (B, K, N, P, 2)
        r = sample_feature_map(raw, pts, goal_distance, size=self.map_size)  # (B, C, K, N, P)
        return r.permute(0, 4, 1, 2, 3).reshape(B, -1, K, N)

    forward = field
