"""Pictures of Panda trajectories with pybullet's TinyRenderer (DIRECT mode, no display).

A picture shows the table, the obstacles, the four regions (flat coloured squares), a few arm
poses along the trajectory (start blue-ish to goal orange-ish) and the end-effector path as a
string of small spheres.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bflightning.franka.pybullet_import import import_pybullet
from bflightning.franka.robot import check_configuration, load_panda
from bflightning.franka.scene import REGIONS, TabletopScene
from bflightning.franka.world import as_world, pybullet_bodies
from bflightning.robots import Arm

__all__ = ["render_trajectory", "render_frames", "frame_indices", "save_png", "straight_line",
           "camera_view", "WORLD_CAMERA_OFFSET"]

_REGION_RGBA = {
    "A": (0.9, 0.3, 0.3, 1),
    "B": (0.3, 0.7, 0.3, 1),
    "C": (0.3, 0.4, 0.9, 1),
    "D": (0.8, 0.7, 0.2, 1),
}


def straight_line(q_start, q_goal, n: int = 64) -> np.ndarray:
    """Straight joint-space interpolation ``(1 - t) q_start + t q_goal`` at ``n`` waypoints,
    shape ``(n, 7)`` (hits both ends exactly)."""
    t = np.linspace(0.0, 1.0, int(n))[:, None]
    return (1 - t) * np.asarray(q_start, float)[None] + t * np.asarray(q_goal, float)[None]


def _trajectory(robot: Arm, q) -> np.ndarray:
    """``q`` checked as an ``(N, 7)`` trajectory within the joint limits (one-line ValueError)."""
    q = check_configuration(robot, q, "trajectory")
    if q.ndim != 2:
        raise ValueError(f"trajectory must have shape (N, {robot.dof}), got {q.shape}")
    return q


def _draw_scene(pb, cid: int, scene) -> None:
    """The scene in pybullet session ``cid``: a tabletop's table, obstacles and four regions as
    boxes; any other world's primitives (:func:`bflightning.franka.world.pybullet_bodies`)."""
    if not isinstance(scene, TabletopScene):
        pybullet_bodies(as_world(scene), pb, cid, visual=True)
        return

    def box(row, rgba):
        cx, cy, cz, hx, hy, hz, yaw = (float(v) for v in row)
        vis = pb.createVisualShape(
            pb.GEOM_BOX, halfExtents=[hx, hy, hz], rgbaColor=rgba, physicsClientId=cid
        )
        pb.createMultiBody(0, -1, vis, [cx, cy, cz],
                           pb.getQuaternionFromEuler([0, 0, yaw]), physicsClientId=cid)

    box(scene.table, (0.75, 0.65, 0.5, 1))
    for row in scene.obstacles:
        box(row, (0.45, 0.45, 0.5, 1))
    for r in REGIONS:
        c = scene.region_centre(r)
        h = scene.region_half
        box([c[0], c[1], 0.001, h, h, 0.001, scene.region_azimuth(r)], _REGION_RGBA[r])


def _draw_path(pb, cid: int, robot: Arm, q) -> None:
    """The end-effector path of ``q`` (at most 48 small spheres) in pybullet session ``cid``."""
    sphere = pb.createVisualShape(
        pb.GEOM_SPHERE, radius=0.008, rgbaColor=(0.1, 0.1, 0.1, 1), physicsClientId=cid
    )
    ee = robot.ee_position(q)
    for p in ee[np.unique(np.linspace(0, len(q) - 1, min(len(q), 48)).round().astype(int))]:
        pb.createMultiBody(0, -1, sphere, list(map(float, p)), physicsClientId=cid)


#: degrees between the azimuth of a world's obstacles and the camera's yaw: the camera looks
#: across the robot at them from behind its shoulder, so a shelf's or a box's open side faces it
WORLD_CAMERA_OFFSET = -135.0


def camera_view(scene, height: float, camera_yaw: float | None = None):
    """The camera's target ``[x, y, z]`` (metres) and yaw (degrees) for ``scene``: the base axis
    at ``height`` and ``camera_yaw`` (default 30) for a tabletop; for any other world the point
    halfway to its obstacles' centroid (at most 0.5 m from the base) and a yaw facing them
    (:data:`WORLD_CAMERA_OFFSET`), unless ``camera_yaw`` is given."""
    if isinstance(scene, TabletopScene) or scene is None:
        return [0.0, 0.0, height], 30.0 if camera_yaw is None else float(camera_yaw)
    world = as_world(scene)
    obstacles = world.position[~world.support] if len(world) else np.zeros((0, 3))
    if len(obstacles) == 0:
        return [0.0, 0.0, height], 30.0 if camera_yaw is None else float(camera_yaw)
    c = obstacles[:, :2].mean(axis=0)
    r = float(np.hypot(*c))
    half = c * min(0.5, r / 2) / r if r > 0 else c
    yaw = (np.degrees(np.arctan2(c[1], c[0])) + WORLD_CAMERA_OFFSET if camera_yaw is None
           else float(camera_yaw))
    return [float(half[0]), float(half[1]), height], float(yaw)


