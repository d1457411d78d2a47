"""Upper bounds of every size a user gives ``bf`` (options, files), in one place.

Each bound is far above every documented use (README, docs/, benchmarks/, configs/) and keeps one
command's memory within a few GB on the largest shipped planner; docs/cli.md, "Bounds", lists
them with their reasons. A value over its bound is one line ``bf: error:`` naming the option,
exit status 2, before any work.
"""

from __future__ import annotations

#: ``--candidates`` K (plan, evaluate, bench, check-equivariance, franka-check): a network pass
#: holds K x N x d floats per activation; documented uses go to 40
MAX_CANDIDATES = 1000
#: ``--waypoints`` N of ``bf plan``: planners are trained at 64
MAX_WAYPOINTS = 1024
#: Euler or DDIM steps (``--steps``, ``--flow-steps``, ``--diffusion-steps``): documented uses
#: go to 30; the time is linear in the steps
MAX_STEPS = 1000
#: ``bf evaluate --bootstrap``: resamples of the 95% intervals (default 1000)
MAX_BOOTSTRAP = 100_000
#: memory of the bootstrap intervals (bflightning.evaluation.stats.bootstrap_ci draws all
#: resamples at once: 16 bytes per resample and task); ``bf evaluate`` refuses above it, before
#: planning (1,000 resamples of 100,000 tasks fit)
MAX_BOOTSTRAP_BYTES = 2 << 30
#: ``--tasks`` (evaluate, bench, franka-check, show-scene): documented uses go to 100; a split
#: has at most this many tasks in every shipped dataset
MAX_TASKS = 1_000_000
#: ``bf bench --repeats``: interleaved rounds (documented: 3 to 10)
MAX_REPEATS = 10_000
#: ``bf check-equivariance --transforms`` and ``--reference-tasks`` (default 16 and 2)
MAX_TRANSFORMS = 10_000
#: ``--refine`` / ``--repair`` iterations (plan, evaluate, bench): default 30 in plan; a
#: candidate that never becomes valid runs every iteration
MAX_REFINE = 10_000
#: ``--time-power`` p of the Euler grid t_k = (k/steps)^p (planners use 1 to 3)
MAX_TIME_POWER = 100.0
#: ``--threads`` (torch.set_num_threads)
MAX_THREADS = 256
#: ``bf generate --workers``: each worker is an interpreter with OMPL (about 150 MB); never more
#: than the scenes left to generate
MAX_WORKERS = 256
#: ``bf franka-render --poses``: arm poses drawn (also at most the trajectory's waypoints)
MAX_POSES = 64
#: ``bf franka-render --width/--height``: pixels per side (TinyRenderer holds colour, depth and
#: segmentation buffers, about 12 bytes a pixel: 200 MB at 4096 x 4096)
MAX_IMAGE_SIDE = 4096
#: ``--sigma`` (the bridge prior's scale, world units or radians; planners use 0.05 to 1)
MAX_SIGMA = 100.0
#: ``--omega`` (guidance weight; planners use 0 to 5): ``|omega| <= MAX_OMEGA``
MAX_OMEGA = 1000.0
#: ``--max-translation`` (the se2 split's translation square, world units; default 1 and 10):
#: float32 rounding of world coordinates grows with the translation (about 1e-5 at 100)
MAX_TRANSLATION = 100.0
#: obstacles (circles + boxes) in a 2D scene file; generated scenes stop at 400
MAX_OBSTACLES_2D = 10_000
#: boxes in a tabletop scene file; generated scenes hold 4 x n_motif <= 64
MAX_OBSTACLES_ARM = 1000
#: JSON inputs (scene files, ``--scenes``, manifests, trajectories): bytes read
MAX_JSON_BYTES = 64 << 20
#: JSON inputs: nesting depth (a scene is 3 deep, a manifest 4)
MAX_JSON_DEPTH = 32
