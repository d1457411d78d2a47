"""The canonical vector-field network of BridgeFlow: a 1D temporal U-Net over the waypoints.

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

Classifier-free guidance: where ``null_mask`` is True the map is replaced by learned null
embeddings (a global vector and a per-waypoint feature vector), so one batched forward evaluates
both branches of Eq. (6) of docs/method.md.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import nn

from bflightning.scene import sample_canonical_map

__all__ = ["PlannerNet", "MapCode", "MAP_MODES", "sample_feature_map", "plan_with_net"]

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


def sample_feature_map(fmap, points_canon, distance, *, size: float = 3.0):
    """Bilinear read of canonical feature maps at canonical waypoints, batched over tasks.

    Calls :func:`bflightning.scene.sample_canonical_map` (the twin of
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


class SinusoidalEmbedding(nn.Module):
    """``[sin(s x f_k), cos(s x f_k)]`` with geometric frequencies ``f_k``: ``(M,) -> (M, dim)``."""

    def __init__(self, dim: int, scale: float):
        super().__init__()
        if dim % 2:
            raise ValueError(f"embedding dim must be even, got {dim}")
        half = dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float64) / max(half - 1, 1))
        self.register_buffer("freqs", (freqs * scale).to(torch.float32), persistent=False)

    def forward(self, x):
        arg = x[:, None] * self.freqs.to(x.dtype)[None, :]
        return torch.cat([arg.sin(), arg.cos()], dim=-1)


class _EndpointFeatures(nn.Module):
    """Sinusoidal features of each of the 4 endpoint coordinates: ``(B, 4) -> (B, 4 dim)``."""

    def __init__(self, dim: int, scale: float):
        super().__init__()
        self.embed = SinusoidalEmbedding(dim, scale)

    def forward(self, e):
        return self.embed(e.reshape(-1)).reshape(e.shape[0], -1)


def _groups(channels: int, groups: int) -> int:
    g = min(groups, channels)
    while channels % g:
        g -= 1
    return g


