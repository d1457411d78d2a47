"""Plan from an exported planner (``bf export``): the guided field in ``onnxruntime``, everything
else in :mod:`bfref` (NumPy, float64), without torch.

Per batch of B tasks on their scenes, with standard-normal noise ``eps`` (B, K, N, 2) in the
canonical frame (the same noise :meth:`bflightning.planners.Planner.plan` takes):

1. each task's canonical frame (:func:`bfref.canon.goal_canon`) and canonical map, sampled from
   the scene's geometry once per task (:meth:`bfref.scene.Scene2D.canonical_signed_distance`,
   ``canonical_sdf_gradient``: the channels the manifest names);
2. the prior sample in the canonical frame, :func:`bfref.prior.bridge_from_noise` (Eq. (1), with
   the planner's noise correlation) or the Gaussian prior with in-painted ends;
3. Euler steps on the manifest's time grid, :func:`bfref.sampler.euler` (Eq. (7)), of the
   exported graph's guided field (Eq. (6), both branches in one call) with the end waypoints'
   velocities zeroed when the planner pins them;
4. back to the world, :func:`bfref.canon.decanonicalize` (Eq. (11)).

The state, the frames and the prior are float64 as in the torch planner; only the field runs in
float32 (the torch planner feeds its float32 network the same float32 inputs).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bfref import canon, prior, sampler
from bfref.scene import Scene2D, canonical_grid

__all__ = ["MANIFEST_FORMAT", "OnnxPlanner", "load", "canonical_map"]

#: the manifest format this runtime reads (:mod:`bflightning.planners.export_onnx` writes it)
MANIFEST_FORMAT = "bridgeflow-onnx/1"
#: the planner settings the runtime needs from the manifest
_NEEDED = ("prior", "sigma", "steps", "omega", "step_omega", "time_power", "prior_correlation",
           "prior_length", "pin_endpoints")
#: largest ONNX file read (bytes): the shipped 2D planner exports to ~1.5 MB
MAX_ONNX_BYTES = 256 * 2**20


def canonical_map(scene: Scene2D, start, goal, *, size: float, resolution: int, channels):
    """The network's canonical map of one task from the scene's geometry, NumPy float64.

    The counterpart of :func:`bflightning.twins.scene.canonical_map` (equal to rounding).

    Parameters
    ----------
    scene : Scene2D; start, goal : (2,) float arrays, world frame
    size, resolution : the map window's side (world units) and cells per side
    channels : names among "occupancy", "sdf", "sdf_dx", "sdf_dy", in order

    Returns
    -------
    (C, H, W) float64 array, canonical layout (:func:`bfref.scene.canonical_grid`)
    """
    channels = tuple(channels)
    if any(c in ("sdf_dx", "sdf_dy") for c in channels):
        # one evaluation of the distance and its gradient at the grid's world points (what
        # canonical_signed_distance and canonical_sdf_gradient each compute; the distance
        # equals Scene2D.signed_distance exactly)
        grid = canonical_grid(start, goal, size=size, resolution=resolution)
        sd = scene.signed_distance_and_gradient(canon.decanonicalize(grid, start, goal))
        sdf, grad = sd.distance, canon.velocity_to_canon(sd.gradient, start, goal)
        planes = {"sdf_dx": grad[..., 0], "sdf_dy": grad[..., 1]}
    else:
        sdf = scene.canonical_signed_distance(start, goal, size=size, resolution=resolution)
        planes = {}
    planes.update({"occupancy": (sdf < 0).astype(np.float64), "sdf": sdf})
    bad = [c for c in channels if c not in planes]
    if bad:
        raise ValueError(f"unknown map channel(s) {bad} in the manifest")
    return np.stack([planes[c] for c in channels])


def _read_manifest(path: Path) -> dict:
    mpath = path.with_suffix(".manifest.json")
    try:
        m = json.loads(mpath.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: no manifest {mpath.name} beside it (bf export writes one)") \
            from None
    except (OSError, ValueError, UnicodeDecodeError):
        raise ValueError(f"{mpath}: the manifest of {path.name} is not valid JSON") from None
    if not isinstance(m, dict) or m.get("format") != MANIFEST_FORMAT:
        got = m.get("format") if isinstance(m, dict) else type(m).__name__
        raise ValueError(f"{mpath} is not a {MANIFEST_FORMAT} manifest (format {got!r})")
    for key in ("file", "sha256", "settings", "space", "n_waypoints", "d"):
        if key not in m:
            raise ValueError(f"{mpath}: the manifest has no {key!r}")
    if m["file"] != path.name:
        raise ValueError(f"{mpath} describes {m['file']!r}, not {path.name}")
    missing = [k for k in _NEEDED if k not in m["settings"]]
    if missing:
        raise ValueError(f"{mpath}: the manifest's settings lack {missing}")
    return m


@dataclass(frozen=True)
class OnnxPlanner:
    """An exported planner: an ``onnxruntime`` session of the guided field and the settings of
    its manifest. Made by :func:`load`.

    Fields
    ------
    path : the ONNX file; manifest : dict, its manifest; session : onnxruntime.InferenceSession
    """

    path: Path
    manifest: dict
    session: object

    @property
    def settings(self) -> dict:
        return self.manifest["settings"]

    @property
    def n_waypoints(self) -> int:
        return int(self.manifest["n_waypoints"])

    @property
    def d(self) -> int:
        return int(self.manifest["d"])

    def omega_at(self, steps: int) -> float | None:
        """The guidance weight of a plan with ``steps`` Euler steps (the settings' ``step_omega``,
        else ``omega``), as :meth:`bflightning.planners.FlowSettings.omega_at`."""
        s = self.settings
        return {int(k): w for k, w in s["step_omega"]}.get(int(steps), s["omega"])

    def maps(self, scenes, start, goal):
        """The canonical maps of B tasks, ``(B, C, H, W)`` float64 (:func:`canonical_map`)."""
        sp = self.manifest["space"]
        return np.stack([canonical_map(sc, s, g, size=float(sp["map_size"]),
                                       resolution=int(sp["map_resolution"]),
                                       channels=tuple(sp["map_channels"]))
                         for sc, s, g in zip(scenes, start, goal, strict=True)])

    def velocity(self, x_canon, t: float, goal_distance, maps, omega: float | None):
        """The guided canonical field of the graph, Eq. (6), float64 (not end-pinned).

        Parameters
        ----------
        x_canon : (B, K, N, d) float array, canonical frame
        t : float, flow time
        goal_distance : (B,) float array; maps : (B, C, H, W) float array, canonical layout
        omega : float or None (None: the map branch alone, evaluated as omega = 1)

        Returns
        -------
        v_canon : (B, K, N, d) float64 array, canonical frame
        """
        B, K, N, d = x_canon.shape
        feed = {"x_t": np.ascontiguousarray(x_canon.reshape(B * K, N, d), dtype=np.float32),
                "t": np.asarray(t, dtype=np.float32),
                "goal_distance": np.asarray(goal_distance, dtype=np.float32).reshape(B),
                "map": np.ascontiguousarray(maps, dtype=np.float32),
                "omega": np.asarray(1.0 if omega is None else omega, dtype=np.float32)}
        (v,) = self.session.run(None, feed)
        return v.astype(np.float64).reshape(B, K, N, d)

    def plan(self, start, goal, scenes, eps, steps: int | None = None, *, maps=None,
             return_path: bool = False):
        """Candidates of a batch of B tasks, world frame (steps 1-4 of the module docstring).

        Parameters
        ----------
        start, goal : (B, 2) float arrays, world frame
        scenes : list of B Scene2D, or None when ``maps`` is given
        eps : (B, K, N, 2) float array, standard normal noise, canonical frame
        steps : int >= 1, Euler steps; None: the planner's ``steps``
        maps : (B, C, H, W) float array, optional: the canonical maps (:meth:`maps`)
        return_path : bool, default False: every Euler state ``(S + 1, B, K, N, 2)``

        Returns
        -------
        x_world : (B, K, N, 2) float64 array (or the path), world frame
        """
        s = self.settings
        start = np.asarray(start, dtype=np.float64)
        goal = np.asarray(goal, dtype=np.float64)
        eps = np.asarray(eps, dtype=np.float64)
        if start.ndim != 2 or start.shape[-1] != self.d or goal.shape != start.shape:
            raise ValueError(f"start and goal must have shape (B, {self.d}), got {start.shape} "
                             f"and {goal.shape}")
        B = start.shape[0]
        if eps.ndim != 4 or eps.shape[0] != B or eps.shape[-2:] != (self.n_waypoints, self.d):
            raise ValueError(f"eps must have shape ({B}, K, {self.n_waypoints}, {self.d}), "
                             f"got {eps.shape}")
        steps = int(s["steps"] if steps is None else steps)
        omega = self.omega_at(steps)
        g_canon = np.stack([canon.goal_canon(a, b) for a, b in zip(start, goal, strict=True)])
        if maps is None:
            if scenes is None or len(scenes) != B:
                raise ValueError(f"planning needs {B} scenes (one per task) or their maps")
            maps = self.maps(scenes, start, goal)
        maps = np.asarray(maps, dtype=np.float64)
        s_canon = np.zeros_like(g_canon)
        if s["prior"] == "bridge":
            x0 = prior.bridge_from_noise(s_canon[:, None, :], g_canon[:, None, :], eps,
                                         float(s["sigma"]), s["prior_correlation"],
                                         float(s["prior_length"]))
        else:  # the gaussian prior: eps with its ends in-painted
            x0 = eps.copy()
            x0[..., 0, :] = s_canon[:, None, :]
            x0[..., -1, :] = g_canon[:, None, :]
        distance = g_canon[:, 0]
        pin = bool(s["pin_endpoints"])

        def field(x, t):
            v = self.velocity(x, t, distance, maps, omega)
            if pin:
                v[..., 0, :] = 0.0
                v[..., -1, :] = 0.0
            return v

        x = sampler.euler(field, x0, steps, time_power=float(s["time_power"]),
                          return_path=return_path)
        if return_path:
            return np.stack([self._to_world(p, start, goal) for p in x])
        return self._to_world(x, start, goal)

    @staticmethod
    def _to_world(x_canon, start, goal):
        return np.stack([canon.decanonicalize(x_canon[b], start[b], goal[b])
                         for b in range(start.shape[0])])


def load(path, *, threads: int = 1) -> OnnxPlanner:
    """An exported planner from ``path`` (``F.onnx``) and its manifest ``F.manifest.json``.

    The file's sha256 must be the manifest's; the graph is read by ``onnxruntime`` (a protobuf:
    loading executes no code).

    Parameters
    ----------
    path : the ONNX file
    threads : int >= 1, onnxruntime's intra-op threads (default 1)

    Returns
    -------
    OnnxPlanner

    Raises
    ------
    ValueError
        one line, for a missing or damaged file or manifest, or onnxruntime not installed.
    """
    try:  # an optional heavy dependency: the extra "onnx" (pyproject.toml)
        import onnxruntime as ort
    except ImportError:
        raise ValueError("planning from an exported planner needs onnxruntime: "
                         "pip install 'bridgeflow[onnx]'") from None
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such file")
    if path.stat().st_size > MAX_ONNX_BYTES:
        raise ValueError(f"{path} is larger than {MAX_ONNX_BYTES >> 20} MiB: not an exported "
                         "planner")
    m = _read_manifest(path)
    data = path.read_bytes()
    if hashlib.sha256(data).hexdigest() != m["sha256"]:
        raise ValueError(f"{path} is damaged: its sha256 differs from the one in its manifest")
    if isinstance(threads, bool) or int(threads) != threads or threads < 1:
        raise ValueError(f"threads must be an integer >= 1, got {threads!r}")
    so = ort.SessionOptions()
    so.intra_op_num_threads = int(threads)
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    try:
        session = ort.InferenceSession(data, so, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own types for a graph it cannot read
        first = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"{path} is not a readable ONNX graph: {first}") from None
    names = [i.name for i in session.get_inputs()]
    if names != ["x_t", "t", "goal_distance", "map", "omega"]:
        raise ValueError(f"{path}: the graph's inputs are {names}, not an exported planner's")
    return OnnxPlanner(path, m, session)
