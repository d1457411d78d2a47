"""The Panda's sphere model (:class:`SphereModel`, its JSON file) and how it is fitted: spheres
that cover each convex link hull, with a guarantee (NumPy/SciPy only; torch users import
:mod:`bflightning.franka.spheres`).

Method
------
For one link, with its convex hull ``P`` (the same hull FCL checks, from
:func:`bflightning.franka.collision.link_meshes`) and ``k`` sphere centres ``c_1..c_k`` strictly
inside ``P``:

1. Centres: k-means (Lloyd) on points drawn uniformly in the volume of ``P``, then a local search
   (Nelder-Mead on all centres at once) that lowers the sum of the sphere volumes below.
2. Radii, exactly: the Voronoi cells of the centres split ``P`` into ``k`` convex pieces
   ``P_i = P ∩ {x : |x - c_i| <= |x - c_j| for all j}``. Each piece is a polytope (a half-space
   intersection, computed with :class:`scipy.spatial.HalfspaceIntersection` from the interior point
   ``c_i``), and a ball contains a polytope iff it contains its vertices, so
   ``r_i = max_{v vertex of P_i} |v - c_i| + pad`` makes ball ``i`` contain ``P_i``. The pieces
   cover ``P``, so the union of the balls covers ``P``: a box that touches the hull touches a
   sphere (no collision missed), whatever the centres are. The centres only decide how tight it is.

``pad`` (metres, default :data:`DEFAULT_PAD`) absorbs rounding: float32 kinematics moves a sphere
by about 3e-7 m (measured against float64) and FCL's own tolerances are below 1e-6 m.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
from scipy.optimize import minimize
from scipy.spatial import ConvexHull, HalfspaceIntersection

from bflightning.franka.collision import link_meshes
from bflightning.franka.robot import load_panda
from bflightning.robots import Arm
from bflightning.robots.panda import PANDA

__all__ = [
    "SPHERES_PATH",
    "SPHERES_FORMAT",
    "SphereModel",
    "load_sphere_model",
    "DEFAULT_PAD",
    "LinkSpheres",
    "hull_halfspaces",
    "covering_radii",
    "fit_link_spheres",
    "sample_in_hull",
    "DEFAULT_COUNTS",
    "fit_sphere_model",
    "write_sphere_model",
]

#: Radius padding (metres) added to every exact covering radius.
DEFAULT_PAD = 1e-5

#: Spheres per collision link of the Panda (its description's ``sphere_counts``).
DEFAULT_COUNTS = PANDA.sphere_counts


#: The shipped sphere model, package data (written by fixtures/franka/make_panda_spheres.py).
SPHERES_PATH = PANDA.spheres_path
#: ``format`` field of a sphere-model JSON file (every robot's: the name is historical).
SPHERES_FORMAT = "bridgeflow-panda-spheres/1"


@dataclass(frozen=True)
class SphereModel:
    """Spheres attached to a robot's links, link frames.

    Parameters
    ----------
    links : tuple of S str, the link of each sphere (a name of ``link_order``), grouped by link
        in ``link_order``
    centres : (S, 3) float64 array, metres, each in its link's frame
    radii : (S,) float64 array, metres, > 0
    pad : float, metres; the padding the fit added to the exact covering radii
    link_order : tuple of str, the robot's collision links (default the Panda's)
    """

    links: tuple
    centres: np.ndarray
    radii: np.ndarray
    pad: float = 0.0
    link_order: tuple = PANDA.collision_links

    def __post_init__(self):
        c = np.asarray(self.centres, dtype=np.float64).reshape(-1, 3)
        r = np.asarray(self.radii, dtype=np.float64).reshape(-1)
        links = tuple(str(name) for name in self.links)
        if not (len(links) == len(c) == len(r)):
            raise ValueError(
                f"sphere model: {len(links)} links, {len(c)} centres and {len(r)} radii differ"
            )
        order = tuple(str(name) for name in self.link_order)
        unknown = sorted(set(links) - set(order))
        if unknown:
            raise ValueError(f"sphere model: unknown links {unknown}")
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(r)) and np.all(r > 0)):
            raise ValueError("sphere model: centres and radii must be finite, radii > 0")
        c.setflags(write=False)
        r.setflags(write=False)
        object.__setattr__(self, "links", links)
        object.__setattr__(self, "link_order", order)
        object.__setattr__(self, "centres", c)
        object.__setattr__(self, "radii", r)

    def __len__(self) -> int:
        return len(self.radii)

    def counts(self) -> dict:
        """Number of spheres of each link, ``link_order``."""
        return {name: self.links.count(name) for name in self.link_order if name in self.links}

    @classmethod
    def from_links(cls, per_link: dict, *, pad: float = 0.0,
                   link_order: tuple = PANDA.collision_links) -> SphereModel:
        """From ``{link: (centres (k, 3), radii (k,))}`` (e.g. ``sphere_fit.fit_sphere_model``),
        the links in ``link_order`` (a robot's collision links, default the Panda's)."""
        links, centres, radii = [], [], []
        for name in link_order:
            if name not in per_link:
                continue
            c, r = per_link[name]
            c = np.asarray(c, dtype=np.float64).reshape(-1, 3)
            links += [name] * len(c)
            centres.append(c)
            radii.append(np.asarray(r, dtype=np.float64).reshape(-1))
        return cls(tuple(links), np.concatenate(centres), np.concatenate(radii), float(pad),
                   tuple(link_order))

    def to_dict(self) -> dict:
        links = {}
        for name in self.link_order:
            idx = [i for i, n in enumerate(self.links) if n == name]
            if idx:
                links[name] = {
                    "centres": self.centres[idx].tolist(),
                    "radii": self.radii[idx].tolist(),
                }
        return {"format": SPHERES_FORMAT, "frame": "link", "pad": self.pad, "links": links}

    @classmethod
    def from_dict(cls, d: dict, link_order: tuple = PANDA.collision_links) -> SphereModel:
        if d.get("format") != SPHERES_FORMAT:
            raise ValueError(
                f"sphere model: format {d.get('format')!r} is not {SPHERES_FORMAT!r}"
            )
        per_link = {
            name: (v["centres"], v["radii"]) for name, v in dict(d.get("links", {})).items()
        }
        unknown = sorted(set(per_link) - set(link_order))
        if unknown:
            raise ValueError(f"sphere model: unknown links {unknown}")
        return cls.from_links(per_link, pad=float(d.get("pad", 0.0)), link_order=link_order)

    def save(self, path) -> str:
        """Write the model as JSON (atomically); returns the file's sha256."""
        path = Path(path)
        text = json.dumps(self.to_dict(), indent=1) + "\n"
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(text)
        tmp.replace(path)
        return hashlib.sha256(text.encode()).hexdigest()