class ResBlock1d(nn.Module):
    """Two Conv1d -> GroupNorm -> Mish layers with FiLM conditioning and a residual path."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, *, kernel: int = 5, groups: int = 8):
        super().__init__()
        pad = kernel // 2
        self.conv1 = nn.Conv1d(c_in, c_out, kernel, padding=pad)
        self.norm1 = nn.GroupNorm(_groups(c_out, groups), c_out)
        self.conv2 = nn.Conv1d(c_out, c_out, kernel, padding=pad)
        self.norm2 = nn.GroupNorm(_groups(c_out, groups), c_out)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()
        self.act = nn.Mish()

    def forward(self, x, cond):
        h = self.act(self.norm1(self.conv1(x)))
        scale, shift = self.film(cond)[:, :, None].chunk(2, dim=1)
        h = h * (1 + scale) + shift
        h = self.act(self.norm2(self.conv2(h)))
        return h + self.skip(x)


def _conv2d_block(c_in, c_out, stride, groups):
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1),
                         nn.GroupNorm(_groups(c_out, groups), c_out), nn.Mish())


class MapEncoder(nn.Module):
    """CNN over the canonical map: a per-waypoint feature map at half resolution and/or a global
    embedding. ``(B, C, H, W) -> ((B, F, H/2, W/2) or None, (B, cond_dim) or None)``."""

    def __init__(self, map_channels: int, resolution: int, cond_dim: int, features: int,
                 width: int, groups: int, want_features: bool, want_global: bool):
        super().__init__()
        if resolution < 16 or resolution % 16:
            raise ValueError(f"map_resolution must be a multiple of 16, got {resolution}")
        self.want_features, self.want_global = want_features, want_global
        self.stem = nn.Sequential(_conv2d_block(map_channels, width, 1, groups),
                                  _conv2d_block(width, width, 2, groups),
                                  _conv2d_block(width, width, 1, groups))  # H/2
        self.feature_head = nn.Conv2d(width, features, 1) if want_features else None
        if want_global:
            self.trunk = nn.Sequential(_conv2d_block(width, 2 * width, 2, groups),      # H/4
                                       _conv2d_block(2 * width, 4 * width, 2, groups),  # H/8
                                       _conv2d_block(4 * width, 4 * width, 2, groups))  # H/16
            side = resolution // 16
            self.global_head = nn.Sequential(nn.Flatten(), nn.Linear(4 * width * side * side, cond_dim),
                                             nn.Mish(), nn.Linear(cond_dim, cond_dim))
        else:
            self.trunk = self.global_head = None

    def forward(self, m):
        h = self.stem(m)
        feats = self.feature_head(h) if self.feature_head is not None else None
        emb = self.global_head(self.trunk(h)) if self.trunk is not None else None
        return feats, emb


def unet_trunk(net: nn.Module, h, cond):
    """The temporal U-Net body shared by the planners: ``net.downs`` (pairs of residual blocks and
    a down-sampling), ``net.mid``, ``net.ups`` (skip-concatenating blocks and an up-sampling),
    ``net.out_block`` and ``net.head``.

    Parameters
    ----------
    h : (B', C_in, N) tensor, per-waypoint inputs
    cond : (B', cond_dim) tensor, the conditioning of every residual block

    Returns
    -------
    (B', C_out, N) tensor
    """
    skips = []
    for block1, block2, down in net.downs:
        h = block2(block1(h, cond), cond)
        skips.append(h)
        h = down(h)
    for block in net.mid:
        h = block(h, cond)
    for block1, block2, up in net.ups:
        h = block1(torch.cat([h, skips.pop()], dim=1), cond)
        h = up(block2(h, cond))
    h = net.out_block(torch.cat([h, skips.pop()], dim=1), cond)
    return net.head(h)


class PlannerNet(nn.Module):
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
        (:mod:`bflightning.frames`), where the goal distance no longer says where the task is;
        in the canonical frame the endpoints are ``(0, 0), (d, 0)`` and carry nothing new.
    """

    def __init__(self, *, n_waypoints: int = 64, base_width: int = 32,
                 multipliers: tuple[int, ...] = (1, 2, 4), map_channels: int = 2,
                 map_resolution: int = 64, map_size: float = 3.0, map_mode: str = "both",
                 map_features: int = 16, map_width: int = 32, cond_dim: int = 128,
                 kernel: int = 5, groups: int = 8, endpoint_cond: bool = False):
        super().__init__()
        if map_mode not in MAP_MODES:
            raise ValueError(f"map_mode must be one of {MAP_MODES}, got {map_mode!r}")
        multipliers = tuple(int(m) for m in multipliers)
        if not multipliers:
            raise ValueError("multipliers must not be empty")
        if n_waypoints % (2 ** (len(multipliers) - 1)):
            raise ValueError(f"n_waypoints={n_waypoints} must be divisible by "
                             f"{2 ** (len(multipliers) - 1)} for multipliers {multipliers}")
        self.n_waypoints, self.map_channels, self.map_resolution = n_waypoints, map_channels, map_resolution
        self.map_size, self.map_mode = float(map_size), map_mode
        self.use_waypoint = map_mode in ("waypoint", "both")
        self.use_global = map_mode in ("global", "both")

        self.encoder = MapEncoder(map_channels, map_resolution, cond_dim, map_features, map_width,
                                  groups, self.use_waypoint, self.use_global)
        self.null_embedding = nn.Parameter(torch.zeros(cond_dim)) if self.use_global else None
        wp_dim = map_features + map_channels if self.use_waypoint else 0
        self.null_waypoint = nn.Parameter(torch.zeros(wp_dim)) if self.use_waypoint else None

        self.time_embed = nn.Sequential(SinusoidalEmbedding(64, 100.0), nn.Linear(64, cond_dim),
                                        nn.Mish(), nn.Linear(cond_dim, cond_dim))
        self.dist_embed = nn.Sequential(SinusoidalEmbedding(32, 10.0), nn.Linear(32, cond_dim),
                                        nn.Mish(), nn.Linear(cond_dim, cond_dim))
        self.endpoint_cond = bool(endpoint_cond)
        self.endpoint_embed = (nn.Sequential(_EndpointFeatures(16, 10.0), nn.Linear(4 * 16, cond_dim),
                                             nn.Mish(), nn.Linear(cond_dim, cond_dim))
                               if self.endpoint_cond else None)
        self.register_buffer("gamma", torch.linspace(0.0, 1.0, n_waypoints), persistent=False)

        c_in = 3 + wp_dim  # x, y, gamma_i, map features
        widths = [base_width * m for m in multipliers]
        self.downs = nn.ModuleList()
        prev = c_in
        for i, w in enumerate(widths):
            last = i == len(widths) - 1
            self.downs.append(nn.ModuleList([
                ResBlock1d(prev, w, cond_dim, kernel=kernel, groups=groups),
                ResBlock1d(w, w, cond_dim, kernel=kernel, groups=groups),
                nn.Conv1d(w, w, 3, stride=2, padding=1) if not last else nn.Identity()]))
            prev = w
        self.mid = nn.ModuleList([ResBlock1d(prev, prev, cond_dim, kernel=kernel, groups=groups),
                                  ResBlock1d(prev, prev, cond_dim, kernel=kernel, groups=groups)])
        self.ups = nn.ModuleList()
        for i in range(len(widths) - 1, 0, -1):
            w_out = widths[i - 1]
            self.ups.append(nn.ModuleList([
                ResBlock1d(2 * widths[i], w_out, cond_dim, kernel=kernel, groups=groups),
                ResBlock1d(w_out, w_out, cond_dim, kernel=kernel, groups=groups),
                nn.ConvTranspose1d(w_out, w_out, 4, stride=2, padding=1)]))
        self.out_block = ResBlock1d(2 * widths[0], widths[0], cond_dim, kernel=kernel, groups=groups)
        self.head = nn.Sequential(nn.Conv1d(widths[0], widths[0], kernel, padding=kernel // 2),
                                  nn.GroupNorm(_groups(widths[0], groups), widths[0]), nn.Mish(),
                                  nn.Conv1d(widths[0], 2, 1))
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
        if map_canon.ndim != 4 or tuple(map_canon.shape[1:]) != (self.map_channels, self.map_resolution,
                                                                   self.map_resolution):
            raise ValueError(f"map_canon must have shape (B, {self.map_channels}, {self.map_resolution}, "
                             f"{self.map_resolution}), got {tuple(map_canon.shape)}")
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

    def field(self, x_canon, t, goal_distance, map_canon, null_mask=None, endpoints=None):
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

        Returns
        -------
        v_canon : (B, K, N, 2) tensor, canonical frame
        """
        if x_canon.ndim != 4 or x_canon.shape[-1] != 2:
            raise ValueError(f"x_canon must have shape (B, K, N, 2), got {tuple(x_canon.shape)}")
        B, K, N, _ = x_canon.shape
        if N != self.n_waypoints:
            raise ValueError(f"x_canon has {N} waypoints, the network was built for {self.n_waypoints}")
        dtype, device = x_canon.dtype, x_canon.device
        t = torch.as_tensor(t, dtype=dtype, device=device)
        if t.ndim == 0:
            t = t.expand(B, K)
        elif t.ndim == 1:
            t = t[:, None].expand(B, K)
        if tuple(t.shape) != (B, K):
            raise ValueError(f"t must be a float, (B,) or (B, K) = ({B}, {K}), got {tuple(t.shape)}")
        goal_distance = torch.as_tensor(goal_distance, dtype=dtype, device=device).reshape(B)
        if null_mask is None:
            null_mask = torch.zeros(B, dtype=torch.bool, device=device)
        null_mask = torch.as_tensor(null_mask, device=device).reshape(B).bool()
        code = self._code(map_canon)
        if code.raw.shape[0] != B:
            raise ValueError(f"map_canon has batch {code.raw.shape[0]}, x_canon has {B}")

        keep = (~null_mask).to(dtype)
        cond = self.time_embed(t.reshape(B * K)) + self.dist_embed(goal_distance).repeat_interleave(K, 0)
        if self.endpoint_cond:
            if endpoints is None:
                raise ValueError("this network conditions on the task's endpoints: pass endpoints (B, 4)")
            endpoints = torch.as_tensor(endpoints, dtype=dtype, device=device)
            if tuple(endpoints.shape) != (B, 4):
                raise ValueError(f"endpoints must have shape ({B}, 4), got {tuple(endpoints.shape)}")
            cond = cond + self.endpoint_embed(endpoints).repeat_interleave(K, 0)
        if self.use_global:
            emb = keep[:, None] * code.embedding + (1 - keep[:, None]) * self.null_embedding[None, :]
            cond = cond + emb.repeat_interleave(K, 0)

        gamma = self.gamma.to(dtype)[None, None, :].expand(B, K, N)
        inputs = [x_canon.permute(0, 1, 3, 2), gamma[:, :, None, :]]  # (B, K, c, N)
        if self.use_waypoint:
            feats = sample_feature_map(code.features, x_canon, goal_distance, size=self.map_size)
            raw = sample_feature_map(code.raw, x_canon, goal_distance, size=self.map_size)
            wp = torch.cat([feats, raw], dim=1).permute(0, 2, 1, 3)  # (B, K, F + C, N)
            null = self.null_waypoint[None, None, :, None].expand_as(wp)
            wp = keep[:, None, None, None] * wp + (1 - keep[:, None, None, None]) * null
            inputs.append(wp)
        h = torch.cat(inputs, dim=2).reshape(B * K, -1, N)

        v = unet_trunk(self, h, cond)  # (B K, 2, N)
        return v.reshape(B, K, 2, N).permute(0, 1, 3, 2)

    forward = field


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
