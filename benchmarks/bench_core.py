"""Core timings on bunny (T = 200) beside issue 11's goals and the authors' code on this machine.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_core.py [--scene bunny] [--particles 16 100]
        [--variants paper robust] [--sdf-eval grid network] [--cpu-devices 1 2]

Measured: r + J for 100 trajectories; GN to convergence; TSVEC seconds per iteration at each
particle count and update variant (the *marginal* cost: two runs of ``iters`` and ``3·iters``
iterations, the difference divided by ``2·iters``, so start-up and the final report are not
spread over the iterations); the first compile; peak memory. Each measurement runs in a fresh
subprocess so that its peak resident memory is its own, with the CPU presented to JAX as
``--cpu-devices`` devices (default: one per core, as ``tsvec plan`` does; 1 = one device).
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

#: Issue 11's goals and the figures it quotes (seconds; authors' code on this machine, and the
#: paper's GPU figure at N = 100).
GOALS = {"rj": 0.15, "gn": 1.0, 16: 0.1, 100: 1.0}
AUTHORS = {4: 0.45, 16: 3.6, 32: 15.0, 100: None}
PAPER_GPU = {100: 0.14}


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _child(kind: str, scene_name: str, steps: int, n: int, iters: int, variant: str, ev: str):
    from tsvec_core import use_cpu_devices

    use_cpu_devices()
    import jax
    import jax.numpy as jnp
    import numpy as np

    from app.scenes import resolve_scene, scene_sdf
    from tsvec_core import PlanConfig, make_problem, plan
    from tsvec_core._optimizers._common import batched_linearize
    from tsvec_core._problem import farthest_roi_pair, initial_trajectories

    scene = resolve_scene(scene_name)
    sdf, _ = scene_sdf(scene)
    problem = make_problem(scene, sdf, steps=steps, sdf_eval=ev)
    base = _peak_mb()
    if kind == "rj":
        ends = farthest_roi_pair(np.asarray(problem.points), np.asarray(problem.roi))
        X = jnp.asarray(initial_trajectories(ends, steps, n, noise_std=0.005))
        f = jax.jit(batched_linearize)
        jax.block_until_ready(f(problem, X))
        t = time.perf_counter()
        for _ in range(5):
            jax.block_until_ready(f(problem, X))
        return dict(seconds=(time.perf_counter() - t) / 5, peak_mb=_peak_mb(), base_mb=base)

    def cfg(k):
        return PlanConfig.paper(kind, n_particles=n, iters=k, report_every=60.0, variant=variant)

    t0 = time.perf_counter()
    plan(problem, kind, cfg(2))  # compile (and fill the XLA cache)
    compile_s = time.perf_counter() - t0
    if kind == "gn":
        res = plan(problem, kind, cfg(iters))
        return dict(
            iterations=res.iterations,
            seconds=res.wall_time,
            status=res.status,
            V=float(res.V[res.best_index]),
            compile_s=compile_s,
            peak_mb=_peak_mb(),
        )
    a = plan(problem, kind, cfg(iters))
    b = plan(problem, kind, cfg(3 * iters))
    per_iter = (b.wall_time - a.wall_time) / max(b.iterations - a.iterations, 1)
    return dict(
        iterations=(a.iterations, b.iterations),
        per_iter=per_iter,
        fixed_s=a.wall_time - per_iter * a.iterations,
        compile_s=compile_s,
        peak_mb=_peak_mb(),
        base_mb=base,
    )


def _run(devices: int | None, *args) -> dict | None:
    env = dict(os.environ)
    if devices is not None:
        from tsvec_core import ENV_CPU_DEVICES

        env[ENV_CPU_DEVICES] = str(devices)
    out = subprocess.run(
        [sys.executable, __file__, "--child", *map(str, args)],
        capture_output=True,
        text=True,
        env=env,
    )
    if out.returncode != 0:
        print("FAILED", args, out.stderr[-2000:])
        return None
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", default="bunny")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--particles", type=int, nargs="+", default=[16, 100])
    ap.add_argument("--iters", type=int, default=5)
    ap.add_argument("--variants", nargs="+", default=["paper", "robust"])
    ap.add_argument("--sdf-eval", nargs="+", default=["grid"], choices=["grid", "network"])
    ap.add_argument("--cpu-devices", type=int, nargs="+", default=[None])
    ap.add_argument("--child", nargs=7)
    a = ap.parse_args()
    if a.child:
        kind, scene, steps, n, iters, variant, ev = a.child
        print(json.dumps(_child(kind, scene, int(steps), int(n), int(iters), variant, ev)))
        return 0
    print(f"scene {a.scene}, T={a.steps}, load average {os.getloadavg()}")
    print("| measurement | SDF | devices | ours | goal | authors' code (this CPU) | paper (GPU) |")
    print("|---|---|---|---|---|---|---|")
    for ev in a.sdf_eval:
        for dev in a.cpu_devices:
            d = "all cores" if dev is None else str(dev)
            r = _run(dev, "rj", a.scene, a.steps, 100, 1, "paper", ev)
            if r:
                print(
                    f"| r + J, 100 × {a.steps} poses | {ev} | {d} | {r['seconds']:.3f} s "
                    f"(peak {r['peak_mb']:.0f} MB) | ≤ {GOALS['rj']} s | – | – |"
                )
            r = _run(dev, "gn", a.scene, a.steps, 1, 500, "paper", ev)
            if r:
                print(
                    f"| GN to {r['status']} | {ev} | {d} | {r['seconds']:.2f} s, "
                    f"{r['iterations']} its, V={r['V']:.4g} | ≤ {GOALS['gn']} s | "
                    "21–32 its × 0.31 s | – |"
                )
            for variant in a.variants:
                for n in a.particles:
                    r = _run(dev, "tsvec", a.scene, a.steps, n, a.iters, variant, ev)
                    if not r:
                        continue
                    goal = f"≤ {GOALS[n]} s" if n in GOALS else "–"
                    auth = AUTHORS.get(n)
                    auth_s = f"{auth} s" if auth else ("fails" if n in AUTHORS else "–")
                    gpu = f"{PAPER_GPU[n]} s" if n in PAPER_GPU else "–"
                    print(
                        f"| TSVEC ({variant}) N = {n} | {ev} | {d} | {r['per_iter']:.3f} s/it "
                        f"(start+report {r['fixed_s']:.1f} s, first compile "
                        f"{r['compile_s']:.0f} s, peak {r['peak_mb']:.0f} MB) | {goal} | "
                        f"{auth_s} | {gpu} |",
                        flush=True,
                    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
