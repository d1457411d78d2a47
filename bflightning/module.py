"""Moved: the training modules live in :mod:`bflightning.training`.

``BridgeFlowModule(...)`` (the old 2D flow module's arguments) is
:func:`bflightning.training.legacy.BridgeFlowModule`, which returns a
:class:`~bflightning.training.flow.FlowMatchingModule` on a
:class:`~bflightning.training.spaces.PlanarSpace`. Only a re-export for old callers.
"""

from bflightning.training.base import ema_update
from bflightning.training.legacy import BridgeFlowModule

__all__ = ["BridgeFlowModule", "ema_update"]
