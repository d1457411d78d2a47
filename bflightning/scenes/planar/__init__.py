"""PointMass2D Dense: what differs from the arm. Seeded planar scenes and tasks (:mod:`.scenes`),
the FCL-backed expert space and homotopy classes (:mod:`.experts`), the dataset's config keys
and shard arrays (:mod:`.data`). The checker itself is :mod:`bflightning.planar.collision2d`."""
