"""Effect of evaluating the SDF from its tricubic grid (``sdf_eval="grid"``) instead of the network.

For every scene: the grid's error against the network at cloud points moved off the surface by
N(0, s²) (value, normal angle), then TSVEC (default variant) and GN planned once with each
evaluation from the same start; every resulting trajectory is scored with the *network* energy,
so the column "V (network)" is comparable across the two.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_sdf_grid.py [--scenes bunny pig ...]
        [--methods tsvec gn] [--particles 8] [--steps 100] [--iters 200] [--resolution 128]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def _grid_error(sdf, grid, points, seed=0):
    import jax
    import numpy as np

    from tsvec_core._sdf import sdf_value
    from tsvec_core._sdf_grid import grid_sdf_value

    def vg(fn, prm):
        return jax.jit(jax.vmap(jax.value_and_grad(lambda q: fn(prm, q))))

    rng = np.random.default_rng(seed)
    rows = []
    for s in (0.002, 0.01):
        Q = (points + rng.normal(scale=s, size=points.shape)).astype(np.float32)
        f0, g0 = vg(sdf_value, sdf)(Q)
        f1, g1 = vg(grid_sdf_value, grid)(Q)
        n0 = np.asarray(g0) / np.linalg.norm(g0, axis=-1, keepdims=True)
        n1 = np.asarray(g1) / np.linalg.norm(g1, axis=-1, keepdims=True)
        ang = np.degrees(np.arccos(np.clip(np.sum(n0 * n1, -1), -1.0, 1.0)))
        df = np.abs(np.asarray(f1) - np.asarray(f0))
        rows.append((s, np.percentile(df, 99), np.median(ang), np.percentile(ang, 99)))
    return rows


def main() -> int:
    ap = argparse.ArgumentParser()
    scenes = ["bunny", "pig", "spot", "mustardbottle", "hand"]
    ap.add_argument("--scenes", nargs="+", default=scenes)
    ap.add_argument("--methods", nargs="+", default=["tsvec", "gn"])
    ap.add_argument("--particles", type=int, default=8)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--iters", type=int, default=200)
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()

    import numpy as np

    from app.scenes import resolve_scene, scene_sdf
    from tsvec_core import PlanConfig, make_problem, plan
    from tsvec_core._optimizers._common import batched_energy
    from tsvec_core._sdf_grid import sdf_grid

    print(f"load average {os.getloadavg()}, grid R = {a.resolution}")
    print("| scene | method | eval | V (network) | V (as optimised) | wall s | its |")
    print("|---|---|---|---|---|---|---|")
    errors = []
    for name in a.scenes:
        scene = resolve_scene(name)
        sdf, _ = scene_sdf(scene)
        t = time.perf_counter()
        grid = sdf_grid(sdf, resolution=a.resolution)
        build = time.perf_counter() - t
        errors.append((name, build, _grid_error(sdf, grid, np.asarray(scene.points))))
        exact = make_problem(scene, sdf, steps=a.steps, sdf_eval="network")
        for method in a.methods:
            n = 1 if method == "gn" else a.particles
            for ev in ("network", "grid"):
                prob = make_problem(
                    scene, sdf, steps=a.steps, sdf_eval=ev, sdf_grid_resolution=a.resolution
                )
                cfg = PlanConfig.fast(method, n_particles=n, iters=a.iters, seed=a.seed)
                res = plan(prob, method, cfg)
                V_net = float(np.asarray(batched_energy(exact, res.best_poses[None]))[0])
                V_opt = float(res.V[res.best_index])
                print(
                    f"| {name} | {method} | {ev} | {V_net:.5g} | {V_opt:.5g} "
                    f"| {res.wall_time:.1f} | {res.iterations} |",
                    flush=True,
                )
    print("\n| scene | grid build s | offset σ | p99 value error | median / p99 normal error (°) |")
    print("|---|---|---|---|---|")
    for name, build, rows in errors:
        for s, df, med, p99 in rows:
            print(f"| {name} | {build:.1f} | {s} | {df:.2e} | {med:.3f} / {p99:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
