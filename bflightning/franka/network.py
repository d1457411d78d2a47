"""The joint-space vector field of BridgeFlow for the Panda: a 1D temporal U-Net over waypoints.

The network sees canonical inputs only (the q1 shift of :mod:`bflightning.franka.joint`): the
waypoints ``x_canon`` (``d = 7`` channels), the flow time ``t``, the canonical start (its ``q1``
is 0) and goal, and the canonical top-down map of :func:`bflightning.franka.scene.canonical_map`
through a global CNN embedding (:class:`bflightning.network.MapEncoder`). It is therefore exactly
equivariant under ``q1 -> q1 + alpha`` with the scene turned by ``alpha`` once the planner
decanonicalizes its output.

``condition_on_limits=True`` adds the canonical joint-1 limit interval
``(lower - q1_start, upper - q1_start)`` (:func:`bflightning.franka.joint.q1_limits_canon`) to the
conditioning vector. The joint limits are fixed to the robot, not the scene, so this input is the
part of the problem the symmetry does not remove: with it the planner is equivariant only under
the joint action that shifts the limits too (what :mod:`bflightning.franka.equivariance` checks).

Classifier-free guidance: where ``null_mask`` is True the map embedding is replaced by a learned
null embedding, so one batched forward evaluates both branches of Eq. (6) of docs/method.md.
"""

from __future__ import annotations

import torch
from torch import nn

from bflightning.network import MapEncoder, ResBlock1d, SinusoidalEmbedding, _groups, unet_trunk

__all__ = ["FrankaNet", "DOF"]

DOF = 7


