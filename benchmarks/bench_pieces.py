"""CPU and wall milliseconds of each piece of one TSVEC iteration (bunny, T = 200, N trajectories).

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_pieces.py [N] [--sdf-eval grid|network]

Each piece is jitted alone and timed as the median of 5 runs after one warm-up; CPU time
(`time.process_time`, both cores) is the steadier figure on a shared machine. These are the
numbers behind docs/optimizers.md's "where an iteration goes" table.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("n", nargs="?", type=int, default=100)
    ap.add_argument("--scene", default="bunny")
    ap.add_argument("--sdf-eval", default="grid", choices=["grid", "network"])
    a = ap.parse_args()

    import jax
    import jax.numpy as jnp
    import numpy as np

    from app.scenes import resolve_scene, scene_sdf
    from tsvec_core import PlanConfig, make_problem
    from tsvec_core import _energy as E
    from tsvec_core._optimizers import _common, _pairs, _stein
    from tsvec_core._optimizers._registry import method_spec
    from tsvec_core._problem import farthest_roi_pair, initial_trajectories

    scene = resolve_scene(a.scene)
    sdf, _ = scene_sdf(scene)
    problem = make_problem(scene, sdf, steps=200, sdf_eval=a.sdf_eval)
    ends = farthest_roi_pair(np.asarray(problem.points), np.asarray(problem.roi))
    X = jnp.asarray(initial_trajectories(ends, 200, a.n, noise_std=0.005))
    print(f"{a.scene}, N = {a.n}, T = 200, SDF {a.sdf_eval}, load {os.getloadavg()[0]:.1f}")

    def tm(name, f, *args):
        f = jax.jit(f)
        jax.block_until_ready(f(*args))
        wall, cpu = [], []
        for _ in range(5):
            t, c = time.perf_counter(), time.process_time()
            jax.block_until_ready(f(*args))
            wall.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
        print(
            f"  {name:34s} wall {np.median(wall) * 1e3:7.1f} ms   "
            f"cpu {np.median(cpu) * 1e3:7.1f} ms"
        )

    flat = X.reshape(-1, 7)
    idx = jax.jit(jax.vmap(lambda x: E.neighbours(problem, x)))(X)
    tm("neighbours (kNN)", lambda X: jax.vmap(lambda x: E.neighbours(problem, x))(X), X)
    tm(
        "SDF value/gradient/Hessian",
        lambda F: jax.vmap(lambda x: E._af_jacobian_one(problem, x))(F),
        flat,
    )
    tm("smoothness Jacobian", lambda X: jax.vmap(lambda x: E._smooth_jacobian(problem, x))(X), X)
    tm(
        "ergodic Jacobian",
        lambda X, i: jax.lax.map(lambda t: E._ergodic_jacobian(problem, *t), (X, i)),
        X,
        idx,
    )
    tm("linearisation (all of the above)", lambda X: _common.batched_linearize(problem, X), X)
    tm("energy", lambda X: _common.batched_energy(problem, X), X)
    cfg = PlanConfig.paper("tsvec", n_particles=a.n).validated()
    prm = method_spec("tsvec").params(cfg)
    lin = jax.jit(lambda X: _common.batched_linearize(problem, X))(X)
    g = jax.vmap(E.gradient)(lin)
    band, U = jax.vmap(E.gn_band)(lin), lin.J_ergodic
    tm(
        "gradient, GN band",
        lambda l: (jax.vmap(E.gradient)(l), jax.vmap(E.gn_band)(l)),
        lin,
    )
    Xc, gc = _pairs.to_components(X), _pairs.to_components(g)
    tm(
        "kernel terms, all j",
        lambda Xc, gc: jax.lax.map(
            lambda j: _stein._directions(prm, Xc, gc, j, 1.0), jnp.arange(a.n), batch_size=4
        ),
        Xc,
        gc,
    )
    tm(
        "Stein directions incl. N solves",
        lambda X, g, b, U: _stein.stein_directions(prm, X, g, b, U),
        X,
        g,
        band,
        U,
    )
    st = jax.jit(_stein.stein_init)(problem, prm, X)
    tm("one Stein step (all of it)", lambda s: _stein._stein_phase(problem, s, prm), st)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
