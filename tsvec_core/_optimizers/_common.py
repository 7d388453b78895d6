"""Pieces shared by the optimisers: batched linearisation and energies with bounded memory."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .. import _energy
from .._problem import Problem

# Particles are processed in groups of this size inside lax.map: the ergodic Jacobian gathers a
# (T, K, S) slab of the basis per trajectory, which for 100 particles at once would need ~1.4 GB.
MAP_BATCH = 8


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
