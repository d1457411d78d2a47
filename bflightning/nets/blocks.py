"""The pieces both fields are built from, written once: sinusoidal embeddings, FiLM residual
Conv1d blocks, the temporal U-Net trunk over the waypoints and the 2D map encoder.

:class:`WaypointUNet` is the common base of :class:`bflightning.nets.PlannerNet` (planar,
``d = 2``) and :class:`bflightning.nets.FrankaNet` (joint space, ``d = 7``). It registers the
trunk's modules on the network itself (``downs``, ``mid``, ``ups``, ``out_block``, ``head``), so
the state_dict keys of shipped checkpoints are those of the network, not of a nested module.
The fields differ only in how they build the conditioning vector ``cond`` and the extra
per-waypoint input channels; everything else here is shared.

Shapes: ``B`` tasks, ``K`` candidates per task, ``N`` waypoints, ``d`` state dimension,
``C, H, W`` map channels and size (docs/conventions.md).
"""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = [
    "group_count", "SinusoidalEmbedding", "CoordinateEmbedding", "angle_features", "mlp",
    "embedding_mlp", "time_embedding", "ResBlock1d", "conv2d_block", "MapEncoder",
    "check_levels", "check_map", "broadcast_time", "keep_weights", "mix_null", "WaypointUNet",
    "sine_projection", "ACTIVATIONS", "DEFAULT_ACTIVATION", "activation_layer",
]

#: The nonlinearities a field can be built with (``activation=`` of the networks): name ->
#: parameter-free module class. The choice changes no parameter, so a seeded initialisation is
#: the same for every activation.
ACTIVATIONS = {"mish": nn.Mish, "silu": nn.SiLU, "gelu": nn.GELU, "relu": nn.ReLU}
#: The activation of every shipped network.
DEFAULT_ACTIVATION = "mish"


def activation_layer(name: str = DEFAULT_ACTIVATION) -> nn.Module:
    """A new activation module named by a key of :data:`ACTIVATIONS`.

    Raises
    ------
    ValueError
        for an unknown name.
    """
    if name not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {tuple(ACTIVATIONS)}, got {name!r}")
    return ACTIVATIONS[name]()


def group_count(channels: int, groups: int) -> int:
    """The largest divisor of ``channels`` that is at most ``groups`` (GroupNorm groups)."""
    g = min(groups, channels)
    while channels % g:
        g -= 1
    return g


class SinusoidalEmbedding(nn.Module):
    """``[sin(s x f_k), cos(s x f_k)]`` with geometric frequencies ``f_k``: ``(M,) -> (M, dim)``.

    Parameters
    ----------
    dim : int, even, the number of features
    scale : float, ``s``; the frequencies are ``f_k = 10000 ** (-k / (dim / 2 - 1))``
    """

    def __init__(self, dim: int, scale: float):
        super().__init__()
        if dim % 2:
            raise ValueError(f"embedding dim must be even, got {dim}")
        half = dim // 2
        k = torch.arange(half, dtype=torch.float64)
        freqs = torch.exp(-math.log(10000.0) * k / max(half - 1, 1))
        self.register_buffer("freqs", (freqs * scale).to(torch.float32), persistent=False)

    def forward(self, x):
        arg = x[:, None] * self.freqs.to(x.dtype)[None, :]
        return torch.cat([arg.sin(), arg.cos()], dim=-1)


class CoordinateEmbedding(nn.Module):
    """Sinusoidal features of each of ``m`` coordinates: ``(B, m) -> (B, m dim)``."""

    def __init__(self, dim: int, scale: float):
        super().__init__()
        self.embed = SinusoidalEmbedding(dim, scale)

    def forward(self, e):
        return self.embed(e.reshape(-1)).reshape(e.shape[0], -1)


def angle_features(sin: SinusoidalEmbedding, a: torch.Tensor) -> torch.Tensor:
    """Each coordinate followed by its sinusoidal features.

    Parameters
    ----------
    sin : SinusoidalEmbedding with ``dim`` features
    a : (B, m) tensor (angles in radians, or any coordinates)

    Returns
    -------
    (B, m (dim + 1)) tensor, ``[a_1, sin-features(a_1), a_2, ...]``
    """
    B, m = a.shape
    return torch.cat([a[..., None], sin(a.reshape(-1)).reshape(B, m, -1)], -1).reshape(B, -1)