def load_sphere_model(path=None, robot=None) -> SphereModel:
    """The sphere model in a JSON file (default the robot's cached one: ``robot.description
    .spheres_path``, the Panda's :data:`SPHERES_PATH` without a robot).

    Parameters
    ----------
    path : path of the JSON file, or None
    robot : Arm or RobotDescription, or None (the Panda); its collision links order the spheres

    Raises ``ValueError`` (one line naming the file) when it is missing or malformed.
    """
    desc = PANDA if robot is None else getattr(robot, "description", robot)
    path = Path(path) if path is not None else desc.spheres_path
    try:
        d = json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise ValueError(
            f"{path}: no sphere model (write it with bf robot spheres --robot {desc.name})"
        ) from exc
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not a JSON sphere model ({exc.msg})") from exc
    try:
        return SphereModel.from_dict(d, desc.collision_links)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: {exc}") from exc


class LinkSpheres(NamedTuple):
    """Spheres of one link, link frame.

    Fields
    ------
    centres : (k, 3) float array, metres, link frame (strictly inside the hull)
    radii : (k,) float array, metres; the balls cover the hull
    """

    centres: np.ndarray
    radii: np.ndarray


def hull_halfspaces(vertices) -> np.ndarray:
    """Facet inequalities ``A x + b <= 0`` of the convex hull of ``vertices`` (V, 3).

    Returns ``(F, 4)`` rows ``[A, b]`` with unit normals ``A``, near-duplicate facets (coplanar
    triangles of one face) merged.
    """
    eq = ConvexHull(np.asarray(vertices, dtype=np.float64)).equations
    _, keep = np.unique(np.round(eq, 9), axis=0, return_index=True)
    return eq[np.sort(keep)]


def _inside(points, halfspaces, slack: float = 0.0) -> np.ndarray:
    return np.all(points @ halfspaces[:, :3].T + halfspaces[:, 3] <= -slack, axis=-1)


