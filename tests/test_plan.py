"""plan(): progress snapshots, cancellation, determinism, divergence handling, config checks."""

import dataclasses

import jax.numpy as jnp
import jax_dataclasses as jdc
import numpy as np
import pytest

from tsvec_core import PlanConfig, TsvecInputError, Weights, plan
from tsvec_core._synthetic import sphere_problem


@pytest.fixture(scope="module")
def small():
    # Same shapes as tests/test_optimizers.py: compiled chunks are shared.
    prob, _ = sphere_problem(n_points=900, n_modes=24, steps=24, knn_k=12)
    return prob


def test_progress_snapshots_and_cancel(small):
    snaps = []

    def cb(s):
        snaps.append(s)
        return len(snaps) < 3

    cfg = PlanConfig.fast("tsvec", n_particles=4, iters=200, report_every=0.01)
    res = plan(small, cfg, on_progress=cb)
    assert res.status == "cancelled" and res.cancelled
    assert len(snaps) == 3
    s = snaps[-1]
    assert s.poses.shape == (4, 24, 7) and s.V.shape == (4,)
    assert set(s.terms) == {"V", "V_s", "V_a", "V_f", "V_e"}
    assert 0 <= s.best < 4 and s.V[s.best] == s.V.min()
    assert [x.iteration for x in snaps] == sorted(x.iteration for x in snaps)
    assert res.iterations == s.iteration < 200
    # Snapshots are copies: mutating one does not touch the result.
    s.poses[...] = 0
    assert np.abs(res.particles).sum() > 0
    assert len(res.V_history) == res.iterations == len(res.time_history)


def test_deterministic_for_a_seed(small):
    cfg = PlanConfig.fast("tsvec", n_particles=4, iters=5, seed=3)
    a = plan(small, cfg)
    b = plan(small, cfg)
    np.testing.assert_array_equal(a.particles, b.particles)
    c = plan(small, dataclasses.replace(cfg, seed=4))
    assert np.abs(a.particles - c.particles).max() > 1e-4


def test_divergence_is_detected_and_last_good_state_kept(small):
    # A huge SE step on stiff smoothness blows up within a few iterations.
    with jdc.copy_and_mutate(small, validate=False) as stiff:
        stiff.weights = Weights(
            smooth=jnp.float32(5e5),
            align=jnp.float32(3.0),
            attach=jnp.float32(3.0),
            ergodic=jnp.float32(0.1),
        )
    res = plan(stiff, PlanConfig.fast("se", n_particles=4, iters=200, step=5.0))
    assert res.status == "diverged", res.status
    assert "non-finite" in res.message
    assert np.all(np.isfinite(res.particles)) and np.all(np.isfinite(res.V))


@pytest.mark.parametrize(
    "bad",
    [
        dict(n_particles=0),
        dict(n_particles=-1),
        dict(iters=0),
        dict(step=float("nan")),
        dict(kernel_length=-1.0),
        dict(n_particles=10**6),
        dict(precond="dense?"),
    ],
)
def test_bad_parameters_raise_clear_errors(small, bad):
    with pytest.raises(TsvecInputError) as exc:
        plan(small, "tsvec", dataclasses.replace(PlanConfig.fast("tsvec"), **bad))
    assert next(iter(bad)) in str(exc.value)


def test_unknown_method(small):
    with pytest.raises(TsvecInputError, match="unknown method"):
        plan(small, "nope")


def test_single_trajectory_methods_force_one_particle():
    cfg = PlanConfig.paper("gn", n_particles=50, init_noise=0.1).validated()
    assert cfg.n_particles == 1 and cfg.init_noise == 0.0
