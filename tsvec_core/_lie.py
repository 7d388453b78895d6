"""SE(3) helpers on top of jaxlie, in the paper's conventions.

Poses are stored as raw ``wxyz_xyz`` arrays (…, 7) so that batches vmap and scan cleanly; the
helpers wrap them in :class:`jaxlie.SE3` where the group operations are needed.

* right perturbation: ``x ⊕ δ = x · exp(δ)``, ``δ = (v, ω) ∈ R^6``;
* difference: ``x ⊖ y = log(y⁻¹ x)``, so ``y ⊕ (x ⊖ y) = x``;
* right Jacobian of a map ``F``: ``J F(x) = ∂ [F(x ⊕ ε) ⊖ F(x)] / ∂ε`` at ``ε = 0``.

Jacobians of residuals are taken by forward-mode autodiff through ``x ⊕ ε`` at ``ε = 0``: they are
then the exact right-perturbation derivatives of the residual that is evaluated.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jaxlie


def se3(wxyz_xyz: jax.Array) -> jaxlie.SE3:
    """Wrap raw parameters (…, 7) as a jaxlie SE3 (quaternion first, then translation)."""
    return jaxlie.SE3(wxyz_xyz=wxyz_xyz)


def rplus(wxyz_xyz: jax.Array, delta: jax.Array) -> jax.Array:
    """``x ⊕ δ = x · exp(δ)`` on raw parameters. Shapes (…, 7), (…, 6) -> (…, 7)."""
    return (se3(wxyz_xyz) @ jaxlie.SE3.exp(delta)).wxyz_xyz


def minus(a: jax.Array, b: jax.Array) -> jax.Array:
    """``a ⊖ b = log(b⁻¹ a)``. Shapes (…, 7), (…, 7) -> (…, 6) as (v, ω)."""
    return (se3(b).inverse() @ se3(a)).log()


def adjoint(wxyz_xyz: jax.Array) -> jax.Array:
    """Adjoint ``Ad_x`` (…, 6, 6) acting on (v, ω) tangents."""
    return se3(wxyz_xyz).adjoint()


def transport(from_pose: jax.Array, to_pose: jax.Array, xi: jax.Array) -> jax.Array:
    """Parallel transport of a tangent (…, 6) from ``T_from`` to ``T_to``: ``Ad_{to⁻¹ from} ξ``."""
    rel = se3(to_pose).inverse() @ se3(from_pose)
    return jnp.einsum("...ij,...j->...i", rel.adjoint(), xi)


def normalize(wxyz_xyz: jax.Array) -> jax.Array:
    """Renormalise the quaternion part (guards float32 drift)."""
    q = wxyz_xyz[..., :4]
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return jnp.concatenate([q, wxyz_xyz[..., 4:]], axis=-1)


def z_axis(wxyz_xyz: jax.Array) -> jax.Array:
    """Tool z-axis in the parent frame, (…, 3)."""
    return jaxlie.SO3(wxyz_xyz[..., :4]).apply(jnp.array([0.0, 0.0, 1.0], dtype=wxyz_xyz.dtype))


def translation(wxyz_xyz: jax.Array) -> jax.Array:
    return wxyz_xyz[..., 4:]
