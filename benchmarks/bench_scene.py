"""Scene-preparation benchmark: cold/cached preparation time and grid-kNN speed/exactness.

Run:  OPENBLAS_NUM_THREADS=1 python benchmarks/bench_scene.py [--scenes bunny torus]
      OPENBLAS_NUM_THREADS=1 python benchmarks/bench_scene.py --phases builtin:torus [--eig-slice 0]
          [--sdf-steps 600] [--grid-band 0]
Prints one line per measurement. Uses a fresh temporary cache dir (cold = empty cache).
``--phases SPEC``: one cold preparation of a scene spec (as ``tsvec plan --scene``) including its
SDF and SDF grid, each phase's wall and CPU seconds and the load average; the options switch the
preparation's approximations off (docs/scene.md).
"""

from __future__ import annotations

import argparse
import os
import resource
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


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def bench_phases(spec: str, eig_slice: int | None, sdf_steps: int | None, band: float | None):
    """Cold preparation of ``spec`` phase by phase (wall and CPU seconds of this process)."""
    import tsvec_core._scene as core_scene
    from app.scenes import resolve_scene, scene_sdf
    from tsvec_core import SdfConfig
    from tsvec_core._sdf_grid import DEFAULT_BAND, sdf_grid

    times: dict[str, list[float]] = {}

    def timed(name, fn):
        def run(*a, **k):
            t, c = time.perf_counter(), _cpu()
            out = fn(*a, **k)
            row = times.setdefault(name, [0.0, 0.0])
            row[0] += time.perf_counter() - t
            row[1] += _cpu() - c
            return out

        return run

    for name in ("laplacian_and_mass", "eigenbasis", "mean_knn_spacing", "build_neighbor_grid"):
        setattr(core_scene, name, timed(name, getattr(core_scene, name)))
    cfg = SceneConfig() if eig_slice is None else SceneConfig(eig_slice=eig_slice)
    sdf_cfg = SdfConfig() if sdf_steps is None else SdfConfig(steps=sdf_steps)
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as cache:
        t0, c0 = time.perf_counter(), _cpu()
        scene = timed("scene (all)", resolve_scene)(spec, config=cfg, cache_dir=cache)
        sdf, rep = timed("sdf training", scene_sdf)(scene, sdf_cfg, cache)
        grid = timed("sdf grid", sdf_grid)(
            sdf, cache_dir=cache, band=DEFAULT_BAND if band is None else band
        )
        jax.block_until_ready(grid.coeffs)
        wall, cpu = time.perf_counter() - t0, _cpu() - c0
    for name, (w, c) in times.items():
        print(f"{spec}: {name:20s} wall {w:6.2f} s  cpu {c:6.2f} s")
    print(
        f"{spec}: total wall {wall:.2f} s, cpu {cpu:.2f} s; P={scene.n_points} S={scene.n_eig}"
        f" eig_slice={cfg.eig_slice} sdf steps={sdf_cfg.steps} (|f| {rep.mean_abs_surface:.2e},"
        f" {rep.mean_normal_angle_deg:.2f} deg) grid band={DEFAULT_BAND if band is None else band};"
        f" load {load0:.1f} -> {os.getloadavg()[0]:.1f}"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", nargs="+", default=["bunny", "torus"])
    ap.add_argument("--phases", metavar="SPEC", help="time one cold preparation phase by phase")
    ap.add_argument("--eig-slice", type=int, help="SceneConfig.eig_slice (0 = one ARPACK call)")
    ap.add_argument("--sdf-steps", type=int, help="SdfConfig.steps")
    ap.add_argument("--grid-band", type=float, help="sdf_grid band (0 = every node exactly)")
    args = ap.parse_args()
    if args.phases:
        bench_phases(args.phases, args.eig_slice, args.sdf_steps, args.grid_band)
        return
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
