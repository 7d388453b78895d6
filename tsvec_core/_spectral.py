"""Laplace–Beltrami eigenbasis of a point cloud and the spectral target.

Math (object frame, P points, S modes):

* ``L`` (P, P): the robust point-cloud Laplacian of Sharp & Crane (``robust_laplacian``), a
  weak (stiffness) cotangent-style operator, symmetric positive semi-definite; ``M`` = diag(mass)
  its lumped area (mass) matrix.
* Generalised eigenproblem ``L φ_i = λ_i M φ_i`` for the S smallest ``λ``, with
  ``Φᵀ M Φ = I``; ``λ_0 ≈ 0`` (constant mode).
* Frequency weights ``Λ_i = (1 + λ_i/λ_1)^(-s)`` with ``λ_1`` the first non-zero eigenvalue
  (``evals[1]``, "λ_2" in 1-based numbering), ``Λ_0 = 0`` (both densities have unit mass, the
  constant coefficient carries no information).
"""

from __future__ import annotations

import numpy as np
import robust_laplacian
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as sla
from scipy.spatial import cKDTree

from ._errors import TsvecInputError

#: Below this many points the eigenproblem is solved densely (robust for tiny test clouds).
DENSE_LIMIT = 1500


def laplacian_and_mass(points: np.ndarray, n_neighbors: int) -> tuple[sp.csr_matrix, np.ndarray]:
    """Robust point-cloud Laplacian and lumped mass.

    Args:
        points: (P, 3) float64.
        n_neighbors: neighbours of the local tangent-Delaunay fans.

    Returns:
        L: (P, P) csr, symmetric PSD.
        mass: (P,) positive lumped areas.
    """
    pts = np.ascontiguousarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise TsvecInputError(f"laplacian_and_mass: points must be (P, 3), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise TsvecInputError("laplacian_and_mass: points contain NaN or inf")
    P = len(pts)
    nn = int(n_neighbors)
    if nn < 3 or nn >= P:
        raise TsvecInputError(f"laplacian_neighbors={nn} must be in [3, P-1={P - 1}]")
    L, M = robust_laplacian.point_cloud_laplacian(pts, n_neighbors=nn)
    L = sp.csr_matrix(L)
    mass = np.asarray(M.diagonal(), dtype=np.float64)
    if not np.all(np.isfinite(mass)) or np.any(mass <= 0):
        raise TsvecInputError(
            "laplacian_and_mass: zero or invalid lumped area (duplicate or degenerate points?)"
        )
    return L, mass


def eigenbasis(
    L: sp.spmatrix, mass: np.ndarray, k: int, slice_size: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """The k smallest eigenpairs of ``L φ = λ M φ``, M-orthonormal.

    Solved as the symmetric standard problem ``A v = λ v`` with ``A = M^{-1/2} L M^{-1/2}`` and
    ``φ = M^{-1/2} v`` by ARPACK in shift-invert mode (``σ = -1e-8``: just below 0 so that
    ``A - σI`` is positive definite although ``L`` is singular), with a seeded start vector so
    results are reproducible. Small problems (P <= DENSE_LIMIT) use a dense solver.

    ``slice_size > 0`` and ``k > slice_size``: spectrum slicing (:func:`_sliced_eigsh`), the
    same eigenpairs (to ~1e-12 relative, docs/scene.md) for a fraction of ARPACK's cost, whose
    level-2 reorthogonalisation grows like ``P k²``; 0 = one ARPACK call for all k.

    Signs are fixed so that each eigenvector's largest-magnitude entry is positive.

    Returns:
        evals: (k,) ascending, evals[0] ≈ 0 (clamped to >= 0).
        evecs: (P, k) with ``evecsᵀ diag(mass) evecs = I``.
    """
    P = L.shape[0]
    k = int(k)
    if k < 2:
        raise TsvecInputError(f"n_eig={k} must be >= 2")
    if k >= P - 1:
        raise TsvecInputError(f"n_eig={k} must be < P - 1 = {P - 1} (the cloud has {P} points)")
    m = np.asarray(mass, dtype=np.float64)
    d = 1.0 / np.sqrt(m)
    A = sp.diags(d) @ sp.csr_matrix(L) @ sp.diags(d)
    A = ((A + A.T) * 0.5).tocsc()
    if P <= DENSE_LIMIT:
        w, V = scipy.linalg.eigh(A.toarray(), subset_by_index=[0, k - 1])
    else:
        sliced = _sliced_eigsh(A, k, int(slice_size)) if 0 < slice_size < k else None
        w, V = sliced if sliced is not None else _eigsh_nearest(A, k, -1e-8)
    order = np.argsort(w)
    w, V = w[order], V[:, order]
    evecs = V * d[:, None]
    # Deterministic signs.
    amax = np.argmax(np.abs(evecs), axis=0)
    sgn = np.sign(evecs[amax, np.arange(k)])
    sgn[sgn == 0] = 1.0
    evecs = evecs * sgn[None, :]
    w = np.maximum(w, 0.0)
    return w, evecs


def _eigsh_nearest(A: sp.csc_matrix, k: int, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """The k eigenpairs of symmetric ``A`` nearest ``sigma`` (ARPACK shift-invert, seeded
    start), ascending."""
    v0 = np.random.default_rng(0).standard_normal(A.shape[0])
    w, V = sla.eigsh(A, k=k, sigma=sigma, which="LM", v0=v0)
    order = np.argsort(w)
    return w[order], V[:, order]


def _sliced_eigsh(
    A: sp.csc_matrix, k: int, size: int, overlap: int = 12
) -> tuple[np.ndarray, np.ndarray] | None:
    """The k smallest eigenpairs of symmetric PSD ``A`` by spectrum slicing, or None.

    ARPACK's cost for k pairs grows like ``P k²`` (its reorthogonalisation and restarts are
    level-2 BLAS over an ``ncv = 2k + 1`` basis), so several shift-invert calls of ``size``
    pairs each are cheaper than one call for all k (torus, P = 20 000, k = 300: 6.6 s against
    16 s of CPU). Slice 1 is the bottom of the spectrum (``σ = -1e-8``); each next ``σ`` is
    placed from the density of the eigenvalues found so far so that its window overlaps the
    last one by about ``overlap`` values. A slice returns every eigenvalue within its radius of
    ``σ``, so an overlap (its lowest value below the highest found) means nothing was skipped;
    the two slices are then joined at the widest gap inside the overlap, where the eigenvectors
    of both are well defined, after checking that both count the same eigenvalues below the cut.
    Returns None when a check fails (the caller then solves for all k at once).
    """
    found, V = _eigsh_nearest(A, size, -1e-8)
    while len(found) < k:
        n, top = len(found), float(found[-1])
        upper = found[n // 2 :]
        density = (len(upper) - 1) / max(float(upper[-1] - upper[0]), 1e-12)
        need = min(size, k - n + overlap + 5)
        sigma = top + (need / 2 - overlap) / density
        w2, V2 = _eigsh_nearest(A, need, sigma)
        tol = 1e-9 * max(1.0, abs(float(w2[0])))
        above = w2[w2 > top + tol]
        if not w2[0] < top - tol or len(above) == 0:
            return None  # no overlap: eigenvalues between the slices could be missing
        cand = np.concatenate([found[found > w2[0] + tol], above[:1]])
        j = int(np.argmax(np.diff(cand)))
        cut = 0.5 * (cand[j] + cand[j + 1])
        n_prev = int(np.sum((found >= w2[0] - tol) & (found < cut)))
        if n_prev != int(np.sum(w2 < cut)):
            return None
        keep = found < cut
        found = np.concatenate([found[keep], w2[w2 > cut]])
        V = np.concatenate([V[:, keep], V2[:, w2 > cut]], axis=1)
    return found[:k], V[:, :k]


def frequency_weights(evals: np.ndarray, exponent: float) -> np.ndarray:
    """``Λ_i = (1 + λ_i/λ_1)^(-exponent)``, ``Λ_0 = 0`` (λ_1 = evals[1], first non-zero)."""
    ev = np.asarray(evals, dtype=np.float64)
    if ev.ndim != 1 or len(ev) < 2:
        raise TsvecInputError("frequency_weights: need at least 2 eigenvalues")
    lam1 = ev[1] if ev[1] > 0 else np.max(ev[ev > 0], initial=1.0)
    w = (1.0 + ev / lam1) ** (-float(exponent))
    w[0] = 0.0
    return w


def mean_knn_spacing(points: np.ndarray, k: int = 3) -> float:
    """Mean distance from each point to its k nearest other points (h of ``dt = α h²``)."""
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) <= k:
        raise TsvecInputError(f"mean_knn_spacing: need more than k={k} points")
    d, _ = cKDTree(pts).query(pts, k=k + 1)
    return float(np.mean(d[:, 1:]))


def target_coefficients(
    evals: np.ndarray,
    evecs: np.ndarray,
    mass: np.ndarray,
    roi: np.ndarray,
    heat_dt: float,
    beta: float,
) -> np.ndarray:
    """Spectral target ``c*`` of an ROI (the paper's "diffusion convexly combined with sharp
    features").

    ``ρ = roi / Σ_n mass_n roi_n`` (unit-mass density), ``c_raw = Φᵀ M ρ``,
    ``c* = ((1-β) e^{-λ dt} + β) ⊙ c_raw``.

    Returns:
        (S,) target coefficients.
    """
    r = np.asarray(roi, dtype=np.float64)
    m = np.asarray(mass, dtype=np.float64)
    if r.shape != m.shape:
        raise TsvecInputError(f"roi must have shape {m.shape}, got {r.shape}")
    if not np.all(np.isfinite(r)) or np.any(r < 0):
        raise TsvecInputError("roi must be finite and non-negative")
    total = float(np.sum(m * r))
    if total <= 0:
        raise TsvecInputError("roi is all zero: paint a region of interest first")
    rho = r / total
    c_raw = evecs.T @ (m * rho)
    ev = np.asarray(evals, dtype=np.float64)
    return ((1.0 - beta) * np.exp(-ev * heat_dt) + beta) * c_raw
