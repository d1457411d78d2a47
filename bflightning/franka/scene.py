"""The 4-fold-symmetric tabletop scene of the Panda and its canonical top-down map.

IK tasks on the scene live in :mod:`bflightning.franka.ik`.

Frames
------
World = the robot's base frame: the base (``panda_link0``) stands at the origin, at the centre
of a square table whose top is the plane ``z = 0``; ``z`` is the axis of joint 1.

Boxes are rows ``[cx, cy, cz, hx, hy, hz, yaw]`` (centre, half sizes, rotation about ``z``).
Four target regions ``A, B, C, D`` sit at azimuths 45, 135, 225, 315 degrees about the base axis,
and the obstacles repeat one quadrant's motif four times by quarter turns, so turning the scene
by 90 degrees about the base axis maps it onto itself (region ``A`` onto ``B`` and so on).

Turning the scene by ``alpha`` acts on joint space as ``q1 -> q1 + alpha``
(:func:`bfref.joint.shift_q1`); the joint limits do not turn with it (docs/franka.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bflightning.franka.world import BOX, CYLINDER, WORLD_FORMAT, World, as_world, quaternion_matrix
from bfref import joint

__all__ = [
    "REGIONS",
    "REGION_AZIMUTHS",
    "TabletopScene",
    "default_scene",
    "random_scene",
    "same_box_set",
    "scene_from_dict",
    "canonical_grid",
    "canonical_map",
    "DEFAULT_MAP_SIZE",
    "DEFAULT_MAP_RESOLUTION",
    "DEFAULT_MAP_HEIGHTS",
]

REGIONS = ("A", "B", "C", "D")
#: metres / radians: the largest values a tabletop scene holds (far above any real table; a
#: size of 1e160 would overflow the squared distances, a yaw of 1e300 has no meaning)
MAX_HALF_SIZE, MAX_COORDINATE, MAX_YAW = 10.0, 100.0, 1e4
#: each scalar field's range ``(low, high]``
FIELD_RANGES = {"table_half": (0.0, 10.0), "table_thickness": (0.0, 1.0),
                "rotation": (-1e4, 1e4), "region_radius": (0.0, 5.0), "region_half": (0.0, 1.0)}
#: Azimuth of each region's centre about the base axis (radians): 45, 135, 225, 315 degrees.
REGION_AZIMUTHS = {name: np.pi / 4 + k * np.pi / 2 for k, name in enumerate(REGIONS)}

#: Side (metres) of the canonical map window centred on the base, its cells per side, and the
#: heights (metres above the table) of its slices.
DEFAULT_MAP_SIZE = 1.6
DEFAULT_MAP_RESOLUTION = 64
DEFAULT_MAP_HEIGHTS = (0.05, 0.15, 0.3, 0.5)


def _quarter_cs(k: int):
    return [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)][int(k) % 4]


def _turn_boxes(boxes: np.ndarray, c: float, s: float, alpha: float) -> np.ndarray:
    out = boxes.copy()
    x, y = boxes[:, 0], boxes[:, 1]
    out[:, 0] = c * x - s * y
    out[:, 1] = s * x + c * y
    out[:, 6] = boxes[:, 6] + alpha
    return out


def _normalise_boxes(boxes: np.ndarray, atol: float) -> np.ndarray:
    """Each box in a unique form: yaw in [0, pi/2) (a quarter turn swaps hx and hy); a yaw
    within ``atol`` below pi/2 counts as 0 (swapped once more)."""
    out = boxes.copy()
    quarter = np.pi / 2
    k = np.floor(out[:, 6] / quarter)
    out[:, 6] = out[:, 6] - k * quarter
    near = out[:, 6] > quarter - atol
    out[near, 6] = 0.0
    k = k + near
    odd = (k.astype(np.int64) % 2) == 1
    out[odd, 3], out[odd, 4] = boxes[odd, 4], boxes[odd, 3]
    return out


def same_box_set(a, b, *, atol: float = 1e-12) -> bool:
    """Whether two box arrays ``(k, 7)`` describe the same set of boxes (any order, a box's yaw
    taken modulo a quarter turn with its half sizes swapped), to ``atol``."""
    a, b = np.asarray(a, float).reshape(-1, 7), np.asarray(b, float).reshape(-1, 7)
    if a.shape != b.shape:
        return False
    na, nb = _normalise_boxes(a, atol), _normalise_boxes(b, atol)
    used = np.zeros(len(nb), dtype=bool)
    for row in na:
        hit = np.flatnonzero(~used & np.all(np.abs(nb - row) <= atol, axis=1))
        if len(hit) == 0:
            return False
        used[hit[0]] = True
    return True


@dataclass(frozen=True)
class TabletopScene:
    """A square table around the base, obstacle boxes and four target regions.

    Parameters
    ----------
    obstacles : (k, 7) float array, rows ``[cx, cy, cz, hx, hy, hz, yaw]``, world frame
    table_half : float, half side of the square table top (metres), default 0.8
    table_thickness : float, default 0.05; the top is ``z = 0``
    rotation : float, default 0; the angle the whole scene (table, regions) has been turned by
    region_radius : float, default 0.55; distance of a region's centre from the base axis
    region_half : float, default 0.08; half side of a region's square footprint
    target_height : (2,) floats, default (0.12, 0.25); heights above the table of IK targets

    Examples
    --------
    >>> s = default_scene()
    >>> same_box_set(s.quarter_turned(1).obstacles, s.obstacles)
    True
    """

    obstacles: np.ndarray
    table_half: float = 0.8
    table_thickness: float = 0.05
    rotation: float = 0.0
    region_radius: float = 0.55
    region_half: float = 0.08
    target_height: tuple = (0.12, 0.25)
    _rot_cs: tuple = field(default=(1.0, 0.0), repr=False)

    def __post_init__(self):
        try:
            obs = np.asarray(self.obstacles, dtype=np.float64).reshape(-1, 7)
        except (TypeError, ValueError):
            raise ValueError("obstacles: must be rows of 7 numbers "
                             "[cx, cy, cz, hx, hy, hz, yaw]") from None
        if not np.all(np.isfinite(obs)):
            raise ValueError("obstacles contain NaN or inf")
        if np.any(obs[:, 3:6] <= 0):
            raise ValueError("obstacle half sizes must be > 0")
        if np.any(obs[:, 3:6] > MAX_HALF_SIZE):
            raise ValueError(f"obstacle half sizes must be at most {MAX_HALF_SIZE:g} m")
        if np.any(np.abs(obs[:, :3]) > MAX_COORDINATE):
            raise ValueError(f"obstacle centres must be within {MAX_COORDINATE:g} m of the base")
        if np.any(np.abs(obs[:, 6]) > MAX_YAW):
            raise ValueError(f"obstacle yaws must be within {MAX_YAW:g} rad")
        for name, (lo, hi) in FIELD_RANGES.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                raise ValueError(f"{name}: must be a number, got {v!r:.40}")
            if not (np.isfinite(v) and lo < v <= hi):
                raise ValueError(f"{name}: must be a finite number in ({lo:g}, {hi:g}], got {v}")
        th = self.target_height
        if (not isinstance(th, (tuple, list)) or len(th) != 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in th)
                or not all(np.isfinite(v) and 0.0 <= v <= 2.0 for v in th) or th[0] > th[1]):
            raise ValueError(f"target_height: must be 2 finite heights [low, high] in [0, 2] m "
                             f"with low <= high, got {th!r:.60}")
        obs.setflags(write=False)
        object.__setattr__(self, "obstacles", obs)
        object.__setattr__(self, "target_height", (float(th[0]), float(th[1])))

    @property
    def table(self) -> np.ndarray:
        """The table top as a box row ``(7,)``, world frame."""
        h, t = self.table_half, self.table_thickness
        return np.array([0.0, 0.0, -t / 2, h, h, t / 2, self.rotation])

    @property
    def world(self) -> World:
        """The scene as a :class:`~bflightning.franka.world.World`: the obstacle boxes, then the
        table as the one ``support`` box (rows copied bit for bit)."""
        k = len(self.obstacles)
        return World.from_boxes(
            np.vstack([self.obstacles, self.table[None]]),
            support=np.arange(k + 1) == k,
            names=[f"box{i}" for i in range(k)] + ["table"],
        )

    def region_azimuth(self, region: str) -> float:
        """Azimuth (radians) of a region's centre in this (possibly turned) scene."""
        if region not in REGION_AZIMUTHS:
            raise ValueError(f"unknown region {region!r}; regions are {', '.join(REGIONS)}")
        return REGION_AZIMUTHS[region] + self.rotation

    def region_centre(self, region: str) -> np.ndarray:
        """Centre ``(x, y)`` of a region's footprint on the table, world frame."""
        k = REGIONS.index(region) if region in REGIONS else None
        if k is None:
            raise ValueError(f"unknown region {region!r}; regions are {', '.join(REGIONS)}")
        r = self.region_radius / np.sqrt(2.0)
        x, y = [(r, r), (-r, r), (-r, -r), (r, -r)][k]
        c, s = self._rot_cs
        return np.array([c * x - s * y, s * x + c * y])

    # -- symmetry ----------------------------------------------------------------------------------
    def rotated(self, alpha: float) -> TabletopScene:
        """The whole scene turned by ``alpha`` (radians) about the base axis."""
        alpha = float(alpha)
        c, s = np.cos(alpha), np.sin(alpha)
        c0, s0 = self._rot_cs
        return self._replace(
            _turn_boxes(self.obstacles, c, s, alpha),
            self.rotation + alpha,
            (c * c0 - s * s0, s * c0 + c * s0),
        )

    def quarter_turned(self, k: int) -> TabletopScene:
        """The scene turned by ``k`` quarter turns, with exact cosines and sines."""
        c, s = _quarter_cs(k)
        c0, s0 = self._rot_cs
        alpha = (int(k) % 4) * (np.pi / 2)
        return self._replace(
            _turn_boxes(self.obstacles, c, s, alpha),
            self.rotation + alpha,
            (c * c0 - s * s0, s * c0 + c * s0),
        )

    def _replace(self, obstacles, rotation, cs):
        return TabletopScene(
            obstacles,
            self.table_half,
            self.table_thickness,
            rotation,
            self.region_radius,
            self.region_half,
            tuple(self.target_height),
            cs,
        )

    # -- io ---------------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "obstacles": self.obstacles.tolist(),
            "table_half": self.table_half,
            "table_thickness": self.table_thickness,
            "rotation": self.rotation,
            "region_radius": self.region_radius,
            "region_half": self.region_half,
            "target_height": list(self.target_height),
        }

    @classmethod
    def from_dict(cls, d: dict) -> TabletopScene:
        known = {
            "obstacles",
            "table_half",
            "table_thickness",
            "rotation",
            "region_radius",
            "region_half",
            "target_height",
        }
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown Franka scene keys: {sorted(unknown)}")
        rot = float(d.get("rotation", 0.0))
        return cls(
            np.asarray(d["obstacles"], float).reshape(-1, 7),
            float(d.get("table_half", 0.8)),
            float(d.get("table_thickness", 0.05)),
            rot,
            float(d.get("region_radius", 0.55)),
            float(d.get("region_half", 0.08)),
            tuple(d.get("target_height", (0.12, 0.25))),
            (float(np.cos(rot)), float(np.sin(rot))),
        )