class FrankaNet(nn.Module):
    """The canonical joint-space field ``v_theta(x_t, t | q_start, q_goal, map[, limits])``.

    Parameters
    ----------
    n_waypoints : int, N (a multiple of ``2 ** (len(multipliers) - 1)``), default 64
    base_width : int, default 32; level widths are ``base_width * multipliers``
    multipliers : tuple of int, default (1, 2, 4)
    map_channels : int, height slices of the canonical map, default 4
    map_resolution : int, H = W of the canonical map (a multiple of 16), default 32
    map_width : int, CNN width, default 16
    cond_dim : int, width of the conditioning vector, default 128
    condition_on_limits : bool, add the canonical joint-1 limit interval, default False
    kernel : int, Conv1d kernel size, default 5
    groups : int, GroupNorm groups, default 8
    """

    def __init__(
        self,
        *,
        n_waypoints: int = 64,
        base_width: int = 32,
        multipliers: tuple[int, ...] = (1, 2, 4),
        map_channels: int = 4,
        map_resolution: int = 32,
        map_width: int = 16,
        cond_dim: int = 128,
        condition_on_limits: bool = False,
        kernel: int = 5,
        groups: int = 8,
    ):
        super().__init__()
        multipliers = tuple(int(m) for m in multipliers)
        if not multipliers:
            raise ValueError("multipliers must not be empty")
        if n_waypoints % (2 ** (len(multipliers) - 1)):
            raise ValueError(
                f"n_waypoints={n_waypoints} must be divisible by "
                f"{2 ** (len(multipliers) - 1)} for multipliers {multipliers}"
            )
        self.n_waypoints = int(n_waypoints)
        self.map_channels, self.map_resolution = int(map_channels), int(map_resolution)
        self.condition_on_limits = bool(condition_on_limits)

        self.encoder = MapEncoder(
            self.map_channels, self.map_resolution, cond_dim, 1, map_width, groups, False, True
        )
        self.null_embedding = nn.Parameter(torch.zeros(cond_dim))
        self.time_embed = nn.Sequential(
            SinusoidalEmbedding(64, 100.0),
            nn.Linear(64, cond_dim),
            nn.Mish(),
            nn.Linear(cond_dim, cond_dim),
        )
        # canonical start (q1 = 0) and goal: 14 angles, each embedded with a few frequencies
        self.task_sin = SinusoidalEmbedding(8, 4.0)
        self.task_embed = nn.Sequential(
            nn.Linear(2 * DOF * (8 + 1), cond_dim), nn.Mish(), nn.Linear(cond_dim, cond_dim)
        )
        if self.condition_on_limits:
            self.limit_sin = SinusoidalEmbedding(16, 4.0)
            self.limit_embed = nn.Sequential(
                nn.Linear(2 * (16 + 1), cond_dim), nn.Mish(), nn.Linear(cond_dim, cond_dim)
            )
        self.register_buffer("gamma", torch.linspace(0.0, 1.0, n_waypoints), persistent=False)

        c_in = DOF + 1  # joints, gamma_i
        widths = [base_width * m for m in multipliers]
        self.downs = nn.ModuleList()
        prev = c_in
        for i, w in enumerate(widths):
            last = i == len(widths) - 1
            self.downs.append(
                nn.ModuleList(
                    [
                        ResBlock1d(prev, w, cond_dim, kernel=kernel, groups=groups),
                        ResBlock1d(w, w, cond_dim, kernel=kernel, groups=groups),
                        nn.Conv1d(w, w, 3, stride=2, padding=1) if not last else nn.Identity(),
                    ]
                )
            )
            prev = w
        self.mid = nn.ModuleList(
            [
                ResBlock1d(prev, prev, cond_dim, kernel=kernel, groups=groups),
                ResBlock1d(prev, prev, cond_dim, kernel=kernel, groups=groups),
            ]
        )
        self.ups = nn.ModuleList()
        for i in range(len(widths) - 1, 0, -1):
            w_out = widths[i - 1]
            self.ups.append(
                nn.ModuleList(
                    [
                        ResBlock1d(2 * widths[i], w_out, cond_dim, kernel=kernel, groups=groups),
                        ResBlock1d(w_out, w_out, cond_dim, kernel=kernel, groups=groups),
                        nn.ConvTranspose1d(w_out, w_out, 4, stride=2, padding=1),
                    ]
                )
            )
        self.out_block = ResBlock1d(
            2 * widths[0], widths[0], cond_dim, kernel=kernel, groups=groups
        )
        self.head = nn.Sequential(
            nn.Conv1d(widths[0], widths[0], kernel, padding=kernel // 2),
            nn.GroupNorm(_groups(widths[0], groups), widths[0]),
            nn.Mish(),
            nn.Conv1d(widths[0], DOF, 1),
        )

    def encode_map(self, map_canon) -> torch.Tensor:
        """Global embedding of canonical maps, once per task: ``(B, C, H, W) -> (B, cond_dim)``."""
        want = (self.map_channels, self.map_resolution, self.map_resolution)
        if map_canon.ndim != 4 or tuple(map_canon.shape[1:]) != want:
            raise ValueError(
                f"map_canon must have shape (B, {want[0]}, {want[1]}, {want[2]}), "
                f"got {tuple(map_canon.shape)}"
            )
        return self.encoder(map_canon)[1]

    def _angles(self, sin: SinusoidalEmbedding, a: torch.Tensor) -> torch.Tensor:
        B, m = a.shape
        return torch.cat([a[..., None], sin(a.reshape(-1)).reshape(B, m, -1)], -1).reshape(B, -1)

    def field(
        self,
        x_canon,
        t,
        start_canon,
        goal_canon,
        map_embedding,
        null_mask=None,
        limits_canon=None,
    ):
        """Canonical velocity.

        Parameters
        ----------
        x_canon : (B, K, N, 7) tensor, canonical frame (radians)
        t : float, 0-d, (B,) or (B, K) tensor in [0, 1]
        start_canon, goal_canon : (B, 7) tensors, canonical frame (``start_canon[:, 0] == 0``)
        map_embedding : (B, cond_dim) tensor from :meth:`encode_map`
        null_mask : (B,) bool tensor or None; True replaces the map by the null embedding
        limits_canon : (B, 2) tensor ``(lower, upper)`` of canonical q1, required when
            ``condition_on_limits`` (ignored otherwise)

        Returns
        -------
        v_canon : (B, K, N, 7) tensor, canonical frame (rad per unit flow time)
        """
        if x_canon.ndim != 4 or x_canon.shape[-1] != DOF:
            raise ValueError(f"x_canon must have shape (B, K, N, 7), got {tuple(x_canon.shape)}")
        B, K, N, d = x_canon.shape
        if N != self.n_waypoints:
            raise ValueError(
                f"x_canon has {N} waypoints, the network was built for {self.n_waypoints}"
            )
        dtype, device = x_canon.dtype, x_canon.device
        t = torch.as_tensor(t, dtype=dtype, device=device)
        if t.ndim == 0:
            t = t.expand(B, K)
        elif t.ndim == 1:
            t = t[:, None].expand(B, K)
        if tuple(t.shape) != (B, K):
            raise ValueError(
                f"t must be a float, (B,) or (B, K) = ({B}, {K}), got {tuple(t.shape)}"
            )
        if null_mask is None:
            null_mask = torch.zeros(B, dtype=torch.bool, device=device)
        keep = (~torch.as_tensor(null_mask, device=device).reshape(B).bool()).to(dtype)[:, None]
        emb = keep * map_embedding + (1 - keep) * self.null_embedding[None, :]
        task = torch.cat([start_canon.to(dtype), goal_canon.to(dtype)], -1)
        cond_task = self.task_embed(self._angles(self.task_sin, task)) + emb
        if self.condition_on_limits:
            if limits_canon is None:
                raise ValueError("this network is conditioned on limits: pass limits_canon (B, 2)")
            lim = torch.as_tensor(limits_canon, dtype=dtype, device=device).reshape(B, 2)
            cond_task = cond_task + self.limit_embed(self._angles(self.limit_sin, lim))
        cond = self.time_embed(t.reshape(B * K)) + cond_task.repeat_interleave(K, 0)

        gamma = self.gamma.to(dtype)[None, None, None, :].expand(B, K, 1, N)
        h = torch.cat([x_canon.permute(0, 1, 3, 2), gamma], dim=2).reshape(B * K, d + 1, N)
        v = unet_trunk(self, h, cond)  # (B K, 7, N)
        return v.reshape(B, K, d, N).permute(0, 1, 3, 2)

    forward = field
