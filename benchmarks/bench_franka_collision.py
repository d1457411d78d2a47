"""Franka benchmark: FK speed and error (NumPy vs pybullet), FCL configurations checked per
second, FCL-vs-pybullet agreement, hull-vs-mesh agreement, IK success rate.

Run (about a minute on 2 cores)::

    .venv/bin/python benchmarks/bench_franka_collision.py            # table + --json
    .venv/bin/python benchmarks/bench_franka_collision.py --pairs    # self-collision pair survey

Numbers are printed, never asserted; docs/franka.md quotes them with this command.
"""

from __future__ import annotations

import argparse
import json
import time
from itertools import combinations

import numpy as np


def _timeit(fn, n_min: float = 0.5):
    """Best-of-3 seconds per call of ``fn`` (each run repeated until ``n_min`` seconds)."""
    best = np.inf
    for _ in range(3):
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < n_min / 3:
            fn()
            n += 1
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def bench(n: int, seed: int) -> dict:
    import pybullet as pb

    from bflightning.franka.collision import FrankaCollisionChecker, PybulletOracle
    from bflightning.franka.ik import IKSolver, sample_region_point
    from bflightning.franka.robot import load_panda, pybullet_link_frames, urdf_path
    from bflightning.franka.scene import REGIONS, default_scene

    rng = np.random.default_rng(seed)
    robot = load_panda()
    lo, hi = robot.limits
    q = rng.uniform(lo, hi, (n, 7))
    out = {"configs": n, "seed": seed}

    # FK
    out["fk_max_abs_error_vs_pybullet"] = float(np.abs(robot.fk(q) - pybullet_link_frames(q)).max())
    for B in (1, 100, 1000):
        qb = q[:B]
        out[f"fk_numpy_us_per_config_B{B}"] = _timeit(lambda qb=qb: robot.fk(qb)) / B * 1e6
    cid = pb.connect(pb.DIRECT)
    body = pb.loadURDF(str(urdf_path()), useFixedBase=True, physicsClientId=cid)
    idx = list(range(pb.getNumJoints(body, physicsClientId=cid)))

    def pb_fk():
        for b in range(100):
            for k in range(7):
                pb.resetJointState(body, k, q[b, k], physicsClientId=cid)
            pb.getLinkStates(body, idx, computeForwardKinematics=True, physicsClientId=cid)

    out["fk_pybullet_us_per_config"] = _timeit(pb_fk) / 100 * 1e6
    pb.disconnect(cid)

    # collision speed
    scene = default_scene()
    checkers = {
        "hull_margin0": FrankaCollisionChecker(scene),
        "hull_margin0.01": FrankaCollisionChecker(scene, margin=0.01),
        "mesh_margin0": FrankaCollisionChecker(scene, hull=False),
    }
    qs = q[:500]
    for name, ch in checkers.items():
        t = _timeit(lambda ch=ch: ch.in_collision(qs), n_min=1.0)
        out[f"collision_{name}_configs_per_s"] = len(qs) / t
    ch = checkers["hull_margin0"]
    t = _timeit(lambda: [ch.is_valid(x) for x in qs[:100]], n_min=1.0)
    out["is_valid_single_config_configs_per_s"] = 100 / t

    # agreement
    c_hull = ch.in_collision(q)
    c_mesh = checkers["mesh_margin0"].in_collision(q)
    out["collision_rate_uniform"] = float(c_hull.mean())
    out["hull_vs_mesh_agreement"] = float((c_hull == c_mesh).mean())
    oracle = PybulletOracle(scene)
    d = oracle.distance(q)
    dis = np.flatnonzero(c_hull != (d < 0))
    out["pybullet_agreement"] = float(1 - len(dis) / n)
    out["pybullet_disagreements"] = int(len(dis))
    out["pybullet_disagreement_max_distance_to_contact_m"] = (
        float(np.abs(d[dis]).max()) if len(dis) else 0.0
    )
    raw = PybulletOracle(scene, remove_margin=False).distance(q)
    dis_raw = np.flatnonzero(c_hull != (raw < 0))
    out["pybullet_raw_margin_agreement"] = float(1 - len(dis_raw) / n)
    out["pybullet_raw_margin_disagreement_max_distance_m"] = (
        float(np.abs(raw[dis_raw]).max()) if len(dis_raw) else 0.0
    )
    oracle.close()

    # IK
    solver = IKSolver(robot)
    ok = tries = 0
    t0 = time.perf_counter()
    for region in REGIONS:
        for _ in range(25):
            p = sample_region_point(scene, region, rng)
            tries += 1
            sol = solver.solve(p, float(np.arctan2(p[1], p[0])), rng, checker=ch)
            ok += sol is not None
    out["ik_targets"] = tries
    out["ik_success_rate"] = ok / tries
    out["ik_ms_per_target"] = (time.perf_counter() - t0) / tries * 1e3
    solver.close()

    # joint-space experts on the tiny fixture's tasks
    from pathlib import Path

    from bflightning.scenes.franka.data import load_dataset
    from bflightning.scenes.franka.experts import expert_trajectory

    data = load_dataset(Path(__file__).resolve().parents[1] / "fixtures/data/franka-tiny")
    ck = FrankaCollisionChecker(data.scenes[0], margin=0.01)
    sk = FrankaCollisionChecker(data.scenes[0], margin=0.02)
    t0, kept, tried = time.perf_counter(), 0, 0
    for t in range(len(data.task_id)):
        for k in range(3):
            x, _ = expert_trajectory(ck, sk, data.starts[t], data.goals[t], 100 + k, 64)
            kept += x is not None
            tried += 1
    out["expert_s_per_trajectory"] = (time.perf_counter() - t0) / tried
    out["expert_success_rate"] = kept / tried
    return out


def pair_survey(n: int, seed: int) -> None:
    """Smallest hull distance of every link pair over ``n`` random configurations in limits."""
    import fcl

    from bflightning.franka.collision import COLLISION_LINKS, FrankaCollisionChecker
    from bflightning.franka.robot import load_panda

    robot = load_panda()
    ch = FrankaCollisionChecker(None)
    q = np.random.default_rng(seed).uniform(*robot.limits, (n, 7))
    poses = robot.fk(q)
    pairs = list(combinations(COLLISION_LINKS, 2))
    dmin = dict.fromkeys(pairs, np.inf)
    for b in range(n):
        ch._set_poses(poses[b])
        for a, c in pairs:
            d = fcl.distance(
                ch._objects[a], ch._objects[c], fcl.DistanceRequest(), fcl.DistanceResult()
            )
            dmin[(a, c)] = min(dmin[(a, c)], d)
    for (a, c), d in dmin.items():
        print(f"{a:18s} {c:18s} {d: .4f}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pairs", action="store_true", help="survey self-collision pair distances")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.pairs:
        pair_survey(5000 if args.configs == 2000 else args.configs, args.seed)
        return
    out = bench(args.configs, args.seed)
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        for k, v in out.items():
            print(f"{k:52s} {v:.6g}" if isinstance(v, float) else f"{k:52s} {v}")


if __name__ == "__main__":
    main()
