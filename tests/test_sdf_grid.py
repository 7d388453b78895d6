"""The SDF grid (tricubic B-spline of the network on R³ nodes) against known functions."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tsvec_core import TsvecInputError
from tsvec_core._problem import _sphere_sdf
from tsvec_core._sdf import _init_model, sdf_value
from tsvec_core._sdf_grid import grid_sdf_value, sdf_grid

SPHERE = jnp.asarray([0.5, 0.45, 0.55, 0.3], jnp.float32)


def _vgh(fn, prm, Q):
    g = jax.grad(lambda q: fn(prm, q))
    return jax.jit(jax.vmap(lambda q: (fn(prm, q), g(q), jax.jacfwd(g)(q))))(Q)


@pytest.fixture(scope="module")
def sphere_grid():
    return sdf_grid(SPHERE, resolution=96, sdf_fn=_sphere_sdf, cache_dir="")


def test_value_gradient_hessian_match_a_sphere(sphere_grid):
    rng = np.random.default_rng(0)
    d = rng.normal(size=(2000, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    r = 0.3 + rng.uniform(-0.05, 0.05, size=(2000, 1))  # the band planning works in
    Q = jnp.asarray(np.asarray(SPHERE[:3]) + r * d, jnp.float32)
    f0, g0, H0 = _vgh(_sphere_sdf, SPHERE, Q)
    f1, g1, H1 = _vgh(grid_sdf_value, sphere_grid, Q)
    h = 1.5 / 92  # node spacing at R = 96, margin 0.25
    assert float(jnp.max(jnp.abs(f1 - f0))) < 0.01 * h  # O(h⁴) for a smooth function
    cos = jnp.sum(g0 * g1, -1) / jnp.linalg.norm(g1, axis=-1)
    assert float(jnp.degrees(jnp.arccos(jnp.clip(jnp.min(cos), -1, 1)))) < 0.05
    # Hessian of a sphere SDF: (I − nnᵀ)/r, |entries| ≤ ~3.3; the spline's is C² and close.
    assert float(jnp.max(jnp.abs(H1 - H0))) < 0.1 * float(jnp.max(jnp.abs(H0)))


def test_continues_as_a_distance_bound_outside_the_box(sphere_grid):
    inside = jnp.asarray([1.2, 0.5, 0.5], jnp.float32)  # within the 0.25 margin
    f_in = float(grid_sdf_value(sphere_grid, inside))
    np.testing.assert_allclose(f_in, float(_sphere_sdf(SPHERE, inside)), atol=1e-4)
    far = jnp.asarray([3.0, 0.5, 0.5], jnp.float32)
    f_far = float(grid_sdf_value(sphere_grid, far))
    assert f_far > f_in + 1.5  # keeps growing with the distance to the box
    g = jax.grad(lambda q: grid_sdf_value(sphere_grid, q))(far)
    assert np.all(np.isfinite(np.asarray(g))) and float(g[0]) > 0.5


def test_network_grid_is_cached_on_disk_and_identical(tmp_path):
    model = _init_model(0, 32, 4)
    a = sdf_grid(model, resolution=40, cache_dir=tmp_path)
    files = list(tmp_path.glob("sdfgrid_*.npy"))
    assert len(files) == 1
    from tsvec_core import _sdf_grid

    _sdf_grid._MEMO.clear()
    b = sdf_grid(model, resolution=40, cache_dir=tmp_path)
    np.testing.assert_array_equal(np.asarray(a.coeffs), np.asarray(b.coeffs))
    # The spline interpolates the network at the nodes.
    node = jnp.asarray(a.origin) + 20 / a.inv_h
    np.testing.assert_allclose(
        float(grid_sdf_value(a, node)), float(sdf_value(model, node)), atol=1e-5
    )


@pytest.mark.parametrize("kw", [dict(resolution=8), dict(resolution=2000), dict(margin=0.0)])
def test_bad_settings_are_refused(kw):
    with pytest.raises(TsvecInputError):
        sdf_grid(SPHERE, sdf_fn=_sphere_sdf, cache_dir="", **kw)


def test_band_is_exact_near_the_surface_and_keyed(tmp_path):
    # Only nodes within the band are evaluated exactly; near the surface the spline is the
    # all-nodes spline's, far away it stays close (the spline through every other node).
    exact = sdf_grid(SPHERE, resolution=128, sdf_fn=_sphere_sdf, cache_dir="", band=0.0)
    banded = sdf_grid(SPHERE, resolution=128, sdf_fn=_sphere_sdf, cache_dir="", band=0.1)
    rng = np.random.default_rng(1)
    d = rng.normal(size=(3000, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    centre = np.asarray(SPHERE[:3])
    near = jnp.asarray(centre + (0.3 + rng.uniform(-0.04, 0.04, (3000, 1))) * d, jnp.float32)
    far = jnp.asarray(centre + (0.3 + rng.uniform(0.15, 0.4, (3000, 1))) * d, jnp.float32)
    f = lambda g, Q: jax.vmap(lambda q: grid_sdf_value(g, q))(Q)  # noqa: E731
    assert float(jnp.max(jnp.abs(f(banded, near) - f(exact, near)))) < 1e-5
    assert float(jnp.max(jnp.abs(f(banded, far) - f(exact, far)))) < 2e-3
    model = _init_model(0, 32, 4)
    sdf_grid(model, resolution=36, cache_dir=tmp_path, band=0.0)  # 36: not in the memo yet
    sdf_grid(model, resolution=36, cache_dir=tmp_path, band=0.1)
    assert len(list(tmp_path.glob("sdfgrid_*.npy"))) == 2  # the band is part of the key
    with pytest.raises(TsvecInputError):
        sdf_grid(model, resolution=40, cache_dir="", band=-1.0)
