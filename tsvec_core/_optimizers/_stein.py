"""Stein variational gradient descent on SE(3)^T: TSVEC (preconditioned) and Stein Ergodic (SE).

Particles ``X_1 … X_N`` (trajectories of T poses) target ``p(X) ∝ exp(−V(X))``. With the kernel

    k(X, X') = (1/T) Σ_t exp(−‖x_t ⊖ x'_t‖² / l)                 (paper: sum over t; see below)

the Stein direction at particle j, transported into its tangent space (paper Eqs. phi, psi), is

    φ_j = (1/N) Σ_i Ad_{X_j⁻¹ X_i} [ k_ij (−∇V(X_i)) + ∇_1 k(X_i, X_j) ]   (per waypoint Ad).

SE uses ``X_j ← X_j ⊕ τ φ_j``. TSVEC solves with the block-diagonal preconditioner of Detommaso
et al. extended to SE(3) (paper Eq. for α):

    S_j = (1/N) Σ_i [ k_ij² (H_i + μI) + ĝ_ij ĝ_ijᵀ ],   ĝ_ij = Ad_{X_j⁻¹X_i} ∇_1 k(X_i, X_j),
    S_j α_j = φ_j,   X_j ← X_j ⊕ τ α_j,

with ``H_i = J_iᵀJ_i`` the Gauss–Newton matrix of particle i (not transported, as in the paper).

``kernel="trajectory"`` uses the authors' code's whole-trajectory form
``k = exp(−Σ_t ‖x_t ⊖ x'_t‖² / l)`` instead (it decays much faster with distance; see
docs/benchmark.md for the measured difference). ``kernel_rank=M`` keeps only the M largest
kernel-gradient rows ĝ_ij in the structured S_j (None = all N, exact).

Kernel normalisation: the paper writes the plain sum over t, for which ``k(X, X) = T`` and the
preconditioned step shrinks by 1/T (α ≈ −H⁻¹∇V / k); with the mean, ``k(X, X) = 1`` and the
paper's τ = 0.1 is a tenth of a Gauss–Newton step. ``kernel_normalize="sum"`` restores the sum.

Structured solve (``precond="structured"``, default): ``S_j`` is block-banded (smoothness,
alignment, attachment: ``Σ_i k_ij² A_i`` computed exactly) plus low rank: the kernel outer
products ``ĝ_ij`` (N rows, exact) and the ergodic Gauss–Newton part. The latter is the only
approximation: ``Σ_i k_ij² J_e,iᵀJ_e,i ≈ (Σ_i k_ij²) J_e,jᵀJ_e,j``, exact when the particles
coincide (start) or do not interact (k_ij ≈ 0 for i ≠ j, later on). It keeps the rank at
S + N and the solve at O(T (S+N)²) by Woodbury instead of O((6T)³). ``precond="exact"`` forms
every S_j densely (O(N (6T)²) memory, accumulated without an (N, N, 6T, 6T) tensor) and
Cholesky-solves it: use it to check the approximation (see docs/optimizers.md for measurements).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jax_dataclasses as jdc

from .. import _energy, _lie, _linalg
from .._problem import Problem
from ._common import STEIN_BATCH, batched_energy, batched_linearize, run_chunk


@jdc.pytree_dataclass
class SteinParams:
    step: float | jax.Array = 0.1
    kernel_length: float | jax.Array = 0.05
    damping: float | jax.Array = 1e-3
    preconditioned: jdc.Static[bool] = True
    precond: jdc.Static[str] = "structured"  # "structured" | "exact"
    kernel_normalize: jdc.Static[str] = "mean"  # "mean" | "sum"
    kernel: jdc.Static[str] = "timestep"  # "timestep" (paper) | "trajectory" (authors' code)
    kernel_rank: jdc.Static[int | None] = None  # keep only the largest ĝ_ij rows in S_j
    repulsion: jdc.Static[bool] = True  # False drops ∇k (tests: particles then collapse)


@jdc.pytree_dataclass
class SteinState:
    X: jax.Array  # (N, T, 7)
    V: jax.Array  # (N,)


def stein_init(problem: Problem, X0: jax.Array) -> SteinState:
    return SteinState(X=X0, V=batched_energy(problem, X0))


def _kernel_row(params: SteinParams, Xs: jax.Array, Xj: jax.Array):
    """Kernel values k_ij (N,), gradients ∇_1 k(X_i, X_j) at X_i (N, T, 6) and Ad_{X_j⁻¹X_i}.

    With ``ξ_t = x_i,t ⊖ x_j,t = log(x_j,t⁻¹ x_i,t)`` the right-perturbation derivative is
    ``∂ξ_t/∂δ_t = J_r⁻¹(ξ_t)`` (jaxlie's ``jlog`` of the relative pose), so
    ``∇_t exp(−‖ξ_t‖²/l) = −(2/l) exp(−‖ξ_t‖²/l) J_r⁻¹(ξ_t)ᵀ ξ_t`` in closed form (tests check
    it against autodiff); this is ~10× cheaper than differentiating through log/exp for the
    N²·T pairs.
    """
    T = Xj.shape[0]
    rel = _lie.se3(Xj).inverse() @ _lie.se3(Xs)  # (N, T): x_j⁻¹ x_i
    xi = rel.log()  # (N, T, 6)
    Jinv = rel.jlog()  # (N, T, 6, 6)
    d2 = jnp.sum(xi**2, axis=-1)
    dir_ = jnp.einsum("ntab,nta->ntb", Jinv, xi) * (-2.0 / params.kernel_length)
    if params.kernel == "trajectory":
        k = jnp.exp(-jnp.sum(d2, axis=-1) / params.kernel_length)
        grad = k[:, None, None] * dir_
    else:
        norm = (1.0 / T) if params.kernel_normalize == "mean" else 1.0
        e = norm * jnp.exp(-d2 / params.kernel_length)
        k = jnp.sum(e, axis=-1)
        grad = e[..., None] * dir_
    return k, grad, rel.adjoint()  # (N,), (N, T, 6), (N, T, 6, 6)


def _directions(params: SteinParams, X: jax.Array, g: jax.Array, j: jax.Array):
    """φ_j (T, 6), transported kernel gradients ĝ_ij (N, T, 6) and k_ij (N,) for particle j."""
    k, grad_k, Ad = _kernel_row(params, X, X[j])
    if not params.repulsion:
        grad_k = jnp.zeros_like(grad_k)
    N = X.shape[0]
    g_hat = jnp.einsum("itab,itb->ita", Ad, grad_k)
    drive = jnp.einsum("itab,itb->ita", Ad, -k[:, None, None] * g)
    phi = (jnp.sum(drive, axis=0) + jnp.sum(g_hat, axis=0)) / N
    return phi, g_hat, k


def _structured_solve(params, band_all, U_self, phi, g_hat, k):
    N = k.shape[0]
    k2 = k**2 / N
    kappa = jnp.sum(k2)
    band = jnp.einsum("i,itkab->tkab", k2, band_all)
    band = _linalg.add_diagonal(band, params.damping * kappa)
    if params.kernel_rank is not None and params.kernel_rank < N:
        # Keep the M largest kernel-gradient rows: the others are ~0 once particles separate,
        # and each row costs O(6T·(S+M)) in the capacitance matrix.
        norms = jnp.sum(g_hat.reshape(N, -1) ** 2, axis=-1)
        _, top = jax.lax.top_k(norms, params.kernel_rank)
        g_hat = g_hat[top]
    U = jnp.concatenate([jnp.sqrt(kappa) * U_self, g_hat / jnp.sqrt(N)], axis=0)
    return _linalg.solve_banded_lowrank(band, U, phi)


def stein_update(
    params: SteinParams, X: jax.Array, g: jax.Array, band_all: jax.Array, U_all: jax.Array
) -> jax.Array:
    """Update directions α (N, T, 6) from energy gradients and Gauss–Newton factors.

    Args:
        X: (N, T, 7) particles; g: (N, T, 6) right-perturbation gradients of V;
        band_all: (N, T, 3, 6, 6) banded part of each H_i; U_all: (N, r, T, 6) low-rank rows
            of each H_i (``H_i = band_i + Σ_a u_a u_aᵀ``). Ignored when not preconditioned.
    """
    N, T = X.shape[:2]
    if params.preconditioned and params.precond == "exact":
        r = U_all.shape[1]
        H_all = jax.lax.map(
            lambda a: (
                _linalg.band_to_dense(a[0])
                + jnp.einsum("ai,aj->ij", a[1].reshape(r, -1), a[1].reshape(r, -1))
            ),
            (band_all, U_all),
        )  # (N, 6T, 6T)

    def per_particle(j):
        phi, g_hat, k = _directions(params, X, g, j)
        if not params.preconditioned:
            return phi
        if params.precond == "exact":
            k2 = k**2 / N
            Gf = g_hat.reshape(N, -1)
            S = jnp.einsum("i,iab->ab", k2, H_all) + Gf.T @ Gf / N
            S = S + params.damping * jnp.sum(k2) * jnp.eye(6 * T, dtype=X.dtype)
            return jnp.linalg.solve(S, phi.reshape(-1)).reshape(T, 6)
        return _structured_solve(params, band_all, U_all[j], phi, g_hat, k)

    return jax.lax.map(per_particle, jnp.arange(N), batch_size=STEIN_BATCH)


def stein_step(problem: Problem, state: SteinState, params: SteinParams) -> SteinState:
    X = state.X
    lin = batched_linearize(problem, X)
    g = jax.vmap(_energy.gradient)(lin)  # (N, T, 6)
    band_all = jax.vmap(_energy.gn_band)(lin)  # (N, T, 3, 6, 6)
    U_all = jax.vmap(_energy.lowrank_factor)(lin)  # (N, S, T, 6)
    alpha = stein_update(params, X, g, band_all, U_all)
    X_new = _lie.normalize(_lie.rplus(X, params.step * alpha))
    return SteinState(X=X_new, V=batched_energy(problem, X_new))


def stein_chunk(problem: Problem, state: SteinState, params: SteinParams, n_steps: jax.Array):
    """Up to ``n_steps`` Stein iterations; returns (state, V history (MAX_CHUNK, N), steps)."""
    return run_chunk(
        lambda s: stein_step(problem, s, params),
        state,
        n_steps,
        lambda s: s.V,
        lambda s: ~jnp.all(jnp.isfinite(s.V)),
    )
