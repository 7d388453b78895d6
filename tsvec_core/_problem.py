"""The optimisation problem: everything the energy needs, as one pytree.

A :class:`Problem` holds device arrays only (cloud, spectral basis, target, SDF parameters,
neighbour grid, weights); the horizon ``steps`` and the neighbour count ``knn_k`` are static
because they fix array shapes. It is built once per (scene, ROI, SDF, weights) and passed to
jitted code as an argument, so changing the ROI or the weights never triggers a recompile.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import jax_dataclasses as jdc
import numpy as np

from ._basis_ops import select_smallest
from ._errors import TsvecInputError


@jdc.pytree_dataclass
class Weights:
    """Energy weights ``w_s, w_a, w_f, w_e`` (paper defaults 5, 3, 3, 0.1)."""

    smooth: float | jax.Array = 5.0
    align: float | jax.Array = 3.0
    attach: float | jax.Array = 3.0
    ergodic: float | jax.Array = 0.1

    def validate(self) -> Weights:
        for name in ("smooth", "align", "attach", "ergodic"):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v < 0.0 or v > 1e6:
                raise TsvecInputError(f"weight {name}={v!r} must be a finite number in [0, 1e6]")
        return self


def _sphere_sdf(params: jax.Array, p: jax.Array) -> jax.Array:
    """Analytic sphere SDF, params = (cx, cy, cz, radius). Used for tests and as a fallback."""
    return jnp.linalg.norm(p - params[:3]) - params[3]


@jdc.pytree_dataclass
class Problem:
    """Ergodic surface-coverage problem in the object frame.

    Attributes (P cloud points, S eigenpairs):
        points: (P, 3) cloud in the object frame.
        roi: (P,) ROI weights in [0, 1] (for the initialisation and coverage figures).
        mass: (P,) lumped area per point.
        basis: (P, S) ``M Φ``: row n is point n's contribution to the spectral coefficients,
            ``c = basisᵀ cov`` for a density ``cov`` sampled on the cloud.
        target: (S,) target coefficients ``c*``.
        freq_weights: (S,) ``Λ_i`` (0 for the constant mode).
        sdf_params: parameters of the SDF (any pytree), evaluated by ``sdf_fn``.
        grid: neighbour grid (``tsvec_core._neighbors.NeighborGrid``) or None for brute force.
        weights: energy weights.
        footprint_sigma: std of the Gaussian footprint kernel, object units.
        scale: mesh units per object unit (``p_mesh = offset + scale · p_object``).
        steps: horizon T (static).
        knn_k: neighbours per waypoint K (static).
        sdf_fn: ``(sdf_params, p (3,)) -> f`` (static).
    """

    points: jax.Array
    roi: jax.Array
    mass: jax.Array
    basis: jax.Array
    target: jax.Array
    freq_weights: jax.Array
    sdf_params: Any
    grid: Any
    weights: Weights
    footprint_sigma: jax.Array
    scale: jax.Array
    steps: jdc.Static[int]
    knn_k: jdc.Static[int]
    sdf_fn: jdc.Static[Callable[[Any, jax.Array], jax.Array]]

    @property
    def n_modes(self) -> int:
        return self.target.shape[0]

    def knn(self, queries: jax.Array) -> tuple[jax.Array, jax.Array]:
        """K nearest cloud points of queries (..., 3) -> (idx (..., K), d2 (..., K))."""
        if self.grid is not None:
            from ._neighbors import knn as grid_knn

            return grid_knn(self.grid, self.points, queries, self.knn_k)
        d2_all = jnp.sum((queries[..., None, :] - self.points) ** 2, axis=-1)
        return select_smallest(d2_all, self.knn_k)


def problem_from_arrays(
    points: np.ndarray,
    roi: np.ndarray,
    mass: np.ndarray,
    evecs: np.ndarray,
    target: np.ndarray,
    freq_weights: np.ndarray,
    *,
    sdf_params: Any,
    sdf_fn: Callable[[Any, jax.Array], jax.Array],
    steps: int = 200,
    knn_k: int = 60,
    weights: Weights | None = None,
    footprint_sigma: float | None = None,
    grid: Any = None,
    scale: float = 1.0,
) -> Problem:
    """Assemble a :class:`Problem` from numpy arrays (object frame).

    ``footprint_sigma=None`` picks ``σ = r_K / 3`` with ``r_K`` the median distance of a cloud
    point to its K-th neighbour: the Gaussian then falls to ``e^{-4.5} ≈ 1 %`` at the edge of the
    K-neighbour set, so truncating it to K neighbours changes the energy very little.
    """
    points = np.asarray(points, dtype=np.float64)
    if steps < 3 or steps > 5000:
        raise TsvecInputError(f"steps={steps} must be an integer in [3, 5000]")
    if knn_k < 1 or knn_k > points.shape[0]:
        raise TsvecInputError(f"knn_k={knn_k} must be in [1, number of points={points.shape[0]}]")
    weights = (weights or Weights()).validate()
    if footprint_sigma is None:
        footprint_sigma = median_knn_radius(points, knn_k) / 3.0
    if not np.isfinite(footprint_sigma) or footprint_sigma <= 0:
        raise TsvecInputError(f"footprint_sigma={footprint_sigma!r} must be positive")
    f32 = jnp.float32
    return Problem(
        points=jnp.asarray(points, f32),
        roi=jnp.asarray(roi, f32),
        mass=jnp.asarray(mass, f32),
        basis=jnp.asarray(np.asarray(evecs) * np.asarray(mass)[:, None], f32),
        target=jnp.asarray(target, f32),
        freq_weights=jnp.asarray(freq_weights, f32),
        sdf_params=sdf_params,
        grid=grid,
        weights=jax.tree.map(lambda x: jnp.asarray(x, f32), weights),
        footprint_sigma=jnp.asarray(footprint_sigma, f32),
        scale=jnp.asarray(scale, f32),
        steps=int(steps),
        knn_k=int(knn_k),
        sdf_fn=sdf_fn,
    )


def median_knn_radius(points: np.ndarray, k: int) -> float:
    """Median over (up to 5000) cloud points of the distance to their k-th neighbour."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(0)
    sample = points if len(points) <= 5000 else points[rng.choice(len(points), 5000, replace=False)]
    d, _ = cKDTree(points).query(sample, k=min(k + 1, len(points)))
    return float(np.median(d[:, -1]))


