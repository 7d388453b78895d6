"""Damped Gauss–Newton on SE(3) (the paper's CHOMP-like "GN") and its batch version.

One iteration for a trajectory X with linearisation ``r + J δ``:

1. ``(JᵀJ + μ I) δ = −Jᵀ r``, solved with the block-banded + low-rank structure (``_linalg``);
2. backtracking line search ``η = 1, ½, ¼ …`` on ``X ⊕ ηδ`` with the Armijo condition
   ``V(X ⊕ ηδ) ≤ V(X) + c₁ η ∇Vᵀδ`` (the neighbour sets are recomputed at each trial point).
   Each trial point is linearised, not only evaluated: the accepted one's linearisation is the
   next iteration's (usually the first trial is accepted: one linearisation per iteration
   instead of a linearisation and an energy);
3. adaptive damping: a full step (η = 1) shrinks μ by ``damping_down``, a shortened step grows it
   by ``damping_up``, a failed search grows it by ``damping_up²`` and keeps X;
4. the run stops when the relative decrease ``(V_old − V_new)/V_old`` of an accepted step falls
   below ``tol`` (paper: 1e-4), when μ reaches ``damping_max``, or at the iteration cap.

Batch GN runs N independent copies (vmapped): each trajectory has its own η, μ and stopping flag.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import jax_dataclasses as jdc

from .. import _energy, _lie, _linalg
from .._devices import particle_map, settle_particles
from .._problem import Problem
from ._common import MAP_BATCH, Best, ChunkTrace, batched_linearize, energies, run_chunk


@jdc.pytree_dataclass
class GNParams:
    damping: float | jax.Array = 1e-3
    damping_up: float | jax.Array = 4.0
    damping_down: float | jax.Array = 1.0 / 3.0
    damping_min: float | jax.Array = 1e-7
    damping_max: float | jax.Array = 1e5
    tol: float | jax.Array = 1e-4
    armijo: float | jax.Array = 1e-4
    max_backtracks: jdc.Static[int] = 12


@jdc.pytree_dataclass
class GNState:
    """:class:`_common.OptimizerState` of GN / Batch GN."""

    X: jax.Array  # (N, T, 7)
    V: jax.Array  # (N,)
    best: Best
    done: jax.Array  # (N,) bool
    iterations: jax.Array  # () int32
    mu: jax.Array  # (N,)
    iters: jax.Array  # (N,) int32, each trajectory's iterations until it stopped
    lin: _energy.Linearization  # at X (N-batched)


def gn_init(problem: Problem, params: GNParams, X0: jax.Array) -> GNState:
    """State at X0 (N, T, 7): every trajectory with damping ``params.damping``, none stopped."""
    N = X0.shape[0]
    lin = batched_linearize(problem, X0)
    V = energies(lin)
    state = GNState(
        X=X0,
        V=V,
        best=Best.of(X0, V),
        done=jnp.zeros((N,), bool),
        iterations=jnp.int32(0),
        mu=jnp.full((N,), params.damping, X0.dtype),
        iters=jnp.zeros((N,), jnp.int32),
        lin=lin,
    )
    return settle_particles(state, N)


def gn_step_one(problem: Problem, params: GNParams, X, V, mu, done, iters, lin):
    """One damped GN iteration of one trajectory X (T, 7) with its linearisation ``lin`` at X.

    Returns ``(X, V, mu, done, iters, lin)`` after the step (``lin`` at the returned X).
    """
    g = _energy.gradient(lin)
    band = _linalg.add_diagonal(_energy.gn_band(lin), mu)
    delta = -_linalg.solve_banded_lowrank(band, _energy.lowrank_factor(lin), g)
    slope = jnp.sum(g * delta)

    def trial_V(l):
        return l.res.terms()["V"]

    def cond(c):
        k, eta, _, lin_new = c
        V_new = trial_V(lin_new)
        ok = V_new <= V + params.armijo * eta * slope
        return (k < params.max_backtracks) & ~(ok & jnp.isfinite(V_new))

    def body(c):
        k, eta, _, _ = c
        eta = jnp.where(k == 0, 1.0, 0.5 * eta).astype(X.dtype)
        Xn = _lie.normalize(_lie.rplus(X, eta * delta))
        return k + 1, eta, Xn, _energy.linearize(problem, Xn)

    # The loop's initial trial is X itself at V = inf (never accepted; replaced in body).
    lin_inf = dataclasses.replace(
        lin, res=dataclasses.replace(lin.res, ergodic=jnp.full_like(lin.res.ergodic, jnp.inf))
    )
    k, eta, X_new, lin_new = jax.lax.while_loop(
        cond, body, (jnp.int32(0), jnp.asarray(2.0, X.dtype), X, lin_inf)
    )
    V_new = trial_V(lin_new)
    accepted = jnp.isfinite(V_new) & (V_new <= V + params.armijo * eta * slope) & (slope < 0)
    rel = (V - V_new) / jnp.maximum(jnp.abs(V), 1e-30)
    mu_new = jnp.where(
        accepted,
        jnp.where(k == 1, mu * params.damping_down, mu * params.damping_up),
        mu * params.damping_up**2,
    )
    mu_new = jnp.clip(mu_new, params.damping_min, params.damping_max)
    stop = (accepted & (rel < params.tol)) | (mu_new >= params.damping_max)
    # Frozen trajectories keep everything.
    keep = done | ~accepted
    return (
        jnp.where(keep, X, X_new),
        jnp.where(keep, V, V_new),
        jnp.where(done, mu, mu_new),
        done | stop,
        jnp.where(done, iters, iters + 1),
        jax.tree_util.tree_map(lambda a, b: jnp.where(keep, a, b), lin, lin_new),
    )


def gn_chunk(
    problem: Problem, params: GNParams, state: GNState, n_steps: jax.Array
) -> tuple[GNState, ChunkTrace]:
    """Up to ``n_steps`` GN iterations for every trajectory (stops early once all have stopped).

    See :func:`_common.run_chunk` for the outputs.
    """

    def step(s: GNState) -> GNState:
        X, V, mu, done, iters, lin = particle_map(
            lambda a: gn_step_one(problem, params, *a),
            (s.X, s.V, s.mu, s.done, s.iters, s.lin),
            batch_size=MAP_BATCH,
        )
        return dataclasses.replace(s, X=X, V=V, mu=mu, done=done, iters=iters, lin=lin)

    return run_chunk(step, state, n_steps)
