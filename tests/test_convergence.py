"""TSVEC convergence machinery: best-iterate bookkeeping, the stopping rule, the variant switches.

Issue 10: the returned plan is the best iterate seen (per particle and overall), a run stops
when its best V stagnates, and every convergence switch changes the result.
"""

import dataclasses

import jax
import jax.numpy as jnp
import jax_dataclasses as jdc
import numpy as np
import pytest

from tsvec_core import PlanConfig, plan
from tsvec_core._optimizers._common import Best, batched_energy, run_chunk
from tsvec_core._synthetic import sphere_problem


@pytest.fixture(scope="module")
def small():
    # Same shapes as tests/test_plan.py and tests/test_optimizers.py: compiled chunks are shared.
    prob, _ = sphere_problem(n_points=900, n_modes=24, steps=24, knn_k=12)
    return prob


@jdc.pytree_dataclass
class _Toy:
    X: jax.Array  # (N, T, 7)
    V: jax.Array  # (N,)
    best: Best
    done: jax.Array
    iterations: jax.Array
    k: jax.Array


def _toy(X, V):
    return _Toy(X=X, V=V, best=Best.of(X, V), done=jnp.bool_(False), iterations=jnp.int32(0), k=0)


def test_run_chunk_keeps_the_best_iterate_per_particle():
    """V per step follows a scripted sequence that rises at the end: the best is the minimum."""
    seq = jnp.asarray([[5.0, 9.0], [3.0, 8.0], [1.0, 7.5], [4.0, 7.0], [6.0, 9.5]])

    def step(s):
        V = seq[s.k]
        X = jnp.broadcast_to(V[:, None, None], s.X.shape)  # pose entries encode the step's V
        return dataclasses.replace(s, X=X, V=V, k=s.k + 1)

    s0 = _toy(jnp.full((2, 3, 7), 10.0), jnp.asarray([10.0, 10.0]))
    s, trace = jax.jit(run_chunk, static_argnums=0)(step, s0, jnp.int32(5))
    assert int(trace.steps) == 5 and not bool(trace.diverged) and int(s.iterations) == 5
    np.testing.assert_allclose(np.asarray(s.V), [6.0, 9.5])  # the last iterate is worse …
    np.testing.assert_allclose(np.asarray(s.best.V), [1.0, 7.0])  # … the best is kept
    np.testing.assert_allclose(np.asarray(s.best.X)[:, 0, 0], [1.0, 7.0])
    np.testing.assert_allclose(np.asarray(trace.V)[:5], np.asarray(seq))


def test_run_chunk_stops_before_a_non_finite_step():
    def step(s):
        V = jnp.where(s.k >= 2, jnp.nan, 3.0 - s.k) * jnp.ones(2)
        return dataclasses.replace(s, X=s.X + 1.0, V=V, k=s.k + 1)

    s0 = _toy(jnp.zeros((2, 3, 7)), jnp.full(2, 5.0))
    s, trace = run_chunk(step, s0, jnp.int32(10))
    assert bool(trace.diverged) and int(trace.steps) == 2 and int(s.iterations) == 2
    assert np.all(np.isfinite(np.asarray(s.V))) and float(s.X[0, 0, 0]) == 2.0
    np.testing.assert_allclose(np.asarray(s.best.V), [2.0, 2.0])


def test_plan_returns_best_iterate_when_the_last_is_worse(small):
    """The paper's update with a full step (τ = 1, no step control) oscillates on this problem:
    the result must be the lowest V seen, not the last iterate (which is worse)."""
    cfg = PlanConfig.fast("tsvec", n_particles=4, iters=60, step=1.0, variant="paper")
    res = plan(small, cfg)
    assert res.status == "max_iters", res.status
    last = np.asarray(batched_energy(small, jnp.asarray(res.last_particles)))
    seen = np.nanmin(res.V_history_all, axis=0)  # each particle's lowest V over the run
    # The run really ended above its best (for most particles; which ones depends on rounding).
    assert np.sum(last > seen + 1e-6) >= 2, (last, seen)
    np.testing.assert_allclose(res.V, seen, rtol=1e-4)
    assert res.V[res.best_index] == pytest.approx(float(np.min(seen)), rel=1e-4)
    assert np.all(np.diff(res.V_history) <= 0)  # the reported history never goes up
    assert res.V_history[-1] == pytest.approx(res.V[res.best_index], rel=1e-4)


