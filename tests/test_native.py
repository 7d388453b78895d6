"""The native CPU kernels (tsvec_core/_native_kernels.cc) against their JAX references.

Values and gradients of every kernel on odd shapes (the vector tails, more than four weight
rows, batches from vmap), the k-smallest selection's order on ties and NaN, the energy and its
linearisation with and without the kernels, and the build's modes and failures. Skipped (with
the reason) when the kernels cannot be built here; CI sets ``TSVEC_NATIVE=require`` so that
there they cannot be skipped.
"""

from __future__ import annotations

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tsvec_core import TsvecInputError, _basis_ops, _native

STATUS = _native.native_status()
needs_native = pytest.mark.skipif(
    not STATUS.available, reason=f"native kernels unavailable: {STATUS.reason}"
)


def _data(P, S, batch, T, K, R, seed=0):
    rng = np.random.default_rng(seed)
    basis = jnp.asarray(rng.normal(size=(P, S)), jnp.float32)
    idx = jnp.asarray(rng.integers(0, P, size=(*batch, T, K)), jnp.int32)
    A = jnp.asarray(rng.normal(size=(*batch, T, R, K)), jnp.float32)
    return basis, idx, A


SHAPES = [  # P, S, batch, T, K, R: tails of every vector width, R > 4, K = 1, batches
    (50, 300, (), 7, 60, 4),
    (40, 3, (), 5, 4, 1),
    (40, 17, (2,), 3, 5, 6),
    (30, 129, (2, 3), 2, 1, 2),
    (64, 64, (), 4, 9, 3),
]


@needs_native
@pytest.mark.parametrize("shape", SHAPES)
def test_basis_contract_matches_jax(shape):
    basis, idx, A = _data(*shape)
    ref = _basis_ops.basis_contract(basis, idx, A, impl="jax")
    got = jax.jit(lambda b, i, a: _basis_ops.basis_contract(b, i, a, impl="native"))(basis, idx, A)
    assert got.shape == ref.shape
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5 * float(jnp.abs(ref).max()))


@needs_native
@pytest.mark.parametrize("shape", SHAPES)
def test_basis_sum_matches_jax(shape):
    basis, idx, A = _data(*shape)
    w = A[..., 0, :]
    ref = _basis_ops.basis_sum(basis, idx, w, impl="jax")
    got = jax.jit(lambda b, i, x: _basis_ops.basis_sum(b, i, x, impl="native"))(basis, idx, w)
    assert got.shape == ref.shape == (*shape[2], shape[1])
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5 * float(jnp.abs(ref).max()))


@needs_native
def test_kernels_under_vmap_match_their_batched_call():
    basis, idx, A = _data(60, 41, (4,), 6, 7, 4, seed=3)
    batched = _basis_ops.basis_contract(basis, idx, A, impl="native")
    mapped = jax.vmap(lambda i, a: _basis_ops.basis_contract(basis, i, a, impl="native"))(idx, A)
    np.testing.assert_array_equal(mapped, batched)
    w = A[..., 1, :]
    s_batched = _basis_ops.basis_sum(basis, idx, w, impl="native")
    s_mapped = jax.vmap(lambda i, x: _basis_ops.basis_sum(basis, i, x, impl="native"))(idx, w)
    np.testing.assert_array_equal(s_mapped, s_batched)


@needs_native
def test_kernels_vmapped_over_the_basis_too():
    basis, idx, A = _data(60, 41, (3,), 6, 7, 4, seed=4)
    bases = jnp.stack([basis, 2.0 * basis, -basis])  # one problem per batch element
    for fn, x in ((_basis_ops.basis_contract, A), (_basis_ops.basis_sum, A[..., 2, :])):
        got = jax.vmap(lambda b, i, y, fn=fn: fn(b, i, y, impl="native"))(bases, idx, x)
        ref = jax.vmap(lambda b, i, y, fn=fn: fn(b, i, y, impl="jax"))(bases, idx, x)
        np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5 * float(jnp.abs(ref).max()))


