"""bfref: the NumPy/SciPy reference specification of BridgeFlow.

Every formula the planner uses is defined here first, in float64, readable before fast:
the Brownian-bridge prior (:mod:`bfref.prior`), the straight flow path (:mod:`bfref.flow`),
mini-batch OT couplings (:mod:`bfref.coupling`), task-centric canonicalization
(:mod:`bfref.canon`, :mod:`bfref.se2`; :mod:`bfref.joint` for an arm's first joint),
classifier-free guidance (:mod:`bfref.cfg`), the Euler sampler and planner (:mod:`bfref.sampler`),
analytic 2D scenes (:mod:`bfref.scene`), metrics (:mod:`bfref.metrics`) and the refinement of
candidates by trajectory optimisation (:mod:`bfref.refine`). :mod:`bfref.testing` has assertion
helpers for other projects.

Importing bfref never imports torch, lightning, fcl, pybullet, trimesh, click or matplotlib.
"""

from bfref import (
           canon,
           cfg,
           coupling,
           fields,
           flow,
           joint,
           metrics,
           prior,
           refine,
           sampler,
           scene,
           se2,
           testing,
)
from bfref.scene import Scene2D

__version__ = "0.1.0"

__all__ = ["canon", "cfg", "coupling", "fields", "flow", "joint", "metrics", "prior", "refine",
           "sampler", "scene", "se2", "testing", "Scene2D"]
