"""The trajectory energy ``V(X) = ½‖r(X)‖²`` and its structured Gauss–Newton Jacobian.

For a trajectory ``X = (x_1 … x_T)``, ``x_t ∈ SE(3)`` in the object frame, the residual has four
blocks (paper Eq. trajectory_terms):

* smoothness ``r_s,t = √w_s (x_{t+1} ⊖ x_t − x_t ⊖ x_{t−1})`` ∈ R^6, t = 2 … T−1 (true SE(3) logs);
* alignment ``r_a,t = √w_a (z_tᵀ n(p_t) − 1)``, ``n = ∇f / ‖∇f‖`` (the tool z-axis points along the
  outward normal);
* attachment ``r_f,t = √w_f f(p_t)``;
* ergodic ``r_e,i = √(w_e Λ_i) (c_i(X) − c*_i)``, i = 1 … S, with the trajectory statistics
  ``c(X) = Φᵀ M cov``, ``cov_n = Σ_t κ(p_t, v_n) / D``, ``D = Σ_n m_n Σ_t κ(p_t, v_n)`` and the
  Gaussian footprint ``κ(p, v) = exp(−‖v − p‖² / 2σ²)`` over the K nearest cloud points of each
  waypoint. The neighbour sets are chosen at the current iterate and held fixed while
  differentiating (as in the paper's and the authors' pipelines).

The Jacobian is taken with respect to the right-perturbation coordinates ``δ_t = (v_t, ω_t)`` of
every waypoint and is returned with its structure instead of as a dense (M, 6T) matrix:
``J_smooth`` (T−2, 6, 3, 6) — each smoothness residual touches three consecutive waypoints —
``J_af`` (T, 2, 6) — alignment and attachment touch one waypoint — and ``J_ergodic`` (T, 3, S),
dense but of rank ≤ S and acting on the translation part ``v_t`` only (stored column-wise, the
layout the band solves of the Woodbury identity consume). All blocks are exact
derivatives of the evaluated residual (forward-mode autodiff through ``x ⊕ δ`` at ``δ = 0`` for
the local blocks, the closed-form chain rule for the ergodic block).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jax_dataclasses as jdc

from . import _lie
from ._basis_ops import basis_contract, basis_sum
from ._lie_jacobians import se3_jl_inv, se3_jr_inv
from ._problem import Problem

_D_EPS = 1e-12


@jdc.pytree_dataclass
class Residuals:
    """Residual blocks of one trajectory.

    smooth (T−2, 6), af (T, 2) = [align, attach], ergodic (S,).
    """

    smooth: jax.Array
    af: jax.Array
    ergodic: jax.Array

    def vector(self) -> jax.Array:
        """Flat residual (6(T−2) + 2T + S,) in the order smooth, align, attach, ergodic."""
        return jnp.concatenate(
            [self.smooth.reshape(-1), self.af[:, 0], self.af[:, 1], self.ergodic]
        )

    def terms(self) -> dict[str, jax.Array]:
        """``V_s, V_a, V_f, V_e`` and their sum ``V``."""
        out = {
            "V_s": 0.5 * jnp.sum(self.smooth**2),
            "V_a": 0.5 * jnp.sum(self.af[:, 0] ** 2),
            "V_f": 0.5 * jnp.sum(self.af[:, 1] ** 2),
            "V_e": 0.5 * jnp.sum(self.ergodic**2),
        }
        out["V"] = out["V_s"] + out["V_a"] + out["V_f"] + out["V_e"]
        return out


@jdc.pytree_dataclass
class Linearization:
    """Residuals and structured Jacobian at one trajectory (see module docstring)."""

    res: Residuals
    J_smooth: jax.Array  # (T-2, 6, 3, 6): d r_s[s] / d δ_{s+j}, j = 0, 1, 2
    J_af: jax.Array  # (T, 2, 6)
    J_ergodic: jax.Array  # (T, 3, S): d r_e / d v_t


# ----------------------------------------------------------------------------- local blocks


def _log_steps(X: jax.Array) -> jax.Array:
    """ξ_t = x_{t+1} ⊖ x_t for t = 0 … T−2, (T−1, 6)."""
    return _lie.minus(X[1:], X[:-1])


def _smooth_residual(problem: Problem, X: jax.Array) -> jax.Array:
    xi = _log_steps(X)
    return jnp.sqrt(problem.weights.smooth) * (xi[1:] - xi[:-1])


def _af_residual_one(problem: Problem, x: jax.Array) -> jax.Array:
    """[r_a, r_f] for one pose (7,)."""
    p = _lie.translation(x)
    f, grad = jax.value_and_grad(lambda q: problem.sdf_fn(problem.sdf_params, q))(p)
    n = grad / jnp.sqrt(jnp.sum(grad**2) + 1e-12)
    z = _lie.z_axis(x)
    r_a = jnp.sqrt(problem.weights.align) * (jnp.dot(z, n) - 1.0)
    r_f = jnp.sqrt(problem.weights.attach) * f
    return jnp.stack([r_a, r_f])


def _af_jacobian_one(problem: Problem, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """[r_a, r_f] (2,) and their right-perturbation Jacobian (2, 6) for one pose.

    Closed form on top of the SDF's value, gradient and Hessian (one forward-over-reverse pass
    with 3 tangents instead of 6): with ``p' = p + R v`` and ``z' = R exp(ω) e_z``,
    ``∂r_f/∂v = √w_f ∇fᵀR``, ``∂n/∂p = (I − nnᵀ) ∇²f / ‖∇f‖``, ``∂r_a/∂v = √w_a zᵀ(∂n/∂p) R``
    and ``∂r_a/∂ω = √w_a (e_z × Rᵀn)ᵀ``.
    """
    p = _lie.translation(x)
    sdf = lambda q: problem.sdf_fn(problem.sdf_params, q)  # noqa: E731
    grad_fn = jax.grad(sdf)
    f = sdf(p)
    grad, hess = grad_fn(p), jax.jacfwd(grad_fn)(p)
    gnorm = jnp.sqrt(jnp.sum(grad**2) + 1e-12)
    n = grad / gnorm
    dn_dp = (jnp.eye(3, dtype=p.dtype) - jnp.outer(n, n)) @ hess / gnorm
    R = _lie.se3(x).rotation().as_matrix()
    z = R[:, 2]
    wa, wf = jnp.sqrt(problem.weights.align), jnp.sqrt(problem.weights.attach)
    r = jnp.stack([wa * (jnp.dot(z, n) - 1.0), wf * f])
    ez = jnp.array([0.0, 0.0, 1.0], dtype=p.dtype)
    J_a = jnp.concatenate([wa * (z @ dn_dp) @ R, wa * jnp.cross(ez, R.T @ n)])
    J_f = jnp.concatenate([wf * grad @ R, jnp.zeros(3, p.dtype)])
    return r, jnp.stack([J_a, J_f])


def _smooth_jacobian(problem: Problem, X: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Residual (T−2, 6) and blocks (T−2, 6, 3, 6) of the smoothness term.

    With ``ξ_t = x_{t+1} ⊖ x_t = log(x_t⁻¹ x_{t+1})``, ``∂ξ_t/∂δ_{t+1} = J_r⁻¹(ξ_t)`` and
    ``∂ξ_t/∂δ_t = −J_l⁻¹(ξ_t)`` in closed form (:mod:`._lie_jacobians`; 8× cheaper than forward
    autodiff through ⊕ and ⊖ with 12 tangents, and float32-accurate for small steps).
    """
    xi = _log_steps(X)  # (T-1, 6)
    A = -se3_jl_inv(xi)  # ∂ξ_t/∂δ_t
    B = se3_jr_inv(xi)  # ∂ξ_t/∂δ_{t+1}
    w = jnp.sqrt(problem.weights.smooth)
    J = jnp.stack([-A[:-1], A[1:] - B[:-1], B[1:]], axis=2) * w  # (T-2, 6, 3, 6)
    return w * (xi[1:] - xi[:-1]), J


