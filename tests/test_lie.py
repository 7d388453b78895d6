"""SE(3) helpers: conventions of the paper (right perturbation, ⊖ = log(y⁻¹x), Ad transport)."""

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np

import tsvec_core
from tsvec_core import _lie


def _random_poses(n, seed=0):
    return jaxlie.SE3.sample_uniform(jax.random.PRNGKey(seed), batch_axes=(n,)).wxyz_xyz


def test_rplus_minus_roundtrip():
    x = _random_poses(16, 0)
    y = _random_poses(16, 1)
    d = _lie.minus(x, y)
    back = _lie.rplus(y, d)
    np.testing.assert_allclose(
        np.asarray(jaxlie.SE3(back).as_matrix()), np.asarray(jaxlie.SE3(x).as_matrix()), atol=2e-5
    )


def test_right_perturbation_moves_in_body_frame():
    x = _random_poses(1, 2)[0]
    delta = jnp.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0])
    moved = _lie.rplus(x, delta)
    R = jaxlie.SE3(x).rotation().as_matrix()
    np.testing.assert_allclose(moved[4:], x[4:] + R @ delta[:3], atol=1e-6)


def test_transport_is_adjoint_of_relative_pose():
    a, b = _random_poses(2, 3)
    xi = jnp.arange(6.0) / 10
    got = _lie.transport(a, b, xi)
    rel = jaxlie.SE3(b).inverse() @ jaxlie.SE3(a)
    np.testing.assert_allclose(got, rel.adjoint() @ xi, atol=1e-5)
    # Transport back recovers the vector.
    np.testing.assert_allclose(_lie.transport(b, a, got), xi, atol=1e-4)


def test_z_axis_and_normalize():
    x = _random_poses(4, 4)
    z = _lie.z_axis(x)
    np.testing.assert_allclose(np.linalg.norm(z, axis=-1), 1.0, atol=1e-6)
    scaled = x.at[:, :4].multiply(1.5)
    np.testing.assert_allclose(_lie.normalize(scaled), x, atol=1e-6)


def _unit_quats():
    """Random rotations plus the awkward ones: identity and half-turns (trace -1, w = 0)."""
    q = np.asarray(jaxlie.SO3.sample_uniform(jax.random.PRNGKey(5), batch_axes=(256,)).wxyz)
    half_turns = np.array([[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [0, 0.6, 0.8, 0]])
    return np.concatenate([q, [[1.0, 0, 0, 0]], half_turns]).astype(np.float64)


def test_so3_matrix_from_wxyz_matches_jaxlie():
    q = _unit_quats()
    want = np.asarray(jaxlie.SO3(jnp.asarray(q)).as_matrix())
    got = tsvec_core.so3_matrix_from_wxyz(q)
    np.testing.assert_allclose(got, want, atol=1e-6)
    # Batch axes are kept; a scaled quaternion gives the same rotation.
    batched = tsvec_core.so3_matrix_from_wxyz(3.0 * q[:12].reshape(3, 4, 4))
    np.testing.assert_allclose(batched, want[:12].reshape(3, 4, 3, 3), atol=1e-6)


def test_so3_wxyz_from_matrix_inverts_and_matches_jaxlie():
    q = _unit_quats()
    R = np.asarray(jaxlie.SO3(jnp.asarray(q)).as_matrix(), dtype=np.float64)
    got = tsvec_core.so3_wxyz_from_matrix(R)
    assert got.shape == q.shape
    assert np.all(got[:, 0] >= 0)
    # Same rotation as jaxlie's own inverse map, up to the sign of the quaternion.
    ref = np.asarray(jaxlie.SO3.from_matrix(jnp.asarray(R)).wxyz)
    np.testing.assert_allclose(np.abs(np.sum(got * ref, axis=-1)), 1.0, atol=1e-5)
    np.testing.assert_allclose(np.abs(np.sum(got * q, axis=-1)), 1.0, atol=1e-6)
    np.testing.assert_allclose(tsvec_core.so3_matrix_from_wxyz(got), R, atol=1e-6)
    one = tsvec_core.so3_wxyz_from_matrix(R[0])
    assert one.shape == (4,)
