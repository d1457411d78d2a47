"""The joint-space vector field of BridgeFlow for a serial arm: a 1D temporal U-Net over the
waypoints (``d`` = the robot's dof, 7 for the Panda), built from :mod:`bflightning.nets.blocks`.

The network sees canonical inputs only (the q1 shift of :mod:`bflightning.twins.joint`): the
waypoints ``x_canon`` (``d = 7`` channels), the flow time ``t``, the canonical start (its ``q1``
is 0) and goal, and the canonical top-down map of :func:`bflightning.franka.scene.canonical_map`
through a global CNN embedding (:class:`bflightning.nets.blocks.MapEncoder`). It is therefore
exactly equivariant under ``q1 -> q1 + alpha`` with the scene turned by ``alpha`` once the planner
decanonicalizes its output.

``condition_on_limits=True`` adds the canonical joint-1 limit interval
``(lower - q1_start, upper - q1_start)`` (:func:`bflightning.twins.joint.q1_limits_canon`) to the
conditioning vector. The joint limits are fixed to the robot, not the scene, so this input is the
part of the problem the symmetry does not remove: with it the planner is equivariant only under
the joint action that shifts the limits too (what :mod:`bflightning.evaluation.equivariance_arm`
checks).

``waypoint_features=F > 0`` adds ``F`` extra input channels per waypoint to the U-Net: the
per-waypoint collision features of :mod:`bflightning.franka.features` (link-to-obstacle and
link-to-table signed distances, the end effector's position, the gradient of a soft penetration
potential; all in the canonical frame), computed by the task space from the current waypoints
and the scene (``features``), so the network reads the scene at every waypoint, as the planar
network does.

Classifier-free guidance: where ``null_mask`` is True the map embedding is replaced by a learned
null embedding (and the waypoint features by a learned null value per channel), so one batched
forward evaluates both branches of Eq. (6) of docs/method.md.
"""

from __future__ import annotations

import torch
from torch import nn

from bflightning.nets.blocks import (
    DEFAULT_ACTIVATION,
    MapEncoder,
    SinusoidalEmbedding,
    WaypointUNet,
    activation_layer,
    angle_features,
    broadcast_time,
    check_levels,
    check_map,
    keep_weights,
    mix_null,
    mlp,
    time_embedding,
)

__all__ = ["FrankaNet"]


