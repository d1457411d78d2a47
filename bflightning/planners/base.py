"""The planner object: a network, a task space and typed settings; ``plan(...)`` is what every
consumer calls (``bf plan``, ``bf evaluate``, ``bf bench``, validation, the equivariance checks,
the Franka table)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import torch
from torch import nn

from bflightning.planners.settings import DiffusionSettings, FlowSettings
from bflightning.spaces import TaskBatch, TaskSpace

__all__ = ["Planner", "DISPLAY_NAMES", "default_name"]

#: how tables and ``bf plan`` write the methods' names
DISPLAY_NAMES = {"bridgeflow": "BridgeFlow", "flowmp": "FlowMP", "mpd": "MPD",
                 "mpd-prior": "MPD-prior"}


def default_name(settings, info: dict | None = None) -> str:
    """The method's name: ``info["method"]`` when recorded, else ``"bridgeflow"`` / ``"flowmp"``
    (flow, by prior) or ``"mpd"`` / ``"mpd-prior"`` (diffusion, with / without cost guidance)."""
    if info and info.get("method"):
        return str(info["method"])
    if isinstance(settings, DiffusionSettings):
        return "mpd" if settings.guidance is not None else "mpd-prior"
    return "bridgeflow" if settings.prior == "bridge" else "flowmp"


@dataclass(frozen=True)
class Planner:
    """A trained (or random-initialised) planner.

    Fields
    ------
    space : TaskSpace (:class:`~bflightning.spaces.PlanarSpace` or
        :class:`~bflightning.spaces.JointSpace`)
    net : nn.Module in eval mode (its dtype is the dtype fed to the field)
    settings : FlowSettings or DiffusionSettings
    net_kwargs : dict, the network's constructor arguments (saved with the weights)
    name : str, the method's name in tables (default :func:`default_name`)
    info : dict of plain types, provenance
    """

    space: TaskSpace
    net: nn.Module
    settings: FlowSettings | DiffusionSettings
    net_kwargs: dict = field(default_factory=dict)
    name: str = ""
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        if not self.name:
            object.__setattr__(self, "name", default_name(self.settings, self.info))

    @property
    def method(self) -> str:
        """``"flow"`` or ``"diffusion"``."""
        return self.settings.method

    @property
    def n_waypoints(self) -> int:
        return int(self.net.n_waypoints)

    @property
    def d(self) -> int:
        """State dimension of the task space."""
        return int(self.space.d)

    @property
    def display_name(self) -> str:
        """The name as tables write it (``BridgeFlow``, ``FlowMP``, ``MPD``, ...; a stage such
        as ``+guide`` is kept: ``BridgeFlow+guide``)."""
        base, plus, stage = self.name.partition("+")
        return DISPLAY_NAMES.get(base, base) + plus + stage

    def with_settings(self, **changes) -> Planner:
        """The same planner (same weights) with settings changed, e.g. ``omega=2.0`` or
        ``guidance=None``; an unknown key raises a one-line ValueError."""
        return dataclasses.replace(self, settings=self.settings.replace(**changes))

    def with_space(self, **changes) -> Planner:
        """The same planner with task-space settings changed (e.g. shifted joint limits)."""
        return dataclasses.replace(self, space=self.space.replace(**changes))

    def task(self, start, goal, scenes=None, maps=None) -> TaskBatch:
        """The task batch in the network's frame (:meth:`TaskSpace.task`)."""
        return self.space.task(start, goal, scenes, maps)

    def plan(self, start, goal, scenes, eps, steps: int | None = None, *, maps=None):
        """Candidates of a batch of B tasks.

        Parameters
        ----------
        start, goal : (B, d) tensors, world frame (converted to float64)
        scenes : list of B scenes (Scene2D / TabletopScene), or None when ``maps`` is given
            (then cost guidance is unavailable)
        eps : (B, K, N, d) tensor, standard normal noise in the network's frame (float64)
        steps : int, Euler steps (flow) or DDIM steps (diffusion); None: ``settings.steps``
        maps : (B, C, H, W) tensor, optional: the maps in the network's frame, as
            ``space.maps`` makes them (computed from ``scenes`` when not given)

        Returns
        -------
        x_world : (B, K, N, d) float64 tensor, world frame
        """
        eps = torch.as_tensor(eps).double()
        if eps.ndim != 4 or eps.shape[-1] != self.d:
            raise ValueError(f"eps must have shape (B, K, N, {self.d}), got {tuple(eps.shape)}")
        if eps.shape[-2] != self.n_waypoints:
            raise ValueError(f"eps has {eps.shape[-2]} waypoints, the planner's network was "
                             f"built for {self.n_waypoints}")
        task = self.space.task(start, goal, scenes, maps)
        if eps.shape[0] != task.start.shape[0]:
            raise ValueError(f"eps must have shape (B={task.start.shape[0]}, K, N, {self.d}), "
                             f"got {tuple(eps.shape)}")
        steps = self.settings.steps if steps is None else int(steps)
        with torch.no_grad():
            x_net = self.sample(task, eps.to(task.start.device), steps)
        return self.space.to_world(x_net, task)

    def sample(self, task: TaskBatch, eps, steps: int):  # pragma: no cover - abstract
        """The final state in the network's frame, ``(B, K, N, d)`` float64."""
        raise NotImplementedError
