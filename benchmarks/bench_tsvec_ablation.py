"""TSVEC with one setting changed at a time: the ablation table of docs/benchmark.md.

Each variant is a JSON object of PlanConfig overrides on top of the quick profile's TSVEC
(N = 8, T = 100, cap 200, l = 0.05, torus 0.1); the script prints the returned V, the lowest
current V of the last iteration, iterations, status, wall time, ROI coverage and the four best
particles' V.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_tsvec_ablation.py cylinder,hand,torus \
        '[{}, {"repulsion_half_life": 20}, {"polish": false}, {"polish_after": 0.25}]' 0,1
"""

from __future__ import annotations

import json
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__)
        return 2
    from app import defaults

    defaults.enable_jax_cache(defaults.jax_cache_dir())
    import numpy as np

    from app.bench import PROFILES
    from app.scenes import resolve_scene, scene_problem
    from tsvec_core import PlanConfig, SceneConfig, SdfConfig, Weights, plan

    prof = PROFILES["quick"]
    variants = json.loads(argv[1])
    seeds = [int(x) for x in argv[2].split(",")] if len(argv) > 2 else [0]
    N = int(os.environ.get("N", 8))
    iters = int(os.environ.get("ITERS", 200))
    T = int(os.environ.get("T", prof.steps))
    print(f"N={N} T={T} cap={iters} load={os.getloadavg()[0]:.1f}")
    for name in argv[0].split(","):
        scene = resolve_scene(name, config=SceneConfig(**prof.scene_config))
        problem, _, _ = scene_problem(
            scene, steps=T, weights=Weights(), sdf_config=SdfConfig(**prof.sdf_config)
        )
        kl = prof.torus_kernel_length if name == "torus" else prof.kernel_length
        for v in variants:
            for seed in seeds:
                cfg = PlanConfig.paper(
                    "tsvec", n_particles=N, iters=iters, kernel_length=kl, seed=seed, **v
                )
                t0 = time.perf_counter()
                r = plan(problem, cfg)
                dt = time.perf_counter() - t0
                cov = r.metrics.get("roi_covered_fraction", float("nan"))
                last = float(np.nanmin(r.V_history_all[-1])) if len(r.V_history_all) else np.nan
                print(
                    f"{name:13s} s{seed} {json.dumps(v):50s} V={r.V.min():.4g} last={last:.4g} "
                    f"it={r.iterations} {r.status:9s} {dt:6.1f}s cov={cov:.2f} "
                    f"best4={np.sort(r.V)[:4].round(5).tolist()}",
                    flush=True,
                )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
