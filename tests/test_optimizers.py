"""Optimisers: SE(3) SVGD statistics, preconditioning, descent on a small scene, known optimum."""

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest

from tsvec_core import METHODS, PlanConfig, Weights, _lie, plan
from tsvec_core._optimizers._stein import SteinParams, stein_update
from tsvec_core._synthetic import sphere_problem

# ----------------------------------------------------------------------------- SVGD on SE(3)

MU = jaxlie.SE3.exp(jnp.array([0.3, -0.2, 0.5, 0.4, -0.3, 0.2])).wxyz_xyz
SIGMA = jnp.array([0.10, 0.07, 0.08, 0.10, 0.06, 0.07])  # tangent std of the target


def _gauss_energy(x):
    xi = _lie.minus(x, MU)
    return 0.5 * jnp.sum((xi / SIGMA) ** 2)


def _gauss_terms(X):
    """Gradients (N, 1, 6) and GN factors of V(x) = ½‖Σ^{-½}(x ⊖ μ)‖² for T = 1."""

    def res(x, d):
        return _lie.minus(_lie.rplus(x, d), MU) / SIGMA

    def one(x):
        J = jax.jacfwd(lambda d: res(x, d))(jnp.zeros(6))
        g = jax.grad(lambda d: _gauss_energy(_lie.rplus(x, d)))(jnp.zeros(6))
        band = jnp.zeros((1, 3, 6, 6)).at[0, 0].set(J.T @ J)
        return g[None], band

    g, band = jax.vmap(one)(X[:, 0])
    Je = jnp.zeros((X.shape[0], 1, 3, 1))  # (N, T, 3, r) translation columns: none
    return g, band, Je


def _run_svgd(params, X, n_iter):
    @jax.jit
    def loop(X):
        def body(X, _):
            g, band, U = _gauss_terms(X)
            a = stein_update(params, X, g, band, U)
            return _lie.normalize(_lie.rplus(X, params.step * a)), None

        return jax.lax.scan(body, X, None, length=n_iter)[0]

    return loop(X)


def _initial(n, seed=0, scale=0.3):
    d = jax.random.normal(jax.random.PRNGKey(seed), (n, 6)) * scale
    return _lie.rplus(jnp.broadcast_to(MU, (n, 7)), d)[:, None, :]


def test_se3_svgd_matches_tangent_gaussian():
    N = 48
    xi2 = float(jnp.sum(SIGMA**2))
    params = SteinParams(step=0.004, kernel_length=2 * xi2 / np.log(N), preconditioned=False)
    X = _run_svgd(params, _initial(N), 600)
    xi = np.asarray(_lie.minus(X[:, 0], MU))
    mean_err = np.abs(xi.mean(0)) / np.asarray(SIGMA)
    std_ratio = xi.std(0) / np.asarray(SIGMA)
    # Vanilla SVGD with N ≪ 100 slightly under-disperses in 6-D; 0.6–1.25 bounds it.
    assert mean_err.max() < 0.25, mean_err
    assert np.all((std_ratio > 0.6) & (std_ratio < 1.25)), std_ratio


def test_svgd_without_repulsion_collapses_to_mode():
    """With a short kernel the particles act alone: without ∇k they all fall into the mode,
    with it they keep a spread."""
    N = 32
    spread = {}
    for rep in (False, True):
        params = SteinParams(step=0.004, kernel_length=0.002, preconditioned=False, repulsion=rep)
        X = _run_svgd(params, _initial(N, 1, 0.05), 800)
        spread[rep] = np.asarray(_lie.minus(X[:, 0], MU))
    assert np.abs(spread[False]).max() < 0.2 * float(SIGMA.min()), np.abs(spread[False]).max()
    assert np.all(spread[True].std(0) > 0.2 * np.asarray(SIGMA)), spread[True].std(0)


