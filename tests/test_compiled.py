"""The executable cache (tsvec_core._compiled): same results with and without it, entries
reused across calls, and a corrupt, stale or unusable entry falls back to the plain jit."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tsvec_core
from tsvec_core import PlanConfig, plan
from tsvec_core import _compiled as compiled
from tsvec_core._synthetic import sphere_problem


@pytest.fixture
def cache(tmp_path):
    folder = tsvec_core.set_executable_cache(tmp_path / "executables")
    yield folder
    tsvec_core.set_executable_cache(None)


@functools.cache
def _problem():
    return sphere_problem(n_points=400, n_modes=16, steps=12, knn_k=8)[0]


def _config(method: str) -> PlanConfig:
    return PlanConfig.fast(method, n_particles=3, iters=4, report_every=0.01)


def _same(a, b) -> bool:
    return all(
        np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    )


def _outputs(result):
    return (result.best_poses, result.particles, result.V, result.V_history_all, result.terms)


@pytest.mark.parametrize("method", ["tsvec", "gn"])
def test_plan_same_with_and_without_cache(tmp_path, method):
    problem = _problem()
    plain = plan(problem, _config(method))
    tsvec_core.set_executable_cache(tmp_path / "executables")
    programs = (tsvec_core.METHODS[method].init, tsvec_core.METHODS[method].chunk)
    try:
        for f in programs:  # what an earlier test of the same shapes left in memory
            f._programs.clear()
        stored = plan(problem, _config(method))  # exports and stores
        entries = sorted(p.name for p in (tmp_path / "executables").iterdir())
        # A later process: nothing in memory, the entries on disk.
        for f in programs:
            f._programs.clear()
        loaded = plan(problem, _config(method))
    finally:
        tsvec_core.set_executable_cache(None)
    assert any(name.startswith(("stein_chunk", "gn_chunk")) for name in entries), entries
    assert _same(_outputs(plain), _outputs(stored))
    assert _same(_outputs(plain), _outputs(loaded))
    assert plain.iterations == loaded.iterations and plain.status == loaded.status


def _double(x, scale):
    return {"y": x * 2.0 * scale}


def test_corrupt_or_stale_entry_falls_back(cache):
    f = compiled.cached_jit(_double)
    x = jnp.arange(4.0)
    want = jax.jit(_double)(x, 1.5)
    assert _same(f(x, 1.5), want)
    (entry,) = list(cache.iterdir())
    for blob in (b"not a pickle", entry.read_bytes()[:100]):
        entry.write_bytes(blob)
        f._programs.clear()
        assert _same(f(x, 1.5), want)  # no error; the entry is written again
    f._programs.clear()
    assert _same(f(x, 1.5), want)


def test_key_separates_shapes_dtypes_and_static_fields(cache):
    f = compiled.cached_jit(_double)
    f(jnp.arange(4.0), 1.0)
    f(jnp.arange(5.0), 1.0)
    f(jnp.arange(4, dtype=jnp.int32), 1.0)
    assert len(list(cache.iterdir())) == 3
    assert _same(f(jnp.arange(5.0), 2.0), {"y": jnp.arange(5.0) * 4.0})


def test_uncacheable_static_field_uses_plain_jit(cache):
    problem = _problem()
    local = lambda params, q: problem.sdf_fn(params, q)  # noqa: E731 (no stable name)
    tsvec_core.set_executable_cache(None)
    want = plan(problem, _config("gn"))
    tsvec_core.set_executable_cache(cache)
    got = plan(dataclasses.replace(problem, sdf_fn=local), _config("gn"))
    assert not cache.exists()  # nothing stored for the lambda's programs
    assert _same(_outputs(want), _outputs(got))


def test_app_switch(monkeypatch, tmp_path):
    from app import defaults

    monkeypatch.delenv("TSVEC_EXECUTABLE_CACHE", raising=False)
    try:
        assert defaults.enable_executable_cache(tmp_path) == tmp_path / "executables"
        monkeypatch.setenv("TSVEC_EXECUTABLE_CACHE", "0")
        assert defaults.enable_executable_cache(tmp_path) is None
        monkeypatch.setenv("TSVEC_EXECUTABLE_CACHE", str(tmp_path / "x"))
        assert defaults.enable_executable_cache() == tmp_path / "x"
    finally:
        tsvec_core.set_executable_cache(None)


def test_inside_a_trace_and_numpy_leaves(cache):
    f = compiled.cached_jit(_double)
    x = np.arange(4.0)  # float64: jit canonicalises it to float32, so must the cache
    want = jax.jit(_double)(x, 1.5)
    assert _same(f(x, 1.5), want)
    assert _same(f(x, 1.5), want)  # the stored program, called again
    assert _same(jax.jit(lambda v: f(v, 1.5))(x), want)  # tracers: the plain jit inside