def mlp(d_in: int, d_out: int, activation: str = DEFAULT_ACTIVATION) -> nn.Sequential:
    """``Linear(d_in, d_out) -> activation -> Linear(d_out, d_out)`` (Mish by default)."""
    return nn.Sequential(nn.Linear(d_in, d_out), activation_layer(activation),
                         nn.Linear(d_out, d_out))


def embedding_mlp(features: nn.Module, d_in: int, d_out: int,
                  activation: str = DEFAULT_ACTIVATION) -> nn.Sequential:
    """``features`` (parameter-free, ``d_in`` outputs) followed by :func:`mlp` in one Sequential
    (so the linear layers are its entries 1 and 3)."""
    return nn.Sequential(features, *mlp(d_in, d_out, activation))


def time_embedding(cond_dim: int, activation: str = DEFAULT_ACTIVATION) -> nn.Sequential:
    """The flow-time embedding of both fields: 64 sinusoidal features (scale 100) and an MLP,
    ``(M,) -> (M, cond_dim)``."""
    return embedding_mlp(SinusoidalEmbedding(64, 100.0), 64, cond_dim, activation)


class ResBlock1d(nn.Module):
    """Two Conv1d -> GroupNorm -> activation (Mish by default) layers with FiLM conditioning
    and a residual path: ``(B', c_in, N), (B', cond_dim) -> (B', c_out, N)``."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, *, kernel: int = 5, groups: int = 8,
                 activation: str = DEFAULT_ACTIVATION):
        super().__init__()
        pad = kernel // 2
        self.conv1 = nn.Conv1d(c_in, c_out, kernel, padding=pad)
        self.norm1 = nn.GroupNorm(group_count(c_out, groups), c_out)
        self.conv2 = nn.Conv1d(c_out, c_out, kernel, padding=pad)
        self.norm2 = nn.GroupNorm(group_count(c_out, groups), c_out)
        self.film = nn.Sequential(activation_layer(activation), nn.Linear(cond_dim, 2 * c_out))
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()
        self.act = activation_layer(activation)

    def forward(self, x, cond):
        h = self.act(self.norm1(self.conv1(x)))
        scale, shift = self.film(cond)[:, :, None].chunk(2, dim=1)
        h = h * (1 + scale) + shift
        h = self.act(self.norm2(self.conv2(h)))
        return h + self.skip(x)


def conv2d_block(c_in: int, c_out: int, stride: int, groups: int,
                 activation: str = DEFAULT_ACTIVATION) -> nn.Sequential:
    """``Conv2d(3x3, stride) -> GroupNorm -> activation`` (Mish by default)."""
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1),
                         nn.GroupNorm(group_count(c_out, groups), c_out),
                         activation_layer(activation))


class MapEncoder(nn.Module):
    """CNN over a canonical map: a per-waypoint feature map at half resolution and/or a global
    embedding. ``(B, C, H, W) -> ((B, F, H/2, W/2) or None, (B, cond_dim) or None)``.

    Parameters
    ----------
    map_channels : int, C
    resolution : int, H = W, a multiple of 16
    cond_dim : int, width of the global embedding
    features : int, F, channels of the feature map
    width : int, CNN width
    groups : int, GroupNorm groups
    want_features, want_global : bool, which of the two outputs to build
    activation : str, a key of :data:`ACTIVATIONS`, default ``"mish"``
    """

    def __init__(self, map_channels: int, resolution: int, cond_dim: int, features: int,
                 width: int, groups: int, want_features: bool, want_global: bool,
                 activation: str = DEFAULT_ACTIVATION):
        super().__init__()
        if resolution < 16 or resolution % 16:
            raise ValueError(f"map_resolution must be a multiple of 16, got {resolution}")
        self.want_features, self.want_global = want_features, want_global
        act = activation
        self.stem = nn.Sequential(conv2d_block(map_channels, width, 1, groups, act),
                                  conv2d_block(width, width, 2, groups, act),
                                  conv2d_block(width, width, 1, groups, act))  # H/2
        self.feature_head = nn.Conv2d(width, features, 1) if want_features else None
        if want_global:
            self.trunk = nn.Sequential(conv2d_block(width, 2 * width, 2, groups, act),  # H/4
                                       conv2d_block(2 * width, 4 * width, 2, groups, act),  # H/8
                                       conv2d_block(4 * width, 4 * width, 2, groups, act))
            side = resolution // 16  # the trunk ends at H/16
            self.global_head = nn.Sequential(nn.Flatten(),
                                             *mlp(4 * width * side * side, cond_dim, act))
        else:
            self.trunk = self.global_head = None

    def forward(self, m):
        h = self.stem(m)
        feats = self.feature_head(h) if self.feature_head is not None else None
        emb = self.global_head(self.trunk(h)) if self.trunk is not None else None
        return feats, emb


def check_levels(n_waypoints: int, multipliers) -> tuple[int, ...]:
    """Validate the U-Net's level multipliers against ``N``; returns them as a tuple of int.

    Raises
    ------
    ValueError
        for no level, or ``N`` not divisible by ``2 ** (levels - 1)``.
    """
    multipliers = tuple(int(m) for m in multipliers)
    if not multipliers:
        raise ValueError("multipliers must not be empty")
    if n_waypoints % (2 ** (len(multipliers) - 1)):
        raise ValueError(f"n_waypoints={n_waypoints} must be divisible by "
                         f"{2 ** (len(multipliers) - 1)} for multipliers {multipliers}")
    return multipliers


def check_map(map_canon, channels: int, resolution: int) -> None:
    """Raise ValueError unless ``map_canon`` has shape ``(B, channels, resolution, resolution)``."""
    want = (channels, resolution, resolution)
    if map_canon.ndim != 4 or tuple(map_canon.shape[1:]) != want:
        raise ValueError(f"map_canon must have shape (B, {want[0]}, {want[1]}, {want[2]}), "
                         f"got {tuple(map_canon.shape)}")


def broadcast_time(t, B: int, K: int, *, dtype, device) -> torch.Tensor:
    """Flow time as a ``(B, K)`` tensor.

    Parameters
    ----------
    t : float, 0-d tensor, (B,) or (B, K) tensor in [0, 1]

    Returns
    -------
    (B, K) tensor of ``dtype`` on ``device``
    """
    t = torch.as_tensor(t, dtype=dtype, device=device)
    if t.ndim == 0:
        t = t.expand(B, K)
    elif t.ndim == 1:
        t = t[:, None].expand(B, K)
    if tuple(t.shape) != (B, K):
        raise ValueError(f"t must be a float, (B,) or (B, K) = ({B}, {K}), got {tuple(t.shape)}")
    return t


def keep_weights(null_mask, B: int, *, dtype, device) -> torch.Tensor:
    """``1`` where a task keeps its map, ``0`` where classifier-free guidance drops it.

    Parameters
    ----------
    null_mask : (B,) bool tensor or None (None: keep every map)

    Returns
    -------
    keep : (B,) tensor of ``dtype``
    """
    if null_mask is None:
        null_mask = torch.zeros(B, dtype=torch.bool, device=device)
    return (~torch.as_tensor(null_mask, device=device).reshape(B).bool()).to(dtype)


def mix_null(keep: torch.Tensor, value: torch.Tensor, null: torch.Tensor) -> torch.Tensor:
    """``keep * value + (1 - keep) * null``, with ``keep`` (B,) broadcast over the trailing
    axes of ``value`` (B, ...) and ``null`` broadcastable to ``value``."""
    k = keep.reshape(keep.shape[0], *([1] * (value.ndim - 1)))
    return k * value + (1 - k) * null


def sine_projection(n_waypoints: int, modes: int) -> torch.Tensor:
    """The orthogonal projection onto a trajectory's first ``modes`` sine modes, ``(N, N)``.

    The modes are ``phi_k(gamma_i) = sin(k pi gamma_i)``, ``k = 1..modes``, on the waypoint grid
    ``gamma_i = i / (N - 1)``: the first terms of the Brownian bridge's sine (Karhunen-Loeve)
    expansion, zero at both ends. Applied along the waypoint axis of a velocity it removes every
    wavelength shorter than ``2 / modes`` of the trajectory and keeps the end velocities at zero;
    it acts on the time axis only, so it commutes with every frame change of the state (the
    SE(2) rotations, the arm's q1 shift).

    Parameters
    ----------
    n_waypoints : int >= 3, N
    modes : int in [1, N - 2]; the modes are orthogonal on the grid's N - 2 interior points

    Returns
    -------
    (N, N) float64 tensor ``P``, symmetric and idempotent (``P @ P == P``); rows and columns 0
    and N - 1 are zero

    Examples
    --------
    >>> P = sine_projection(8, 2)
    >>> bool(torch.allclose(P @ P, P)) and float(P.trace().round())
    2.0
    """
    n, m = int(n_waypoints), int(modes)
    if n < 3 or not 1 <= m <= n - 2:
        raise ValueError(f"output_modes must be in [1, {max(n - 2, 1)}] for {n} waypoints "
                         f"(or 0: no projection), got {modes}")
    gamma = torch.linspace(0.0, 1.0, n, dtype=torch.float64)
    k = torch.arange(1, m + 1, dtype=torch.float64)
    q, _ = torch.linalg.qr(torch.sin(math.pi * gamma[:, None] * k[None, :]))  # (N, m) orthonormal
    return q @ q.T


class WaypointUNet(nn.Module):
    """Base class of the fields: a 1D temporal U-Net over the ``N`` waypoints of ``(B, K, N, d)``
    trajectories, every residual block FiLM-conditioned on one vector per trajectory.

    A subclass calls :meth:`_build_unet` at the end of its ``__init__`` and :meth:`_run_unet`
    in its field. Each waypoint's input channels are its ``d`` coordinates, its normalized
    index ``gamma_i = i / (N - 1)`` and any extra channels of the subclass; the output is
    ``d`` channels per waypoint.
    """

    def _build_unet(self, *, state_dim: int, extra_channels: int, n_waypoints: int,
                    base_width: int, multipliers: tuple[int, ...], cond_dim: int, kernel: int,
                    groups: int, activation: str = DEFAULT_ACTIVATION) -> None:
        """Register ``gamma`` and the trunk: ``downs`` (pairs of residual blocks and a stride-2
        convolution), ``mid``, ``ups`` (skip-concatenating pairs and a transposed convolution),
        ``out_block`` and ``head``; level widths ``base_width * multipliers``."""
        self.state_dim = int(state_dim)
        self.register_buffer("gamma", torch.linspace(0.0, 1.0, n_waypoints), persistent=False)

        def res(c_in, c_out):
            return ResBlock1d(c_in, c_out, cond_dim, kernel=kernel, groups=groups,
                              activation=activation)

        widths = [base_width * m for m in multipliers]
        self.downs = nn.ModuleList()
        prev = state_dim + 1 + extra_channels
        for i, w in enumerate(widths):
            last = i == len(widths) - 1
            self.downs.append(nn.ModuleList([  # created in this order: it fixes a seeded init
                res(prev, w), res(w, w),
                nn.Conv1d(w, w, 3, stride=2, padding=1) if not last else nn.Identity()]))
            prev = w
        self.mid = nn.ModuleList([res(prev, prev), res(prev, prev)])
        self.ups = nn.ModuleList()
        for i in range(len(widths) - 1, 0, -1):
            w_out = widths[i - 1]
            self.ups.append(nn.ModuleList([
                res(2 * widths[i], w_out), res(w_out, w_out),
                nn.ConvTranspose1d(w_out, w_out, 4, stride=2, padding=1)]))
        self.out_block = res(2 * widths[0], widths[0])
        self.head = nn.Sequential(nn.Conv1d(widths[0], widths[0], kernel, padding=kernel // 2),
                                  nn.GroupNorm(group_count(widths[0], groups), widths[0]),
                                  activation_layer(activation),
                                  nn.Conv1d(widths[0], state_dim, 1))

    def _build_interval(self, interval_cond: bool, cond_dim: int,
                        activation: str = DEFAULT_ACTIVATION) -> None:
        """Register ``interval_embed`` when ``interval_cond``: the embedding of the step length
        ``h`` of an average-velocity field (docs/method.md, Sec. 5.2), added to the time
        embedding. Its last layer starts at zero, so a new network's field does not depend on
        ``h`` and equals the field without it; built last, so every other weight of a seeded
        initialisation is that of the network without it."""
        self.interval_cond = bool(interval_cond)
        self.interval_embed = time_embedding(cond_dim, activation) if self.interval_cond else None
        if self.interval_embed is not None:
            nn.init.zeros_(self.interval_embed[-1].weight)
            nn.init.zeros_(self.interval_embed[-1].bias)

    def _build_output_modes(self, output_modes: int, n_waypoints: int) -> None:
        """Keep the projection of :func:`sine_projection` when ``output_modes > 0``: the field's
        output is then a sum of the first ``output_modes`` sine modes along the waypoints, a
        smooth velocity by construction. Parameter-free and not in the state_dict, so a seeded
        initialisation and the state_dict keys are those of the network without it; held in
        float64 and cast at use (a float32 copy would round it for a float64 network); 0 (the
        default) leaves the output as it was."""
        self.output_modes = int(output_modes)
        if self.output_modes < 0:
            raise ValueError(f"output_modes must be >= 0, got {output_modes}")
        self._projection64 = (sine_projection(n_waypoints, self.output_modes)
                              if self.output_modes else None)
        self._projection_cache: dict = {}

    def _project_output(self, v: torch.Tensor) -> torch.Tensor:
        """``v @ P`` for ``(..., N)`` outputs (``P`` is symmetric), ``P`` in ``v``'s dtype and
        device (cast once per dtype and device)."""
        key = (v.dtype, v.device)
        P = self._projection_cache.get(key)
        if P is None:
            P = self._projection_cache[key] = self._projection64.to(device=v.device,
                                                                    dtype=v.dtype)
        return v @ P

    def _interval_cond(self, interval, B: int, K: int, *, dtype, device):
        """The embedding ``(B K, cond_dim)`` of the step length ``interval`` (float, (B,) or
        (B, K)), or None when the field takes no interval and ``interval`` is None.

        Raises
        ------
        ValueError
            for an interval given to a network built without ``interval_cond``.
        """
        if not getattr(self, "interval_cond", False):
            if interval is not None:
                raise ValueError("this network takes no step length (built without "
                                 "interval_cond): it is an instantaneous field")
            return None
        if interval is None:
            interval = 0.0  # the instantaneous field, u(x, t, 0) = v(x, t)
        h = broadcast_time(interval, B, K, dtype=dtype, device=device)
        return self.interval_embed(h.reshape(B * K))

    def _unpack(self, x_canon) -> tuple[int, int, int, int]:
        """Validate ``x_canon`` (B, K, N, d) against the network; returns ``(B, K, N, d)``."""
        d = self.state_dim
        if x_canon.ndim != 4 or x_canon.shape[-1] != d:
            raise ValueError(f"x_canon must have shape (B, K, N, {d}), got {tuple(x_canon.shape)}")
        B, K, N, _ = x_canon.shape
        if N != self.n_waypoints:
            raise ValueError(f"x_canon has {N} waypoints, the network was built for "
                             f"{self.n_waypoints}")
        return B, K, N, d

    def _run_unet(self, x_canon, cond, extra=None):
        """The trunk on the waypoints.

        Parameters
        ----------
        x_canon : (B, K, N, d) tensor, canonical frame
        cond : (B K, cond_dim) tensor, the conditioning of every residual block
        extra : (B, K, E, N) tensor or None, extra per-waypoint channels

        Returns
        -------
        (B, K, N, d) tensor
        """
        B, K, N, d = x_canon.shape
        gamma = self.gamma.to(x_canon.dtype)[None, None, None, :].expand(B, K, 1, N)
        parts = [x_canon.permute(0, 1, 3, 2), gamma] + ([extra] if extra is not None else [])
        h = torch.cat(parts, dim=2).reshape(B * K, -1, N)
        skips = []
        for block1, block2, down in self.downs:
            h = block2(block1(h, cond), cond)
            skips.append(h)
            h = down(h)
        for block in self.mid:
            h = block(h, cond)
        for block1, block2, up in self.ups:
            h = block1(torch.cat([h, skips.pop()], dim=1), cond)
            h = up(block2(h, cond))
        h = self.out_block(torch.cat([h, skips.pop()], dim=1), cond)
        v = self.head(h)  # (B K, d, N)
        if getattr(self, "output_modes", 0):
            v = self._project_output(v)
        return v.reshape(B, K, d, N).permute(0, 1, 3, 2)
