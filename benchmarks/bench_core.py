"""Core timings on bunny (T = 200): r + J for 100 trajectories, TSVEC seconds per iteration at
several particle counts, GN to convergence, and peak memory.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_core.py [--scene bunny] [--particles 4 16 32 100]

Each measurement runs in a fresh subprocess so that its peak resident memory is its own.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def _setup(scene_name: str, steps: int):
    from app.scenes import resolve_scene, scene_problem

    scene = resolve_scene(scene_name)
    problem, _, _ = scene_problem(scene, steps=steps)
    return scene, problem


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _child(kind: str, scene_name: str, steps: int, n: int, iters: int) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from tsvec_core import PlanConfig, plan
    from tsvec_core._optimizers._common import batched_linearize
    from tsvec_core._problem import farthest_roi_pair, initial_trajectories

    scene, problem = _setup(scene_name, steps)
    base = _peak_mb()
    if kind == "rj":
        ends = farthest_roi_pair(np.asarray(problem.points), np.asarray(problem.roi))
        X = jnp.asarray(initial_trajectories(ends, steps, n, noise_std=0.005))
        f = jax.jit(batched_linearize)
        jax.block_until_ready(f(problem, X))
        t = time.perf_counter()
        for _ in range(3):
            jax.block_until_ready(f(problem, X))
        return dict(
            kind=kind, n=n, seconds=(time.perf_counter() - t) / 3, peak_mb=_peak_mb(), base_mb=base
        )
    method = kind
    cfg = PlanConfig.paper(
        method, n_particles=n, iters=iters, report_every=30.0
    )
    t0 = time.perf_counter()
    plan(problem, method, PlanConfig.paper(method, n_particles=n, iters=2))  # compile
    compile_s = time.perf_counter() - t0
    res = plan(problem, method, cfg)
    per_iter = res.wall_time / max(res.iterations, 1)
    return dict(
        kind=kind,
        n=n,
        iterations=res.iterations,
        seconds=res.wall_time,
        per_iter=per_iter,
        V=float(res.V[res.best_index]),
        compile_s=compile_s,
        peak_mb=_peak_mb(),
        base_mb=base,
        status=res.status,
    )


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", default="bunny")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--particles", type=int, nargs="+", default=[4, 16, 32, 100])
    ap.add_argument("--iters", type=int, default=10)
    ap.add_argument("--child", nargs=5)
    a = ap.parse_args()
    if a.child:
        kind, scene, steps, n, iters = a.child
        print(json.dumps(_child(kind, scene, int(steps), int(n), int(iters))))
        return 0
    jobs = [("rj", 100, 1), ("gn", 1, 500)] + [("tsvec", n, a.iters) for n in a.particles]
    print(f"scene {a.scene}, T={a.steps}, load average {os.getloadavg()}")
    for kind, n, iters in jobs:
        out = subprocess.run(
            [sys.executable, __file__, "--child", kind, a.scene, str(a.steps), str(n), str(iters)],
            capture_output=True,
            text=True,
        )
        if out.returncode != 0:
            print(kind, n, "FAILED", out.stderr[-2000:])
            continue
        r = json.loads(out.stdout.strip().splitlines()[-1])
        if kind == "rj":
            print(
                f"r+J for {n} x {a.steps} poses: {r['seconds']:.3f} s, "
                f"peak RSS {r['peak_mb']:.0f} MB"
            )
        elif kind == "gn":
            print(
                f"gn: {r['iterations']} iterations to {r['status']} in {r['seconds']:.2f} s "
                f"({r['per_iter'] * 1e3:.1f} ms/it), V={r['V']:.4g}, "
                f"compile {r['compile_s']:.1f} s, "
                f"peak RSS {r['peak_mb']:.0f} MB"
            )
        else:
            print(
                f"tsvec N={n}: {r['per_iter']:.3f} s/iteration over {r['iterations']} its, "
                f"compile {r['compile_s']:.1f} s, peak RSS {r['peak_mb']:.0f} MB"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
