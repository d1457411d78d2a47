"""Torch-free worlds and their expert datasets, written once for every robot.

- :mod:`.config`: generator configs (merge over defaults, domain checks, YAML reading);
- :mod:`.shards`: the on-disk format (deterministic ``.npz`` shards, atomic writes, sha256,
  manifest reading, the output-directory lock);
- :mod:`.dataset`: generation with resume, verification, sharding and progress callbacks, and
  the manifest, parameterised by a robot's :class:`~.dataset.DatasetSpec`;
- :mod:`.experts`: the expert pipeline (OMPL RRT-Connect, shortcutting, B-spline smoothing and
  resampling, dense re-check), parameterised by a robot's :class:`~.experts.ExpertSpace`;
- :mod:`.split`: the validation split of a dataset's tasks (training and evaluation share it);
- :mod:`.planar` and :mod:`.franka`: only what differs per robot (scene generation, state
  validity, the per-robot config keys, the shard arrays).

Nothing here imports torch; nothing here prints (progress goes to a callback the CLI renders).
"""
