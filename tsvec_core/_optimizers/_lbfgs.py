"""L-BFGS baseline: optax L-BFGS with its zoom line search on raw (quaternion, position) numbers.

The paper's manifold-unaware baseline: the 7 numbers per waypoint (``wxyz`` + ``xyz``) are
treated as Euclidean parameters, the energy is evaluated on the normalised quaternion, the
gradient comes from autodiff, and after each update the quaternions are projected back onto the
unit sphere. The run stops when the relative decrease of V falls below ``tol`` or at the cap.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import jax_dataclasses as jdc
import optax

from .. import _energy, _lie
from .._problem import Problem
from ._common import Best, ChunkTrace, run_chunk


@jdc.pytree_dataclass
class LbfgsParams:
    tol: float | jax.Array = 1e-4  # stop below this relative decrease of V
    memory: jdc.Static[int] = 10  # L-BFGS history length


@jdc.pytree_dataclass
class LbfgsState:
    """:class:`_common.OptimizerState` of L-BFGS (one trajectory)."""

    X: jax.Array  # (1, T, 7)
    V: jax.Array  # (1,)
    best: Best
    done: jax.Array  # (1,)
    iterations: jax.Array  # () int32
    opt_state: optax.OptState


def _solver(memory: int) -> optax.GradientTransformationExtraArgs:
    return optax.lbfgs(memory_size=memory)


def _fun(problem: Problem):
    return lambda params: _energy.energy(problem, _lie.normalize(params))


def lbfgs_init(problem: Problem, params: LbfgsParams, X0: jax.Array) -> LbfgsState:
    """State at the first trajectory of X0 (N, T, 7) (the others are not used)."""
    x = X0[0]
    V = _energy.energy(problem, x)[None]
    return LbfgsState(
        X=X0[:1],
        V=V,
        best=Best.of(X0[:1], V),
        done=jnp.zeros((1,), bool),
        iterations=jnp.int32(0),
        opt_state=_solver(params.memory).init(x),
    )


def lbfgs_chunk(
    problem: Problem, params: LbfgsParams, state: LbfgsState, n_steps: jax.Array
) -> tuple[LbfgsState, ChunkTrace]:
    """Up to ``n_steps`` L-BFGS iterations (see :func:`_common.run_chunk` for the outputs)."""
    fun = _fun(problem)
    solver = _solver(params.memory)
    value_and_grad = optax.value_and_grad_from_state(fun)

    def step(s: LbfgsState) -> LbfgsState:
        x = s.X[0]
        value, grad = value_and_grad(x, state=s.opt_state)
        updates, opt_state = solver.update(
            grad, s.opt_state, x, value=value, grad=grad, value_fn=fun
        )
        new = _lie.normalize(optax.apply_updates(x, updates))
        V_new = fun(new)
        ok = jnp.isfinite(V_new)
        rel = (s.V[0] - V_new) / jnp.maximum(jnp.abs(s.V[0]), 1e-30)
        stop = ~ok | (rel < params.tol)
        return dataclasses.replace(
            s,
            X=jnp.where(ok, new[None], s.X),
            V=jnp.where(ok, V_new[None], s.V),
            opt_state=opt_state,
            done=s.done | stop,
        )

    return run_chunk(step, state, n_steps)
