"""Block-banded + low-rank solves against dense linear algebra."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tsvec_core import _linalg


def _random_band(T, seed):
    """SPD block band: Jᵀ J of a random 'second-difference-like' Jacobian plus a diagonal."""
    rng = np.random.default_rng(seed)
    J = np.zeros(((T - 2) * 6, T * 6))
    for s in range(T - 2):
        J[6 * s : 6 * s + 6, 6 * s : 6 * s + 18] = rng.normal(size=(6, 18))
    A = J.T @ J + 0.1 * np.eye(6 * T)
    band = np.zeros((T, 3, 6, 6))
    for t in range(T):
        for k in range(3):
            if t + k < T:
                band[t, k] = A[6 * t : 6 * t + 6, 6 * (t + k) : 6 * (t + k) + 6]
    return jnp.asarray(band, jnp.float32), A


@pytest.mark.parametrize("T", [7, 12])
def test_band_roundtrip_and_matvec(T):
    band, A = _random_band(T, 0)
    np.testing.assert_allclose(_linalg.band_to_dense(band), A, rtol=1e-5, atol=1e-5)
    x = np.random.default_rng(1).normal(size=(T, 6)).astype(np.float32)
    np.testing.assert_allclose(
        _linalg.band_matvec(band, jnp.asarray(x)).reshape(-1),
        A @ x.reshape(-1),
        rtol=1e-4,
        atol=1e-3,
    )


@pytest.mark.parametrize("T,r", [(7, 5), (12, 30), (40, 64)])
def test_structured_solve_equals_dense(T, r):
    band, A = _random_band(T, T)
    rng = np.random.default_rng(T + r)
    U = rng.normal(size=(T, 6, r)).astype(np.float32)  # r columns of length 6T
    b = rng.normal(size=(T, 6)).astype(np.float32)
    Ud = U.reshape(-1, r).astype(np.float64)
    x_dense = np.linalg.solve(A + Ud @ Ud.T, b.reshape(-1).astype(np.float64))
    x = jax.jit(_linalg.solve_banded_lowrank)(band, jnp.asarray(U), jnp.asarray(b))
    rel = np.linalg.norm(np.asarray(x).reshape(-1) - x_dense) / np.linalg.norm(x_dense)
    assert rel < 2e-3, rel
    # Without the low-rank part it is the band solve.
    fac = _linalg.band_cholesky(band)
    x0 = _linalg.band_solve(fac, jnp.asarray(b))
    rel0 = np.linalg.norm(np.asarray(x0).reshape(-1) - np.linalg.solve(A, b.reshape(-1)))
    assert rel0 / np.linalg.norm(np.linalg.solve(A, b.reshape(-1))) < 2e-3
