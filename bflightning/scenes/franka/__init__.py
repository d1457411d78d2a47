"""The Franka tabletop: what differs from the point mass. The joint-space expert space
(:mod:`.experts`) and the dataset's config keys and shard arrays (:mod:`.data`). Kinematics,
collision checking, scenes and IK live in :mod:`bflightning.franka`."""
