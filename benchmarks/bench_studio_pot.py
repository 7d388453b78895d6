"""The studio's default plan on the built-in pot with a painted patch, as a user gets it.

Paints circular patches on the pot's side (the studio's brush: every point within a radius of
a surface point), plans with the studio's defaults (``Fast (CPU)``: the fast preset of TSVEC,
T from app/defaults.py) and GN beside it, and prints what a user sees: the ROI covered, the time
over the ROI, the distance from the surface and the misalignment of the returned plan, whether
the returned V is the lowest V the run showed, the iterations and the wall time.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_studio_pot.py --radii 0.12 0.2 --seeds 0 1

Numbers in docs/benchmark.md ("The studio's default plan on the pot").
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def patch_roi(points, radius_frac: float, side: int = 0):
    """ROI weights: the points within ``radius_frac`` × the object size of a side point."""
    import numpy as np

    c = points.mean(0)
    ext = points.max(0) - points.min(0)
    target = c.copy()
    target[side] += ext[side] / 2
    i0 = int(np.argmin(np.linalg.norm(points - target, axis=1)))
    d = np.linalg.norm(points - points[i0], axis=1)
    return (d < radius_frac * ext.max()).astype(np.float32)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="builtin:pot")
    ap.add_argument("--radii", type=float, nargs="+", default=[0.12, 0.2])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--methods", nargs="+", default=["tsvec", "gn"])
    ap.add_argument("--variant", default=None, help="tsvec variant (default: the preset's)")
    a = ap.parse_args()

    from app import defaults

    defaults.enable_jax_cache(defaults.jax_cache_dir())
    import numpy as np

    from app.scenes import resolve_scene, scene_sdf
    from tsvec_core import Weights, make_problem, plan

    scene = resolve_scene(a.scene)
    sdf, _ = scene_sdf(scene)
    pts = np.asarray(scene.points)
    size = float(scene.scale)  # mesh units per object unit: the object's largest extent
    T = defaults.steps(defaults.PRESET)
    print(
        f"{a.scene}: {len(pts)} points, size {size:g} {scene.units}, T={T}, "
        f"load {os.getloadavg()[0]:.1f}"
    )
    print(
        "| patch (ROI points) | method | seed | V returned | lowest V shown | ROI covered | "
        "time over ROI | mean / max distance to surface | mean misalignment | iterations | "
        "status | wall s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in a.radii:
        roi = patch_roi(pts, r)
        problem = make_problem(scene.with_roi(roi), sdf, steps=T, weights=Weights())
        for method in a.methods:
            for seed in a.seeds if method != "gn" else [0]:
                extra = {"variant": a.variant} if a.variant and method == "tsvec" else {}
                cfg = defaults.plan_config(method, defaults.PRESET, seed=seed, **extra)
                shown: list[float] = []

                def on_progress(s, shown=shown):
                    shown.append(float(s.best_V[s.best]))

                t0 = time.perf_counter()
                res = plan(problem, cfg, on_progress=on_progress, units=str(scene.units))
                wall = time.perf_counter() - t0
                m = res.metrics
                V = float(res.V[res.best_index])
                low = min(shown) if shown else float("nan")
                print(
                    f"| {r:g} ({int(roi.sum())}) | {method} | {seed} | {V:.4g} | {low:.4g} | "
                    f"{100 * m['roi_covered_fraction']:.0f} % | "
                    f"{100 * m['time_over_roi_fraction']:.0f} % | "
                    f"{100 * m['sdf_abs_mean'] / size:.2f} / {100 * m['sdf_abs_max'] / size:.2f} "
                    f"% of size | {m['align_deg_mean']:.1f}° | {res.iterations} | {res.status} | "
                    f"{wall:.1f} |",
                    flush=True,
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
