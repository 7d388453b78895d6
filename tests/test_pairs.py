"""The structure-of-arrays Stein kernel (``_optimizers._pairs``) against jaxlie and autodiff."""

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest

from tsvec_core import _lie
from tsvec_core._optimizers import _pairs


def _poses(n, t, seed, rot_scale):
    rng = np.random.default_rng(seed)
    q = jaxlie.SO3.exp(jnp.asarray(rng.normal(scale=rot_scale, size=(n, t, 3)), jnp.float32)).wxyz
    q = q * jnp.where(jnp.asarray(rng.random((n, t, 1)) < 0.5), -1.0, 1.0)  # both signs of q
    p = jnp.asarray(rng.normal(scale=0.3, size=(n, t, 3)), jnp.float32)
    return jnp.concatenate([q, p], axis=-1)


def _reference(X, g, j, l, kernel, beta):
    """The jaxlie formulation: rel = x_j⁻¹ x_i, ξ = log rel, J_r⁻¹ = rel.jlog() (float32-safe
    away from θ ≈ 1e-3), Ad = rel.adjoint()."""
    T = X.shape[1]
    rel = _lie.se3(X[j]).inverse() @ _lie.se3(X)
    xi = rel.log()
    d2 = jnp.sum(xi**2, axis=-1)
    dir_ = jnp.einsum("ntab,nta->ntb", rel.jlog(), xi) * (-2.0 / l)
    if kernel == "trajectory":
        k = jnp.exp(-jnp.sum(d2, axis=-1) / l)
        grad = k[:, None, None] * dir_
    else:
        e = jnp.exp(-d2 / l) / T
        k = jnp.sum(e, axis=-1)
        grad = e[..., None] * dir_
    Ad = rel.adjoint()
    g_hat = beta * jnp.einsum("itab,itb->ita", Ad, grad)
    drive = jnp.einsum("itab,itb->ta", Ad, -k[:, None, None] * g)
    return k, drive, g_hat


@pytest.mark.parametrize("kernel", ["timestep", "trajectory"])
@pytest.mark.parametrize("rot_scale", [0.05, 0.8, 2.5])
def test_kernel_row_matches_jaxlie(kernel, rot_scale):
    N, T, l, beta = 5, 7, 0.8, 0.7
    X = _poses(N, T, 3, rot_scale)
    # Particle 1 close to particle 0 so that the kernel is not ~0 everywhere.
    X = X.at[1].set(_lie.rplus(X[0], jnp.full((T, 6), 0.05, jnp.float32)))
    g = jnp.asarray(np.random.default_rng(4).normal(size=(N, T, 6)), jnp.float32)
    Xc, gc = _pairs.to_components(X), _pairs.to_components(g)
    for j in range(N):
        k, drive, g_hat = jax.jit(_pairs.kernel_row, static_argnums=(4, 5, 7))(
            Xc[:, j], Xc, gc, l, kernel, "mean", beta, True
        )
        rk, rdrive, rg = _reference(X, g, j, l, kernel, beta)
        np.testing.assert_allclose(k, rk, rtol=2e-5, atol=1e-7)
        np.testing.assert_allclose(jnp.stack(drive, -1), rdrive, rtol=1e-4, atol=2e-5)
        np.testing.assert_allclose(jnp.stack(g_hat, -1), rg, rtol=1e-4, atol=2e-5)


@pytest.mark.parametrize("kernel", ["timestep", "trajectory"])
def test_kernel_gradient_matches_autodiff(kernel):
    """∇_1 k(X_i, X_j) at X_i by autodiff through ⊕/⊖, transported by Ad_{x_j⁻¹x_i}: what
    kernel_row returns as ĝ (β = 1), also near θ = 0 where jaxlie's own jlog loses digits."""
    l, T = 0.3, 4
    base = _poses(1, T, 5, 0.4)
    Xs = jnp.concatenate([base, _lie.rplus(base, jnp.full((1, T, 6), 2e-3, jnp.float32))], 0)
    Xc = _pairs.to_components(Xs)
    zero_g = jnp.zeros((6, 2, T))
    k, _, g_hat = _pairs.kernel_row(Xc[:, 1], Xc, zero_g, l, kernel, "mean", 1.0, True)

    def k_of(delta, Xi):
        xi = _lie.minus(_lie.rplus(Xi, delta), Xs[1])
        d2 = jnp.sum(xi**2, axis=-1)
        if kernel == "trajectory":
            return jnp.exp(-jnp.sum(d2) / l)
        return jnp.mean(jnp.exp(-d2 / l))

    for i in range(2):
        ref_k, ref_g = jax.value_and_grad(k_of)(jnp.zeros((T, 6)), Xs[i])
        Ad = (_lie.se3(Xs[1]).inverse() @ _lie.se3(Xs[i])).adjoint()
        np.testing.assert_allclose(k[i], ref_k, rtol=1e-5)
        np.testing.assert_allclose(
            jnp.stack(g_hat, -1)[i], jnp.einsum("tab,tb->ta", Ad, ref_g), atol=1e-5
        )