# ----------------------------------------------------------------------------- ergodic block


def _footprint(problem: Problem, pos: jax.Array, idx: jax.Array):
    v = problem.points[idx]  # (T, K, 3)
    diff = v - pos[:, None, :]
    inv2s2 = 0.5 / problem.footprint_sigma**2
    w = jnp.exp(-jnp.sum(diff**2, axis=-1) * inv2s2)  # (T, K)
    return v, diff, w


def neighbours(problem: Problem, X: jax.Array) -> jax.Array:
    """K nearest cloud points of every waypoint, (…, T, K) int32, outside differentiation."""
    idx, _ = problem.knn(jax.lax.stop_gradient(_lie.translation(X)))
    return idx


def coverage_coefficients(problem: Problem, X: jax.Array, idx: jax.Array | None = None):
    """Trajectory statistics ``c(X)`` (S,) and the normaliser ``D``."""
    if idx is None:
        idx = neighbours(problem, X)
    _, _, w = _footprint(problem, _lie.translation(X), idx)
    m = problem.mass[idx]
    D = jnp.sum(w * m) + _D_EPS
    c = basis_sum(problem.basis, idx, w) / D
    return c, D


def _ergodic_scale(problem: Problem) -> jax.Array:
    return jnp.sqrt(problem.weights.ergodic * problem.freq_weights)


