"""Tests for the neural SDF (tsvec_core._sdf).

Training configs here are smaller than the default to keep the file under ~90 s; each bound is
what that config reaches with margin (see docs/sdf.md for the default config's numbers).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from tsvec_core._errors import TsvecInputError
from tsvec_core._sdf import (
    SdfConfig,
    SdfModel,
    _init_model,
    load_sdf,
    save_sdf,
    sdf_fit_report,
    sdf_value,
    sdf_value_and_grad,
    train_sdf,
)

MESH_DIR = Path(
    os.environ.get(
        "TSVEC_MESH_DIR", Path(__file__).resolve().parents[1] / ".." / "shared" / "meshes"
    )
)

# Small sphere config: 600 steps of a 64-wide net (a few seconds on 2 cores).
SPHERE_CFG = SdfConfig(width=64, depth=4, steps=600, batch=512, seed=0)
# Bunny config: the default (1000 steps of the 4 x 128 network, batch 512): the accuracy that
# docs/sdf.md promises is checked on the settings every scene is trained with.
BUNNY_CFG = SdfConfig()
# Tiny config for the cache tests (they check bookkeeping, not quality).
TINY = SdfConfig(width=16, depth=2, steps=5, batch=64)


# Jitted once per model shape: eager calls compile every primitive, which is slow on 2 cores.
F1 = jax.jit(sdf_value)
FB = jax.jit(jax.vmap(sdf_value, in_axes=(None, 0)))
G1 = jax.jit(sdf_value_and_grad)
H1 = jax.jit(jax.hessian(sdf_value, argnums=1))


def _sphere(n: int, seed: int, c=0.5, r=0.3) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return (c + r * d).astype(np.float32), d.astype(np.float32)


@pytest.fixture(scope="module")
def sphere_fit(tmp_path_factory):
    p, n = _sphere(4000, seed=1)
    cache = tmp_path_factory.mktemp("sdf_cache")
    model, rep = train_sdf(p, n, SPHERE_CFG, cache_dir=cache)
    return p, n, cache, model, rep


@pytest.fixture(scope="module")
def bunny_obj() -> trimesh.Trimesh:
    path = MESH_DIR / "bunny_closed.obj"
    if not path.exists():
        pytest.skip(f"benchmark mesh missing: {path}")
    m = trimesh.load(path, force="mesh")
    lo, hi = m.bounds
    m.apply_translation(-lo)
    m.apply_scale(1.0 / float(np.max(hi - lo)))
    return m


def test_geometric_init_is_sphere_of_radius_half():
    model = _init_model(0, 128, 4)
    f = FB
    c = jnp.full((3,), 0.5)
    # IGR's init is only approximately a sphere: centre ≈ -0.5 and a zero crossing near r=0.5.
    assert float(F1(model, c)) < -0.3
    d = jnp.asarray(_sphere(200, 0, r=1.0)[1])
    assert np.all(np.asarray(f(model, c + 0.8 * d)) > 0.0)
    assert np.all(np.asarray(f(model, c + 0.2 * d)) < 0.0)


def test_sphere_fit(sphere_fit):
    _, _, _, model, rep = sphere_fit
    assert rep.source == "points" and not rep.cached and rep.steps == SPHERE_CFG.steps
    # Report is on held-out training points; check on fresh analytic points too.
    p2, n2 = _sphere(2000, seed=99)
    mean_abs, ang = sdf_fit_report(model, p2, n2)
    # Reached: ~6e-5 and ~0.2°.
    assert mean_abs < 5e-4, mean_abs
    assert ang < 1.0, ang
    assert rep.mean_abs_surface < 5e-4 and rep.mean_normal_angle_deg < 1.0, rep
    assert float(F1(model, jnp.full((3,), 0.5))) < -0.2  # true value -0.3
    assert float(F1(model, jnp.zeros(3))) > 0.3  # true value √0.75 - 0.3 = 0.566
    # Off the surface it is close to a distance (eikonal term): check at r = 0.4 and 0.2.
    d = n2[:200]
    out = FB(model, jnp.asarray(0.5 + 0.4 * d))
    inn = FB(model, jnp.asarray(0.5 + 0.2 * d))
    assert np.allclose(np.asarray(out), 0.1, atol=0.02)
    assert np.allclose(np.asarray(inn), -0.1, atol=0.02)


def test_value_and_grad_consistent_and_smooth(sphere_fit):
    _, _, _, model, _ = sphere_fit
    p = jnp.array([0.5, 0.5, 0.82])
    f, g = G1(model, p)
    assert g.shape == (3,) and f.shape == ()
    np.testing.assert_allclose(float(f), float(F1(model, p)), rtol=1e-6)
    # Finite differences of the gradient agree with the Hessian (C^2, no kinks).
    h = H1(model, p)
    assert h.shape == (3, 3) and np.all(np.isfinite(np.asarray(h)))
    eps = 1e-3
    for k in range(3):
        e = jnp.zeros(3).at[k].set(eps)
        fd = (G1(model, p + e)[1] - G1(model, p - e)[1]) / (2 * eps)
        np.testing.assert_allclose(np.asarray(fd), np.asarray(h[:, k]), atol=0.05)
    # The sphere's Hessian at the surface has eigenvalues ≈ 1/r = 3.3 tangentially, 0 radially.
    ev = np.sort(np.linalg.eigvalsh(np.asarray(h)))
    assert abs(ev[0]) < 0.8 and 2.0 < ev[1] < 5.0 and 2.0 < ev[2] < 5.0, ev


def test_cache_hit_returns_same_params(sphere_fit):
    p, n, cache, model, _ = sphere_fit
    m2, rep2 = train_sdf(p, n, SPHERE_CFG, cache_dir=cache)
    assert rep2.cached and rep2.train_seconds == 0.0
    for (w1, b1), (w2, b2) in zip(model.layers, m2.layers, strict=True):
        np.testing.assert_array_equal(np.asarray(w1), np.asarray(w2))
        np.testing.assert_array_equal(np.asarray(b1), np.asarray(b2))
    assert m2.skip == model.skip and m2.beta == model.beta
    files = list(Path(cache).glob("sdf-*.npz"))
    assert len(files) == 1 and len(files[0].stem) == len("sdf-") + 64


def test_cache_key_depends_on_config_and_data(sphere_fit, tmp_path):
    p, n, _, _, _ = sphere_fit
    tiny = TINY
    _, r1 = train_sdf(p, n, tiny, cache_dir=tmp_path)
    _, r2 = train_sdf(p, n, dataclasses.replace(tiny, seed=1), cache_dir=tmp_path)
    q = p.copy()
    q[0, 0] += 1e-4
    _, r3 = train_sdf(q, n, tiny, cache_dir=tmp_path)
    _, r4 = train_sdf(p, n, tiny, cache_dir=tmp_path)
    assert not r1.cached and not r2.cached and not r3.cached and r4.cached
    assert len(list(tmp_path.glob("sdf-*.npz"))) == 3


def test_corrupt_cache_retrains(sphere_fit, tmp_path):
    p, n, _, _, _ = sphere_fit
    tiny = TINY
    m1, r1 = train_sdf(p, n, tiny, cache_dir=tmp_path)
    (f,) = tmp_path.glob("sdf-*.npz")
    f.write_bytes(b"not a zip file")
    m2, r2 = train_sdf(p, n, tiny, cache_dir=tmp_path)
    assert not r1.cached and not r2.cached
    # Same seed -> same params after retraining; and the file was rewritten and now hits.
    np.testing.assert_allclose(np.asarray(m1.layers[0][0]), np.asarray(m2.layers[0][0]))
    _, r3 = train_sdf(p, n, tiny, cache_dir=tmp_path)
    assert r3.cached
    # A valid zip with wrong shapes is also rejected (and retrained).
    w = {f"W{i}": np.zeros((2, 2), np.float32) for i in range(3)}
    np.savez(
        f,
        format=np.array(1),
        n_layers=np.array(3),
        skip=np.array(1),
        beta=np.array(100.0),
        meta_json=np.array("{}"),
        **w,
        **{f"b{i}": np.zeros(2, np.float32) for i in range(3)},
    )
    with pytest.raises(TsvecInputError, match="inconsistent"):
        load_sdf(f)
    _, r4 = train_sdf(p, n, tiny, cache_dir=tmp_path)
    assert not r4.cached


def test_save_load_roundtrip(sphere_fit, tmp_path):
    _, _, _, model, _ = sphere_fit
    path = tmp_path / "m.npz"
    save_sdf(path, model)
    m2 = load_sdf(path)
    assert isinstance(m2, SdfModel)
    q = jnp.asarray(np.random.default_rng(0).uniform(size=(50, 3)), jnp.float32)
    np.testing.assert_array_equal(np.asarray(FB(model, q)), np.asarray(FB(m2, q)))
    with pytest.raises(TsvecInputError, match="m2.npz"):
        load_sdf(tmp_path / "m2.npz")


def test_bad_input_raises(tmp_path):
    p, n = _sphere(100, 0)
    with pytest.raises(TsvecInputError, match="points"):
        train_sdf(p[:, :2], n, cache_dir=tmp_path)
    with pytest.raises(TsvecInputError, match="normals"):
        train_sdf(p, n[:50], cache_dir=tmp_path)
    with pytest.raises(TsvecInputError, match="steps"):
        train_sdf(p, n, SdfConfig(steps=0), cache_dir=tmp_path)
    q = p.copy()
    q[3, 1] = np.nan
    with pytest.raises(TsvecInputError, match="NaN"):
        train_sdf(q, n, cache_dir=tmp_path)


def test_bunny_mesh_fit(bunny_obj, tmp_path):
    """Mesh-sampled training on the closed bunny; the report is on separate surface samples."""
    hp, fi = trimesh.sample.sample_surface(bunny_obj, 5000, seed=123)
    hn = bunny_obj.face_normals[fi]
    model, rep = train_sdf(hp, hn, BUNNY_CFG, cache_dir=tmp_path, mesh=bunny_obj)
    assert rep.source == "mesh" and not rep.cached
    # Reached with 600 steps (the default): 0.0017 and 8.1° (1000 steps: 0.0012, 7.4°).
    assert rep.mean_abs_surface < 0.004, rep
    assert rep.mean_normal_angle_deg < 10.0, rep
    # Sign: points well inside the bunny are negative, points in the empty box corners positive.
    rng = np.random.default_rng(5)
    q = rng.uniform(0.0, 1.0, (3000, 3))
    # "Far" = nearest of 200k surface samples (spacing ~3e-3) is over 0.03 away.
    dense, _ = trimesh.sample.sample_surface(bunny_obj, 200_000, seed=3)
    far = cKDTree(dense).query(q)[0] > 0.03
    inside = bunny_obj.contains(q[far])
    f = np.asarray(FB(model, jnp.asarray(q[far], jnp.float32)))
    agree = np.mean((f < 0) == inside)
    assert far.sum() > 1000 and inside.sum() > 100
    assert agree > 0.99, agree


def test_points_only_fit(bunny_obj, tmp_path):
    """Benchmark-PLY style input: only points + normals, no mesh."""
    p, fi = trimesh.sample.sample_surface(bunny_obj, 15000, seed=7)
    n = bunny_obj.face_normals[fi]
    model, rep = train_sdf(p, n, BUNNY_CFG, cache_dir=tmp_path)
    assert rep.source == "points"
    # Reached: 0.0020 and 8.3° (held-out 10% of the given points).
    assert rep.mean_abs_surface < 0.004, rep
    assert rep.mean_normal_angle_deg < 10.5, rep


def test_mesh_with_sign_term(tmp_path):
    """The optional inside/outside term (watertight mesh) trains and keeps the fit."""
    m = trimesh.creation.icosphere(subdivisions=4, radius=0.3)
    m.apply_translation([0.5, 0.5, 0.5])
    p, n = _sphere(1000, seed=4)
    cfg = dataclasses.replace(SPHERE_CFG, steps=200, sign_weight=1.0, n_train_points=3000)
    model, rep = train_sdf(p, n, cfg, cache_dir=tmp_path, mesh=m)
    assert rep.source == "mesh"
    # Held-out points are on the analytic sphere; the mesh is a polyhedron slightly inside it.
    # Reached: 2.9e-4 and 0.45°.
    assert rep.mean_abs_surface < 1.5e-3 and rep.mean_normal_angle_deg < 1.5, rep
    assert float(F1(model, jnp.full((3,), 0.5))) < -0.2


def test_training_reports_chunks_and_can_be_cancelled(sphere_fit, tmp_path):
    """``on_chunk`` sees the steps done; an exception from it stops training, caches nothing."""
    p, n, _, _, _ = sphere_fit
    cfg = dataclasses.replace(TINY, steps=12, chunk=4)
    seen = []
    train_sdf(p, n, cfg, cache_dir=tmp_path / "a", on_chunk=lambda d, t: seen.append((d, t)))
    assert seen == [(4, 12), (8, 12), (12, 12)]

    class Stop(Exception):
        pass

    def stop_after_first(done, total):
        if done >= 4:
            raise Stop()

    with pytest.raises(Stop):
        train_sdf(p, n, cfg, cache_dir=tmp_path / "b", on_chunk=stop_after_first)
    assert not list((tmp_path / "b").glob("sdf-*.npz"))  # nothing cached