def render_trajectory(
    q,
    scene: TabletopScene | None = None,
    *,
    poses: int = 4,
    width: int = 640,
    height: int = 480,
    robot: Arm | None = None,
    camera_distance: float = 2.4,
    camera_yaw: float | None = None,
    camera_pitch: float = -45.0,
) -> np.ndarray:
    """RGB picture of a trajectory.

    Parameters
    ----------
    q : (N, 7) float array, radians, within the joint limits
    scene : TabletopScene or None (robot and a bare table)
    poses : int >= 1, default 4; arm poses drawn, evenly spaced along the waypoints
    width, height : ints, image size in pixels
    camera_distance, camera_yaw, camera_pitch : pybullet debug-camera parameters (metres, degrees);
        ``camera_yaw`` None: :func:`camera_view` (30 degrees for a tabletop)

    Returns
    -------
    image : (height, width, 3) uint8 array
    """
    pb = import_pybullet()  # optional heavy dependency, its banner silenced

    robot = robot or load_panda()
    q = _trajectory(robot, q)
    if int(poses) < 1:
        raise ValueError(f"poses must be >= 1, got {poses}")
    scene = scene if scene is not None else TabletopScene(np.zeros((0, 7)))
    cid = pb.connect(pb.DIRECT)
    try:
        _draw_scene(pb, cid, scene)
        idx = np.unique(np.linspace(0, len(q) - 1, int(poses)).round().astype(int))
        for n, i in enumerate(idx):
            body = pb.loadURDF(str(robot.path), useFixedBase=True, physicsClientId=cid)
            robot.pybullet_reset(pb, body, cid, q[i])
            s = n / max(len(idx) - 1, 1)
            rgba = [0.35 + 0.6 * s, 0.55, 0.95 - 0.6 * s, 1.0]
            for link in range(-1, pb.getNumJoints(body, physicsClientId=cid)):
                pb.changeVisualShape(body, link, rgbaColor=rgba, physicsClientId=cid)
        _draw_path(pb, cid, robot, q)
        target, yaw = camera_view(scene, 0.35, camera_yaw)
        view = pb.computeViewMatrixFromYawPitchRoll(
            target, camera_distance, yaw, camera_pitch, 0.0, 2, physicsClientId=cid
        )
        proj = pb.computeProjectionMatrixFOV(50.0, width / height, 0.05, 10.0, physicsClientId=cid)
        img = pb.getCameraImage(
            int(width),
            int(height),
            view,
            proj,
            renderer=pb.ER_TINY_RENDERER,
            lightDirection=[1.0, 1.0, 2.0],
            physicsClientId=cid,
        )
        rgba = np.reshape(np.asarray(img[2], dtype=np.uint8), (int(height), int(width), 4))
        return rgba[..., :3].copy()
    finally:
        pb.disconnect(cid)


def frame_indices(n_waypoints: int, frames: int) -> np.ndarray:
    """``frames`` waypoint indices evenly spaced over ``0 .. n_waypoints - 1``, both ends included
    (fewer when there are fewer waypoints), ascending int array."""
    return np.unique(np.linspace(0, int(n_waypoints) - 1, max(int(frames), 1)).round().astype(int))


def render_frames(
    q,
    scene: TabletopScene | None = None,
    *,
    frames: int = 16,
    width: int = 320,
    height: int = 240,
    robot: Arm | None = None,
    camera_distance: float = 1.9,
    camera_yaw: float | None = None,
    camera_pitch: float = -40.0,
) -> np.ndarray:
    """Pictures of the arm moving along a trajectory: one pose per frame, the scene, the four
    regions and the whole end-effector path (small spheres) in every frame; one pybullet
    (DIRECT, TinyRenderer) session for all frames.

    Parameters
    ----------
    q : (N, 7) float array, radians, within the joint limits
    scene : TabletopScene or None (robot and a bare table)
    frames : int >= 1, default 16; poses at :func:`frame_indices` ``(N, frames)``
    width, height : ints, image size in pixels
    camera_distance, camera_yaw, camera_pitch : as in :func:`render_trajectory`

    Returns
    -------
    images : (F, height, width, 3) uint8 array, ``F = len(frame_indices(N, frames))``
    """
    pb = import_pybullet()  # optional heavy dependency, its banner silenced

    robot = robot or load_panda()
    q = _trajectory(robot, q)
    if int(frames) < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    scene = scene if scene is not None else TabletopScene(np.zeros((0, 7)))
    cid = pb.connect(pb.DIRECT)
    try:
        _draw_scene(pb, cid, scene)
        _draw_path(pb, cid, robot, q)
        body = pb.loadURDF(str(robot.path), useFixedBase=True, physicsClientId=cid)
        joints = robot.pybullet_reset(pb, body, cid, q[0]).joints
        for link in range(-1, pb.getNumJoints(body, physicsClientId=cid)):
            pb.changeVisualShape(body, link, rgbaColor=(0.55, 0.6, 0.85, 1.0),
                                 physicsClientId=cid)
        target, yaw = camera_view(scene, 0.25, camera_yaw)
        view = pb.computeViewMatrixFromYawPitchRoll(
            target, camera_distance, yaw, camera_pitch, 0.0, 2, physicsClientId=cid
        )
        proj = pb.computeProjectionMatrixFOV(50.0, width / height, 0.05, 10.0, physicsClientId=cid)
        out = []
        for i in frame_indices(len(q), frames):
            for k, j in enumerate(joints):
                pb.resetJointState(body, j, float(q[i, k]), physicsClientId=cid)
            img = pb.getCameraImage(int(width), int(height), view, proj,
                                    renderer=pb.ER_TINY_RENDERER, lightDirection=[1.0, 1.0, 2.0],
                                    physicsClientId=cid)
            rgba = np.reshape(np.asarray(img[2], dtype=np.uint8), (int(height), int(width), 4))
            out.append(rgba[..., :3].copy())
        return np.stack(out)
    finally:
        pb.disconnect(cid)


def save_png(image: np.ndarray, path) -> Path:
    """Write an ``(H, W, 3)`` uint8 image as PNG (Pillow); returns the path."""
    from PIL import Image  # optional dependency (Pillow): loaded only to write a PNG

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.asarray(image, dtype=np.uint8)).save(path)
    return path
