"""Sparse basis contractions and k-smallest selection: native CPU kernels or their JAX reference.

The ergodic term reads, for every waypoint, the basis rows of its K nearest cloud points. In
JAX that is a gather ``basis[idx]`` of a (…, T, K, S) slab followed by a contraction; the
native kernels (:mod:`._native`) read each row once and accumulate in registers. Both compute

* :func:`basis_contract`: ``G[…, t, r, :] = Σ_k A[…, t, r, k] · basis[idx[…, t, k], :]``;
* :func:`basis_sum`: ``c[…, :] = Σ_{q, k} w[…, q, k] · basis[idx[…, q, k], :]``;
* :func:`select_smallest`: the k smallest entries of every row, ascending, ties by position
  (``lax.top_k`` of the negated row).

``impl`` chooses: ``None`` the native kernel when :func:`._native.native_available` (CPU
backend, built and loaded) else JAX; ``"jax"`` or ``"native"`` force one. The native path is
wrapped in ``lax.platform_dependent`` so that a program lowered for another platform takes the
JAX path. Gradients (reverse mode) are exact for every input; forward mode is not defined for
the native path (nothing in tsvec uses it).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import _native

IMPLS = (None, "jax", "native")


def _use_native(impl: str | None) -> bool:
    if impl not in IMPLS:
        raise ValueError(f"impl must be one of {IMPLS}, got {impl!r}")
    if impl == "jax":
        return False
    if impl == "native":
        if not _native.native_status().available:
            raise _native.NativeBuildError(_native.native_status().reason)
        return True
    return _native.native_available()


def _on_cpu(native, reference, *args):
    return jax.lax.platform_dependent(*args, cpu=native, default=reference)


def _ffi(name: str, out_batch):
    """The native kernel ``name`` as a function of (basis, idx, x); ``out_batch(x)``: the result's
    leading shape (before S)."""

    def call(basis, idx, x):
        out = jax.ShapeDtypeStruct((*out_batch(x), basis.shape[-1]), jnp.float32)
        fn = jax.ffi.ffi_call(name, out, vmap_method="expand_dims")
        return fn(basis.astype(jnp.float32), idx.astype(jnp.int32), x.astype(jnp.float32))

    return call


def _native_op(native, reference, bwd):
    """``native`` on the CPU, ``reference`` elsewhere, with the VJP ``bwd(basis, idx, x, g)`` →
    (d basis, d x) (the kernels are not differentiable by JAX)."""

    @jax.custom_vjp
    def op(basis, idx, x):
        return _on_cpu(native, reference, basis, idx, x)

    def fwd(basis, idx, x):
        return op(basis, idx, x), (basis, idx, x)

    def back(res, g):
        dbasis, dx = bwd(*res, g)
        return dbasis, None, dx

    op.defvjp(fwd, back)
    return op


def _scatter_rows(basis, idx, contrib):
    """``d basis``: each (…, S) row of ``contrib`` (shaped like ``idx`` + (S,)) added to its row."""
    rows = contrib.reshape(-1, basis.shape[-1])
    return jnp.zeros_like(basis).at[idx.reshape(-1)].add(rows)


# ----------------------------------------------------------------------------- basis_contract


def _contract_jax(basis, idx, A):
    return jnp.einsum("...tak,...tks->...tas", A, basis[idx])


def _contract_bwd(basis, idx, A, g):
    # ∂/∂A: Σ_s g[t, r, s] · basis[idx[t, k], s]; ∂/∂basis: A ⊗ g scattered onto the rows.
    dA = jnp.einsum("...tas,...tks->...tak", g, basis[idx])
    return _scatter_rows(basis, idx, jnp.einsum("...tak,...tas->...tks", A, g)), dA


_contract = _native_op(
    _ffi("tsvec_basis_contract", lambda A: A.shape[:-1]), _contract_jax, _contract_bwd
)


def basis_contract(basis: jax.Array, idx: jax.Array, A: jax.Array, impl: str | None = None):
    """``G[…, t, r, :] = Σ_k A[…, t, r, k] basis[idx[…, t, k], :]``.

    Args:
        basis: (P, S) float32.
        idx: (…, T, K) int row indices (in range; out-of-range rows are clamped, as a gather).
        A: (…, T, R, K) float32 weights.

    Returns:
        (…, T, R, S) float32.
    """
    if not _use_native(impl):
        return _contract_jax(basis, idx, A)
    return _contract(basis, idx, A)


# ----------------------------------------------------------------------------- basis_sum


def _sum_jax(basis, idx, w):
    return jnp.einsum("...qk,...qks->...s", w, basis[idx])


def _sum_bwd(basis, idx, w, g):
    # ∂/∂w[q, k] = (basis · g)[idx[q, k]] (one matrix-vector product, then a gather of scalars).
    proj = jnp.einsum("ps,...s->...p", basis, g)
    dw = jnp.take_along_axis(proj, idx.reshape(*idx.shape[:-2], -1), axis=-1).reshape(idx.shape)
    return _scatter_rows(basis, idx, w[..., None] * g[..., None, None, :]), dw


_sum = _native_op(_ffi("tsvec_basis_sum", lambda w: w.shape[:-2]), _sum_jax, _sum_bwd)


def basis_sum(basis: jax.Array, idx: jax.Array, w: jax.Array, impl: str | None = None):
    """``c[…, :] = Σ_{q, k} w[…, q, k] basis[idx[…, q, k], :]``.

    Args:
        basis: (P, S) float32.
        idx: (…, Q, K) int row indices.
        w: (…, Q, K) float32 weights.

    Returns:
        (…, S) float32.
    """
    if not _use_native(impl):
        return _sum_jax(basis, idx, w)
    return _sum(basis, idx, w)


# ----------------------------------------------------------------------------- select_smallest


def _select_jax(d, k):
    neg, pos = jax.lax.top_k(-d, k)
    return pos.astype(jnp.int32), -neg


def _select_native(d, k):
    shape = (*d.shape[:-1], k)
    out = (jax.ShapeDtypeStruct(shape, jnp.int32), jax.ShapeDtypeStruct(shape, jnp.float32))
    call = jax.ffi.ffi_call("tsvec_select_smallest", out, vmap_method="expand_dims")
    return call(d.astype(jnp.float32))


def select_smallest(d: jax.Array, k: int, impl: str | None = None):
    """The ``k`` smallest entries of every row of ``d`` (…, C): positions (…, k) int32 and
    values (…, k), ascending (ties: lower position first). Not differentiated (the values are
    returned under ``stop_gradient``)."""
    k = int(k)
    if not 0 <= k <= d.shape[-1]:
        raise ValueError(f"k={k} must be in [0, {d.shape[-1]}]")
    d = jax.lax.stop_gradient(d)
    if not _use_native(impl):
        return _select_jax(d, k)
    return _on_cpu(lambda x: _select_native(x, k), lambda x: _select_jax(x, k), d)