#: How planning evaluates the neural SDF: "grid" (its tricubic B-spline fit, ``_sdf_grid``; 5–7×
#: cheaper per waypoint, error measured in docs/optimizers.md) or "network" (the MLP itself).
SDF_EVALS = ("grid", "network")


def make_problem(
    scene: Any,
    sdf: Any,
    *,
    steps: int = 200,
    weights: Weights | None = None,
    footprint_sigma: float | None = None,
    sdf_eval: str = "grid",
    sdf_grid_resolution: int | None = None,
    cache_dir: Any = None,
) -> Problem:
    """Problem for a prepared scene (``tsvec_core.Scene``) and a trained neural SDF model.

    ``sdf_eval`` (one of :data:`SDF_EVALS`) chooses how the energy evaluates the SDF;
    ``sdf_grid_resolution`` the grid's nodes per axis (None: ``_sdf_grid.DEFAULT_RESOLUTION``).
    The grid is built once per SDF and kept in memory and in ``cache_dir`` (None: the SDF
    cache folder, ``$TSVEC_CACHE_DIR`` or ``~/.cache/tsvec``).
    """
    from ._sdf import sdf_value
    from ._sdf_grid import DEFAULT_RESOLUTION, grid_sdf_value, sdf_grid

    if float(np.sum(scene.roi)) <= 0.0:
        raise TsvecInputError("the region of interest is empty: paint or load an ROI first")
    if sdf_eval not in SDF_EVALS:
        raise TsvecInputError(f"sdf_eval {sdf_eval!r} must be one of {', '.join(SDF_EVALS)}")
    if sdf_eval == "grid":
        res = DEFAULT_RESOLUTION if sdf_grid_resolution is None else int(sdf_grid_resolution)
        sdf_params, sdf_fn = sdf_grid(sdf, resolution=res, cache_dir=cache_dir), grid_sdf_value
    else:
        sdf_params, sdf_fn = sdf, sdf_value
    return problem_from_arrays(
        scene.points,
        scene.roi,
        scene.mass,
        scene.evecs,
        scene.target,
        scene.freq_weights,
        sdf_params=sdf_params,
        sdf_fn=sdf_fn,
        steps=steps,
        knn_k=scene.config.knn_k,
        weights=weights,
        footprint_sigma=footprint_sigma,
        grid=scene.grid,
        scale=float(scene.scale),
    )


