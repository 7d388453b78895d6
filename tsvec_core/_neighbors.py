"""Fast, jittable k-nearest-neighbour queries against a fixed point cloud.

The planner asks for the k nearest cloud points of every waypoint position, N·T ≈ 20000 queries
per iteration. A tree search is not jittable and ``lax.approx_min_k`` over all P points is far
too slow on a CPU, so we precompute a **voxel grid of candidate lists** on the fixed cloud:

* a regular grid of cubic cells of side ``h_c`` covers the cloud's bounding box, grown by
  ``margin`` (times the longest side) on every side; queries outside it are clamped to the
  border cell;
* every cell maps (``cell_row``) to one row of ``table``: the ``C`` cloud points nearest to a
  reference point. Cells within ``near_factor · r_k`` of the cloud (``r_k`` = median k-NN radius)
  get their own row, built from the C nearest points to the cell centre. Far cells, which only
  matter for queries well off the surface, share the row of a coarse super-cell
  (``coarse_factor``³ fine cells), which keeps the memory small;
* a query gathers its row's C candidates, computes the squared distances and keeps the k
  smallest with ``lax.top_k``. Static shapes throughout: jit/vmap friendly.

Why it is (almost always) exact near the surface: a query ``q`` in a cell with centre ``c`` has
``|q - c| ≤ δ = h_c·√3/2``; its k nearest points lie within ``r_k(q)`` of ``q``, hence within
``r_k(q) + δ`` of ``c``. The C nearest points to ``c`` contain every point within ``R_C(c)`` of
``c``; on a surface of locally uniform density ``R_C ≈ r_k·√(C/k)``. With ``C = 2.5k`` and
``h_c = 0.5 r_k`` we get ``R_C ≈ 1.58 r_k ≥ r_k + 0.43 r_k``. The measured exact-match rate is in
docs/scene.md. Far-away queries can get a slightly wrong neighbour set (the candidates of a
coarse super-cell), which is harmless there.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import jax_dataclasses as jdc
import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from ._basis_ops import select_smallest
from ._errors import TsvecInputError


@jdc.pytree_dataclass
class NeighborGrid:
    """Voxel grid of candidate neighbour lists over a fixed cloud (see the module docstring).

    Attributes:
        origin: (3,) lower corner of the grid.
        cell_size: () side of a cubic cell.
        dims: (3,) int32 number of cells along x, y, z.
        cell_row: (n_cells,) int32, row of ``table`` for each cell (flat index
            ``(i·dims[1] + j)·dims[2] + l``).
        table: (n_rows, C) int32 candidate point indices of each row.
        k: static number of neighbours returned by :func:`knn` by default.
    """

    origin: jax.Array
    cell_size: jax.Array
    dims: jax.Array
    cell_row: jax.Array
    table: jax.Array
    k: jdc.Static[int]

    @property
    def n_candidates(self) -> int:
        return int(self.table.shape[1])

    @property
    def nbytes(self) -> int:
        return int(self.cell_row.size * 4 + self.table.size * 4)

    def to_numpy(self) -> dict[str, np.ndarray]:
        """Arrays for the on-disk cache (``np.savez``)."""
        return {
            "grid_origin": np.asarray(self.origin),
            "grid_cell_size": np.asarray(self.cell_size),
            "grid_dims": np.asarray(self.dims),
            "grid_cell_row": np.asarray(self.cell_row),
            "grid_table": np.asarray(self.table),
            "grid_k": np.asarray(self.k),
        }

    @staticmethod
    def from_numpy(d: dict[str, np.ndarray]) -> NeighborGrid:
        dims = np.asarray(d["grid_dims"], dtype=np.int32)
        cell_row = np.asarray(d["grid_cell_row"], dtype=np.int32)
        table = np.asarray(d["grid_table"], dtype=np.int32)
        if dims.shape != (3,) or cell_row.shape != (int(np.prod(dims)),) or table.ndim != 2:
            raise ValueError("inconsistent neighbour-grid arrays")
        if cell_row.min() < 0 or cell_row.max() >= len(table):
            raise ValueError("neighbour-grid rows out of range")
        return NeighborGrid(
            origin=jnp.asarray(d["grid_origin"], dtype=jnp.float32),
            cell_size=jnp.asarray(d["grid_cell_size"], dtype=jnp.float32),
            dims=jnp.asarray(dims),
            cell_row=jnp.asarray(cell_row),
            table=jnp.asarray(table),
            k=int(d["grid_k"]),
        )


def build_neighbor_grid(
    points: np.ndarray,
    k: int,
    *,
    candidates: int | None = None,
    margin: float = 0.15,
    max_cells: int = 2_000_000,
    cell_factor: float = 0.5,
    near_factor: float = 2.0,
    coarse_factor: int = 4,
) -> NeighborGrid:
    """Precompute the candidate grid for ``points``.

    Args:
        points: (P, 3) the fixed cloud (object frame).
        k: neighbours per query (``knn`` default).
        candidates: C, candidates per cell; default ``ceil(2.5·k)`` (capped at P).
        margin: grid extension beyond the bounding box, as a fraction of its longest side.
        max_cells: upper bound on the number of fine cells (the cell size grows to respect it).
        cell_factor: cell side as a fraction of the median k-NN radius.
        near_factor: cells whose centre is within ``near_factor·r_k`` of a cloud point get
            their own candidate row; others share a coarse super-cell's row.
        coarse_factor: super-cell side in fine cells.

    Returns:
        NeighborGrid (jax arrays).
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise TsvecInputError(f"build_neighbor_grid: points must be (P, 3), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise TsvecInputError("build_neighbor_grid: points contain NaN or inf")
    P = len(pts)
    if not (1 <= k <= P):
        raise TsvecInputError(f"build_neighbor_grid: k={k} must be in [1, P={P}]")
    C = min(P, int(math.ceil(2.5 * k)) if candidates is None else int(candidates))
    if C < k:
        raise TsvecInputError(f"build_neighbor_grid: candidates={C} must be >= k={k}")
    if margin < 0 or max_cells < 1 or cell_factor <= 0 or near_factor < 0 or coarse_factor < 1:
        raise TsvecInputError("build_neighbor_grid: margin/max_cells/factors out of range")

    tree = cKDTree(pts)
    dk, _ = tree.query(pts, k=min(k + 1, P))
    dk = np.atleast_2d(dk.T).T if dk.ndim == 1 else dk
    r_k = float(np.median(dk[:, -1]))
    lo, hi = pts.min(0), pts.max(0)
    longest = float(max((hi - lo).max(), 1e-12))
    r_k = max(r_k, 1e-6 * longest)
    origin = lo - margin * longest
    size = (hi - lo) + 2 * margin * longest
    size = np.maximum(size, 1e-6 * longest)
    cell = cell_factor * r_k
    while np.prod(np.ceil(size / cell)) > max_cells:
        cell *= 1.05
    dims = np.maximum(np.ceil(size / cell).astype(np.int64), 1)
    n_cells = int(np.prod(dims))

    # Near cells: rasterise the cloud, dilate by the near radius (in cells).
    occ = np.zeros(dims, dtype=bool)
    ijk = np.clip(np.floor((pts - origin) / cell).astype(np.int64), 0, dims - 1)
    occ[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    rad = int(math.ceil(near_factor * r_k / cell))
    if rad > 0:
        g = np.arange(-rad, rad + 1)
        ball = (g[:, None, None] ** 2 + g[None, :, None] ** 2 + g[None, None, :] ** 2) <= (
            rad + 0.5
        ) ** 2
        near = ndimage.binary_dilation(occ, structure=ball)
    else:
        near = occ
    near_flat = np.flatnonzero(near.reshape(-1))
    cell_row = np.empty(n_cells, dtype=np.int64)
    cell_row[near_flat] = np.arange(len(near_flat))
    near_ijk = np.stack(np.unravel_index(near_flat, dims), axis=1)
    centres = origin + (near_ijk + 0.5) * cell
    _, idx_near = tree.query(centres, k=C)
    idx_near = idx_near.reshape(len(near_flat), C)

    # Far cells share the row of their coarse super-cell (candidates nearest its centre).
    far_flat = np.flatnonzero(~near.reshape(-1))
    tables = [idx_near]
    if len(far_flat):
        far_ijk = np.stack(np.unravel_index(far_flat, dims), axis=1) // coarse_factor
        cdims = (dims + coarse_factor - 1) // coarse_factor
        cflat = np.ravel_multi_index(far_ijk.T, cdims)
        ucoarse, inv = np.unique(cflat, return_inverse=True)
        cijk = np.stack(np.unravel_index(ucoarse, cdims), axis=1)
        ccentres = origin + np.minimum((cijk + 0.5) * coarse_factor, dims) * cell
        _, idx_far = tree.query(ccentres, k=C)
        tables.append(idx_far.reshape(len(ucoarse), C))
        cell_row[far_flat] = len(near_flat) + inv.reshape(-1)
    table = np.concatenate(tables, axis=0).astype(np.int32)
    return NeighborGrid(
        origin=jnp.asarray(origin, dtype=jnp.float32),
        cell_size=jnp.asarray(cell, dtype=jnp.float32),
        dims=jnp.asarray(dims.astype(np.int32)),
        cell_row=jnp.asarray(cell_row.astype(np.int32)),
        table=jnp.asarray(table),
        k=int(k),
    )


def knn(
    grid: NeighborGrid, points: jax.Array, queries: jax.Array, k: int | None = None
) -> tuple[jax.Array, jax.Array]:
    """Approximate k nearest cloud points of each query (pure jax; jit/vmap friendly).

    Args:
        grid: built on ``points`` by :func:`build_neighbor_grid`.
        points: (P, 3) the same cloud.
        queries: (..., 3).
        k: static neighbour count, ``<= grid.n_candidates``; default ``grid.k``.

    Returns:
        idx: (..., k) int32 indices into ``points``, nearest first.
        d2: (..., k) squared distances, ascending.
    """
    k = grid.k if k is None else int(k)
    if k > grid.table.shape[1]:
        raise TsvecInputError(f"knn: k={k} exceeds the grid's {grid.table.shape[1]} candidates")
    q = jnp.asarray(queries)
    batch = q.shape[:-1]
    q = q.reshape(-1, 3)
    pts = jnp.asarray(points, dtype=q.dtype)
    ijk = jnp.floor((q - grid.origin.astype(q.dtype)) / grid.cell_size.astype(q.dtype))
    ijk = jnp.clip(ijk.astype(jnp.int32), 0, grid.dims - 1)
    flat = (ijk[:, 0] * grid.dims[1] + ijk[:, 1]) * grid.dims[2] + ijk[:, 2]
    cand = grid.table[grid.cell_row[flat]]  # (N, C)
    # Gather per coordinate (structure of arrays): ~10x faster on XLA:CPU than pts[cand].
    d2 = (
        (pts[:, 0][cand] - q[:, 0:1]) ** 2
        + (pts[:, 1][cand] - q[:, 1:2]) ** 2
        + (pts[:, 2][cand] - q[:, 2:3]) ** 2
    )
    # Exact selection among the candidates. lax.top_k dominates the cost on CPU, ~linearly in k
    # (it sorts its k outputs); the exact pure-XLA alternatives we timed (bit-bisection threshold
    # + compaction, sorts) are slower: benchmarks/bench_knn.py, docs/scene.md. Cheap on a GPU.
    pos, d2k = select_smallest(d2, k)
    idx = jnp.take_along_axis(cand, pos, axis=1)
    return idx.reshape(*batch, k), d2k.reshape(*batch, k)