@needs_native
@pytest.mark.parametrize("op", ["contract", "sum"])
def test_gradients_match_jax(op):
    basis, idx, A = _data(30, 19, (2,), 4, 5, 3, seed=1)
    if op == "sum":
        A = A[..., 0, :]
    fn = _basis_ops.basis_contract if op == "contract" else _basis_ops.basis_sum

    def loss(impl):
        return lambda b, a: jnp.sum(jnp.sin(fn(b, idx, a, impl=impl)))

    ref = jax.grad(loss("jax"), argnums=(0, 1))(basis, A)
    got = jax.jit(jax.grad(loss("native"), argnums=(0, 1)))(basis, A)
    for g, r in zip(got, ref, strict=True):
        np.testing.assert_allclose(g, r, rtol=1e-4, atol=1e-5 * float(jnp.abs(r).max()))
    assert float(jnp.abs(ref[1]).max()) > 0.1  # the comparison is not of zeros


def _rows():
    rng = np.random.default_rng(2)
    d = rng.random((6, 150)).astype(np.float32)
    d[1] = np.sort(d[1]) + rng.normal(scale=0.01, size=150)  # nearly sorted, like the grid's rows
    d[2, [3, 40, 77, 100]] = 0.25  # ties: lower position first
    d[3, [5, 9]] = np.nan  # NaN last
    d[4] = np.round(d[4] * 4) / 4  # many ties
    d[5] = d[5][::-1].copy()
    return jnp.asarray(d)


@needs_native
@pytest.mark.parametrize("k", [1, 7, 60, 150])
def test_select_smallest_matches_top_k(k):
    d = _rows()
    pos, val = jax.jit(lambda x: _basis_ops.select_smallest(x, k, impl="native"))(d)
    ref_neg, ref_pos = jax.lax.top_k(-d, k)
    finite = np.isfinite(np.asarray(d)).all(axis=1)
    np.testing.assert_array_equal(np.asarray(pos)[finite], np.asarray(ref_pos)[finite])
    np.testing.assert_array_equal(np.asarray(val)[finite], -np.asarray(ref_neg)[finite])
    # The NaN row: the finite entries in order first, the NaNs (by position) at the end.
    row = np.asarray(d[3])
    order = np.lexsort((np.arange(150), np.where(np.isnan(row), np.inf, row)))
    np.testing.assert_array_equal(np.asarray(pos[3]), order[:k])
    # vmap adds a batch dimension the kernel flattens.
    pos_v, _ = jax.vmap(lambda x: _basis_ops.select_smallest(x, k, impl="native"))(d)
    np.testing.assert_array_equal(pos_v, pos)


@needs_native
def test_energy_and_linearisation_with_and_without_the_kernels(monkeypatch):
    from tsvec_core import _energy
    from tsvec_core._problem import farthest_roi_pair, initial_trajectories
    from tsvec_core._synthetic import sphere_problem

    problem, _ = sphere_problem(n_points=1500, n_modes=40, steps=40, knn_k=16)
    ends = farthest_roi_pair(np.asarray(problem.points), np.asarray(problem.roi))
    X = jnp.asarray(initial_trajectories(ends, 40, 1, noise_std=0.01)[0])

    def run():
        lin = jax.jit(_energy.linearize)(problem, X)
        V = jax.jit(_energy.energy)(problem, X)
        g = jax.jit(jax.grad(lambda x: _energy.energy(problem, x)))(X)
        return lin, V, g

    native = run()
    monkeypatch.setattr(_basis_ops, "_use_native", lambda impl: False)
    ref = run()
    for a, b in zip(jax.tree.leaves(native), jax.tree.leaves(ref), strict=True):
        np.testing.assert_allclose(a, b, rtol=2e-4, atol=1e-6 * max(1.0, float(jnp.abs(b).max())))
    assert float(ref[1]) > 0


def test_mode_setting(monkeypatch):
    monkeypatch.setenv(_native.ENV_NATIVE, "sometimes")
    with pytest.raises(TsvecInputError, match="TSVEC_NATIVE"):
        _native.native_mode()
    monkeypatch.setenv(_native.ENV_NATIVE, "0")
    assert _native.native_mode() == "off"
    monkeypatch.delenv(_native.ENV_NATIVE)
    assert _native.native_mode() == "auto"


