"""L-BFGS baseline: optax L-BFGS with its zoom line search on raw (quaternion, position) numbers.

The paper's manifold-unaware baseline: the 7 numbers per waypoint (``wxyz`` + ``xyz``) are
treated as Euclidean parameters, the energy is evaluated on the normalised quaternion, the
gradient comes from autodiff, and after each update the quaternions are projected back onto the
unit sphere. The run stops when the relative decrease of V falls below ``tol`` or at the cap.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jax_dataclasses as jdc
import optax

from .. import _energy, _lie
from .._problem import Problem
from ._common import run_chunk


@jdc.pytree_dataclass
class LbfgsState:
    X: jax.Array  # (1, T, 7)
    V: jax.Array  # (1,)
    opt_state: optax.OptState
    done: jax.Array  # (1,)
    iters: jax.Array  # (1,)


def _solver(memory: int = 10) -> optax.GradientTransformationExtraArgs:
    return optax.lbfgs(memory_size=memory)


def _fun(problem: Problem):
    return lambda params: _energy.energy(problem, _lie.normalize(params))


def lbfgs_init(problem: Problem, X0: jax.Array, memory: int = 10) -> LbfgsState:
    params = X0[0]
    return LbfgsState(
        X=X0[:1],
        V=_energy.energy(problem, params)[None],
        opt_state=_solver(memory).init(params),
        done=jnp.zeros((1,), bool),
        iters=jnp.zeros((1,), jnp.int32),
    )


def lbfgs_chunk(
    problem: Problem, state: LbfgsState, tol: jax.Array, n_steps: jax.Array, best, memory: int = 10
):
    """Up to ``n_steps`` L-BFGS iterations (see :func:`_common.run_chunk` for the outputs)."""
    fun = _fun(problem)
    solver = _solver(memory)
    value_and_grad = optax.value_and_grad_from_state(fun)

    def step(s: LbfgsState) -> LbfgsState:
        params = s.X[0]
        value, grad = value_and_grad(params, state=s.opt_state)
        updates, opt_state = solver.update(
            grad, s.opt_state, params, value=value, grad=grad, value_fn=fun
        )
        new = _lie.normalize(optax.apply_updates(params, updates))
        V_new = fun(new)
        ok = jnp.isfinite(V_new)
        rel = (s.V[0] - V_new) / jnp.maximum(jnp.abs(s.V[0]), 1e-30)
        stop = ~ok | (rel < tol)
        return LbfgsState(
            X=jnp.where(ok, new[None], s.X),
            V=jnp.where(ok, V_new[None], s.V),
            opt_state=opt_state,
            done=s.done | stop,
            iters=s.iters + 1,
        )

    return run_chunk(step, state, n_steps, best)
