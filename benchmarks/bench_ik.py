"""Benchmark: Panda + pen sequential IK time per waypoint (mink, daqp) on a pot path, the
placement search on the real pot plan, and the offscreen video.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_ik.py [--T 1000] [--repeats 3]
        [--suggest] [--plan docs/data/pot_tsvec.json] [--budget 5] [--video]

Prints: the first-waypoint approach time, the per-waypoint tracking time (mean over the path),
iterations per waypoint, the collision-check time per waypoint, and the error figures.
``--suggest``: on the plan (default: the TSVEC pot plan, mesh static_meshes/pot.obj) at the
default placement, the reachability map's build time (cold, into an empty cache folder) and
load time (from that cache), then ``suggest_placement`` (warm map) with its stage times and the
unreachable waypoints before and after. ``--video``: seconds per frame of ``render_replay``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from app.robot import default_placement, load_panda, replay_ik  # noqa: E402
from app.robot._ik import find_collisions  # noqa: E402
from tsvec_core import so3_wxyz_from_matrix  # noqa: E402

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
    return mesh, np.concatenate([so3_wxyz_from_matrix(R), p], 1)  # wxyz_xyz, mesh frame


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--T", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--suggest", action="store_true", help="benchmark the placement search")
    ap.add_argument("--plan", default=str(REPO / "docs" / "data" / "pot_tsvec.json"))
    ap.add_argument("--mesh", default=str(REPO / "static_meshes" / "pot.obj"))
    ap.add_argument("--budget", type=float, default=5.0, help="search time budget (s)")
    ap.add_argument("--video", action="store_true", help="benchmark the MP4 rendering")
    args = ap.parse_args()
    if args.suggest:
        bench_suggest(args.plan, args.mesh, args.budget)
    if args.video:
        bench_video(args.plan, args.mesh)
    if args.suggest or args.video:
        return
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
    hits = find_collisions(model, res.q, pl.T_base_mesh)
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


def bench_suggest(plan: str, mesh_path: str, budget: float) -> None:
    import os
    import tempfile

    from app.robot import _reachmap as rmod
    from app.robot import read_trajectory, suggest_placement
    from app.robot._reach import placement_measure

    traj = read_trajectory(plan)
    mesh = trimesh.load(mesh_path, force="mesh")
    model = load_panda(0.10, object_mesh=mesh)
    start = default_placement(mesh.bounds, 1.0)
    with tempfile.TemporaryDirectory() as d:
        os.environ["TSVEC_CACHE_DIR"] = d
        rmod._MAPS.clear()
        t0 = time.perf_counter()
        rm = rmod.reach_map(model)
        cold = time.perf_counter() - t0
        rmod._MAPS.clear()
        t0 = time.perf_counter()
        rmod.reach_map(model)
        load = time.perf_counter() - t0
        t0 = time.perf_counter()
        rmod.object_distance(model)
        grid = time.perf_counter() - t0
    print(
        f"reachability map: build {cold:.2f} s ({rm.n_samples} samples, "
        f"{(rm.counts > 0).mean():.1%} of {rm.counts.size} cells), load from cache {load:.2f} s; "
        f"object distance grid {grid:.2f} s"
    )
    sug = suggest_placement(model, traj.Ts_mesh_waypoint, start, time_budget_s=budget)
    (n0, e0), (n1, e1) = placement_measure(sug.start_report), placement_measure(sug.report)
    stages = ", ".join(f"{k} {v:.2f} s" for k, v in sug.stage_s.items())
    print(f"plan {plan}: {len(traj.Ts_mesh_waypoint)} waypoints, budget {budget:g} s")
    print(f"suggestion: {sug.seconds:.2f} s ({stages})")
    print(
        f"unreachable waypoints: default {n0} -> suggested {n1} (mean error {e0:.2f} -> "
        f"{e1:.2f} mm+deg); {sug.tried} placements scored, {sug.verified} IK checks; "
        f"applied: {sug.improved}"
    )
    print(sug.summary())


def bench_video(plan: str, mesh_path: str) -> None:
    from app.robot import read_trajectory
    from app.robot._video import render_replay

    traj = read_trajectory(plan)
    mesh = trimesh.load(mesh_path, force="mesh")
    model = load_panda(0.10, object_mesh=mesh)
    pl = default_placement(mesh.bounds, 1.0)
    res = replay_ik(model, pl, traj.Ts_mesh_waypoint[:60])
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        info = render_replay(res, model, pl, Path(d) / "bench.mp4", fps=30, speed=1.0)
    print(
        f"video: {info.frames} frames {info.width}x{info.height} in {info.seconds:.1f} s "
        f"({info.seconds / info.frames * 1e3:.0f} ms / frame, {info.backend})"
    )


def model_seeds() -> int:
    from app.robot import IkConfig

    return IkConfig().n_seeds


if __name__ == "__main__":
    main()
