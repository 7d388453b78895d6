"""Benchmark: Panda + pen sequential IK time per waypoint (mink, daqp) on a pot path.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_ik.py [--T 1000] [--repeats 3]

Prints: the first-waypoint approach time, the per-waypoint tracking time (mean over the path),
iterations per waypoint, the collision-check time per waypoint, and the error figures.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.robot import default_placement, load_panda, replay_ik  # noqa: E402
from app.robot._ik import find_collisions  # noqa: E402
from app.robot._model import _mat_to_quat  # noqa: E402

R_POT, H_POT = 0.11, 0.161


def pot_path(T: int) -> tuple[trimesh.Trimesh, np.ndarray]:
    """Closed cylinder (axis +y) and a T-waypoint scribble on its robot-facing side."""
    mesh = trimesh.creation.cylinder(radius=R_POT, height=H_POT, sections=128)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    u = np.linspace(0, 1, T)
    s = 0.05 * np.sin(2 * np.pi * 3 * u)
    h = 0.06 * np.sin(2 * np.pi * 2 * u + 0.3)
    phi = np.pi + s / R_POT
    p = np.stack([R_POT * np.cos(phi), h, R_POT * np.sin(phi)], 1)
    n = np.stack([np.cos(phi), np.zeros(T), np.sin(phi)], 1)
    x = np.tile([0.0, 1.0, 0.0], (T, 1))
    R = np.stack([x, np.cross(n, x), n], -1)
    return mesh, np.concatenate([p, _mat_to_quat(R)], 1)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--T", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    mesh, poses = pot_path(args.T)
    model = load_panda(0.10, object_mesh=mesh)
    pl = default_placement(mesh.bounds, 1.0)
    replay_ik(model, pl, poses[:5], check_collisions=False)  # warm-up (imports, caches)
    best = None
    for _ in range(args.repeats):
        r1 = replay_ik(model, pl, poses[:1], check_collisions=False)
        res = replay_ik(model, pl, poses, check_collisions=False)
        per_wp = (res.solve_time_s - r1.solve_time_s) / max(1, len(poses) - 1)
        if best is None or per_wp < best[0]:
            best = (per_wp, r1.solve_time_s, res)
    per_wp, first, res = best
    t0 = time.perf_counter()
    hits = find_collisions(model, res.q, pl.T_base_object)
    coll = (time.perf_counter() - t0) / len(poses)
    print(f"T = {len(poses)} waypoints, path length {res.t[-1] * 0.05:.3f} m, pot (convex)")
    print(f"first waypoint (approach, {1 + model_seeds()} seeds): {first * 1e3:.1f} ms")
    print(
        f"tracking: {per_wp * 1e3:.3f} ms / waypoint (best of {args.repeats}), "
        f"{res.iterations[1:].mean():.2f} IK steps / waypoint"
    )
    print(f"collision check: {coll * 1e3:.3f} ms / waypoint ({len(hits)} contacts)")
    print(
        f"errors: max {res.position_error_mm.max():.3f} mm, "
        f"{res.orientation_error_deg.max():.3f} deg; reachable {res.reachable}"
    )


def model_seeds() -> int:
    from app.robot import IkConfig

    return IkConfig().n_seeds


if __name__ == "__main__":
    main()
