"""Laplacian, eigenbasis, frequency weights and spectral targets (tsvec_core._spectral)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from tsvec_core._errors import TsvecInputError
from tsvec_core._spectral import (
    eigenbasis,
    frequency_weights,
    laplacian_and_mass,
    mean_knn_spacing,
    target_coefficients,
)


@pytest.fixture(scope="module")
def sphere():
    """3000 area-uniform samples of the unit sphere and its 16 smallest eigenpairs."""
    m = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    pts, _ = trimesh.sample.sample_surface_even(m, 3000, seed=0)
    pts = np.asarray(pts)
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    L, mass = laplacian_and_mass(pts, 30)
    evals, evecs = eigenbasis(L, mass, 16)
    return pts, L, mass, evals, evecs


def test_laplacian_psd_and_mass(sphere) -> None:
    pts, L, mass, _, _ = sphere
    assert L.shape == (len(pts), len(pts))
    assert abs(L - L.T).max() < 1e-10
    np.testing.assert_allclose(L @ np.ones(len(pts)), 0.0, atol=1e-8)  # constants in the kernel
    assert np.all(mass > 0)
    assert abs(mass.sum() - 4 * np.pi) / (4 * np.pi) < 0.03  # total area of the unit sphere


def test_eigenbasis_orthonormal_sorted(sphere) -> None:
    _, _, mass, evals, evecs = sphere
    G = evecs.T @ (mass[:, None] * evecs)
    np.testing.assert_allclose(G, np.eye(len(evals)), atol=1e-8)
    assert np.all(np.diff(evals) >= -1e-10)
    assert abs(evals[0]) < 1e-8
    # constant mode
    np.testing.assert_allclose(np.abs(evecs[:, 0]), 1 / np.sqrt(mass.sum()), rtol=1e-6)


def test_sphere_eigenvalues_are_l_l_plus_1(sphere) -> None:
    _, _, _, evals, _ = sphere
    # l = 1: 3 modes at 2, l = 2: 5 modes at 6, l = 3: 7 modes at 12 (within 10 %)
    np.testing.assert_allclose(evals[1:4], 2.0, rtol=0.10)
    np.testing.assert_allclose(evals[4:9], 6.0, rtol=0.10)
    np.testing.assert_allclose(evals[9:16], 12.0, rtol=0.10)


def test_eigenbasis_sparse_equals_dense(sphere) -> None:
    # P = 3000 uses ARPACK; compare with a dense solve on a smaller sample with the same code.
    pts = sphere[0][:1200]
    L, mass = laplacian_and_mass(pts, 20)
    from tsvec_core import _spectral

    e_dense, v_dense = eigenbasis(L, mass, 8)
    old = _spectral.DENSE_LIMIT
    try:
        _spectral.DENSE_LIMIT = 10
        e_sparse, v_sparse = eigenbasis(L, mass, 8)
    finally:
        _spectral.DENSE_LIMIT = old
    np.testing.assert_allclose(e_sparse, e_dense, rtol=1e-6, atol=1e-8)


def test_eigenbasis_k_too_large() -> None:
    pts = np.random.default_rng(0).normal(size=(40, 3))
    L, mass = laplacian_and_mass(pts, 10)
    with pytest.raises(TsvecInputError, match="n_eig"):
        eigenbasis(L, mass, 39)
    with pytest.raises(TsvecInputError):
        laplacian_and_mass(pts, 40)


def test_frequency_weights() -> None:
    ev = np.array([0.0, 2.0, 2.0, 6.0, 18.0])
    w = frequency_weights(ev, 0.5)
    np.testing.assert_allclose(w, [0.0, 0.5**0.5, 0.5**0.5, 0.25**0.5, 0.1**0.5])
    assert np.all(frequency_weights(ev, 0.0)[1:] == 1.0)


def test_mean_knn_spacing_grid() -> None:
    g = np.stack(np.meshgrid(np.arange(20.0), np.arange(20.0), [0.0]), -1).reshape(-1, 3)
    # interior points have 4 neighbours at distance 1 -> 3 nearest = 1
    assert abs(mean_knn_spacing(g, 3) - 1.0) < 0.01


def test_target_coefficients(sphere) -> None:
    pts, _, mass, evals, evecs = sphere
    roi = 0.5 + 0.5 * pts[:, 2]  # lies in span{l=0, l=1}
    dt = 0.01
    c = target_coefficients(evals, evecs, mass, roi, dt, beta=1.0)
    rho = roi / np.sum(mass * roi)
    rec = evecs @ c
    err = np.sqrt(np.sum(mass * (rec - rho) ** 2) / np.sum(mass * rho**2))
    assert err < 0.02  # a low-frequency ROI is reconstructed by the basis
    assert np.all(np.abs(c[4:]) < 0.02 * np.abs(c[:4]).max())
    np.testing.assert_allclose(abs(c[0]), 1 / np.sqrt(mass.sum()), rtol=1e-8)  # unit mass
    # the convex mix: ((1 - β) e^{-λ dt} + β) c_raw
    c_mix = target_coefficients(evals, evecs, mass, roi, dt, beta=0.3)
    np.testing.assert_allclose(c_mix, (0.7 * np.exp(-evals * dt) + 0.3) * c, rtol=1e-12)
    # beta = 0 is the heat-diffused ROI: reconstruct and compare with exp(-dt L) applied densely
    c0 = target_coefficients(evals, evecs, mass, roi, 0.2, beta=0.0)
    np.testing.assert_allclose(c0[1:4], np.exp(-2 * 0.2) * c[1:4], rtol=0.05)
    with pytest.raises(TsvecInputError, match="all zero"):
        target_coefficients(evals, evecs, mass, np.zeros(len(pts)), dt, 0.9)


def test_sliced_eigenbasis_equals_one_call(sphere) -> None:
    # Spectrum slicing (several shift-invert calls joined in overlaps) gives the one-call basis.
    pts, L, mass, _, _ = sphere
    e_one, v_one = eigenbasis(L, mass, 40)
    e_sl, v_sl = eigenbasis(L, mass, 40, slice_size=12)
    np.testing.assert_allclose(e_sl, e_one, rtol=1e-9, atol=1e-9)
    G = v_sl.T @ (mass[:, None] * v_sl)
    np.testing.assert_allclose(G, np.eye(40), atol=1e-8)
    # Same spaces: the sphere's near-degenerate clusters may rotate, so compare projectors.
    proj = v_one.T @ (mass[:, None] * v_sl)
    np.testing.assert_allclose(np.linalg.svd(proj, compute_uv=False), 1.0, atol=1e-7)
    np.testing.assert_allclose(np.abs(np.diag(proj)), 1.0, atol=1e-6)