def test_cancelled_run_returns_its_best(small):
    snaps = []

    def cb(s):
        snaps.append(s)
        return len(snaps) < 3

    cfg = PlanConfig.fast("tsvec", n_particles=4, iters=400, step=1.0, variant="paper")
    res = plan(small, dataclasses.replace(cfg, report_every=0.01), on_progress=cb)
    assert res.status == "cancelled"
    s = snaps[-1]
    assert s.best_V[s.best] == pytest.approx(float(np.min(s.best_V)))
    assert np.all(s.best_V <= s.V * (1 + 1e-6))  # a particle's best is never above its current
    np.testing.assert_allclose(res.V, s.best_V, rtol=1e-4)
    np.testing.assert_allclose(res.best_poses, s.best_poses)


def test_stopping_rule_ends_a_stagnating_run(small):
    base = PlanConfig.fast("tsvec", n_particles=4, iters=400)
    capped = plan(small, dataclasses.replace(base, variant="paper", iters=60))
    assert capped.status == "max_iters" and capped.iterations == 60
    stopped = plan(small, dataclasses.replace(base, polish=False, stop_window=10, stop_tol=1e-2))
    assert stopped.status == "converged", stopped.message
    assert stopped.iterations < 400 and stopped.iterations % 10 == 0
    # At the stop the best V improved by less than 1 % over the last window.
    h = stopped.V_history
    assert (h[-11] - h[-1]) / h[-11] < 1e-2
    # A tolerance of 0 never triggers: the run goes to its cap.
    never = plan(small, dataclasses.replace(base, iters=40, polish=False, stop_tol=0.0))
    assert never.status == "max_iters" and never.iterations == 40


def test_time_limit_stops_the_run(small):
    cfg = PlanConfig.fast("tsvec", n_particles=4, iters=100_000, time_limit=0.5, stop_window=0)
    res = plan(small, dataclasses.replace(cfg, report_every=0.05))
    assert res.status == "time_limit" and res.iterations < 100_000


def test_robust_tsvec_never_raises_a_particle_above_its_start_and_converges(small):
    res = plan(small, PlanConfig.fast("tsvec", n_particles=4, iters=300))
    V0 = np.asarray(batched_energy(small, jnp.asarray(res.initial_poses)))
    H = res.V_history_all
    # Step control: every particle's V is non-increasing (a rejected step keeps the particle).
    assert np.all(np.diff(np.vstack([V0[None], H]), axis=0) <= 1e-6 * np.abs(H).max())
    assert res.status == "converged", res.message
    assert res.V.min() < V0.min() / 20


@pytest.mark.parametrize(
    "switch",
    [
        dict(variant="paper"),
        dict(kernel="timestep"),
        dict(step_control=False),
        dict(polish=False),
        dict(polish_after=0.1),
        dict(repulsion_half_life=5.0, kernel_length=5.0),  # a kernel wide enough to interact
        dict(stop_window=5, stop_tol=0.2),
    ],
)
def test_each_switch_changes_the_result(small, switch):
    # τ = 1: long enough that some steps would raise V, so step control has work to do.
    base = PlanConfig.fast("tsvec", n_particles=4, iters=40, step=1.0)
    shared = {k: v for k, v in switch.items() if k == "kernel_length"}
    ref = plan(small, dataclasses.replace(base, **shared))
    other = plan(small, dataclasses.replace(base, **switch))
    differs = (
        other.iterations != ref.iterations or np.abs(other.particles - ref.particles).max() > 1e-5
    )
    assert differs, switch
    for k, v in switch.items():
        assert getattr(other.config, k) == v  # the resolved config records the switch


def test_variant_defaults_resolve_and_are_recorded():
    robust = PlanConfig.fast("tsvec").validated()
    paper = PlanConfig.fast("tsvec", variant="paper").validated()
    assert robust.kernel == "trajectory" and robust.step_control and robust.polish
    assert paper.kernel == "timestep" and not paper.step_control and not paper.polish
    assert paper.stop_window == 0 and robust.stop_window > 0
    se = PlanConfig.fast("se").validated()  # SE: no preconditioner, so no LM / polish
    assert not se.step_control and not se.polish
    explicit = PlanConfig.fast("tsvec", variant="paper", kernel="trajectory").validated()
    assert explicit.kernel == "trajectory"  # an explicit setting wins over the variant's
    assert robust.to_dict()["kernel"] == "trajectory"