def scene_from_dict(d: dict) -> TabletopScene | World:
    """An arm scene from its JSON form: a :class:`~bflightning.franka.world.World` when ``d``
    says ``"format": "bridgeflow-world/1"`` (:meth:`World.from_dict
    <bflightning.franka.world.World.from_dict>`), a :class:`TabletopScene` when it names no
    format (:meth:`TabletopScene.from_dict`); any other format is refused (one-line ValueError).

    >>> type(scene_from_dict(default_scene().to_dict())).__name__
    'TabletopScene'
    >>> type(scene_from_dict(default_scene().world.to_dict())).__name__
    'World'
    """
    if not isinstance(d, dict):
        raise ValueError(f"an arm scene is a mapping, got {type(d).__name__}")
    if "format" in d:
        if d["format"] != WORLD_FORMAT:
            raise ValueError(f"scene format must be {WORLD_FORMAT!r} (or absent: a tabletop "
                             f"scene), got {d['format']!r:.40}")
        return World.from_dict(d)
    return TabletopScene.from_dict(d)


def _replicate(motif: np.ndarray) -> np.ndarray:
    """The motif boxes and their 3 quarter turns about the base axis (exact)."""
    motif = np.asarray(motif, dtype=np.float64).reshape(-1, 7)
    return np.concatenate([_turn_boxes(motif, *_quarter_cs(k), k * np.pi / 2) for k in range(4)])