def _ergodic_residual(problem: Problem, X: jax.Array, idx: jax.Array) -> jax.Array:
    c, _ = coverage_coefficients(problem, X, idx)
    return _ergodic_scale(problem) * (c - problem.target)


def _ergodic_jacobian(problem: Problem, X: jax.Array, idx: jax.Array):
    """Residual (S,) and ``∂r_e/∂v_t`` as (T, 3, S).

    ``∂c/∂p_t = (1/D) Σ_k (B_{n_tk} − c m_{n_tk}) ⊗ ∂κ_tk/∂p_t`` with
    ``∂κ/∂p = κ (v − p)/σ²``; the right perturbation moves the position by ``R_t v``. The
    neighbours' basis rows are read once: one (4 × K)·(K × S) contraction per waypoint
    (:func:`._basis_ops.basis_contract`, a native kernel on the CPU) gives both
    ``Σ_k κ_tk B_{n_tk}`` (for c) and ``Σ_k (R_tᵀ∂κ_tk/∂p) B_{n_tk}`` (2× cheaper than
    contracting into an (S, T, 3) layout, measured).
    """
    pos = _lie.translation(X)
    _, diff, w = _footprint(problem, pos, idx)
    m = problem.mass[idx]  # (T, K)
    D = jnp.sum(w * m) + _D_EPS
    R = jax.vmap(lambda q: _lie.se3(q).rotation().as_matrix())(X)  # (T, 3, 3)
    dw = w[..., None] * diff / problem.footprint_sigma**2  # (T, K, 3) ∂κ/∂p
    dw_v = jnp.einsum("tkd,tde->tek", dw, R)  # (T, 3, K) ∂κ/∂v
    G = basis_contract(problem.basis, idx, jnp.concatenate([w[:, None], dw_v], axis=1))
    c = jnp.sum(G[:, 0], axis=0) / D
    dc_dv = (G[:, 1:] - jnp.einsum("tk,tek->te", m, dw_v)[..., None] * c) / D  # (T, 3, S)
    scale = _ergodic_scale(problem)
    return scale * (c - problem.target), dc_dv * scale


# ----------------------------------------------------------------------------- public API


def residuals(problem: Problem, X: jax.Array, idx: jax.Array | None = None) -> Residuals:
    """Residual blocks at one trajectory X (T, 7)."""
    if idx is None:
        idx = neighbours(problem, X)
    af = jax.vmap(lambda x: _af_residual_one(problem, x))(X)
    return Residuals(
        smooth=_smooth_residual(problem, X), af=af, ergodic=_ergodic_residual(problem, X, idx)
    )


def energy(problem: Problem, X: jax.Array, idx: jax.Array | None = None) -> jax.Array:
    """``V(X) = ½‖r(X)‖²`` for one trajectory (T, 7)."""
    return residuals(problem, X, idx).terms()["V"]


def energy_terms(problem: Problem, X: jax.Array) -> dict[str, jax.Array]:
    """``V`` and ``V_s, V_a, V_f, V_e`` for one trajectory (T, 7)."""
    return residuals(problem, X).terms()


