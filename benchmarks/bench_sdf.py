"""Neural SDF benchmark: training time and fit quality per scene.

Usage (from the repo root)::

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_sdf.py [--steps N] [--width W] [--batch B]
        [--scenes bunny_closed,torus,spot,hand_points] [--repeat R]

Scenes: the meshes ``bunny_closed``, ``torus`` and ``spot`` from ``../shared/meshes`` (trained on
mesh samples; the report is on 10k separate area-uniform surface samples with face normals),
and ``hand_points``: the points + normals of
``../shared/benchmark_scenes/hand/hand_colored.ply`` only (no mesh; 10%, at most 2000 points,
held out). Every mesh/cloud is first mapped into the object frame (offset = bbox min, scale =
longest side). The cache is a fresh temporary folder, so every run trains; the cached reload
time is printed too. ``time`` is the wall time of ``train_sdf`` (sampling, jit compile, training,
report); ``ms/step`` is measured separately on the compiled 100-step chunk (min over 5 runs,
which filters out other processes' load on a shared machine).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.scenes import benchmark_data_dir, mesh_data_dir  # noqa: E402
from tsvec_core._sdf import SdfConfig, train_sdf  # noqa: E402

# The benchmark data where the app finds it ($TSVEC_DATA_DIR / $TSVEC_MESH_DIR, ../shared, ...).
MESH_DIR = mesh_data_dir() or Path("meshes")
DATA_DIR = benchmark_data_dir() or Path("benchmark_scenes")


def _normalise(p: np.ndarray, lo: np.ndarray, scale: float) -> np.ndarray:
    return ((p - lo) / scale).astype(np.float32)


def load_mesh_scene(name: str) -> tuple[np.ndarray, np.ndarray, trimesh.Trimesh]:
    m = trimesh.load(MESH_DIR / f"{name}.obj", force="mesh")
    lo, hi = m.bounds
    m.apply_translation(-lo)
    m.apply_scale(1.0 / float(np.max(hi - lo)))
    pts, fi = trimesh.sample.sample_surface(m, 10000, seed=12345)
    return np.asarray(pts, np.float32), np.asarray(m.face_normals[fi], np.float32), m


def load_points_scene(rel: str) -> tuple[np.ndarray, np.ndarray]:
    from tsvec_core._io import load_colored_ply

    cloud = load_colored_ply(DATA_DIR / rel)
    if cloud.normals is None:
        raise SystemExit(f"{rel} has no normals")
    p = np.asarray(cloud.points, np.float64)
    lo, hi = p.min(0), p.max(0)
    return _normalise(p, lo, float(np.max(hi - lo))), np.asarray(cloud.normals, np.float32)


def step_ms(cfg: SdfConfig, pts: np.ndarray, nrm: np.ndarray) -> float:
    """Min wall time per training step of the compiled chunk (ms)."""
    import jax
    import jax.numpy as jnp
    import optax

    from tsvec_core._sdf import _init_model, _make_train_chunk

    c = dataclasses.replace(cfg, chunk=100, steps=10**9)
    opt = optax.adam(c.lr)
    model = _init_model(0, c.width, c.depth)
    st = jax.jit(opt.init)(model)
    run = _make_train_chunk(c, opt, False)
    data = (jnp.asarray(pts), jnp.asarray(nrm), jnp.zeros((1, 3)), jnp.ones((1,)))
    key = jax.random.PRNGKey(0)
    jax.block_until_ready(run(model, st, np.int32(0), key, data))
    best = np.inf
    for _ in range(5):
        t = time.perf_counter()
        jax.block_until_ready(run(model, st, np.int32(0), key, data))
        best = min(best, (time.perf_counter() - t) / c.chunk * 1e3)
    return float(best)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    d = SdfConfig()
    ap.add_argument("--steps", type=int, default=d.steps)
    ap.add_argument("--width", type=int, default=d.width)
    ap.add_argument("--batch", type=int, default=d.batch)
    ap.add_argument("--lr", type=float, default=d.lr)
    ap.add_argument("--scenes", default="bunny_closed,torus,spot,hand_points")
    args = ap.parse_args()
    cfg = dataclasses.replace(d, steps=args.steps, width=args.width, batch=args.batch, lr=args.lr)
    print(f"config: {cfg}")
    print(f"cpu cores: {os.cpu_count()}  load avg at start: {os.getloadavg()[0]:.2f}")
    hdr = f"{'scene':<14}{'source':<8}{'train s':>9}{'reload s':>10}{'mean|f|':>10}{'angle°':>9}"
    print(hdr)
    print("-" * len(hdr))
    for name in args.scenes.split(","):
        if name == "hand_points":
            pts, nrm = load_points_scene("hand/hand_colored.ply")
            mesh = None
        else:
            pts, nrm, mesh = load_mesh_scene(name)
        with tempfile.TemporaryDirectory() as cache:
            t0 = time.perf_counter()
            _, rep = train_sdf(pts, nrm, cfg, cache_dir=cache, mesh=mesh)
            t1 = time.perf_counter()
            _, rep2 = train_sdf(pts, nrm, cfg, cache_dir=cache, mesh=mesh)
            t2 = time.perf_counter()
            assert rep2.cached
        print(
            f"{name:<14}{rep.source:<8}{t1 - t0:>9.1f}{t2 - t1:>10.2f}"
            f"{rep.mean_abs_surface:>10.5f}{rep.mean_normal_angle_deg:>9.2f}",
            flush=True,
        )
    ms = step_ms(cfg, pts, nrm)
    print(f"compiled step: {ms:.2f} ms/step (min of 5) -> {ms * cfg.steps / 1e3:.1f} s of steps")
    print(f"load avg at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