class FrankaNet(WaypointUNet):
    """The canonical joint-space field ``v_theta(x_t, t | q_start, q_goal, map[, limits])``.

    Parameters
    ----------
    dof : int >= 1, d: the robot's joints (the task space passes its robot's,
        :meth:`bflightning.spaces.JointSpace.build_net`)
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
    activation : str, the nonlinearity of every block, a key of
        :data:`bflightning.nets.blocks.ACTIVATIONS`, default ``"mish"``
    waypoint_features : int >= 0, per-waypoint feature channels read with the waypoints (module
        docstring), default 0 (none)
    interval_cond : bool, default False; also take the step length of an average-velocity field
        (as :class:`bflightning.nets.PlannerNet`)
    output_modes : int >= 0, default 0 (off); > 0: the output velocity is projected onto the
        first ``output_modes`` sine modes along the waypoints
        (:func:`bflightning.nets.blocks.sine_projection`), so the field is smooth from waypoint
        to waypoint by construction and zero at the ends; pair it with a smooth prior, whose
        noise it cannot remove (docs/franka.md, "A smooth output")
    """

    def __init__(self, *, dof: int, n_waypoints: int = 64, base_width: int = 32,
                 multipliers: tuple[int, ...] = (1, 2, 4), map_channels: int = 4,
                 map_resolution: int = 32, map_width: int = 16, cond_dim: int = 128,
                 condition_on_limits: bool = False, kernel: int = 5, groups: int = 8,
                 activation: str = DEFAULT_ACTIVATION, waypoint_features: int = 0,
                 interval_cond: bool = False, output_modes: int = 0):
        super().__init__()
        activation_layer(activation)  # validate the name before building anything
        self.activation = str(activation)
        multipliers = check_levels(n_waypoints, multipliers)
        self.n_waypoints = int(n_waypoints)
        if int(dof) < 1:
            raise ValueError(f"dof must be >= 1, got {dof}")
        self.dof = int(dof)
        self.map_channels, self.map_resolution = int(map_channels), int(map_resolution)
        self.condition_on_limits = bool(condition_on_limits)
        self.waypoint_features = int(waypoint_features)
        if self.waypoint_features < 0:
            raise ValueError(f"waypoint_features must be >= 0, got {waypoint_features}")
        extra = self.waypoint_features

        self.encoder = MapEncoder(self.map_channels, self.map_resolution, cond_dim, 1, map_width,
                                  groups, False, True, activation)
        self.null_embedding = nn.Parameter(torch.zeros(cond_dim))
        self.time_embed = time_embedding(cond_dim, activation)
        # canonical start (q1 = 0) and goal: 2 d angles, each embedded with a few frequencies
        self.task_sin = SinusoidalEmbedding(8, 4.0)
        self.task_embed = mlp(2 * self.dof * (8 + 1), cond_dim, activation)
        if self.condition_on_limits:
            self.limit_sin = SinusoidalEmbedding(16, 4.0)
            self.limit_embed = mlp(2 * (16 + 1), cond_dim, activation)
        if self.waypoint_features:  # zeros draw no random numbers: the seeded init is unchanged
            self.null_features = nn.Parameter(torch.zeros(extra))
        self._build_unet(state_dim=self.dof, extra_channels=extra, n_waypoints=self.n_waypoints,
                         base_width=base_width, multipliers=multipliers, cond_dim=cond_dim,
                         kernel=kernel, groups=groups, activation=activation)
        self._build_interval(interval_cond, cond_dim, activation)
        self._build_output_modes(output_modes, n_waypoints)

    def encode_map(self, map_canon) -> torch.Tensor:
        """Global embedding of canonical maps, once per task: ``(B, C, H, W) -> (B, cond_dim)``."""
        check_map(map_canon, self.map_channels, self.map_resolution)
        return self.encoder(map_canon)[1]

    def field(self, x_canon, t, start_canon, goal_canon, map_embedding, null_mask=None,
              limits_canon=None, features=None, *, interval=None):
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
        features : (B, K, F, N) tensor, the per-waypoint features of ``x_canon``
            (:class:`bflightning.franka.features.WaypointFeatures`), required when
            ``waypoint_features`` is F > 0 (ignored otherwise); the null branch replaces them
            by a learned value per channel
        interval : the step length of an average-velocity field, or None (as
            :meth:`bflightning.nets.PlannerNet.field`; ``interval_cond`` networks only)

        Returns
        -------
        v_canon : (B, K, N, 7) tensor, canonical frame (rad per unit flow time)
        """
        B, K, N, d = self._unpack(x_canon)
        dtype, device = x_canon.dtype, x_canon.device
        t = broadcast_time(t, B, K, dtype=dtype, device=device)
        keep = keep_weights(null_mask, B, dtype=dtype, device=device)
        emb = mix_null(keep, map_embedding, self.null_embedding[None, :])
        task = torch.cat([start_canon.to(dtype), goal_canon.to(dtype)], -1)
        cond_task = self.task_embed(angle_features(self.task_sin, task)) + emb
        if self.condition_on_limits:
            if limits_canon is None:
                raise ValueError("this network is conditioned on limits: pass limits_canon (B, 2)")
            lim = torch.as_tensor(limits_canon, dtype=dtype, device=device).reshape(B, 2)
            cond_task = cond_task + self.limit_embed(angle_features(self.limit_sin, lim))
        cond = self.time_embed(t.reshape(B * K)) + cond_task.repeat_interleave(K, 0)
        h_cond = self._interval_cond(interval, B, K, dtype=dtype, device=device)
        if h_cond is not None:
            cond = cond + h_cond
        extra = None
        if self.waypoint_features:
            F = self.waypoint_features
            if features is None or tuple(features.shape) != (B, K, F, N):
                raise ValueError(f"this network reads {F} feature channels at every waypoint: "
                                 f"pass features of shape {(B, K, F, N)}, got "
                                 f"{None if features is None else tuple(features.shape)}")
            null = self.null_features.to(dtype)[None, None, :, None]
            extra = mix_null(keep, features.to(dtype), null)
        return self._run_unet(x_canon, cond, extra)

    forward = field