def _fresh(env: dict, code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code],
        env={**os.environ, **env},
        capture_output=True,
        text=True,
        timeout=300,
    )


_PROBE = (
    "from tsvec_core import _native, _basis_ops\n"
    "import jax.numpy as jnp\n"
    "s = _native.native_status()\n"
    "print('STATUS', s.available, s.mode, s.reason)\n"
    "b = jnp.ones((5, 3)); i = jnp.zeros((2, 4), jnp.int32); a = jnp.ones((2, 1, 4))\n"
    "print('VALUE', float(_basis_ops.basis_contract(b, i, a).sum()))\n"
)


def test_off_and_missing_compiler_fall_back_to_jax(tmp_path):
    off = _fresh({_native.ENV_NATIVE: "off"}, _PROBE)
    assert off.returncode == 0, off.stderr
    assert "STATUS False off" in off.stdout and "VALUE 24.0" in off.stdout
    nocxx = _fresh(
        {
            _native.ENV_NATIVE: "auto",
            "CXX": str(tmp_path / "no-such-compiler"),
            "TMPDIR": str(tmp_path),
        },
        _PROBE,
    )
    assert nocxx.returncode == 0, nocxx.stderr
    assert "STATUS False auto no C++ compiler found" in nocxx.stdout
    assert "VALUE 24.0" in nocxx.stdout
    assert "native CPU kernels not used" in nocxx.stderr  # the one warning


def test_require_fails_clearly_without_a_compiler(tmp_path):
    r = _fresh(
        {
            _native.ENV_NATIVE: "require",
            "CXX": str(tmp_path / "no-such-compiler"),
            "TMPDIR": str(tmp_path),
        },
        _PROBE,
    )
    assert r.returncode != 0
    assert "NativeBuildError" in r.stderr and "no C++ compiler found" in r.stderr


def test_a_broken_build_is_reported_not_loaded(tmp_path):
    cxx = tmp_path / "cxx"
    cxx.write_text("#!/bin/sh\necho 'fake 1.0'\necho 'error: nothing compiles here' >&2\nexit 1\n")
    cxx.chmod(0o755)
    r = _fresh({_native.ENV_NATIVE: "auto", "CXX": str(cxx), "TMPDIR": str(tmp_path)}, _PROBE)
    assert r.returncode == 0, r.stderr
    assert "STATUS False auto the C++ build failed" in r.stdout
    assert "nothing compiles here" in r.stdout
    assert not list(tmp_path.glob("tsvec-native-*/*.so"))


@needs_native
def test_build_is_cached_per_key(tmp_path, monkeypatch):
    monkeypatch.setattr(_native, "_cache", tmp_path)
    path, seconds = _native._build()
    assert path.parent == tmp_path and path.exists() and seconds > 0
    again, seconds2 = _native._build()
    assert again == path and seconds2 == 0.0
    assert not list(tmp_path.glob(".build-*"))  # no temporary file left behind


@needs_native
def test_a_library_others_could_write_is_not_loaded(tmp_path, monkeypatch):
    monkeypatch.setattr(_native, "_cache", tmp_path / "native")
    path, _ = _native._build()
    path.chmod(0o777)
    with pytest.raises(PermissionError, match="writable by others"):
        _native._build()
    path.chmod(0o755)
    (tmp_path / "native").chmod(0o777)
    with pytest.raises(PermissionError, match="writable by others"):
        _native._build()


@needs_native
def test_a_damaged_cached_library_is_rebuilt(tmp_path):
    env = {_native.ENV_NATIVE: "require", "TMPDIR": str(tmp_path)}
    first = _fresh(env, _PROBE)
    assert first.returncode == 0 and "STATUS True require built" in first.stdout, first.stderr
    (lib,) = tmp_path.glob("tsvec-native-*/*.so")
    lib.write_bytes(b"not a shared library")  # a truncated write, a full disk
    again = _fresh(env, _PROBE)
    assert again.returncode == 0, again.stderr
    assert "STATUS True require built" in again.stdout and "VALUE 24.0" in again.stdout
    assert lib.read_bytes()[:4] == b"\x7fELF"