def default_scene() -> TabletopScene:
    """The bundled scene: a tall pillar between each pair of neighbouring regions (azimuths 0, 90,
    180, 270 degrees) and a low wall in front of each region (on the base side), 8 boxes."""
    motif = np.array(
        [
            [0.5, 0.0, 0.2, 0.05, 0.05, 0.2, 0.0],  # pillar at azimuth 0
            [0.26, 0.26, 0.04, 0.03, 0.10, 0.04, np.pi / 4],  # low wall before A
        ]
    )
    return TabletopScene(_replicate(motif))


def random_scene(
    rng: np.random.Generator,
    *,
    n_motif: int = 2,
    min_radius: float = 0.25,
    max_radius: float = 0.75,
    max_tries: int = 1000,
) -> TabletopScene:
    """A random 4-fold-symmetric scene: ``n_motif`` random boxes in the quadrant of azimuths
    [0, 90) degrees, each replicated by the three quarter turns.

    Boxes keep clear of the base (``min_radius``) and of the footprints of the regions (0.05 m
    beyond each footprint), so that IK targets stay reachable.

    Parameters
    ----------
    rng : numpy Generator
    n_motif : int >= 0, default 2 (so ``4 * n_motif`` obstacles)
    min_radius, max_radius : floats, range of the distance of a box centre from the base axis

    Returns
    -------
    TabletopScene
    """
    base = TabletopScene(np.zeros((0, 7)))
    centres = np.stack([base.region_centre(r) for r in REGIONS])
    motif = []
    for _ in range(max_tries):
        if len(motif) == n_motif:
            break
        r, az = rng.uniform(min_radius, max_radius), rng.uniform(0.0, np.pi / 2)
        hx, hy = rng.uniform(0.02, 0.08, size=2)
        hz = rng.uniform(0.03, 0.25)
        yaw = rng.uniform(0.0, np.pi / 2)
        box = np.array([r * np.cos(az), r * np.sin(az), hz, hx, hy, hz, yaw])
        reach = np.hypot(hx, hy)
        if r - reach < min_radius:
            continue
        if np.min(np.max(np.abs(centres - box[:2]), axis=1)) < base.region_half + 0.05 + reach:
            continue
        motif.append(box)
    if len(motif) < n_motif:
        raise ValueError(f"could not place {n_motif} motif boxes in {max_tries} tries")
    return TabletopScene(_replicate(np.array(motif)))