def farthest_roi_pair(points: np.ndarray, roi: np.ndarray, threshold: float = 0.1) -> np.ndarray:
    """The two ROI points (roi > threshold) farthest apart, (2, 3). Exact, via the convex hull."""
    sel = np.asarray(points)[np.asarray(roi) > threshold]
    if len(sel) == 0:
        raise TsvecInputError("the region of interest is empty: paint or load an ROI first")
    if len(sel) == 1:
        return np.stack([sel[0], sel[0]])
    cand = sel
    if len(sel) > 64:
        from scipy.spatial import ConvexHull, QhullError

        try:
            cand = sel[ConvexHull(sel).vertices]
        except QhullError:  # flat or degenerate ROI: fall back to all points (chunked below)
            cand = sel
    best, pair = -1.0, (0, 0)
    for start in range(0, len(cand), 2048):
        d2 = np.sum((cand[start : start + 2048, None] - cand[None]) ** 2, axis=-1)
        i, j = np.unravel_index(np.argmax(d2), d2.shape)
        if d2[i, j] > best:
            best, pair = float(d2[i, j]), (start + i, j)
    return np.stack([cand[pair[0]], cand[pair[1]]])


def straight_line(endpoints: np.ndarray, steps: int) -> np.ndarray:
    """(T, 7) wxyz_xyz: identity orientation, positions on the segment between the endpoints."""
    s = np.linspace(0.0, 1.0, steps)[:, None]
    pos = endpoints[0] * (1.0 - s) + endpoints[1] * s
    quat = np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (steps, 1))
    return np.concatenate([quat, pos], axis=-1)


def initial_trajectories(
    endpoints: np.ndarray, steps: int, n: int, *, seed: int = 0, noise_std: float = 0.005
) -> np.ndarray:
    """N noisy copies of the straight-line initialisation, (N, T, 7) float32 wxyz_xyz.

    Noise (the paper: "small white noise ... to each via point"; we use standard deviation
    ``noise_std`` in object units for positions and radians for orientations, the authors'
    code's 0.005): positions of interior waypoints get ``N(0, σ²)`` per coordinate (end points
    stay on the ROI), every orientation is right-perturbed by ``exp(N(0, σ²) ω)``.
    ``noise_std = 0`` gives N identical lines (single-trajectory methods).
    """
    import jaxlie

    base = straight_line(np.asarray(endpoints, np.float64), steps)
    rng = np.random.default_rng(seed)
    out = np.repeat(base[None], n, axis=0)
    if noise_std > 0:
        dp = rng.normal(0.0, noise_std, size=(n, steps, 3))
        dp[:, 0] = 0.0
        dp[:, -1] = 0.0
        out[..., 4:] += dp
        dw = rng.normal(0.0, noise_std, size=(n, steps, 3))
        q = jaxlie.SO3.exp(jnp.asarray(dw)).wxyz
        out[..., :4] = np.asarray(q)
    return out.astype(np.float32)
