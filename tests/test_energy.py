"""Residual blocks and their structured Jacobian against central finite differences on SE(3)."""

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest

from tsvec_core import _energy, _lie
from tsvec_core._problem import farthest_roi_pair, initial_trajectories
from tsvec_core._synthetic import sphere_problem

T = 12


@pytest.fixture(scope="module")
def problem():
    prob, _ = sphere_problem(n_points=800, n_modes=24, steps=T, knn_k=12)
    return prob


def _trajectory(kind: str, seed: int = 0) -> jnp.ndarray:
    """Poses near the sphere (so every residual block is active)."""
    rng = np.random.default_rng(seed)
    ang = np.linspace(-0.6, 0.6, T)
    pos = 0.5 + 0.5 * np.stack([np.cos(ang), np.sin(ang), 0.1 * rng.normal(size=T)], -1)
    pos += rng.normal(scale=0.01, size=pos.shape)
    if kind == "random":
        q = jaxlie.SO3.sample_uniform(jax.random.PRNGKey(seed), batch_axes=(T,)).wxyz
    elif kind == "identity":
        q = jaxlie.SO3.exp(jnp.asarray(rng.normal(scale=1e-4, size=(T, 3)))).wxyz
    else:  # rotations near π, and consecutive relative rotations near π too
        axes = rng.normal(size=(T, 3))
        axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
        # Stay 0.02 rad inside π: the log itself wraps there, so a finite difference across π
        # measures the jump, not the derivative.
        base = np.pi - 0.02
        w = np.where((np.arange(T) % 2)[:, None] == 0, base * axes[0], 0.0 * axes)
        w += rng.normal(scale=1e-3, size=(T, 3))
        q = jaxlie.SO3.exp(jnp.asarray(w)).wxyz
    return jnp.concatenate([jnp.asarray(q, jnp.float32), jnp.asarray(pos, jnp.float32)], -1)


@pytest.mark.parametrize("kind", ["random", "identity", "near_pi"])
def test_jacobian_matches_central_differences(problem, kind):
    X = _trajectory(kind, seed=1)
    idx = _energy.neighbours(problem, X)
    lin = jax.jit(_energy.linearize)(problem, X, idx)
    J = np.asarray(_energy.dense_jacobian(lin), np.float64)

    def rvec(d):
        return _energy.residuals(problem, _lie.rplus(X, d.reshape(T, 6)), idx).vector()

    rvec = jax.jit(rvec)
    eps = 2e-3
    E = np.eye(6 * T, dtype=np.float32) * eps
    fd = np.stack(
        [(np.asarray(rvec(E[k])) - np.asarray(rvec(-E[k]))) / (2 * eps) for k in range(6 * T)],
        axis=1,
    )
    scale = np.maximum(np.abs(fd).max(axis=0, keepdims=True), 1.0)
    err = np.abs(J - fd) / scale
    assert err.max() < 2e-2, f"max scaled error {err.max():.3g}"
    # Every block is exercised (none is identically zero).
    n_s, n_a = 6 * (T - 2), T
    for name, rows in [
        ("smooth", slice(0, n_s)),
        ("align", slice(n_s, n_s + n_a)),
        ("attach", slice(n_s + n_a, n_s + 2 * n_a)),
        ("ergodic", slice(n_s + 2 * n_a, None)),
    ]:
        assert np.abs(J[rows]).max() > 1e-3, name


def test_gradient_and_gn_blocks_match_dense(problem):
    X = _trajectory("random", seed=2)
    lin = _energy.linearize(problem, X)
    J = _energy.dense_jacobian(lin)
    r = lin.res.vector()
    np.testing.assert_allclose(_energy.gradient(lin).reshape(-1), J.T @ r, rtol=1e-4, atol=1e-4)
    from tsvec_core._linalg import band_to_dense

    U = np.moveaxis(np.asarray(_energy.lowrank_factor(lin)), -1, 0).reshape(problem.n_modes, -1)
    H = band_to_dense(_energy.gn_band(lin)) + U.T @ U
    np.testing.assert_allclose(H, J.T @ J, rtol=1e-4, atol=1e-3)
    # V is half the squared residual.
    np.testing.assert_allclose(_energy.energy(problem, X), 0.5 * jnp.sum(r**2), rtol=1e-5)


def test_ergodic_zero_when_statistics_equal_target(problem):
    X = _trajectory("random", seed=3)
    c, _ = _energy.coverage_coefficients(problem, X)
    import jax_dataclasses as jdc

    with jdc.copy_and_mutate(problem, validate=False) as matched:
        matched.target = c
    assert float(_energy.energy_terms(matched, X)["V_e"]) < 1e-10
    assert float(_energy.energy_terms(problem, X)["V_e"]) > 1e-4


def test_moving_onto_roi_lowers_ergodic(problem):
    """Waypoints spread over the ROI caps beat waypoints over the unpainted belt."""
    pts = np.asarray(problem.points)
    roi = np.asarray(problem.roi) > 0.5
    rng = np.random.default_rng(0)
    on = pts[rng.choice(np.flatnonzero(roi), T, replace=False)]
    off = pts[rng.choice(np.flatnonzero(~roi), T, replace=False)]
    q = np.tile([1.0, 0, 0, 0], (T, 1))
    X_on = jnp.asarray(np.concatenate([q, on], -1), jnp.float32)
    X_off = jnp.asarray(np.concatenate([q, off], -1), jnp.float32)
    v_on = float(_energy.energy_terms(problem, X_on)["V_e"])
    v_off = float(_energy.energy_terms(problem, X_off)["V_e"])
    assert v_on < 0.7 * v_off, (v_on, v_off)


def test_initialisation_is_straight_line_between_farthest_roi_points(problem):
    ends = farthest_roi_pair(np.asarray(problem.points), np.asarray(problem.roi))
    # The two caps are at ±x: the farthest pair spans them.
    assert np.linalg.norm(ends[0] - ends[1]) > 0.9
    X = initial_trajectories(ends, T, 3, seed=0, noise_std=0.0)
    np.testing.assert_allclose(X[:, :, :4], np.tile([1, 0, 0, 0], (3, T, 1)), atol=1e-7)
    np.testing.assert_allclose(X[0, 0, 4:], ends[0], atol=1e-6)
    np.testing.assert_allclose(X[0, -1, 4:], ends[1], atol=1e-6)
    noisy = initial_trajectories(ends, T, 3, seed=0, noise_std=0.005)
    assert 0.002 < np.std(noisy[:, 1:-1, 4:] - X[:, 1:-1, 4:]) < 0.008
    same = initial_trajectories(ends, T, 3, seed=0, noise_std=0.005)
    np.testing.assert_array_equal(noisy, same)
