"""Small self-contained problems (analytic sphere) for tests, examples and smoke benchmarks.

They use the same :class:`~tsvec_core._problem.Problem` as real scenes, with an exact sphere SDF
instead of the neural one and brute-force neighbours, so that every optimiser can be exercised in
seconds without scene preparation.
"""

from __future__ import annotations

import numpy as np

from ._problem import Problem, Weights, _sphere_sdf, problem_from_arrays


def fibonacci_sphere(n: int, center=(0.5, 0.5, 0.5), radius: float = 0.5) -> np.ndarray:
    """Near-uniform points on a sphere, (n, 3)."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1.0 - 2.0 * i / n)
    theta = np.pi * (1.0 + 5.0**0.5) * i
    d = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], -1)
    return np.asarray(center) + radius * d


def sphere_problem(
    n_points: int = 1500,
    n_modes: int = 40,
    steps: int = 40,
    knn_k: int = 16,
    roi_axis=(1.0, 0.0, 0.0),
    roi_cos: float = 0.6,
    two_patches: bool = True,
    weights: Weights | None = None,
    beta: float = 0.9,
    heat_alpha: float = 100.0,
    lambda_exponent: float = 0.5,
) -> tuple[Problem, np.ndarray]:
    """Sphere of radius 0.5 centred in the unit box with one or two circular ROI caps.

    Returns the problem and the per-point ROI weights (P,).
    """
    import robust_laplacian
    import scipy.sparse.linalg as sla
    from scipy.spatial import cKDTree

    center = np.array([0.5, 0.5, 0.5])
    pts = fibonacci_sphere(n_points, center, 0.5)
    L, M = robust_laplacian.point_cloud_laplacian(pts)
    mass = np.asarray(M.diagonal())
    evals, evecs = sla.eigsh(L, k=n_modes, M=M, sigma=-1e-8)
    order = np.argsort(evals)
    evals, evecs = evals[order], evecs[:, order]
    dirs = (pts - center) / 0.5
    axis = np.asarray(roi_axis, float) / np.linalg.norm(roi_axis)
    roi = (dirs @ axis > roi_cos).astype(float)
    if two_patches:
        roi = np.maximum(roi, (dirs @ -axis > roi_cos).astype(float))
    h = float(np.mean(cKDTree(pts).query(pts, k=4)[0][:, 1:]))
    dt = heat_alpha * h**2
    rho = roi / np.sum(mass * roi)
    c_raw = evecs.T @ (mass * rho)
    target = ((1.0 - beta) * np.exp(-evals * dt) + beta) * c_raw
    lam2 = max(evals[1], 1e-9)
    freq = (1.0 + np.maximum(evals, 0) / lam2) ** (-lambda_exponent)
    freq[0] = 0.0
    problem = problem_from_arrays(
        pts,
        roi,
        mass,
        evecs,
        target,
        freq,
        sdf_params=np.array([0.5, 0.5, 0.5, 0.5], np.float32),
        sdf_fn=_sphere_sdf,
        steps=steps,
        knn_k=knn_k,
        weights=weights,
    )
    return problem, roi
