"""Closed-form SE(3) inverse Jacobians against float64 autodiff, over the whole range of θ."""

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest

from tsvec_core._lie_jacobians import se3_jl_inv, se3_jr_inv


@pytest.mark.parametrize("theta", [0.0, 1e-5, 1e-3, 3e-3, 0.05, 0.49, 0.51, 1.5, 3.0])
def test_inverse_jacobians_match_autodiff(theta):
    rng = np.random.default_rng(int(theta * 1000))
    axis = rng.normal(size=3)
    xi = np.concatenate([rng.normal(size=3) * 0.2, axis / np.linalg.norm(axis) * theta])
    with jax.enable_x64(True):
        T = jaxlie.SE3.exp(jnp.asarray(xi, jnp.float64))
        zero = jnp.zeros(6, jnp.float64)
        Jr = np.asarray(jax.jacfwd(lambda d: (T @ jaxlie.SE3.exp(d)).log())(zero))
        Jl = np.asarray(jax.jacfwd(lambda d: (jaxlie.SE3.exp(d) @ T).log())(zero))
        # float64: the formulas (series and closed form) agree with autodiff through jaxlie's
        # log (whose own first-order Taylor branch below θ = 1e-5 limits the reference to ~1e-6).
        np.testing.assert_allclose(se3_jr_inv(jnp.asarray(xi)), Jr, atol=1e-6)
        np.testing.assert_allclose(se3_jl_inv(jnp.asarray(xi)), Jl, atol=1e-6)
    # float32: no cancellation anywhere (jaxlie's SE3.jlog is off by ~1e-4 around θ = 3e-3).
    x32 = jnp.asarray(xi, jnp.float32)
    np.testing.assert_allclose(se3_jr_inv(x32), Jr, atol=1e-6 * max(1.0, np.abs(Jr).max()))
    np.testing.assert_allclose(se3_jl_inv(x32), Jl, atol=1e-6 * max(1.0, np.abs(Jl).max()))
