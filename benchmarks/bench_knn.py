"""Grid-kNN selection: `lax.top_k` against exact pure-XLA alternatives, and exactness vs cKDTree.

    TSVEC_DATA_DIR=/work/shared/benchmark_scenes TSVEC_MESH_DIR=/work/shared/meshes \
    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_knn.py [--scene bunny] [--repeats 7]

Queries: the waypoints of N = 16 and N = 100 initial trajectories (T = 200, the optimisers' first
linearisation: 3 200 and 20 000 queries) and surface queries (cloud points + N(0, 0.002) jitter +
an offset along ±normal). Every variant is jitted alone; they run interleaved, one call each per
round, and the median over rounds is printed as wall and CPU (`time.process_time`, both cores)
milliseconds, with the load average. Variants (all but `knn` are measured here only):

* ``knn``: `tsvec_core._neighbors.knn` as shipped (per-coordinate gathers, `lax.top_k`);
* ``d2 only``: the candidate gather and squared distances, the floor under any selection;
* ``top_k k=…``: `lax.top_k` on the same distances for smaller k (its cost grows ~linearly in k);
* ``threshold``: the exact K-th smallest distance per query by bisection on the float bits with
  an early exit (a count of ``d2 <= mid`` per round), chunked so the data stays in cache;
* ``threshold+compact``: the threshold plus a stable compaction of the selected candidates
  (prefix counts + a binary search per output slot) into (Q, K) indices: the same K-sets as
  `lax.top_k`, ties included (checked below), in candidate order.

Also printed: how often each variant's sets equal `knn`'s, and `knn`'s identical-set rate vs
scipy's cKDTree.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

CHUNK = 400  # queries per chunk of the pure-XLA variants (fastest of 250 … 4000 measured)


def _candidates(grid, pts, q):
    """(Q, C) candidate indices and squared distances, as `knn` computes them."""
    import jax.numpy as jnp

    ijk = jnp.floor((q - grid.origin) / grid.cell_size)
    ijk = jnp.clip(ijk.astype(jnp.int32), 0, grid.dims - 1)
    flat = (ijk[:, 0] * grid.dims[1] + ijk[:, 1]) * grid.dims[2] + ijk[:, 2]
    cand = grid.table[grid.cell_row[flat]]
    d2 = (
        (pts[:, 0][cand] - q[:, 0:1]) ** 2
        + (pts[:, 1][cand] - q[:, 1:2]) ** 2
        + (pts[:, 2][cand] - q[:, 2:3]) ** 2
    )
    return cand, d2


def _kth_bits(bt, k: int):
    """Exact K-th smallest of each column of bt (C, Q) int32 (non-negative float bits).

    Bisection on [lo, hi] with ``#{b < lo} < k <= #{b <= hi}``; stops per query when a count hits
    k exactly (any threshold in the gap selects the K-set) or the bracket closes (a tie at the
    K-th value). Rows are unrolled so XLA:CPU fuses each round into one loop over Q (a reduce over
    axis 0 is 3x slower here).
    """
    import jax
    import jax.numpy as jnp

    C, Q = bt.shape
    rows = [bt[i] for i in range(C)]
    hi = rows[0]
    for r in rows[1:k]:
        hi = jnp.maximum(hi, r)  # max of any k values >= the k-th smallest
    lo = rows[k - 1]
    for r in rows[k:]:
        lo = jnp.minimum(lo, r)  # min of any C-k+1 values <= the k-th smallest

    def body(s):
        lo, hi, t, done = s
        mid = lo + (hi - lo) // 2
        cnt = jnp.zeros(Q, jnp.int32)
        for r in rows:
            cnt = cnt + (r <= mid).astype(jnp.int32)
        ge = cnt >= k
        nlo, nhi = jnp.where(ge, lo, mid + 1), jnp.where(ge, mid, hi)
        nt = jnp.where(cnt == k, mid, nhi)
        return (
            jnp.where(done, lo, nlo),
            jnp.where(done, hi, nhi),
            jnp.where(done, t, nt),
            done | (cnt == k) | (nlo >= nhi),
        )

    return jax.lax.while_loop(lambda s: ~jnp.all(s[3]), body, (lo, hi, hi, lo >= hi))[2]


def _compact(bt, t, k: int):
    """(k, Q) positions of the k-set given the threshold: ``b < t`` plus the lowest-index ties."""
    import jax.numpy as jnp

    C, Q = bt.shape
    lt, eq = bt < t[None], bt == t[None]
    need = k - jnp.sum(lt.astype(jnp.int32), axis=0)
    packed = lt.astype(jnp.int32) + (eq.astype(jnp.int32) << 16)  # two prefix counts in one
    acc, inc = jnp.zeros(Q, jnp.int32), []
    for j in range(C):
        acc = acc + packed[j]
        inc.append(acc)
    inc = jnp.stack(inc)
    n_sel = (inc & 0xFFFF) + jnp.minimum(inc >> 16, need[None])  # selected among 0..j
    target = jnp.arange(1, k + 1, dtype=jnp.int32)[:, None]
    lo, hi = jnp.zeros((k, Q), jnp.int32), jnp.full((k, Q), C - 1, jnp.int32)
    for _ in range(int(C - 1).bit_length()):
        mid = (lo + hi) // 2
        ge = jnp.take_along_axis(n_sel, mid, axis=0) >= target
        hi, lo = jnp.where(ge, mid, hi), jnp.where(ge, lo, mid + 1)
    return lo


def _chunked(one, q):
    import jax

    n = q.shape[0] // CHUNK
    assert n * CHUNK == q.shape[0]
    out = jax.lax.map(one, q.reshape(n, CHUNK, 3))
    return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), out)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", default="bunny")
    ap.add_argument("--repeats", type=int, default=7)
    a = ap.parse_args()

    import jax
    import jax.numpy as jnp
    import numpy as np
    from scipy.spatial import cKDTree

    from app.scenes import resolve_scene
    from tsvec_core._neighbors import knn
    from tsvec_core._problem import farthest_roi_pair, initial_trajectories

    scene = resolve_scene(a.scene)
    grid, pts = scene.grid, np.asarray(scene.points, np.float32)
    P, K = jnp.asarray(pts), grid.k
    ends = farthest_roi_pair(pts, np.asarray(scene.roi))
    print(
        f"{a.scene}: P = {len(pts)}, K = {K}, C = {grid.n_candidates}, "
        f"load {os.getloadavg()[0]:.1f} (2-core machine)"
    )

    def threshold(q):
        def one(qc):
            _, d2 = _candidates(grid, P, qc)
            return _kth_bits(jax.lax.bitcast_convert_type(d2, jnp.int32).T, K)

        return _chunked(one, q)

    def threshold_compact(q):
        def one(qc):
            cand, d2 = _candidates(grid, P, qc)
            bt = jax.lax.bitcast_convert_type(d2, jnp.int32).T
            pos = _compact(bt, _kth_bits(bt, K), K).T
            return jnp.take_along_axis(cand, pos, axis=1), jnp.take_along_axis(d2, pos, axis=1)

        return _chunked(one, q)

    def top_k(k):
        return lambda q: jax.lax.top_k(-_candidates(grid, P, q)[1], k)

    variants = {
        "knn (top_k)": lambda q: knn(grid, P, q),
        "d2 only": lambda q: _candidates(grid, P, q)[1],
        **{f"top_k k={k}": top_k(k) for k in (1, 15, 30)},
        "threshold": threshold,
        "threshold+compact": threshold_compact,
    }
    fns = {n: jax.jit(f) for n, f in variants.items()}

    for n in (16, 100):
        X = initial_trajectories(ends, 200, n, noise_std=0.005)
        q = jnp.asarray(np.asarray(X[..., 4:7]).reshape(-1, 3), jnp.float32)
        outs = {name: jax.block_until_ready(f(q)) for name, f in fns.items()}
        wall = {name: [] for name in fns}
        cpu = {name: [] for name in fns}
        for _ in range(a.repeats):
            for name, f in fns.items():
                t, c = time.perf_counter(), time.process_time()
                jax.block_until_ready(f(q))
                wall[name].append(time.perf_counter() - t)
                cpu[name].append(time.process_time() - c)
        ref = np.sort(np.asarray(outs["knn (top_k)"][0]), axis=1)
        same = np.mean(np.all(np.sort(np.asarray(outs["threshold+compact"][0]), 1) == ref, 1))
        print(f"N = {n}: {q.shape[0]} queries, load {os.getloadavg()[0]:.1f}")
        for name in fns:
            print(
                f"  {name:20s} wall {np.median(wall[name]) * 1e3:7.1f} ms   "
                f"cpu {np.median(cpu[name]) * 1e3:7.1f} ms"
            )
        print(f"  threshold+compact sets == knn's: {same * 100:.2f} %")
        _, tree_idx = cKDTree(pts).query(np.asarray(q), k=K)
        exact = np.mean(np.all(ref == np.sort(tree_idx, 1), 1))
        print(f"  knn sets == cKDTree's: {exact * 100:.2f} % (trajectory waypoints)")

    rng = np.random.default_rng(0)
    nrm = np.asarray(scene.normals)
    tree = cKDTree(pts)
    f = fns["knn (top_k)"]
    for off in (0.0, 0.01, 0.02, 0.05):
        i = rng.integers(0, len(pts), 4000)
        sign = rng.choice([-1.0, 1.0], (4000, 1))
        q = pts[i] + 0.002 * rng.normal(size=(4000, 3)) + off * sign * nrm[i]
        idx = np.sort(np.asarray(f(jnp.asarray(q, jnp.float32))[0]), 1)
        ref = np.sort(tree.query(q, k=K)[1], 1)
        rate = np.mean(np.all(idx == ref, 1)) * 100
        print(f"  knn sets == cKDTree's: {rate:.2f} % (surface queries, offset {off})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
