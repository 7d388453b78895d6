"""Loaders and writer of meshes and ROI-coloured clouds (tsvec_core._io)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from _data import DATA, MESHES, needs_files, scene_marks

from tsvec_core._errors import TsvecInputError
from tsvec_core._io import load_any, load_colored_ply, load_mesh, save_colored_ply
from tsvec_core._scene import BENCHMARK_SCENES

# ROI counts (green > 0.1) and point counts from ../shared/benchmark_scenes/README.md.
README_COUNTS = {
    "bunny": (14573, 1327, True),
    "cylinder": (29393, 1317, True),
    "hand": (10262, 1770, True),
    "mustardbottle": (14606, 1365, False),
    "pig": (29202, 1524, True),
    "spot": (29182, 1194, True),
    "torus": (29136, 3058, True),
}


@pytest.mark.parametrize("name", [pytest.param(n, marks=scene_marks(n)) for n in README_COUNTS])
def test_benchmark_colored_ply_counts(name: str) -> None:
    n_pts, n_roi, has_normals = README_COUNTS[name]
    assert DATA is not None
    c = load_colored_ply(DATA / BENCHMARK_SCENES[name][0])
    assert c.points.shape == (n_pts, 3) and c.points.dtype == np.float64
    assert c.roi.shape == (n_pts,)
    assert 0.0 <= c.roi.min() and c.roi.max() <= 1.0
    assert int(np.sum(c.roi > 0.1)) == n_roi
    assert (c.normals is not None) == has_normals
    # load_any sees a face-less PLY as a cloud
    mesh, cloud = load_any(DATA / BENCHMARK_SCENES[name][0])
    assert mesh is None and cloud is not None and len(cloud.points) == n_pts


@needs_files(
    *(
        f"benchmark_scenes/{r}"
        for r in ("cylinder/cylinder.ply", "pig/pig.ply", "spot/spot.ply", "torus/torus.ply")
    ),
    "benchmark_scenes/bunny/bunny.ply",
)
def test_plain_benchmark_plys_have_no_roi() -> None:
    for rel in ("cylinder/cylinder.ply", "pig/pig.ply", "spot/spot.ply", "torus/torus.ply"):
        assert not np.any(load_colored_ply(DATA / rel).roi > 0)
    assert not np.any(load_colored_ply(DATA / "bunny/bunny.ply").roi)  # no colour at all


@needs_files("benchmark_scenes/cylinder/cylinder2.ply")
def test_ply_with_faces_is_a_mesh() -> None:
    mesh, cloud = load_any(DATA / "cylinder/cylinder2.ply")
    assert cloud is None and isinstance(mesh, trimesh.Trimesh)
    assert mesh.faces.shape == (8880, 3)


# (V, F, watertight) from ../shared/meshes/README.md
MESH_COUNTS = {
    "bunny_closed.obj": (34834, 69664, True),
    "spot.obj": (11533, 23062, True),
    "hand_closed.obj": (7993, 15982, True),
    "mustard_bottle.obj": (8192, 16380, True),
    "torus.obj": (22080, 44160, True),
    "pot_cylinder.obj": (20546, 41088, True),
    "bunny.obj": (34834, 69451, False),
}


@needs_files(*(f"meshes/{f}" for f in MESH_COUNTS), what="benchmark meshes")
def test_benchmark_meshes_load_clean() -> None:
    assert MESHES is not None
    for f, (v, nf, wt) in MESH_COUNTS.items():
        m = load_mesh(MESHES / f)
        assert (len(m.vertices), len(m.faces), m.is_watertight) == (v, nf, wt), f


def test_colored_ply_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(500, 3))
    nrm = rng.normal(size=(500, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    roi = rng.random(500)
    roi[:100] = 0.0
    f = tmp_path / "cloud.ply"
    save_colored_ply(f, pts, nrm, roi)
    c = load_colored_ply(f)
    np.testing.assert_array_equal(c.points, pts)  # doubles: exact
    np.testing.assert_allclose(c.normals, nrm, atol=1e-6)  # floats
    np.testing.assert_allclose(c.roi, roi, atol=0.5 / 255 + 1e-12)
    assert np.all(c.roi[:100] == 0)
    # without normals
    save_colored_ply(f, pts, None, roi)
    c = load_colored_ply(f)
    assert c.normals is None and np.allclose(c.roi, roi, atol=0.5 / 255 + 1e-12)


def test_ascii_and_big_endian_ply(tmp_path: Path) -> None:
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.5, 0.25], [2.0, 1.0, 3.0]])
    green = np.array([0, 255, 51], dtype=np.uint8)
    head = "ply\nformat {fmt} 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
    head += "property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n"
    head += "element face 0\nproperty list uchar int vertex_indices\nend_header\n"
    f = tmp_path / "a.ply"
    body = "".join(f"{x} {y} {z} 0 {g} 0\n" for (x, y, z), g in zip(pts, green, strict=True))
    f.write_text(head.format(fmt="ascii") + body)
    c = load_colored_ply(f)
    np.testing.assert_allclose(c.points, pts)
    np.testing.assert_allclose(c.roi, green / 255.0)
    dt = np.dtype([("x", ">f4"), ("y", ">f4"), ("z", ">f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")])
    arr = np.zeros(3, dt)
    arr["x"], arr["y"], arr["z"], arr["g"] = pts[:, 0], pts[:, 1], pts[:, 2], green
    f.write_bytes(head.format(fmt="binary_big_endian").encode() + arr.tobytes())
    c = load_colored_ply(f)
    np.testing.assert_allclose(c.points, pts)
    np.testing.assert_allclose(c.roi, green / 255.0)


def _assert_bad(fn, path: Path) -> None:
    with pytest.raises(TsvecInputError) as e:
        fn(path)
    assert path.name in str(e.value), str(e.value)


def test_bad_files_raise_naming_the_file(tmp_path: Path) -> None:
    missing = tmp_path / "missing_file.ply"
    for fn in (load_mesh, load_colored_ply, load_any):
        _assert_bad(fn, missing)
    empty_ply = tmp_path / "empty.ply"
    empty_ply.write_bytes(b"")
    empty_obj = tmp_path / "empty.obj"
    empty_obj.write_bytes(b"")
    garbage_ply = tmp_path / "garbage.ply"
    garbage_ply.write_bytes(np.random.default_rng(0).bytes(4000))
    garbage_obj = tmp_path / "garbage.obj"
    garbage_obj.write_bytes(np.random.default_rng(1).bytes(4000))
    wrong_ext = tmp_path / "mesh.txt"
    wrong_ext.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    nan_obj = tmp_path / "nan.obj"
    nan_obj.write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
    no_faces_obj = tmp_path / "nofaces.obj"
    no_faces_obj.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    degenerate_obj = tmp_path / "degenerate.obj"
    degenerate_obj.write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")
    for f in (empty_ply, garbage_ply, empty_obj, garbage_obj, wrong_ext, nan_obj):
        _assert_bad(load_mesh, f)
        _assert_bad(load_any, f)
    for f in (no_faces_obj, degenerate_obj):
        _assert_bad(load_mesh, f)
    for f in (empty_ply, garbage_ply, wrong_ext):
        _assert_bad(load_colored_ply, f)


def test_truncated_and_nan_ply(tmp_path: Path) -> None:
    pts = np.random.default_rng(2).normal(size=(100, 3))
    good = tmp_path / "good.ply"
    save_colored_ply(good, pts, pts, np.ones(100))
    data = good.read_bytes()
    trunc = tmp_path / "truncated.ply"
    trunc.write_bytes(data[: len(data) // 2])
    _assert_bad(load_colored_ply, trunc)
    _assert_bad(load_any, trunc)
    header_only = tmp_path / "headercut.ply"
    header_only.write_bytes(data[:40])
    _assert_bad(load_colored_ply, header_only)
    bad = pts.copy()
    bad[5, 1] = np.nan
    nan_ply = tmp_path / "nanpoints.ply"
    save_colored_ply(nan_ply, bad, None, np.ones(100))
    _assert_bad(load_colored_ply, nan_ply)
    # a cloud PLY is not a mesh
    _assert_bad(load_mesh, good)


def test_load_mesh_drops_degenerate_duplicate_unreferenced(tmp_path: Path) -> None:
    f = tmp_path / "m.obj"
    f.write_text(
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nv 2 0 0\nv 9 9 9\n"
        "f 1 2 3\nf 1 2 3\nf 1 3 4\nf 1 2 5\n"  # duplicate face, degenerate (collinear) face
    )
    m = load_mesh(f)
    assert len(m.faces) == 2
    assert len(m.vertices) == 4  # vertices 5 (degenerate only) and 6 (unused) dropped


def test_load_mesh_formats(tmp_path: Path) -> None:
    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    for ext in ("obj", "ply", "stl", "off", "glb"):
        f = tmp_path / f"box.{ext}"
        box.export(f)
        m = load_mesh(f)
        assert len(m.faces) == 12, ext
        assert m.is_watertight, ext
        np.testing.assert_allclose(m.extents, (1.0, 2.0, 3.0), atol=1e-6)
    mesh, cloud = load_any(tmp_path / "box.ply")
    assert cloud is None and len(mesh.faces) == 12
