"""Pieces shared by the optimisers: batched linearisation and energies with bounded memory."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .. import _energy
from .._problem import Problem

# Particles are processed one after the other inside lax.map (batch_size=None): the ergodic
# Jacobian gathers a (T, K, S) slab of the basis per trajectory (14 MB at T=200, K=60, S=300);
# vmapping even 4–8 trajectories at once was measured 2–4× slower on this CPU (cache misses),
# and all of them at once would need ~1.4 GB at N = 100.
MAP_BATCH = None
# The per-particle Stein solves are small enough that groups of 4 run fastest (measured).
STEIN_BATCH = 4


def batched_energy(problem: Problem, Xs: jax.Array) -> jax.Array:
    """V for every trajectory, Xs (N, T, 7) -> (N,)."""
    return jax.lax.map(lambda X: _energy.energy(problem, X), Xs, batch_size=MAP_BATCH)


def batched_terms(problem: Problem, Xs: jax.Array) -> dict[str, jax.Array]:
    """Energy terms for every trajectory, dict of (N,)."""
    return jax.lax.map(lambda X: _energy.energy_terms(problem, X), Xs, batch_size=MAP_BATCH)


def batched_linearize(problem: Problem, Xs: jax.Array) -> _energy.Linearization:
    return jax.lax.map(lambda X: _energy.linearize(problem, X), Xs, batch_size=MAP_BATCH)


def finite_or(x: jax.Array, fallback: jax.Array) -> jax.Array:
    return jnp.where(jnp.isfinite(x), x, fallback)


# Iterations per jitted chunk are a *dynamic* trip count (no recompilation when the plan loop
# adapts the chunk length to keep progress reports ~0.3 s apart); the per-iteration V history of
# a chunk goes into a fixed buffer of this length.
MAX_CHUNK = 64


def run_chunk(step_fn, state, n_steps, values_fn, done_fn):
    """Apply ``step_fn`` up to ``n_steps`` (≤ MAX_CHUNK, traced) times, stopping once ``done_fn``.

    Returns (state, history (MAX_CHUNK, N) with NaN past the last step, steps taken).
    """
    N = values_fn(state).shape[0]
    hist = jnp.full((MAX_CHUNK, N), jnp.nan, values_fn(state).dtype)

    def cond(c):
        i, s, _ = c
        return (i < n_steps) & ~done_fn(s)

    def body(c):
        i, s, h = c
        s = step_fn(s)
        return i + 1, s, h.at[i].set(values_fn(s))

    i, state, hist = jax.lax.while_loop(cond, body, (jnp.int32(0), state, hist))
    return state, hist, i