def linearize(problem: Problem, X: jax.Array, idx: jax.Array | None = None) -> Linearization:
    """Residuals and the structured right-perturbation Jacobian at X (T, 7)."""
    if idx is None:
        idx = neighbours(problem, X)
    r_s, J_s = _smooth_jacobian(problem, X)
    r_af, J_af = jax.vmap(lambda x: _af_jacobian_one(problem, x))(X)
    r_e, J_e = _ergodic_jacobian(problem, X, idx)
    return Linearization(
        res=Residuals(smooth=r_s, af=r_af, ergodic=r_e), J_smooth=J_s, J_af=J_af, J_ergodic=J_e
    )


def gradient(lin: Linearization) -> jax.Array:
    """``Jᵀ r`` as (T, 6) right-perturbation gradient of V."""
    T = lin.J_af.shape[0]
    g = jnp.einsum("tad,ta->td", lin.J_af, lin.res.af)
    gs = jnp.einsum("sajd,sa->sjd", lin.J_smooth, lin.res.smooth)  # (T-2, 3, 6)
    for j in range(3):
        g = g.at[j : T - 2 + j].add(gs[:, j])
    ge = jnp.einsum("tds,s->td", lin.J_ergodic, lin.res.ergodic)
    return g.at[:, :3].add(ge)


def gn_band(lin: Linearization) -> jax.Array:
    """Block-banded part of ``JᵀJ`` (smoothness + alignment + attachment), (T, 3, 6, 6).

    ``band[t, k]`` is the 6×6 block coupling waypoint t with waypoint t+k (k = 0, 1, 2); the
    ergodic part ``J_eᵀ J_e`` is kept separately as a low-rank factor (see :func:`lowrank_factor`).
    All nine products ``J_s[s, :, j]ᵀ J_s[s, :, l]`` of a smoothness residual's three blocks come
    from one (18 × 6)·(6 × 18) product per residual, then are shifted to the waypoint they
    couple (3.5× faster on XLA:CPU than nine small products added in place, measured).
    """
    Js, Jaf = lin.J_smooth, lin.J_af
    T = Jaf.shape[0]
    Jf = Js.reshape(T - 2, 6, 18)
    G = jnp.einsum("sam,san->smn", Jf, Jf).reshape(T - 2, 3, 6, 3, 6)

    def at_waypoint(blk: jax.Array, j: int) -> jax.Array:
        # Residual s touches waypoints s, s+1, s+2: its block j belongs to waypoint s + j.
        return jnp.pad(blk, ((j, 2 - j), (0, 0), (0, 0)))

    b0 = jnp.einsum("tai,taj->tij", Jaf, Jaf) + sum(at_waypoint(G[:, j, :, j], j) for j in range(3))
    b1 = sum(at_waypoint(G[:, j, :, j + 1], j) for j in range(2))
    b2 = at_waypoint(G[:, 0, :, 2], 0)
    return jnp.stack([b0, b1, b2], axis=1)


def lowrank_factor(lin: Linearization) -> jax.Array:
    """Ergodic Jacobian as columns (T, 6, S) (zeros on ω): ``J_eᵀJ_e = Σ_a u_a u_aᵀ`` with
    ``u_a = U[..., a]`` (the layout of :func:`tsvec_core._linalg.solve_banded_lowrank`)."""
    Je = lin.J_ergodic
    return jnp.concatenate([Je, jnp.zeros_like(Je)], axis=1)


def dense_jacobian(lin: Linearization) -> jax.Array:
    """The full (M, 6T) Jacobian, rows ordered as :meth:`Residuals.vector`. Tests only."""
    Js, Jaf, Je = lin.J_smooth, lin.J_af, lin.J_ergodic
    T = Jaf.shape[0]
    rows_s = jnp.zeros((T - 2, 6, T, 6), Js.dtype)
    s = jnp.arange(T - 2)
    for j in range(3):
        rows_s = rows_s.at[s, :, s + j, :].set(Js[:, :, j, :])
    eye = jnp.eye(T, dtype=Jaf.dtype)
    rows_a = eye[:, :, None] * Jaf[:, 0, None, :]
    rows_f = eye[:, :, None] * Jaf[:, 1, None, :]
    rows_e = jnp.moveaxis(jnp.concatenate([Je, jnp.zeros_like(Je)], axis=1), -1, 0)
    return jnp.concatenate(
        [
            rows_s.reshape(-1, 6 * T),
            rows_a.reshape(T, 6 * T),
            rows_f.reshape(T, 6 * T),
            rows_e.reshape(-1, 6 * T),
        ]
    )
