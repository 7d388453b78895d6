"""Pieces shared by the optimisers: batched linearisation and energies with bounded memory, the
state protocol every method's state follows and the chunk loop of the jitted methods."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Protocol, TypeVar

import jax
import jax.numpy as jnp
import jax_dataclasses as jdc

from .. import _energy
from .._devices import particle_map, settle_particles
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
    return particle_map(lambda X: _energy.energy(problem, X), Xs, batch_size=MAP_BATCH)


def batched_linearize(problem: Problem, Xs: jax.Array) -> _energy.Linearization:
    return particle_map(lambda X: _energy.linearize(problem, X), Xs, batch_size=MAP_BATCH)


def energies(lin: _energy.Linearization) -> jax.Array:
    """V (N,) of N-batched linearisations (their residuals are those of the energy)."""
    return jax.vmap(lambda r: r.terms()["V"])(lin.res)


def finite_or(x: jax.Array, fallback: jax.Array) -> jax.Array:
    return jnp.where(jnp.isfinite(x), x, fallback)


# Iterations per jitted chunk are a *dynamic* trip count (no recompilation when the plan loop
# adapts the chunk length to keep progress reports ~0.3 s apart); the per-iteration V history of
# a chunk goes into a fixed buffer of this length.
MAX_CHUNK = 64


@jdc.pytree_dataclass
class Best:
    """Best iterate seen so far, per particle: X (N, T, 7) and its energy V (N,)."""

    X: jax.Array
    V: jax.Array

    @staticmethod
    def of(X: jax.Array, V: jax.Array) -> Best:
        return Best(X=X, V=jnp.where(jnp.isfinite(V), V, jnp.inf))


class OptimizerState(Protocol):
    """What every optimiser's state carries (each method adds its own fields).

    ``X`` (N, T, 7) the current iterate, ``V`` (N,) its energies, ``best`` each particle's best
    iterate so far, ``done`` (any shape) the method's stopping rule (the run ends once all of it
    is true) and ``iterations`` () int32, the iterations applied since ``init``.
    """

    X: jax.Array
    V: jax.Array
    best: Best
    done: jax.Array
    iterations: jax.Array


@jdc.pytree_dataclass
class ChunkTrace:
    """What one chunk reports besides the new state.

    ``V`` (MAX_CHUNK, N): every particle's V after each step, NaN past the last one; ``steps``
    () the steps applied; ``diverged`` () a step came out non-finite and was not applied (the
    state is the last finite one).
    """

    V: jax.Array
    steps: jax.Array
    diverged: jax.Array


S = TypeVar("S", bound=OptimizerState)


def run_chunk(step_fn: Callable[[S], S], state: S, n_steps: jax.Array) -> tuple[S, ChunkTrace]:
    """Apply ``step_fn`` up to ``n_steps`` (≤ MAX_CHUNK, traced) times: the chunk of every method.

    ``step_fn`` maps a state to the next one and leaves ``best`` and ``iterations`` alone: this
    loop keeps them. The chunk ends early once all of ``done`` is true. A step whose X or V is
    not finite is not applied: the chunk ends with the last finite state and
    ``trace.diverged`` set, so the caller never has to roll back. ``best`` is updated after
    every step (a particle's best only improves).
    """
    N = state.V.shape[0]
    hist = jnp.full((MAX_CHUNK, N), jnp.nan, state.V.dtype)

    def cond(c):
        i, s, _, bad = c
        return (i < n_steps) & ~jnp.all(s.done) & ~bad

    def body(c):
        i, s, h, _ = c
        s_new = step_fn(s)
        ok = jnp.all(jnp.isfinite(s_new.V)) & jnp.all(jnp.isfinite(s_new.X))
        s = jax.tree_util.tree_map(lambda new, old: jnp.where(ok, new, old), s_new, s)
        b = s.best
        better = s.V < b.V
        b = Best(X=jnp.where(better[:, None, None], s.X, b.X), V=jnp.where(better, s.V, b.V))
        s = dataclasses.replace(s, best=b, iterations=s.iterations + ok.astype(jnp.int32))
        h = h.at[i].set(jnp.where(ok, s.V, jnp.nan))
        return i + ok.astype(jnp.int32), s, h, ~ok

    i, state, hist, bad = jax.lax.while_loop(
        cond, body, (jnp.int32(0), state, hist, jnp.bool_(False))
    )
    return settle_particles(state, N), ChunkTrace(V=hist, steps=i, diverged=bad)