# -- canonical map --------------------------------------------------------------------------------
def canonical_grid(*, size: float = DEFAULT_MAP_SIZE, resolution: int = DEFAULT_MAP_RESOLUTION):
    """Cell centres ``(H, W, 2)`` of the canonical top-down window, centred on the base axis.

    Row ``i`` is canonical ``y`` (ascending), column ``j`` canonical ``x`` (ascending), as
    :func:`bfref.scene.canonical_grid`. The canonical ``x`` axis is the start's arm direction
    (joint 1 at 0).
    """
    if not (np.isfinite(size) and size > 0):
        raise ValueError(f"size must be a finite number > 0, got {size}")
    if isinstance(resolution, bool) or int(resolution) != resolution or resolution < 1:
        raise ValueError(f"resolution must be an integer >= 1, got {resolution!r}")
    resolution = int(resolution)
    h = size / resolution
    offsets = ((np.arange(resolution) + 0.5) - resolution / 2) * h
    X, Y = np.meshgrid(offsets, offsets, indexing="xy")
    return np.stack([X, Y], axis=-1)


def canonical_map(
    scene,
    q_start,
    *,
    size: float = DEFAULT_MAP_SIZE,
    resolution: int = DEFAULT_MAP_RESOLUTION,
    heights=DEFAULT_MAP_HEIGHTS,
):
    """Top-down occupancy of the obstacles in the task's canonical frame.

    The obstacles (a World's primitives that are not ``support``: a tabletop's boxes, never its
    table) are turned by ``-q1_start`` about the base axis (:func:`bfref.joint.boxes_to_canon`
    on the rows ``[position, size, yaw]``) and sampled at the cell centres of
    :func:`canonical_grid`, at each height of ``heights`` (one channel per height): a cell is 1
    where the point is inside a primitive (its local point ``R(tilt)^T Rz(yaw)^T (p - c)``
    within a box's half extents, a cylinder's radius and half height, a sphere's radius).
    Nothing is ever rasterised and then rotated, so turning the whole scene by ``alpha`` and
    ``q1_start`` by the same ``alpha`` gives the same array (up to cells within rounding of a
    face). Upright boxes take the tabletop's operations, so a TabletopScene and its World give
    the same array bit for bit.

    Parameters
    ----------
    scene : World or TabletopScene, world frame
    q_start : (7,) float array, radians (only ``q_start[0]`` is used)
    size : float, default 1.6 (metres, side of the window centred on the base)
    resolution : int, default 64 (``H = W``)
    heights : sequence of C floats, default (0.05, 0.15, 0.3, 0.5), metres above the table

    Returns
    -------
    map_canon : (C, H, W) float32 array of 0/1, row = canonical y, column = canonical x
    """
    q_start = np.asarray(q_start, dtype=np.float64)
    if q_start.ndim != 1 or q_start.size < 1:
        raise ValueError(f"q_start must have shape (d,) (joint 1 first), got {q_start.shape}")
    heights = np.asarray(heights, dtype=np.float64).reshape(-1)
    if len(heights) == 0:
        raise ValueError("heights must name at least one slice")
    grid = canonical_grid(size=size, resolution=resolution)
    world = as_world(scene)
    obstacles = world.subset(~world.support)
    rows = np.concatenate([obstacles.position, obstacles.size, obstacles.yaw[:, None]], axis=1)
    boxes = joint.boxes_to_canon(rows, float(q_start[0]))
    plain = (obstacles.kind == BOX) & obstacles.upright
    H, W, _ = grid.shape
    out = np.zeros((len(heights), H, W), dtype=np.float32)
    px, py = grid[..., 0], grid[..., 1]
    for i, b in enumerate(boxes):
        cx, cy, cz, hx, hy, hz, yaw = b
        c, s = np.cos(yaw), np.sin(yaw)
        dx, dy = px - cx, py - cy
        if plain[i]:
            inside_xy = (np.abs(c * dx + s * dy) <= hx) & (np.abs(c * dy - s * dx) <= hy)
            for k, h in enumerate(heights):
                if abs(h - cz) <= hz:
                    out[k][inside_xy] = 1.0
            continue
        T = quaternion_matrix(obstacles.tilt[i])  # local = T^T (Rz(yaw)^T (p - c))
        u, v = c * dx + s * dy, c * dy - s * dx
        for k, h in enumerate(heights):
            w = np.full_like(u, h - cz)
            lx, ly, lz = (u * T[0, j] + v * T[1, j] + w * T[2, j] for j in range(3))
            kind = int(obstacles.kind[i])
            if kind == BOX:
                inside = (np.abs(lx) <= hx) & (np.abs(ly) <= hy) & (np.abs(lz) <= hz)
            elif kind == CYLINDER:
                inside = (lx * lx + ly * ly <= hx * hx) & (np.abs(lz) <= hz)
            else:
                inside = lx * lx + ly * ly + lz * lz <= hx * hx
            out[k][inside] = 1.0
    return out
