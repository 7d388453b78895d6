"""Grid kNN (tsvec_core._neighbors) against scipy's cKDTree."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from tsvec_core._errors import TsvecInputError
from tsvec_core._neighbors import NeighborGrid, build_neighbor_grid, knn


@pytest.fixture(scope="module")
def cloud() -> tuple[np.ndarray, np.ndarray]:
    """A bumpy closed surface in [0,1]^3 (object-frame-like), with normals."""
    m = trimesh.creation.icosphere(subdivisions=4)
    v = m.vertices
    r = 1.0 + 0.2 * np.sin(3 * v[:, 0]) * np.cos(2 * v[:, 1])
    m = trimesh.Trimesh(v * r[:, None], m.faces)
    pts, fi = trimesh.sample.sample_surface(m, 6000, seed=3)
    pts = np.asarray(pts)
    lo = pts.min(0)
    s = (pts.max(0) - lo).max()
    return (pts - lo) / s, np.asarray(m.face_normals[fi])


def _exact_rate(idx: np.ndarray, ref: np.ndarray) -> float:
    return float(np.mean([set(a) == set(b) for a, b in zip(idx, ref, strict=True)]))


def test_knn_matches_ckdtree_near_surface(cloud) -> None:
    pts, nrm = cloud
    k = 30
    grid = build_neighbor_grid(pts, k)
    tree = cKDTree(pts)
    rng = np.random.default_rng(0)
    f = jax.jit(lambda q: knn(grid, jnp.asarray(pts, jnp.float32), q))
    for off in (0.0, 0.01, 0.03):
        i = rng.integers(0, len(pts), 3000)
        q = (
            pts[i]
            + 0.003 * rng.normal(size=(3000, 3))
            + off * nrm[i] * rng.choice([-1, 1], (3000, 1))
        )
        idx, d2 = f(jnp.asarray(q, jnp.float32))
        idx, d2 = np.asarray(idx), np.asarray(d2)
        _, ref = tree.query(q, k=k)
        # aim from the design: >= 99 % identical neighbour sets near the surface
        assert _exact_rate(idx, ref) >= 0.99, off
        # returned distances are the true ones, ascending
        true_d2 = np.sum((pts[idx] - q[:, None]) ** 2, -1)
        np.testing.assert_allclose(d2, true_d2, atol=1e-5)
        assert np.all(np.diff(d2, axis=1) >= -1e-7)


def test_knn_far_queries_are_valid(cloud) -> None:
    pts, _ = cloud
    grid = build_neighbor_grid(pts, 20)
    q = np.random.default_rng(1).uniform(-2.0, 3.0, size=(500, 3))  # also outside the grid
    idx, d2 = knn(grid, jnp.asarray(pts, jnp.float32), jnp.asarray(q, jnp.float32))
    idx = np.asarray(idx)
    assert idx.min() >= 0 and idx.max() < len(pts)
    assert np.all([len(set(r)) == 20 for r in idx])  # distinct points
    # approximate there, but the nearest found is never absurdly far from the true nearest
    dtrue, _ = cKDTree(pts).query(q, k=1)
    assert np.all(np.sqrt(np.asarray(d2)[:, 0]) <= dtrue + 0.5)


def test_knn_batch_shapes_vmap_and_k(cloud) -> None:
    pts, _ = cloud
    grid = build_neighbor_grid(pts, 16)
    P = jnp.asarray(pts, jnp.float32)
    q = jnp.asarray(pts[:60].reshape(3, 20, 3), jnp.float32)
    idx, d2 = knn(grid, P, q)
    assert idx.shape == (3, 20, 16) and d2.shape == (3, 20, 16) and idx.dtype == jnp.int32
    idx_v, _ = jax.vmap(lambda qq: knn(grid, P, qq))(q)
    np.testing.assert_array_equal(np.asarray(idx_v), np.asarray(idx))
    # a query at a cloud point finds itself first
    assert np.all(np.asarray(idx)[..., 0].reshape(-1) == np.arange(60))
    idx8, _ = jax.jit(knn, static_argnums=3)(grid, P, q, 8)
    np.testing.assert_array_equal(np.asarray(idx8), np.asarray(idx)[..., :8])
    with pytest.raises(TsvecInputError):
        knn(grid, P, q, grid.n_candidates + 1)


def test_grid_pytree_and_numpy_round_trip(cloud) -> None:
    pts, _ = cloud
    grid = build_neighbor_grid(pts, 10, candidates=30)
    assert grid.table.shape[1] == 30
    leaves = jax.tree_util.tree_leaves(grid)
    assert len(leaves) == 5  # k is static
    g2 = NeighborGrid.from_numpy(grid.to_numpy())
    assert g2.k == 10
    for a, b in zip(jax.tree_util.tree_leaves(g2), leaves, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # memory: the index is 4 bytes per cell plus 4*C per row
    assert grid.nbytes == 4 * grid.cell_row.size + 4 * grid.table.size


def test_build_neighbor_grid_bad_input() -> None:
    with pytest.raises(TsvecInputError):
        build_neighbor_grid(np.zeros((5, 2)), 2)
    with pytest.raises(TsvecInputError):
        build_neighbor_grid(np.random.rand(5, 3), 6)
    with pytest.raises(TsvecInputError):
        build_neighbor_grid(np.random.rand(50, 3), 10, candidates=5)
    bad = np.random.rand(50, 3)
    bad[0, 0] = np.inf
    with pytest.raises(TsvecInputError):
        build_neighbor_grid(bad, 5)
