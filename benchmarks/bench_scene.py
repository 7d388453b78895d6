"""Scene-preparation benchmark: cold/cached preparation time and grid-kNN speed/exactness.

Run:  OPENBLAS_NUM_THREADS=1 python benchmarks/bench_scene.py [--scenes bunny torus]
Prints one line per measurement. Uses a fresh temporary cache dir (cold = empty cache).
"""

from __future__ import annotations

import argparse
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree

from app.scenes import benchmark_data_dir, mesh_data_dir
from tsvec_core._neighbors import knn
from tsvec_core._scene import SceneConfig, load_benchmark_scene

# The benchmark data where the app finds it ($TSVEC_DATA_DIR, ../shared beside the checkout, ...).
DATA = {"data_dir": benchmark_data_dir(), "mesh_dir": mesh_data_dir()}


def bench_knn(scene, n_queries: int = 20000, repeats: int = 10) -> None:
    pts = np.asarray(scene.points)
    P = jnp.asarray(pts, jnp.float32)
    k = scene.grid.k
    f = jax.jit(lambda q: knn(scene.grid, P, q))
    rng = np.random.default_rng(0)
    i = rng.integers(0, len(pts), n_queries)
    q = jnp.asarray(pts[i] + 0.002 * rng.normal(size=(n_queries, 3)), jnp.float32)
    jax.block_until_ready(f(q))
    t = time.perf_counter()
    for _ in range(repeats):
        jax.block_until_ready(f(q))
    ms = (time.perf_counter() - t) / repeats * 1e3
    print(
        f"{scene.name}: knn k={k} C={scene.grid.n_candidates} {n_queries} queries: {ms:.1f} ms/call"
        f"  grid {np.asarray(scene.grid.dims).tolist()} cells, {scene.grid.table.shape[0]} rows,"
        f" {scene.grid.nbytes / 1e6:.1f} MB"
    )
    tree = cKDTree(pts)
    n = scene.normals
    for off in (0.0, 0.01, 0.02, 0.05, 0.1):
        j = rng.integers(0, len(pts), 5000)
        qq = (
            pts[j]
            + 0.002 * rng.normal(size=(5000, 3))
            + off * n[j] * rng.choice([-1, 1], (5000, 1))
        )
        idx = np.asarray(f(jnp.asarray(qq, jnp.float32))[0])
        _, ref = tree.query(qq, k=k)
        same = np.array([set(a) == set(b) for a, b in zip(idx, ref, strict=True)])
        missed = np.array([len(set(b) - set(a)) for a, b in zip(idx, ref, strict=True)])
        print(
            f"{scene.name}: offset {off:.2f}: identical sets {100 * same.mean():.2f} %,"
            f" mean missed {missed.mean():.3f}, max missed {missed.max()} of {k}"
        )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", nargs="+", default=["bunny", "torus"])
    args = ap.parse_args()
    cfg = SceneConfig()
    with tempfile.TemporaryDirectory() as cache:
        for name in args.scenes:
            t = time.perf_counter()
            s = load_benchmark_scene(name, config=cfg, **DATA, cache_dir=cache)
            cold = time.perf_counter() - t
            t = time.perf_counter()
            s2 = load_benchmark_scene(name, config=cfg, **DATA, cache_dir=cache)
            warm = time.perf_counter() - t
            assert not s.cache_hit and s2.cache_hit
            t = time.perf_counter()
            s.with_roi(np.clip(s.roi + (s.points[:, 0] < 0.2), 0, 1))
            wr = (time.perf_counter() - t) * 1e3
            print(
                f"{name}: P={s.n_points} S={s.n_eig} cold {cold:.1f} s, cached {warm:.2f} s,"
                f" with_roi {wr:.1f} ms, h={s.spacing_h:.4f} dt={s.heat_dt:.4f}"
                f" normals={s.normals_source}"
            )
            bench_knn(s)


if __name__ == "__main__":
    main()
