"""Stein variational gradient descent on SE(3)^T: TSVEC (preconditioned) and Stein Ergodic (SE).

Particles ``X_1 … X_N`` (trajectories of T poses) target ``p(X) ∝ exp(−V(X))``. The Stein
direction at particle j, transported into its tangent space (paper Eqs. phi, psi), is

    φ_j = (1/N) Σ_i Ad_{X_j⁻¹ X_i} [ k_ij (−∇V(X_i)) + β ∇_1 k(X_i, X_j) ]   (per waypoint Ad),

with β = 1 (the paper) or an annealed repulsion weight. Kernels (``kernel``):

* ``"trajectory"`` (default of the ``robust`` variant; the authors' code):
  ``k(X, X') = exp(−Σ_t ‖x_t ⊖ x'_t‖² / l)``;
* ``"timestep"`` (the paper's text, ``paper`` variant): ``k = (1/T) Σ_t exp(−‖x_t ⊖ x'_t‖² / l)``
  (``kernel_normalize="sum"`` drops the 1/T).

SE uses ``X_j ← X_j ⊕ τ φ_j``. TSVEC solves with the block-diagonal preconditioner of Detommaso
et al. extended to SE(3) (paper Eq. for α):

    S_j = (1/N) Σ_i [ k_ij² (H_i + μ_j I) + β² ĝ_ij ĝ_ijᵀ ],   ĝ_ij = Ad_{X_j⁻¹X_i} ∇_1 k(X_i, X_j),
    S_j α_j = φ_j,   X_j ← X_j ⊕ τ_j α_j,

with ``H_i = J_iᵀJ_i`` the Gauss–Newton matrix of particle i (not transported, as in the paper).

The paper's update (``step_control=False``) uses a fixed τ and μ = 1e-3. With
``step_control=True`` (default ``robust`` variant, docs/formulation.md "Convergent TSVEC") each
particle keeps its own damping μ_j (Levenberg–Marquardt rule): the trial ``X_j ⊕ τ α_j`` is
accepted only if it does not raise V_j; an accepted step divides μ_j by ``damping_down⁻¹``, a
rejected one keeps X_j and multiplies μ_j by ``damping_up``. With ``polish=True`` the run
switches, once the particles no longer interact (max_{i≠j} k_ij < ``polish_interaction``) or the
best V has stagnated over ``stop_window`` iterations, to independent damped Gauss–Newton steps
with backtracking (the GN baseline's step) from every particle: the end phase of TSVEC, where
α_j → −(H_j + μ)⁻¹∇V_j anyway, done with a line search instead of τ = 0.1.

Stopping (``stop_window > 0``): every ``stop_window`` iterations the best V seen is compared with
the one ``stop_window`` iterations earlier; a relative improvement under ``stop_tol`` ends the
Stein phase (into polish when enabled) or the run. The polish phase also ends when every
particle has met GN's own rule (relative decrease < ``gn.tol``).

``kernel_rank=M`` keeps only the M largest kernel-gradient rows ĝ_ij in the structured S_j (None
= all N, exact).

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

import dataclasses

import jax
import jax.numpy as jnp
import jax_dataclasses as jdc

from .. import _energy, _lie, _linalg
from .._devices import particle_map, settle_particles
from .._problem import Problem
from . import _pairs
from ._common import (
    MAP_BATCH,
    STEIN_BATCH,
    Best,
    ChunkTrace,
    batched_linearize,
    energies,
    run_chunk,
)
from ._gn import GNParams, gn_step_one


@jdc.pytree_dataclass
class SteinParams:
    step: float | jax.Array = 0.1
    kernel_length: float | jax.Array = 0.05
    damping: float | jax.Array = 1e-3  # μ (paper), and the floor of μ_j with step control
    preconditioned: jdc.Static[bool] = True
    precond: jdc.Static[str] = "structured"  # "structured" | "exact"
    kernel_normalize: jdc.Static[str] = "mean"  # "mean" | "sum" (timestep kernel only)
    kernel: jdc.Static[str] = "timestep"  # "timestep" (paper) | "trajectory" (authors' code)
    kernel_rank: jdc.Static[int | None] = None  # keep only the largest ĝ_ij rows in S_j
    repulsion: jdc.Static[bool] = True  # False drops ∇k (tests: particles then collapse)
    # Convergence controls (docs/formulation.md); the defaults here are the paper's update.
    step_control: jdc.Static[bool] = False  # per-particle accept/reject + LM damping
    damping_up: float | jax.Array = 4.0
    damping_down: float | jax.Array = 1.0 / 3.0
    damping_max: float | jax.Array = 1e4
    repulsion_half_life: float | jax.Array = 0.0  # iterations; 0 = constant β = 1
    polish: jdc.Static[bool] = False
    polish_interaction: float | jax.Array = 0.0  # > 0: also polish once max k_ij is below
    polish_at: int | jax.Array = 0  # > 0: polish from this iteration on at the latest
    stop_window: int | jax.Array = 0  # 0 = run to the cap (the paper)
    stop_tol: float | jax.Array = 1e-3
    gn: GNParams = GNParams()


@jdc.pytree_dataclass
class SteinState:
    """:class:`_common.OptimizerState` of TSVEC / SE."""

    X: jax.Array  # (N, T, 7)
    V: jax.Array  # (N,)
    best: Best
    done: jax.Array  # () stopping rule met
    iterations: jax.Array  # () int32 iterations done
    mu: jax.Array  # (N,) damping per particle
    phase: jax.Array  # () 0 = Stein, 1 = polish (independent damped GN)
    best_V: jax.Array  # () lowest V seen
    V_ref: jax.Array  # () lowest V seen at the last window check
    gn_done: jax.Array  # (N,) polish: GN's own stopping rule met
    interaction: jax.Array  # () max_{i≠j} k_ij at the last Stein step (1 before the first)
    # The linearisation at X (N-batched): the trial point of a Stein step is linearised instead
    # of only evaluated, so an accepted step's linearisation is the next step's (one
    # linearisation per iteration instead of a linearisation and an energy: −25 % at N = 100).
    # The polish phase's GN steps do the same.
    lin: _energy.Linearization


def stein_init(problem: Problem, params: SteinParams, X0: jax.Array) -> SteinState:
    """State at the particles X0 (N, T, 7): Stein phase, damping ``params.damping``."""
    N = X0.shape[0]
    lin = batched_linearize(problem, X0)
    V = energies(lin)
    best = jnp.min(jnp.where(jnp.isfinite(V), V, jnp.inf))
    state = SteinState(
        X=X0,
        V=V,
        best=Best.of(X0, V),
        done=jnp.bool_(False),
        iterations=jnp.int32(0),
        mu=jnp.full((N,), params.damping, X0.dtype),
        phase=jnp.int32(0),
        best_V=best,
        V_ref=best,
        gn_done=jnp.zeros((N,), bool),
        interaction=jnp.asarray(1.0, X0.dtype),
        lin=lin,
    )
    return settle_particles(state, N)


def _directions(params: SteinParams, Xc: jax.Array, gc: jax.Array, j: jax.Array, beta):
    """φ_j (T, 6), transported kernel gradients β ĝ_ij (6 components (N, T)) and k_ij (N,).

    ``Xc`` (7, N, T) and ``gc`` (6, N, T) are the particles and gradients as component arrays
    (:mod:`._pairs`, which has the closed-form kernel gradient
    ``∇_t exp(−‖ξ_t‖²/l) = −(2/l) exp(−‖ξ_t‖²/l) J_r⁻¹(ξ_t)ᵀ ξ_t``).
    """
    N = Xc.shape[1]
    k, drive, g_hat = _pairs.kernel_row(
        Xc[:, j],
        Xc,
        gc,
        params.kernel_length,
        params.kernel,
        params.kernel_normalize,
        beta,
        params.repulsion,
    )
    phi = (
        jnp.stack([d + jnp.sum(c, axis=0) for d, c in zip(drive, g_hat, strict=True)], axis=-1) / N
    )
    return phi, g_hat, k


def _kernel_columns(params, g_hat, k):
    """``κ_j = Σ_i k_ij² / N`` (N,) and the kernel-gradient columns of every particle j's
    system, ``ĝ_ij / √N`` as (N_j, T, 6, M) (the M strongest when ``kernel_rank`` < N).

    Args: g_hat: 6 arrays (N_j, N_i, T) (components of ĝ_ij); k (N_j, N_i) kernel values.
    """
    N = k.shape[0]
    kappa = jnp.sum(k**2, axis=-1) / N
    if params.kernel_rank is not None and params.kernel_rank < N:
        # Keep the M largest kernel-gradient columns: the others are ~0 once particles
        # separate, and each costs O(6T·(S+M)) in the capacitance matrix.
        norms = sum(jnp.sum(c**2, axis=-1) for c in g_hat)  # (N_j, N_i)
        _, top = jax.lax.top_k(norms, params.kernel_rank)
        g_hat = tuple(jnp.take_along_axis(c, top[..., None], axis=1) for c in g_hat)
    g_cols = jnp.stack([jnp.swapaxes(c, 1, 2) for c in g_hat], axis=2)  # (N, T, 6, M)
    return kappa, g_cols / jnp.sqrt(N)


def _structured_solve(band, Je, g_cols, kappa, phi):
    """One particle's α (T, 6) from its band (T, 3, 6, 6), J_e (T, 3, S), kernel columns
    (T, 6, M), κ and φ (T, 6)."""
    # The ergodic columns act on translations only: their ω rows are zeros, written here
    # together with the kernel columns in one pass (no padded (N, T, 6, S) copy of J_e).
    U = jnp.concatenate(
        [jnp.concatenate([jnp.sqrt(kappa) * Je, jnp.zeros_like(Je)], axis=1), g_cols], axis=-1
    )
    return _linalg.solve_banded_lowrank(band, U, phi)


def stein_directions(
    params: SteinParams,
    X: jax.Array,
    g: jax.Array,
    band_all: jax.Array,
    Je_all: jax.Array,
    mu: jax.Array | None = None,
    beta: jax.Array | float = 1.0,
) -> tuple[jax.Array, jax.Array]:
    """Update directions α (N, T, 6) and each particle's strongest interaction (N,).

    Args:
        X: (N, T, 7) particles; g: (N, T, 6) right-perturbation gradients of V;
        band_all: (N, T, 3, 6, 6) banded part of each H_i; Je_all: (N, T, 3, r) low-rank
            columns of each H_i acting on the translations (the ergodic Jacobian,
            ``H_i = band_i + Σ_a u_a u_aᵀ`` with ``u_a = (Je_i[..., a], 0)``). Ignored when not
            preconditioned.
        mu: (N,) damping per particle (default ``params.damping`` for all).
        beta: repulsion weight.

    Returns: α and ``max_{i≠j} k_ij`` for every j.

    The kernel terms of all pairs are computed together (batched over j); then each
    particle's system ``(Σ_i k_ij² H_i / N + μ_j κ_j I + Ĝ_j Ĝ_jᵀ / N) α_j = φ_j`` is solved on
    its own (:func:`_devices.particle_map`: split over the host's devices), as banded plus
    low-rank: ``Σ_i k_ij² band_i / N + μ_j κ_j I`` plus the columns ``√κ_j (J_e,j, 0)`` and
    ``ĝ_ij / √N``, where the ergodic part of ``Σ_i k_ij² H_i`` is approximated by particle
    j's own (docs/optimizers.md).
    """
    N, T = X.shape[:2]
    mu = jnp.full((N,), params.damping, X.dtype) if mu is None else mu
    Xc, gc = _pairs.to_components(X), _pairs.to_components(g)
    # phi (N, T, 6); g_hat: 6 × (N_j, N_i, T); k (N_j, N_i)
    phi, g_hat, k = jax.vmap(lambda j: _directions(params, Xc, gc, j, beta))(jnp.arange(N))
    others = jnp.where(jnp.eye(N, dtype=bool), 0.0, k)
    k_other = jnp.max(others, axis=-1) if N > 1 else jnp.zeros((N,), X.dtype)
    if not params.preconditioned:
        return phi, k_other
    k2 = k**2 / N
    if params.precond == "exact":

        def dense_H(a):
            U = jnp.concatenate([a[1], jnp.zeros_like(a[1])], axis=1).reshape(6 * T, -1)
            return _linalg.band_to_dense(a[0]) + U @ U.T

        H_all = jax.lax.map(dense_H, (band_all, Je_all))  # (N, 6T, 6T)
        Gf = jnp.stack(g_hat, axis=-1).reshape(N, N, -1)  # (N_j, N_i, 6T)

        def exact(a):
            phi_j, k2_j, G_j, mu_j = a
            S = jnp.einsum("i,iab->ab", k2_j, H_all) + G_j.T @ G_j / N
            S = S + mu_j * jnp.sum(k2_j) * jnp.eye(6 * T, dtype=X.dtype)
            return jnp.linalg.solve(S, phi_j.reshape(-1)).reshape(T, 6)

        return particle_map(exact, (phi, k2, Gf, mu), batch_size=STEIN_BATCH), k_other
    kappa, g_cols = _kernel_columns(params, g_hat, k)
    bands = jnp.einsum("ji,itkab->jtkab", k2, band_all)  # Σ_i k_ij² band_i / N, every j
    bands = jax.vmap(_linalg.add_diagonal)(bands, mu * kappa)
    alpha = particle_map(
        lambda a: _structured_solve(*a), (bands, Je_all, g_cols, kappa, phi), STEIN_BATCH
    )
    return alpha, k_other


def stein_update(
    params: SteinParams, X: jax.Array, g: jax.Array, band_all: jax.Array, Je_all: jax.Array
) -> jax.Array:
    """Update directions α (N, T, 6) with the paper's damping (see :func:`stein_directions`)."""
    return stein_directions(params, X, g, band_all, Je_all)[0]


def _stein_phase(problem: Problem, state: SteinState, params: SteinParams) -> SteinState:
    X, lin = state.X, state.lin
    g = jax.vmap(_energy.gradient)(lin)  # (N, T, 6)
    band_all = jax.vmap(_energy.gn_band)(lin)  # (N, T, 3, 6, 6)
    hl = jnp.asarray(params.repulsion_half_life, X.dtype)
    beta = jnp.where(hl > 0, 0.5 ** (state.iterations.astype(X.dtype) / jnp.maximum(hl, 1e-9)), 1.0)
    alpha, k_other = stein_directions(params, X, g, band_all, lin.J_ergodic, state.mu, beta)
    X_try = _lie.normalize(_lie.rplus(X, params.step * alpha))
    lin_try = batched_linearize(problem, X_try)
    V_try = energies(lin_try)
    if params.step_control:
        accept = jnp.isfinite(V_try) & (V_try <= state.V)
        X_new = jnp.where(accept[:, None, None], X_try, X)
        V_new = jnp.where(accept, V_try, state.V)
        lin_new = jax.tree_util.tree_map(
            lambda a, b: jnp.where(accept.reshape((-1,) + (1,) * (a.ndim - 1)), a, b),
            lin_try,
            lin,
        )
        mu = jnp.where(accept, state.mu * params.damping_down, state.mu * params.damping_up)
        mu = jnp.clip(mu, params.damping, params.damping_max)
    else:
        X_new, V_new, lin_new, mu = X_try, V_try, lin_try, state.mu
    return dataclasses.replace(
        state, X=X_new, V=V_new, mu=mu, interaction=jnp.max(k_other), lin=lin_new
    )


def _polish_phase(problem: Problem, state: SteinState, params: SteinParams) -> SteinState:
    X, V, mu, done, _, lin = particle_map(
        lambda a: gn_step_one(problem, params.gn, *a),
        (state.X, state.V, state.mu, state.gn_done, jnp.zeros_like(state.V, jnp.int32), state.lin),
        batch_size=MAP_BATCH,
    )
    return dataclasses.replace(state, X=X, V=V, mu=mu, gn_done=done, lin=lin)


def stein_step(problem: Problem, state: SteinState, params: SteinParams) -> SteinState:
    """One iteration: a Stein step (or a polish step), then the phase/stopping bookkeeping.

    ``iterations`` is left to :func:`_common.run_chunk`, which adds the step once applied.
    """
    if params.polish:
        s = jax.lax.cond(
            state.phase == 1,
            lambda st: _polish_phase(problem, st, params),
            lambda st: _stein_phase(problem, st, params),
            state,
        )
    else:
        s = _stein_phase(problem, state, params)
    it = s.iterations + 1
    best = jnp.minimum(s.best_V, jnp.min(jnp.where(jnp.isfinite(s.V), s.V, jnp.inf)))
    window = jnp.asarray(params.stop_window, jnp.int32)
    check = (window > 0) & (it % jnp.maximum(window, 1) == 0)
    rel = (s.V_ref - best) / jnp.maximum(jnp.abs(s.V_ref), 1e-30)
    stagnated = check & (rel < params.stop_tol)
    V_ref = jnp.where(check, best, s.V_ref)
    if params.polish:
        separated = s.interaction < params.polish_interaction
        due = (params.polish_at > 0) & (it >= params.polish_at)
        to_polish = (s.phase == 0) & (stagnated | separated | due)
        finished = (s.phase == 1) & (stagnated | jnp.all(s.gn_done))
        phase = jnp.where(to_polish, 1, s.phase)
        # Polish starts from the Stein phase's damping, a fresh GN stopping state.
        gn_done = jnp.where(to_polish, False, s.gn_done)
        V_ref = jnp.where(to_polish, best, V_ref)
    else:
        finished, phase, gn_done = stagnated, s.phase, s.gn_done
    return dataclasses.replace(
        s,
        phase=phase.astype(jnp.int32),
        done=s.done | finished,
        best_V=best,
        V_ref=V_ref,
        gn_done=gn_done,
    )


def stein_chunk(
    problem: Problem, params: SteinParams, state: SteinState, n_steps: jax.Array
) -> tuple[SteinState, ChunkTrace]:
    """Up to ``n_steps`` Stein iterations (see :func:`_common.run_chunk` for the outputs)."""
    return run_chunk(lambda s: stein_step(problem, s, params), state, n_steps)
