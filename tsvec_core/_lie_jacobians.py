"""Closed-form inverse Jacobians of SE(3)'s log, accurate in float32.

For ``ξ = (ρ, φ) = log(T)`` (jaxlie's tangent order: translation part first)

    log(exp(δ) T) ≈ ξ + J_l⁻¹(ξ) δ,      log(T exp(δ)) ≈ ξ + J_r⁻¹(ξ) δ,      J_r⁻¹(ξ) = J_l⁻¹(−ξ),

with (Barfoot, *State Estimation for Robotics*, §7.1.5)

    J_l⁻¹(ξ) = [[J⁻¹(φ), −J⁻¹(φ) Q(ρ, φ) J⁻¹(φ)], [0, J⁻¹(φ)]],
    J⁻¹(φ)   = I − ½ φ^ + b(θ) φ^φ^,                              b = 1/θ² − (1 + cos θ)/(2θ sin θ),
    Q(ρ, φ)  = ½ ρ^ + a₁(θ)(φ^ρ^ + ρ^φ^ + φ^ρ^φ^)
               + a₂(θ)(φ^φ^ρ^ + ρ^φ^φ^ − 3 φ^ρ^φ^) + a₃(θ)(φ^ρ^φ^φ^ + φ^φ^ρ^φ^),
    a₁ = (θ − sin θ)/θ³,   a₂ = (θ² + 2 cos θ − 2)/(2θ⁴),   a₃ = (2θ − 3 sin θ + θ cos θ)/(2θ⁵).

Why not ``jaxlie.SE3.jlog``: its coefficients are evaluated in closed form down to
``θ² = 1e-5`` and lose ~3 digits to cancellation in float32 around θ ≈ 3e-3 rad (measured error
1.5e-3 against autodiff), which is exactly the rotation between consecutive waypoints of a
smooth trajectory. Here every coefficient (:func:`log_coefficients`, shared with the Stein
kernel) switches to its Taylor series below ``θ = 0.5`` (truncation error < 1e-7 there), so the
result is float32-accurate for every θ < π.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

_SERIES_BELOW = 0.5


def _skew(v: jax.Array) -> jax.Array:
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = jnp.zeros_like(x)
    return jnp.stack(
        [jnp.stack([o, -z, y], -1), jnp.stack([z, o, -x], -1), jnp.stack([-y, x, o], -1)], -2
    )


def log_coefficients(theta: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """``a₁, a₂, a₃, b`` of the module docstring, series below ``_SERIES_BELOW``."""
    t2 = theta * theta
    small = theta < _SERIES_BELOW
    th = jnp.where(small, 1.0, theta)  # keeps the unused closed-form branch finite
    s, c = jnp.sin(th), jnp.cos(th)
    a1 = jnp.where(small, 1 / 6 - t2 / 120 + t2 * t2 / 5040 - t2**3 / 362880, (th - s) / th**3)
    a2 = jnp.where(
        small,
        1 / 24 - t2 / 720 + t2 * t2 / 40320 - t2**3 / 3628800,
        (th * th + 2 * c - 2) / (2 * th**4),
    )
    a3 = jnp.where(
        small,
        1 / 120 - t2 / 2520 + t2 * t2 / 120960 - t2**3 / 6652800,
        (2 * th - 3 * s + th * c) / (2 * th**5),
    )
    b = jnp.where(
        small,
        1 / 12 + t2 / 720 + t2 * t2 / 30240 + t2**3 / 1209600,
        1 / (th * th) - (1 + c) / (2 * th * s),
    )
    return a1, a2, a3, b


def se3_jl_inv(xi: jax.Array) -> jax.Array:
    """``J_l⁻¹(ξ)`` (…, 6, 6) for tangents ``ξ = (ρ, φ)`` (…, 6); see the module docstring."""
    rho, phi = xi[..., :3], xi[..., 3:]
    theta = jnp.sqrt(jnp.sum(phi * phi, axis=-1))
    a1, a2, a3, b = (x[..., None, None] for x in log_coefficients(theta))
    P, R = _skew(phi), _skew(rho)
    PP = P @ P
    PR, RP = P @ R, R @ P
    PRP = PR @ P
    Q = (
        0.5 * R
        + a1 * (PR + RP + PRP)
        + a2 * (PP @ R + RP @ P - 3.0 * PRP)
        + a3 * (PRP @ P + PP @ RP)
    )
    eye = jnp.eye(3, dtype=xi.dtype)
    Jinv = eye - 0.5 * P + b * PP
    top = jnp.concatenate([Jinv, -Jinv @ Q @ Jinv], axis=-1)
    bottom = jnp.concatenate([jnp.zeros_like(Jinv), Jinv], axis=-1)
    return jnp.concatenate([top, bottom], axis=-2)


def se3_jr_inv(xi: jax.Array) -> jax.Array:
    """``J_r⁻¹(ξ) = J_l⁻¹(−ξ)`` (…, 6, 6): ``log(T exp(δ)) ≈ log T + J_r⁻¹ δ``."""
    return se3_jl_inv(-xi)