def test_preconditioning_converges_much_faster_on_quadratic():
    """Ill-conditioned quadratic (σ from 0.04 to 0.1): TSVEC reaches the mode's neighbourhood
    in a few dozen iterations, vanilla SE (largest stable step) needs many more."""
    N = 8
    X0 = _initial(N, 2, 0.5)

    def iters_to(params, tol, cap):
        X = X0
        step = jax.jit(
            lambda X: _lie.rplus(X, params.step * stein_update(params, X, *_gauss_terms(X)))
        )
        for k in range(1, cap + 1):
            X = step(X)
            if float(jnp.max(jax.vmap(_gauss_energy)(X[:, 0]))) < tol:
                return k
        return cap + 1

    l = 0.05
    k_tsvec = iters_to(SteinParams(step=0.5, kernel_length=l, damping=0.0), 10.0, 400)
    se_step = 0.8 * float(SIGMA.min()) ** 2  # beyond ~2σ_min² the explicit step diverges
    k_se = iters_to(SteinParams(step=se_step, kernel_length=l, preconditioned=False), 10.0, 2000)
    assert k_tsvec <= 40, k_tsvec
    assert k_se >= 5 * k_tsvec, (k_se, k_tsvec)


# ----------------------------------------------------------------------------- methods on a scene


@pytest.fixture(scope="module")
def small():
    prob, _ = sphere_problem(n_points=900, n_modes=24, steps=24, knn_k=12)
    return prob


#: By how much plan() must lower the best initial V of each registered method (a new method in
#: tsvec_core.METHODS needs its entry here: the registry test's stated amount).
FACTORS = {"gn": 20.0, "batch-gn": 20.0, "lbfgs": 5.0, "ipopt": 5.0, "tsvec": 20.0, "se": 2.0}


@pytest.mark.parametrize("method", list(METHODS))
def test_each_method_lowers_energy(small, method):
    iters = {"se": 200, "tsvec": 60}.get(method, 100)
    cfg = PlanConfig.fast(method, n_particles=4, iters=iters, report_every=5.0)
    res = plan(small, method, cfg)
    V0 = float(np.min(res.V_history[:1])) if method != "ipopt" else None
    from tsvec_core._optimizers._common import batched_energy

    V_init = float(np.min(np.asarray(batched_energy(small, jnp.asarray(res.initial_poses)))))
    V_end = float(res.V[res.best_index])
    assert np.isfinite(V_end)
    assert V_end < V_init / FACTORS[method], (method, V_init, V_end, V0)
    assert res.best_poses.shape == (24, 7)
    assert set(res.metrics) >= {"V", "V_s", "V_a", "V_f", "V_e", "roi_covered_fraction"}


def test_gn_reaches_known_optimum(small):
    """Without the ergodic term, a rigid rotation about the sphere centre with z along the
    outward normal has V = 0 (constant SE(3) velocity, on the surface, aligned); GN started from
    a perturbed copy must return to V ≈ 0. (Same shapes as ``small``: no recompilation.)"""
    import jax_dataclasses as jdc

    T = small.steps
    with jdc.copy_and_mutate(small, validate=False) as prob:
        prob.weights = Weights(
            smooth=jnp.float32(5.0),
            align=jnp.float32(3.0),
            attach=jnp.float32(3.0),
            ergodic=jnp.float32(0.0),
        )
    ang = np.linspace(0.0, 1.2, T)
    # Pose on the equator at angle a: z = outward radial, rotation about the world z-axis.
    R = jaxlie.SO3.from_z_radians(jnp.asarray(ang)) @ jaxlie.SO3.from_y_radians(np.pi / 2)
    pos = 0.5 + 0.5 * np.stack([np.cos(ang), np.sin(ang), np.zeros(T)], -1)
    X_opt = jnp.concatenate([R.wxyz, jnp.asarray(pos, jnp.float32)], -1)
    from tsvec_core._energy import energy

    assert float(energy(prob, X_opt)) < 1e-8
    rng = np.random.default_rng(0)
    X0 = _lie.rplus(X_opt, jnp.asarray(rng.normal(scale=0.02, size=(T, 6)), jnp.float32))
    assert float(energy(prob, X0)) > 1e-2
    res = plan(prob, "gn", PlanConfig.fast("gn", iters=100, tol=1e-9), initial=np.asarray(X0)[None])
    assert res.V[0] < 1e-6, res.V[0]
