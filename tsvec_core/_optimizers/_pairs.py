"""The Stein kernel between one particle and all others, in structure-of-arrays form.

TSVEC's per-iteration cost at N = 100 is dominated by the N²·T relative poses of the kernel:
``rel_t = x_j,t⁻¹ x_i,t``, ``ξ_t = log rel_t``, the kernel gradient direction
``J_r⁻¹(ξ_t)ᵀ ξ_t`` and the transport ``Ad_{rel_t}`` of two tangents. Written with jaxlie on
``(…, 7)`` arrays, XLA's CPU backend evaluates each stacked component separately and reads the
small trailing axis with strides (measured 17× slower for the compose alone). Here every pose
component is its own ``(N, T)`` array (``(7, N, T)`` in, ``(6, N, T)`` out), so each formula is
one vectorised elementwise loop.

Formulas (tangent order ``(ρ, φ)``, translation first, as jaxlie; ``a₁, a₂, a₃, b`` from
:mod:`tsvec_core._lie_jacobians`):

* ``φ = log(q)`` with ``q`` taken with ``w ≥ 0``; ``ρ = J⁻¹(φ) p``, ``J⁻¹(φ) = I − ½φ^ + bφ^φ^``
  (jaxlie's ``SE3.log``);
* ``J_r⁻¹(ξ) = J_l⁻¹(−ξ) = [[A, −A Q' A], [0, A]]`` with ``A = J⁻¹(−φ)``, ``Q' = Q(−ρ, −φ)``, so
  ``J_r⁻¹(ξ)ᵀ ξ = (Aᵀρ, φ − Aᵀ Q'ᵀ Aᵀ ρ)``, ``Aᵀ = J⁻¹(φ)``, and ``Q'ᵀ`` is applied with cross
  products (``P = (−φ)^``, ``R = (−ρ)^``, ``Pᵀ = −P``, ``Rᵀ = −R``):
  ``Q'ᵀ = −½R + a₁(RP + PR − PRP) + a₂(3PRP − RPP − PPR) + a₃(PPRP + PRPP)``;
* ``Ad_rel (v, ω) = (R v + p × R ω, R ω)``.

``tests/test_pairs.py`` checks every output against the jaxlie formulation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .._lie_jacobians import log_coefficients

Vec = tuple[jax.Array, jax.Array, jax.Array]


def _cross(a: Vec, b: Vec) -> Vec:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _add(*vs: tuple[float | jax.Array, Vec]) -> Vec:
    return tuple(sum(c * v[k] for c, v in vs) for k in range(3))  # type: ignore[return-value]


def _dot(a: Vec, b: Vec) -> jax.Array:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _rotate(w: jax.Array, u: Vec, v: Vec) -> Vec:
    """``q v q⁻¹`` for a unit quaternion ``(w, u)``: ``v + 2w (u × v) + 2 u × (u × v)``."""
    c = _cross(u, v)
    cc = _cross(u, c)
    return tuple(v[k] + 2.0 * (w * c[k] + cc[k]) for k in range(3))  # type: ignore[return-value]


def _jinv_apply(phi: Vec, b: jax.Array, x: Vec) -> Vec:
    """``J⁻¹(φ) x = x − ½ φ × x + b φ × (φ × x)``."""
    c = _cross(phi, x)
    return _add((1.0, x), (-0.5, c), (b, _cross(phi, c)))


def relative_log(Xj: jax.Array, Xs: jax.Array):
    """``rel = x_j⁻¹ x_i`` and ``ξ = log rel`` for every particle i and waypoint t.

    Args: Xj (7, T) and Xs (7, N, T) poses as component arrays (wxyz, xyz).
    Returns: ``(w, u, p)`` of rel (unit quaternion with w ≥ 0, its vector part, translation)
    and ``(ρ, φ, θ, coefficients)`` of its log; every entry an (N, T) array.
    """
    wj, uj = Xj[0], (-Xj[1], -Xj[2], -Xj[3])  # q_j⁻¹
    wi, ui = Xs[0], (Xs[1], Xs[2], Xs[3])
    w = wj * wi - _dot(uj, ui)
    u = _add((wj, ui), (wi, uj), (1.0, _cross(uj, ui)))
    d = (Xs[4] - Xj[4], Xs[5] - Xj[5], Xs[6] - Xj[6])
    p = _rotate(wj, uj, d)
    s = jnp.where(w < 0.0, -1.0, 1.0)  # q and −q are the same rotation; log wants w ≥ 0
    w, u = s * w, (s * u[0], s * u[1], s * u[2])
    n = jnp.sqrt(_dot(u, u))
    small = n < 1e-6
    n_safe = jnp.where(small, 1.0, n)
    theta = 2.0 * jnp.arctan2(n, w)
    factor = jnp.where(small, 2.0 / w - (2.0 / 3.0) * n * n / (w * w * w), theta / n_safe)
    phi = (factor * u[0], factor * u[1], factor * u[2])
    coef = log_coefficients(theta)
    rho = _jinv_apply(phi, coef[3], p)
    return (w, u, p), (rho, phi, theta, coef)


def jr_inv_transpose_xi(rho: Vec, phi: Vec, coef) -> tuple[Vec, Vec]:
    """``J_r⁻¹(ξ)ᵀ ξ`` for ``ξ = (ρ, φ)``, as its (v, ω) parts."""
    a1, a2, a3, b = coef
    At_rho = _jinv_apply(phi, b, rho)  # Aᵀ ρ
    mphi = (-phi[0], -phi[1], -phi[2])
    mrho = (-rho[0], -rho[1], -rho[2])

    def P(y: Vec) -> Vec:
        return _cross(mphi, y)

    def R(y: Vec) -> Vec:
        return _cross(mrho, y)

    y = At_rho
    Py, Ry = P(y), R(y)
    PRy, RPy = P(Ry), R(Py)
    PRPy = P(RPy)
    Qt_y = _add(
        (-0.5, Ry),
        (a1, _add((1.0, RPy), (1.0, PRy), (-1.0, PRPy))),
        (a2, _add((3.0, PRPy), (-1.0, R(P(Py))), (-1.0, P(PRy)))),
        (a3, _add((1.0, P(P(RPy))), (1.0, P(R(P(Py)))))),
    )
    omega = _add((1.0, phi), (-1.0, _jinv_apply(phi, b, Qt_y)))
    return At_rho, omega


def adjoint_apply(w: jax.Array, u: Vec, p: Vec, v: Vec, om: Vec) -> tuple[Vec, Vec]:
    """``Ad_rel (v, ω) = (R v + p × R ω, R ω)`` for rel = (w, u, p)."""
    Rom = _rotate(w, u, om)
    Rv = _rotate(w, u, v)
    return _add((1.0, Rv), (1.0, _cross(p, Rom))), Rom


def _split(a: jax.Array) -> tuple[Vec, Vec]:
    return (a[0], a[1], a[2]), (a[3], a[4], a[5])


def kernel_row(
    Xj: jax.Array,
    Xs: jax.Array,
    gs: jax.Array,
    kernel_length: jax.Array,
    kernel: str,
    normalize: str,
    beta: jax.Array | float,
    repulsion: bool,
):
    """Kernel values and transported terms of particle j against all N particles.

    Args:
        Xj: (7, T) particle j; Xs: (7, N, T) all particles; gs: (6, N, T) their gradients ∇V.
        kernel_length: l; kernel: "trajectory" | "timestep"; normalize: "mean" | "sum"
        (timestep kernel); beta: repulsion weight; repulsion: False drops ∇k.

    Returns:
        k (N,) kernel values k_ij; drive: 6 arrays (T,), the components of
        Σ_i Ad_ij [−k_ij ∇V_i]; g_hat: 6 arrays (N, T), the components of the transported,
        β-weighted kernel gradients ``β Ad_ij ∇_1 k(X_i, X_j)``. Components stay separate
        arrays: ``jnp.stack`` of (N, T) components costs XLA:CPU ~25× the whole kernel
        (measured), so callers stack only what they have reduced or selected.
    """
    T = Xj.shape[-1]
    # Barriers materialise the shared intermediates (a few (N, T) buffers): without them XLA
    # fuses the whole chain into each of the ~20 component outputs and evaluates it per
    # output (measured 20× slower than the chain itself).
    barrier = jax.lax.optimization_barrier
    (w, u, p), (rho, phi, _, coef) = barrier(relative_log(Xj, Xs))
    d2 = _dot(rho, rho) + _dot(phi, phi)  # (N, T)
    if kernel == "trajectory":
        k = jnp.exp(-jnp.sum(d2, axis=-1) / kernel_length)
        e = jnp.broadcast_to(k[:, None], d2.shape)
    else:
        norm = (1.0 / T) if normalize == "mean" else 1.0
        e = norm * jnp.exp(-d2 / kernel_length)
        k = jnp.sum(e, axis=-1)
    gv, gw = _split(gs)
    kk = k[:, None]
    dv, dw = barrier(adjoint_apply(w, u, p, _add((-1.0, gv)), _add((-1.0, gw))))
    drive = tuple(jnp.sum(kk * c, axis=0) for c in dv + dw)
    if repulsion:
        jv, jw = barrier(jr_inv_transpose_xi(rho, phi, coef))
        s = (-2.0 / kernel_length) * e * beta
        hv, hw = adjoint_apply(w, u, p, _add((s, jv)), _add((s, jw)))
        g_hat = barrier(hv + hw)
    else:
        g_hat = (jnp.zeros_like(d2),) * 6
    return k, drive, g_hat


def to_components(a: jax.Array) -> jax.Array:
    """(N, T, c) -> (c, N, T): the layout of this module."""
    return jnp.moveaxis(a, -1, 0)


__all__ = ["kernel_row", "relative_log", "to_components"]
