"""The frame a planner network works in: the task's canonical frame, or one fixed world frame.

BridgeFlow's network always works in the task's canonical frame (Eq. (10) of docs/method.md):
origin at the start, x-axis towards the goal. The baselines of the paper that are *not*
canonicalized (FlowMP, MPD, "BridgeFlow without canonicalization") work in the world frame.
Both are expressed here as the frame of a *reference segment* ``(frame_start, frame_goal)``:

- ``canonicalize=True``: the reference segment is the task itself, ``(start, goal)``;
- ``canonicalize=False``: it is the fixed segment :data:`WORLD_START` -> :data:`WORLD_GOAL`
  (from ``(-1, 0)`` to ``(1, 0)``) for every task, so the network frame is the world frame moved
  by ``(1, 0)``, not rotated, and the map window (centred on the segment's midpoint, see
  :func:`bflightning.twins.scene.canonical_map`) is the world square ``[-1.5, 1.5]^2`` around the
  workspace for a window side of 3. The network is then told where the task's start and goal
  are in that frame (:func:`endpoints_in_frame`); it sees absolute positions, so nothing makes it
  equivariant.

Every conversion is a call of :mod:`bflightning.twins.canon` with the reference segment in place of
the
task, so the world frame reuses the canonical code path unchanged.

Mirrors no bfref module: the one twin without a spec counterpart (bfref is the spec of the
canonical method only; the fixed world frame of the baselines exists in torch alone).
"""

from __future__ import annotations

import torch

from bflightning.twins import canon

__all__ = ["WORLD_START", "WORLD_GOAL", "reference_segment", "endpoints_in_frame"]

#: the fixed reference segment of the world frame (world coordinates)
WORLD_START = (-1.0, 0.0)
WORLD_GOAL = (1.0, 0.0)


def reference_segment(start, goal, canonicalize: bool):
    """The reference segment ``(frame_start, frame_goal)`` of a task batch.

    Parameters
    ----------
    start, goal : (B, 2) tensors, world frame
    canonicalize : bool; True returns ``(start, goal)`` themselves

    Returns
    -------
    (frame_start, frame_goal) : (B, 2) tensors, dtype and device of ``start``
    """
    if canonicalize:
        return start, goal
    shape = tuple(start.shape)
    fs = torch.tensor(WORLD_START, dtype=start.dtype, device=start.device).expand(shape)
    fg = torch.tensor(WORLD_GOAL, dtype=start.dtype, device=start.device).expand(shape)
    return fs, fg


def endpoints_in_frame(start, goal, frame_start, frame_goal):
    """The task's start and goal in the frame of the reference segment, ``(B, 4)``:
    ``[start_x, start_y, goal_x, goal_y]`` (for the canonical frame ``[0, 0, d, 0]`` up to
    rounding).

    Parameters
    ----------
    start, goal, frame_start, frame_goal : (B, 2) tensors, world frame

    Returns
    -------
    (B, 4) tensor
    """
    ends = torch.stack([start, goal], dim=1)  # (B, 2, 2)
    return canon.canonicalize(ends, frame_start, frame_goal).reshape(start.shape[0], 4)