def sample_in_hull(vertices, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points uniform in the volume of the convex hull of ``vertices``, by rejection from its
    bounding box; ``(n, 3)``."""
    vertices = np.asarray(vertices, dtype=np.float64)
    hs = hull_halfspaces(vertices)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    out = []
    count = 0
    while count < n:
        p = rng.uniform(lo, hi, size=(2 * n, 3))
        p = p[_inside(p, hs)]
        out.append(p)
        count += len(p)
    return np.concatenate(out)[:n]


def covering_radii(centres, halfspaces, *, pad: float = DEFAULT_PAD) -> np.ndarray:
    """Exact covering radii of the Voronoi pieces of a hull (see the module docstring).

    Parameters
    ----------
    centres : (k, 3) float array, strictly inside the hull
    halfspaces : (F, 4) float array from :func:`hull_halfspaces`
    pad : float >= 0, added to every radius

    Returns
    -------
    radii : (k,) float array; ball ``i`` contains the piece of the hull nearer to ``c_i`` than to
    every other centre
    """
    centres = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    if not np.all(_inside(centres, halfspaces, slack=1e-9)):
        raise ValueError("sphere centres must lie strictly inside the hull")
    k = len(centres)
    radii = np.empty(k)
    for i in range(k):
        others = np.delete(centres, i, axis=0)
        # |x - c_i|^2 <= |x - c_j|^2  <=>  2 (c_j - c_i) . x + |c_i|^2 - |c_j|^2 <= 0
        A = 2.0 * (others - centres[i])
        b = np.sum(centres[i] ** 2) - np.sum(others**2, axis=1)
        hs = np.concatenate([halfspaces, np.column_stack([A, b])]) if k > 1 else halfspaces
        verts = HalfspaceIntersection(hs, centres[i]).intersections
        radii[i] = np.max(np.linalg.norm(verts - centres[i], axis=1)) + pad
    return radii


def _kmeans(points, k: int, rng: np.random.Generator, iters: int = 100) -> np.ndarray:
    """Lloyd's k-means with k-means++ seeding; ``(k, 3)`` centres."""
    centres = [points[rng.integers(len(points))]]
    for _ in range(1, k):
        d2 = np.min(np.sum((points[:, None] - np.array(centres)[None]) ** 2, axis=-1), axis=1)
        centres.append(points[rng.choice(len(points), p=d2 / d2.sum())])
    centres = np.array(centres)
    for _ in range(iters):
        label = np.argmin(np.sum((points[:, None] - centres[None]) ** 2, axis=-1), axis=1)
        new = centres.copy()
        for j in range(k):
            if np.any(label == j):
                new[j] = points[label == j].mean(axis=0)
        if np.max(np.abs(new - centres)) < 1e-12:
            break
        centres = new
    return centres


def fit_link_spheres(
    vertices,
    k: int,
    rng: np.random.Generator,
    *,
    n_points: int = 20000,
    restarts: int = 4,
    refine_iters: int = 1500,
    pad: float = DEFAULT_PAD,
) -> LinkSpheres:
    """``k`` spheres covering the convex hull of one link's vertices (module docstring).

    Parameters
    ----------
    vertices : (V, 3) float array, link frame (metres)
    k : int >= 1, number of spheres
    rng : numpy Generator (volume samples, k-means seeds)
    n_points : int, volume samples for k-means
    restarts : int >= 1, k-means restarts; the one with the smallest sum of cubed radii is refined
    refine_iters : int >= 0, Nelder-Mead iterations on the centres (0: k-means centres)
    pad : float >= 0, see :func:`covering_radii`

    Returns
    -------
    LinkSpheres, link frame; the balls cover the hull whatever the search found
    """
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    hs = hull_halfspaces(vertices)
    points = sample_in_hull(vertices, n_points, rng)
    best, best_cost = None, np.inf
    for _ in range(max(1, restarts)):
        c = _kmeans(points, k, rng)
        cost = np.sum(covering_radii(c, hs, pad=0.0) ** 3)
        if cost < best_cost:
            best, best_cost = c, cost

    def objective(flat):
        c = flat.reshape(k, 3)
        if not np.all(_inside(c, hs, slack=1e-6)):
            return np.inf
        if k > 1:
            gaps = np.linalg.norm(c[:, None] - c[None], axis=-1)[np.triu_indices(k, 1)]
            if np.min(gaps) < 1e-6:  # coincident centres: no Voronoi piece
                return np.inf
        return float(np.sum(covering_radii(c, hs, pad=0.0) ** 3))

    if refine_iters > 0:
        res = minimize(
            objective,
            best.ravel(),
            method="Nelder-Mead",
            options={"maxiter": refine_iters, "xatol": 1e-6, "fatol": 1e-12},
        )
        if np.isfinite(res.fun) and res.fun < best_cost:
            best = res.x.reshape(k, 3)
    return LinkSpheres(best, covering_radii(best, hs, pad=pad))


def fit_sphere_model(
    robot: Arm | None = None,
    *,
    counts: dict | None = None,
    seed: int = 0,
    pad: float = DEFAULT_PAD,
    **fit_options,
) -> dict:
    """Spheres of every collision link of a robot (default the Panda), each link fitted by
    :func:`fit_link_spheres` to the convex hull of its URDF collision mesh.

    Parameters
    ----------
    robot : Arm, default :func:`~bflightning.franka.robot.load_panda`
    counts : dict link name -> number of spheres, default the description's ``sphere_counts``;
        every collision link of the robot's description must be named
    seed : int; link ``i`` (in ``collision_links`` order) draws from
        ``np.random.default_rng([seed, i])``, so links are independent of each other's counts
    pad : float >= 0
    **fit_options : passed to :func:`fit_link_spheres` (``n_points``, ``restarts``,
        ``refine_iters``)

    Returns
    -------
    dict link name -> LinkSpheres (link frame), in ``collision_links`` order
    """
    robot = robot or load_panda()
    links = robot.description.collision_links
    counts = dict(robot.description.sphere_counts if counts is None else counts)
    missing = [name for name in links if name not in counts]
    if missing or set(counts) - set(links):
        raise ValueError(
            f"counts must name exactly the links {links}; missing {missing}, "
            f"unknown {sorted(set(counts) - set(links))}"
        )
    meshes = link_meshes(robot, hull=True)
    out = {}
    for i, name in enumerate(links):
        rng = np.random.default_rng([seed, i])
        vertices = meshes[name][0]
        out[name] = fit_link_spheres(vertices, int(counts[name]), rng, pad=pad, **fit_options)
    return out


def write_sphere_model(robot: Arm, out, *, counts: dict | None = None, seed: int = 0,
                       pad: float = DEFAULT_PAD, **fit_options) -> dict:
    """Fit a robot's sphere model (:func:`fit_sphere_model`) and write it as JSON at ``out``
    with its manifest beside it (``<stem>.manifest.json``: the URDF's sha256, every collision
    mesh's, the fit's settings, per-link sizes); returns the manifest.

    Parameters
    ----------
    robot : Arm; out : path of the JSON file
    counts, seed, pad, **fit_options : as :func:`fit_sphere_model`
    """
    out = Path(out)
    desc = robot.description
    counts = dict(desc.sphere_counts if counts is None else counts)
    t0 = time.perf_counter()
    per_link = fit_sphere_model(robot, counts=counts, seed=seed, pad=pad, **fit_options)
    fit_s = time.perf_counter() - t0
    model = SphereModel.from_links({k: (v.centres, v.radii) for k, v in per_link.items()},
                                   pad=pad, link_order=desc.collision_links)
    sha = model.save(out)
    meshes = link_meshes(robot, hull=True)
    links = {name: {"spheres": len(per_link[name].radii), "hull_vertices": len(meshes[name][0]),
                    "hull_volume_m3": float(ConvexHull(meshes[name][0]).volume),
                    "radius_min_m": float(per_link[name].radii.min()),
                    "radius_max_m": float(per_link[name].radii.max())}
             for name in desc.collision_links}
    manifest = {
        "file": out.name,
        "sha256": sha,
        "robot": desc.name,
        "written_by": "bf robot spheres",
        "method": "bflightning.franka.sphere_fit.fit_sphere_model: k-means + Nelder-Mead centres,"
        " exact Voronoi-piece covering radii of each link's convex hull (link frame)",
        "seed": int(seed),
        "counts": counts,
        "fit_options": dict(fit_options),
        "pad_m": float(pad),
        "finger_opening_m": robot.finger,
        "spheres_total": len(model),
        "links": links,
        "meshes": {c.link: {"file": c.mesh.name,
                            "sha256": hashlib.sha256(c.mesh.read_bytes()).hexdigest()}
                   for c in robot.collisions},
        "urdf_sha256": hashlib.sha256(Path(robot.path).read_bytes()).hexdigest(),
        "fit_seconds": round(fit_s, 1),
    }
    path = out.with_name(out.stem + ".manifest.json")
    path.write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest
