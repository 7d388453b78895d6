"""Effect of the structured TSVEC preconditioner approximation on the final energy.

``precond="structured"`` approximates the ergodic Gauss–Newton part of S_j by the particle's
own (see tsvec_core/_optimizers/_stein.py); ``precond="exact"`` forms every S_j densely. Both run
from the same seeds; the script prints final best V, mean V and seconds per iteration.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_precond.py --scenes bunny torus \
        --particles 8 --iters 100 --steps 200 --seeds 0 1
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", nargs="+", default=["bunny", "torus"])
    ap.add_argument("--particles", type=int, default=8)
    ap.add_argument("--iters", type=int, default=100)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    a = ap.parse_args()
    import numpy as np

    from app.scenes import resolve_scene, scene_problem
    from tsvec_core import PlanConfig, plan

    print(f"N={a.particles} iters={a.iters} T={a.steps} seeds={a.seeds} load={os.getloadavg()}")
    print("| scene | precond | best V (mean over seeds) | mean particle V | s/iter |")
    print("|---|---|---|---|---|")
    for name in a.scenes:
        scene = resolve_scene(name)
        problem, _, _ = scene_problem(scene, steps=a.steps)
        length = 0.1 if name == "torus" else 0.05
        for precond in ("structured", "exact"):
            best, mean, per = [], [], []
            for seed in a.seeds:
                cfg = PlanConfig.paper(
                    "tsvec",
                    n_particles=a.particles,
                    iters=a.iters,
                    seed=seed,
                    kernel_length=length,
                    precond=precond,
                    report_every=30.0,
                )
                plan(
                    problem,
                    "tsvec",
                    PlanConfig.paper("tsvec", n_particles=a.particles, iters=1, precond=precond),
                )  # compile
                res = plan(problem, "tsvec", cfg)
                best.append(float(res.V[res.best_index]))
                mean.append(float(np.mean(res.V)))
                per.append(res.wall_time / max(res.iterations, 1))
            print(
                f"| {name} | {precond} | {np.mean(best):.4g} ± {np.std(best):.2g} | "
                f"{np.mean(mean):.4g} | {np.mean(per):.3f} |",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
