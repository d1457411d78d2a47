"""The vector-field networks of BridgeFlow, one room for both robots.

- :mod:`.blocks`: the shared pieces (sinusoidal embeddings, FiLM residual Conv1d blocks, the
  temporal U-Net trunk :class:`~.blocks.WaypointUNet`, the 2D map encoder);
- :mod:`.planar`: :class:`PlannerNet`, the point mass's field (``d = 2``);
- :mod:`.joint`: :class:`FrankaNet`, a serial arm's joint-space field (``d`` = its robot's dof,
  given by the task space).

The constants are defined where their concept lives and only re-exported here:
``MAP_CHANNELS`` (the planar map's channel names) in :mod:`bflightning.twins.scene`,
``MAP_MODES`` in :mod:`.planar`.
"""

from bflightning.nets.joint import FrankaNet
from bflightning.nets.planar import MAP_MODES, MapCode, PlannerNet, sample_feature_map
from bflightning.twins.scene import MAP_CHANNELS

__all__ = ["PlannerNet", "FrankaNet", "MapCode", "sample_feature_map", "MAP_MODES",
           "MAP_CHANNELS"]
