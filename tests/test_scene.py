"""Scene preparation, normalisation, caching and with_roi (tsvec_core._scene)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import trimesh
from _data import DATA, MESHES, needs_files

from tsvec_core._errors import TsvecInputError
from tsvec_core._scene import (
    BENCHMARK_SCENES,
    Scene,
    SceneConfig,
    load_benchmark_scene,
    prepare_scene,
    scene_from_colored_ply,
    scene_from_mesh,
)

SMALL = SceneConfig(n_points=2500, n_eig=24, laplacian_neighbors=20, knn_k=20)


def _mesh() -> trimesh.Trimesh:
    m = trimesh.creation.capsule(height=1.0, radius=0.4)
    m.apply_translation([3.0, -1.0, 2.0])
    return m


def test_box_sampling_is_area_uniform(tmp_path: Path) -> None:
    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    cfg = dataclasses.replace(SMALL, n_points=6000)
    s = scene_from_mesh(box, name="box", config=cfg, cache_dir=tmp_path)
    p = s.to_mesh(s.points)
    areas = {0: 2 * 6.0, 1: 2 * 3.0, 2: 2 * 2.0}  # faces normal to x, y, z
    total = sum(areas.values())
    for ax, half in ((0, 0.5), (1, 1.0), (2, 1.5)):
        frac = np.mean(np.isclose(np.abs(p[:, ax]), half, atol=1e-9))
        expect = areas[ax] / total
        sd = np.sqrt(expect * (1 - expect) / len(p))
        assert abs(frac - expect) < 4 * sd, (ax, frac, expect)
    # normals: outward face normals of the sampled faces
    assert s.normals_source == "mesh_samples"
    centre = s.to_object(np.zeros(3))
    assert np.all(np.sum(s.normals * (s.points - centre), axis=1) > 0)


def test_normalisation_and_transforms(tmp_path: Path) -> None:
    m = _mesh()
    s = scene_from_mesh(m, name="capsule", units="m", config=SMALL, cache_dir=tmp_path)
    np.testing.assert_allclose(s.offset, m.bounds[0])
    assert s.scale == pytest.approx(float(m.extents.max()))
    assert s.points.min() >= -1e-9 and s.points.max() <= 1 + 1e-9
    np.testing.assert_allclose(s.mesh.bounds[0], 0.0, atol=1e-12)
    assert s.mesh.extents.max() == pytest.approx(1.0)
    q = np.random.default_rng(0).normal(size=(7, 3))
    np.testing.assert_allclose(s.to_mesh(s.to_object(q)), q, atol=1e-12)
    assert s.units == "m" and s.name == "capsule"
    # basic shapes
    P, S = s.points.shape[0], s.evals.shape[0]
    assert (P, S) == (2500, 24)
    assert s.evecs.shape == (P, S) and s.mass.shape == (P,) and s.target.shape == (S,)
    G = s.evecs.T @ (s.mass[:, None] * s.evecs)
    np.testing.assert_allclose(G, np.eye(S), atol=1e-8)
    assert s.freq_weights[0] == 0.0 and np.all(np.diff(s.freq_weights[1:]) <= 1e-12)
    assert s.heat_dt == pytest.approx(100.0 * s.spacing_h**2)
    np.testing.assert_allclose(np.linalg.norm(s.normals, axis=1), 1.0)


def test_cache_hit_identical_and_corrupt_cache(tmp_path: Path) -> None:
    m = _mesh()
    s1 = scene_from_mesh(m, name="c", config=SMALL, cache_dir=tmp_path)
    assert not s1.cache_hit
    files = list(tmp_path.glob("basis-*.npz"))
    assert len(files) == 1
    s2 = scene_from_mesh(m, name="c", config=SMALL, cache_dir=tmp_path)
    assert s2.cache_hit
    for f in ("points", "mass", "evals", "evecs", "target", "freq_weights", "normals"):
        np.testing.assert_array_equal(getattr(s1, f), getattr(s2, f))
    assert s1.sha256 == s2.sha256 and s1.basis_key == s2.basis_key
    np.testing.assert_array_equal(np.asarray(s1.grid.table), np.asarray(s2.grid.table))
    # corrupt -> recompute (no crash), same result, file rewritten
    files[0].write_bytes(b"not an npz at all")
    s3 = scene_from_mesh(m, name="c", config=SMALL, cache_dir=tmp_path)
    assert not s3.cache_hit
    np.testing.assert_allclose(s3.evals, s1.evals, rtol=1e-10)
    assert scene_from_mesh(m, name="c", config=SMALL, cache_dir=tmp_path).cache_hit
    # truncated npz -> recompute
    data = files[0].read_bytes()
    files[0].write_bytes(data[: len(data) // 3])
    assert not scene_from_mesh(m, name="c", config=SMALL, cache_dir=tmp_path).cache_hit
    # a different basis config is a different cache entry; ROI-only config changes are not
    s4 = scene_from_mesh(
        m, name="c", config=dataclasses.replace(SMALL, beta=0.5), cache_dir=tmp_path
    )
    assert s4.cache_hit and s4.basis_key == s1.basis_key and s4.sha256 != s1.sha256
    s5 = scene_from_mesh(
        m, name="c", config=dataclasses.replace(SMALL, n_eig=20), cache_dir=tmp_path
    )
    assert not s5.cache_hit and s5.basis_key != s1.basis_key


def test_with_roi_reuses_basis(tmp_path: Path) -> None:
    s = scene_from_mesh(_mesh(), name="c", config=SMALL, cache_dir=tmp_path)
    roi = (s.points[:, 2] > 0.7).astype(float)
    s2 = s.with_roi(roi)
    assert s2.evecs is s.evecs and s2.grid is s.grid and s2.basis_key == s.basis_key
    assert s2.sha256 != s.sha256
    np.testing.assert_array_equal(s2.roi, roi)
    # same as preparing from scratch with that ROI
    s3 = prepare_scene(s.to_mesh(s.points), None, roi, name="c", config=SMALL, cache_dir=tmp_path)
    assert s3.sha256 != s.sha256
    s4 = scene_from_mesh(_mesh(), name="c", roi=roi, config=SMALL, cache_dir=tmp_path)
    np.testing.assert_allclose(s4.target, s2.target, rtol=1e-12)
    assert s4.sha256 == s2.sha256
    with pytest.raises(TsvecInputError, match="all zero"):
        s.with_roi(np.zeros(s.n_points))
    with pytest.raises(TsvecInputError):
        s.with_roi(np.ones(3))
    with pytest.raises(TsvecInputError):
        s.with_roi(np.full(s.n_points, 2.0))


def test_target_reconstructs_diffused_roi(tmp_path: Path) -> None:
    cfg = dataclasses.replace(SMALL, n_eig=80, beta=0.0, heat_alpha=300.0)
    s = scene_from_mesh(_mesh(), name="c", config=cfg, cache_dir=tmp_path)
    roi = np.exp(-np.sum((s.points - s.points[0]) ** 2, axis=1) / 0.05)  # smooth blob
    s2 = s.with_roi(roi)
    rho = roi / np.sum(s.mass * roi)
    rec = s.evecs @ s2.target
    # diffusion preserves mass and the peak stays where the ROI is
    assert np.sum(s.mass * rec) == pytest.approx(1.0, rel=1e-6)
    assert np.argmax(rec) in np.argsort(-rho)[:200]
    assert rec.max() < rho.max()
    # beta = 1 (no diffusion) reconstructs the smooth ROI closely
    s3 = scene_from_mesh(
        _mesh(), name="c", roi=roi, config=dataclasses.replace(cfg, beta=1.0), cache_dir=tmp_path
    )
    rec1 = s3.evecs @ s3.target
    err = np.sqrt(np.sum(s.mass * (rec1 - rho) ** 2) / np.sum(s.mass * rho**2))
    assert err < 0.1


def test_estimated_normals_point_outward(tmp_path: Path) -> None:
    m = trimesh.creation.icosphere(subdivisions=4)
    pts, _ = trimesh.sample.sample_surface(m, 2500, seed=1)
    s = prepare_scene(np.asarray(pts), None, None, name="s", config=SMALL, cache_dir=tmp_path)
    assert s.normals_source == "estimated"
    radial = s.points - 0.5
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    assert np.min(np.sum(s.normals * radial, axis=1)) > 0.9
    np.testing.assert_allclose(s.roi, 1.0)  # roi=None -> cover everything
    # inward file normals are flipped by a watertight mesh
    s2 = prepare_scene(
        np.asarray(pts), -radial, None, name="s", mesh=m, config=SMALL, cache_dir=tmp_path
    )
    assert s2.normals_source == "file+mesh"
    assert np.min(np.sum(s2.normals * radial, axis=1)) > 0.9
    s3 = prepare_scene(
        np.asarray(pts), None, None, name="s", mesh=m, config=SMALL, cache_dir=tmp_path
    )
    assert s3.normals_source == "mesh" and np.min(np.sum(s3.normals * radial, axis=1)) > 0.9


def test_bad_inputs(tmp_path: Path) -> None:
    pts = np.random.default_rng(0).normal(size=(100, 3))
    with pytest.raises(TsvecInputError, match="units"):
        prepare_scene(pts, None, None, name="x", units="inch", cache_dir=tmp_path)
    with pytest.raises(TsvecInputError, match="n_eig"):
        prepare_scene(pts, None, None, name="x", config=SceneConfig(n_eig=150), cache_dir=tmp_path)
    bad = pts.copy()
    bad[3] = np.nan
    with pytest.raises(TsvecInputError, match="NaN"):
        prepare_scene(bad, None, None, name="x", config=SMALL, cache_dir=tmp_path)
    with pytest.raises(TsvecInputError, match="beta"):
        SceneConfig(beta=1.5)
    with pytest.raises(TsvecInputError, match="n_eig"):
        SceneConfig(n_eig=1)
    with pytest.raises(TsvecInputError, match="unknown benchmark"):
        load_benchmark_scene("teapot", cache_dir=tmp_path)
    assert isinstance(SMALL, SceneConfig) and Scene.__name__ == "Scene"


@pytest.mark.slow
@needs_files(
    "benchmark_scenes/torus/torus_colored.ply",
    "benchmark_scenes/mustardbottle/mustardbottle_colored.ply",
    "meshes/torus.obj",
    "meshes/mustard_bottle.obj",
)
def test_benchmark_scenes_normalisation_and_normals(tmp_path: Path) -> None:
    cfg = SceneConfig(n_eig=12, knn_k=20)
    # values from ../shared/benchmark_scenes/README.md
    t = load_benchmark_scene(
        "torus", data_dir=DATA, mesh_dir=MESHES, config=cfg, cache_dir=tmp_path
    )
    np.testing.assert_allclose(t.offset, [-1.25, -0.25, -1.25], atol=1e-6)
    assert t.scale == pytest.approx(2.5)
    # the torus PLY's normals point inwards; the watertight mesh flips them outwards
    assert t.normals_source == "file+mesh"
    p = t.to_mesh(t.points)
    ring = p.copy()
    ring[:, 1] = 0
    ring = ring / np.linalg.norm(ring, axis=1, keepdims=True)  # axis +Y, major radius 1
    outward = p - ring
    outward /= np.linalg.norm(outward, axis=1, keepdims=True)
    assert np.mean(np.sum(t.normals * outward, axis=1) > 0.9) > 0.99
    # mustard PLY has no normals: they come from the mesh
    mu = scene_from_colored_ply(
        DATA / BENCHMARK_SCENES["mustardbottle"][0],
        mesh_path=MESHES / "mustard_bottle.obj",
        units="m",
        config=cfg,
        cache_dir=tmp_path,
    )
    assert mu.name == "mustardbottle" and mu.normals_source == "mesh"
    assert int(np.sum(mu.roi > 0.1)) == 1365


def test_colored_ply_without_roi_covers_everything(tmp_path: Path) -> None:
    from tsvec_core._io import save_colored_ply

    m = trimesh.creation.icosphere(subdivisions=4)
    pts, _ = trimesh.sample.sample_surface(m, 2500, seed=2)
    f = tmp_path / "plain_colored.ply"
    save_colored_ply(f, np.asarray(pts), None, np.zeros(2500))
    s = scene_from_colored_ply(f, config=SMALL, cache_dir=tmp_path)
    assert s.name == "plain" and s.normals_source == "estimated"
    np.testing.assert_allclose(s.roi, 1.0)
