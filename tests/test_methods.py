"""The method registry (``tsvec_core.METHODS``): consistent specs, one interface, its readers.

That every method lowers the energy through ``plan()`` by a stated factor is
``tests/test_optimizers.py::test_each_method_lowers_energy`` (parametrised over the registry).
"""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from tsvec_core import METHODS, Method, PlanConfig, TsvecInputError, method_spec
from tsvec_core._optimizers._common import MAX_CHUNK
from tsvec_core._problem import farthest_roi_pair, initial_trajectories
from tsvec_core._synthetic import sphere_problem


@pytest.fixture(scope="module")
def small():
    # Same shapes as tests/test_optimizers.py: compiled chunks are shared.
    prob, _ = sphere_problem(n_points=900, n_modes=24, steps=24, knn_k=12)
    return prob


def test_every_spec_is_complete_and_named_by_its_key():
    assert list(METHODS) == ["tsvec", "se", "gn", "batch-gn", "lbfgs", "ipopt"]
    labels = [m.label for m in METHODS.values()]
    assert len(set(labels)) == len(labels)
    for name, spec in METHODS.items():
        assert isinstance(spec, Method) and spec.name == name and method_spec(name) is spec
        assert spec.label and spec.summary
        # One way to run: a jitted chunk or a host loop.
        assert (spec.chunk is None) != (spec.solve is None), name
        assert set(spec.presets) == {"paper", "fast"}
        for preset in spec.presets:
            cfg = PlanConfig.preset(preset, name).validated()
            assert cfg.method == name
            assert (cfg.n_particles > 1) == spec.particles
            if not spec.preconditioned:
                assert not cfg.step_control and not cfg.polish
    assert {n for n, s in METHODS.items() if s.stein} == {"tsvec", "se"}
    assert {n for n, s in METHODS.items() if s.solve is not None} == {"ipopt"}


def test_unknown_method_and_preset_name_the_choices():
    with pytest.raises(TsvecInputError, match="choose one of tsvec, se, gn"):
        method_spec("nope")
    with pytest.raises(TsvecInputError, match="unknown preset"):
        PlanConfig.preset("slow", "gn")


def test_registry_is_read_only():
    with pytest.raises(TypeError):
        METHODS["x"] = METHODS["gn"]  # type: ignore[index]
    with pytest.raises(dataclasses.FrozenInstanceError):
        METHODS["gn"].label = "x"  # type: ignore[misc]


@pytest.mark.parametrize("name", [n for n, s in METHODS.items() if s.chunk is not None])
def test_chunked_state_carries_the_protocol_fields(small, name):
    """init/chunk of every jitted method: X, V, best, done, iterations, and the trace."""
    spec = METHODS[name]
    cfg = PlanConfig.fast(name, n_particles=4, iters=3).validated()
    N = cfg.n_particles
    ends = farthest_roi_pair(np.asarray(small.points), np.asarray(small.roi))
    X0 = jnp.asarray(initial_trajectories(ends, 24, N, seed=0, noise_std=cfg.init_noise))
    params = spec.params(cfg)
    s0 = spec.init(small, params, X0)
    n_out = 1 if name == "lbfgs" else N  # L-BFGS optimises the first trajectory only
    assert s0.X.shape == (n_out, 24, 7) and s0.V.shape == (n_out,) and int(s0.iterations) == 0
    np.testing.assert_array_equal(np.asarray(s0.best.V), np.asarray(s0.V))
    s1, trace = spec.chunk(small, params, s0, jnp.int32(3))
    steps = int(trace.steps)
    assert trace.V.shape == (MAX_CHUNK, n_out) and not bool(trace.diverged)
    assert 1 <= steps <= 3 and int(s1.iterations) == steps
    assert np.all(np.isfinite(np.asarray(trace.V)[:steps]))
    assert np.all(np.asarray(s1.best.V) <= np.asarray(s0.best.V))
    assert np.asarray(s1.done).dtype == bool


def test_cli_and_bench_read_the_registry():
    from app import bench, cli

    p = cli.plan_parser()
    (method,) = [a for a in p._actions if a.dest == "method"]
    assert tuple(method.choices) == tuple(METHODS)
    # Every benchmark entry is a core method (plus settings); its label is derived.
    for e in bench.ENTRIES:
        assert e.core in METHODS
        assert bench.METHOD_LABEL[e.name].startswith(METHODS[e.core].label)
    assert bench.METHOD_LABEL["tsvec-paper"] == "TSVEC (paper update)"
    assert set(bench.SINGLE) == {n for n, s in METHODS.items() if not s.particles}
    assert {bench.core_method(m) for m in bench.METHOD_ORDER} == set(METHODS)
