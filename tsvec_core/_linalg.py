"""Linear solves with block-banded plus low-rank symmetric positive definite matrices.

The Gauss–Newton matrix of a trajectory is ``A + U Uᵀ`` where ``A`` couples each waypoint with
its two neighbours on either side (6×6 blocks, block bandwidth 2: smoothness uses second
differences) and ``U`` (6T × r, stored (T, 6, r)) holds r dense columns (the ergodic Jacobian,
kernel gradients). Grouping waypoints in pairs makes ``A`` block-tridiagonal with 12×12 blocks,
which a block Cholesky factors in O(T) with a scan; the low-rank part is handled by Woodbury's
identity:

    (A + UUᵀ)⁻¹ b = A⁻¹b − A⁻¹U (I + Uᵀ A⁻¹ U)⁻¹ Uᵀ A⁻¹ b.

Nothing of size (6T)² is ever formed. Cost: O(T·r·12²) for ``L⁻¹U`` and O(r²·6T) for the
r×r capacitance matrix.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jax_dataclasses as jdc


def band_to_dense(band: jax.Array) -> jax.Array:
    """(T, 3, 6, 6) symmetric block band -> dense (6T, 6T). Tests and small problems only."""
    T = band.shape[0]
    out = jnp.zeros((T, 6, T, 6), band.dtype)
    t = jnp.arange(T)
    for k in range(3):
        tk = t[: T - k]
        out = out.at[tk, :, tk + k, :].set(band[: T - k, k])
        if k > 0:
            out = out.at[tk + k, :, tk, :].set(jnp.swapaxes(band[: T - k, k], -1, -2))
    return out.reshape(6 * T, 6 * T)


def band_matvec(band: jax.Array, x: jax.Array) -> jax.Array:
    """``A x`` for a block band (T, 3, 6, 6) and x (T, 6)."""
    T = band.shape[0]
    y = jnp.einsum("tij,tj->ti", band[:, 0], x)
    for k in (1, 2):
        y = y.at[: T - k].add(jnp.einsum("tij,tj->ti", band[: T - k, k], x[k:]))
        y = y.at[k:].add(jnp.einsum("tji,tj->ti", band[: T - k, k], x[: T - k]))
    return y


def add_diagonal(band: jax.Array, mu: jax.Array) -> jax.Array:
    """``A + μ I``."""
    return band.at[:, 0].add(mu * jnp.eye(6, dtype=band.dtype))


@jdc.pytree_dataclass
class BandFactor:
    """Block Cholesky factor of a pair-grouped block-tridiagonal matrix.

    ``Linv`` (n, 12, 12) the inverses of the diagonal factors (solves become small matmuls,
    which XLA's CPU backend runs far faster than many tiny triangular solves), ``C`` (n, 12, 12)
    sub-diagonal blocks (C[0] unused), ``T`` (static) the original number of waypoints.
    """

    Linv: jax.Array
    C: jax.Array
    T: jdc.Static[int]


def _pair_blocks(band: jax.Array) -> tuple[jax.Array, jax.Array]:
    T = band.shape[0]
    if T % 2:
        pad = jnp.zeros((1, 3, 6, 6), band.dtype).at[0, 0].set(jnp.eye(6, dtype=band.dtype))
        band = jnp.concatenate([band, pad], axis=0)
    n = band.shape[0] // 2
    b = band.reshape(n, 2, 3, 6, 6)
    d00, d01, d11 = b[:, 0, 0], b[:, 0, 1], b[:, 1, 0]
    D = jnp.concatenate(
        [
            jnp.concatenate([d00, d01], axis=-1),
            jnp.concatenate([jnp.swapaxes(d01, -1, -2), d11], axis=-1),
        ],
        axis=-2,
    )
    # Upper off-diagonal block between pair k and pair k+1 (rows 2k, 2k+1; cols 2k+2, 2k+3).
    e00, e10, e11 = b[:, 0, 2], b[:, 1, 1], b[:, 1, 2]
    E = jnp.concatenate(
        [
            jnp.concatenate([e00, jnp.zeros_like(e00)], axis=-1),
            jnp.concatenate([e10, e11], axis=-1),
        ],
        axis=-2,
    )
    return D, E


def band_cholesky(band: jax.Array) -> BandFactor:
    """Factor an SPD block band (T, 3, 6, 6)."""
    T = band.shape[0]
    D, E = _pair_blocks(band)
    eye = jnp.eye(12, dtype=band.dtype)

    # Each block's inverse is taken in the scan, one 12×12 triangular solve at a time: a
    # batched solve over all T/2 blocks would be split by jaxlib's LAPACK kernel across the
    # CPU thread pool, which deadlocks when several host devices run at once (_devices.py).
    def factor_inverse(S_k):
        L_k = jnp.linalg.cholesky(S_k)
        return jax.scipy.linalg.solve_triangular(L_k, eye, lower=True)

    def step(Linv_prev, inputs):
        D_k, E_prev = inputs
        C_k = (Linv_prev @ E_prev).T  # E_{k-1}ᵀ L_{k-1}^{-T}
        Linv_k = factor_inverse(D_k - C_k @ C_k.T)
        return Linv_k, (Linv_k, C_k)

    Linv0 = factor_inverse(D[0])
    _, (Linvs, Cs) = jax.lax.scan(step, Linv0, (D[1:], E[:-1]))
    Linv = jnp.concatenate([Linv0[None], Linvs], axis=0)
    C = jnp.concatenate([jnp.zeros_like(Linv0)[None], Cs], axis=0)
    return BandFactor(Linv=Linv, C=C, T=T)


def _pairs(b: jax.Array) -> jax.Array:
    """(T, 6, m) -> (T/2, 12, m), padding an odd T with a zero waypoint."""
    T, m = b.shape[0], b.shape[-1]
    if T % 2:
        b = jnp.concatenate([b, jnp.zeros((1, 6, m), b.dtype)], axis=0)
    return b.reshape(b.shape[0] // 2, 12, m)


def band_forward(factor: BandFactor, b: jax.Array) -> jax.Array:
    """``y = L⁻¹ b`` for b (T, 6, m), returned pair-grouped (T/2, 12, m)."""
    bp = _pairs(b)

    def fwd(y_prev, inp):
        Li, C_k, b_k = inp
        y = Li @ (b_k - C_k @ y_prev)
        return y, y

    y0 = factor.Linv[0] @ bp[0]
    _, ys = jax.lax.scan(fwd, y0, (factor.Linv[1:], factor.C[1:], bp[1:]))
    return jnp.concatenate([y0[None], ys], axis=0)


def band_backward(factor: BandFactor, y: jax.Array) -> jax.Array:
    """``x = L⁻ᵀ y`` for pair-grouped y (T/2, 12, m) -> (T, 6, m)."""

    def bwd(x_next, inp):
        Li, C_next, y_k = inp
        x = Li.T @ (y_k - C_next.T @ x_next)
        return x, x

    x_last = factor.Linv[-1].T @ y[-1]
    _, xs = jax.lax.scan(bwd, x_last, (factor.Linv[:-1], factor.C[1:], y[:-1]), reverse=True)
    n = y.shape[0]
    return jnp.concatenate([xs, x_last[None]], axis=0).reshape(2 * n, 6, -1)[: factor.T]


def band_solve(factor: BandFactor, b: jax.Array) -> jax.Array:
    """Solve ``A x = b`` for b (T, 6) or (T, 6, m)."""
    squeeze = b.ndim == 2
    x = band_backward(factor, band_forward(factor, b[..., None] if squeeze else b))
    return x[..., 0] if squeeze else x


def solve_banded_lowrank(band: jax.Array, U: jax.Array, b: jax.Array) -> jax.Array:
    """Solve ``(A + U Uᵀ) x = b``; band (T, 3, 6, 6) SPD, U (T, 6, r) columns, b (T, 6) -> (T, 6).

    With ``A = L Lᵀ``, ``W = L⁻¹U`` and ``y = L⁻¹b`` Woodbury's identity reads
    ``x = L⁻ᵀ (y − W (I + WᵀW)⁻¹ Wᵀ y)``: the r right-hand sides need only the forward
    substitution (half the work of forming ``A⁻¹U``), the backward one runs for one vector.
    """
    factor = band_cholesky(band)
    r = U.shape[-1]
    W = band_forward(factor, U)  # (T/2, 12, r)
    y = band_forward(factor, b[..., None])  # (T/2, 12, 1)
    Wf, yf = W.reshape(-1, r), y.reshape(-1, 1)
    cap = jnp.eye(r, dtype=band.dtype) + Wf.T @ Wf
    cf = jax.scipy.linalg.cho_factor(cap, lower=True)
    z = jax.scipy.linalg.cho_solve(cf, Wf.T @ yf)  # (r, 1)
    return band_backward(factor, (yf - Wf @ z).reshape(y.shape))[..., 0]
