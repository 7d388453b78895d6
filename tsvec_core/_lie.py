"""SE(3) helpers on top of jaxlie, in the paper's conventions.

Poses are stored as raw ``wxyz_xyz`` arrays (…, 7) so that batches vmap and scan cleanly; the
helpers wrap them in :class:`jaxlie.SE3` where the group operations are needed.

* right perturbation: ``x ⊕ δ = x · exp(δ)``, ``δ = (v, ω) ∈ R^6``;
* difference: ``x ⊖ y = log(y⁻¹ x)``, so ``y ⊕ (x ⊖ y) = x``;
* right Jacobian of a map ``F``: ``J F(x) = ∂ [F(x ⊕ ε) ⊖ F(x)] / ∂ε`` at ``ε = 0``.

Jacobians of residuals are taken by forward-mode autodiff through ``x ⊕ ε`` at ``ε = 0``: they are
then the exact right-perturbation derivatives of the residual that is evaluated.

:func:`so3_matrix_from_wxyz` and :func:`so3_wxyz_from_matrix` are the numpy pair for code that
works on host arrays (the app's drawing, cameras, file frames); they agree with ``jaxlie.SO3``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np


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


def so3_matrix_from_wxyz(wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrices (…, 3, 3) of quaternions ``wxyz`` (…, 4), numpy float64.

    The quaternions are normalised first, so a float32 drift in a stored pose does not scale the
    matrix; the result equals ``jaxlie.SO3(wxyz).as_matrix()``.
    """
    q = np.asarray(wxyz, dtype=np.float64)
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def so3_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternions ``wxyz`` (…, 4) of rotation matrices (…, 3, 3), numpy float64, ``w ≥ 0``.

    Shepperd's method, vectorised: each matrix uses the formula built on the largest of
    ``trace, R00, R11, R22`` (the one whose square root is far from zero). The sign is fixed to
    ``w ≥ 0`` so that equal rotations give equal arrays (``q`` and ``-q`` are the same rotation).
    """
    R = np.asarray(R, dtype=np.float64)
    m = R.reshape(-1, 3, 3)
    d0, d1, d2 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    # Candidate k is 4·q_k·(w, x, y, z) for pivot q_k = (w, x, y, z)[k]; its diagonal is 4·q_k².
    a21, a12 = m[:, 2, 1], m[:, 1, 2]
    a02, a20 = m[:, 0, 2], m[:, 2, 0]
    a10, a01 = m[:, 1, 0], m[:, 0, 1]
    cand = np.stack(
        [
            np.stack([1 + d0 + d1 + d2, a21 - a12, a02 - a20, a10 - a01], -1),
            np.stack([a21 - a12, 1 + d0 - d1 - d2, a01 + a10, a02 + a20], -1),
            np.stack([a02 - a20, a01 + a10, 1 - d0 + d1 - d2, a12 + a21], -1),
            np.stack([a10 - a01, a02 + a20, a12 + a21, 1 - d0 - d1 + d2], -1),
        ],
        axis=1,
    )  # (N, 4 pivots, 4)
    pivot = np.argmax(np.stack([d0 + d1 + d2, d0, d1, d2], -1), axis=-1)
    q = cand[np.arange(len(m)), pivot]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q.reshape(R.shape[:-2] + (4,))
