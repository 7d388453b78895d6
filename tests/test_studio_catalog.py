"""Scene sources (built-in index, benchmark listing), upload checks, drawing helpers."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.studio import draw
from app.studio.catalog import (
    benchmark_sources,
    builtin_sources,
    check_upload,
    safe_upload_name,
    store_upload,
)
from tsvec_core._errors import TsvecInputError


def test_builtin_index_lenient(tmp_path):
    (tmp_path / "pot.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "torus.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    # Without an index every mesh file is listed.
    names = sorted(s.name for s in builtin_sources(tmp_path))
    assert names == ["pot", "torus"]
    index = {
        "meshes": [
            {"name": "pot", "file": "pot.obj", "units": "metres", "label": "Pot 22x16 cm"},
            {"name": "ghost", "file": "missing.obj"},
            {"name": "escape", "file": "../outside.obj"},
            "not a dict",
        ]
    }
    (tmp_path / "index.json").write_text(json.dumps(index))
    srcs = builtin_sources(tmp_path)
    assert [s.name for s in srcs] == ["pot"], "missing files and paths outside are skipped"
    assert srcs[0].units == "m" and srcs[0].label == "Pot 22x16 cm"
    assert srcs[0].key == "builtin:pot"
    # A list-shaped index works too.
    (tmp_path / "index.json").write_text(json.dumps([{"file": "torus.obj"}]))
    assert [s.name for s in builtin_sources(tmp_path)] == ["torus"]


def test_repo_static_meshes_listed():
    srcs = builtin_sources()
    if not srcs:
        pytest.skip("static_meshes/ not generated yet in this checkout")
    assert all(s.path.is_file() for s in srcs)


def test_benchmark_listing(tmp_path, monkeypatch):
    root = tmp_path / "bench"
    (root / "torus").mkdir(parents=True)
    (root / "torus" / "torus_colored.ply").write_bytes(b"ply\n")
    monkeypatch.setenv("TSVEC_DATA_DIR", str(root))
    srcs = benchmark_sources(tmp_path)
    assert [s.key for s in srcs] == ["benchmark:torus"]


def test_upload_checks(tmp_path):
    assert safe_upload_name("../../etc/passwd.obj") == "passwd.obj"
    assert safe_upload_name("C:\\x\\my mesh (1).STL") == "my_mesh_1_.STL"
    assert safe_upload_name("") == "upload"
    with pytest.raises(TsvecInputError, match="unsupported file type '.exe'"):
        check_upload("x.exe", b"abc")
    with pytest.raises(TsvecInputError, match="empty"):
        check_upload("x.obj", b"")
    with pytest.raises(TsvecInputError, match="over the 0.001 MB limit"):
        check_upload("x.obj", b"0" * 2000, cap_mb=0.001)
    p = store_upload(tmp_path, "../a/b.obj", b"v 0 0 0\n", cap_mb=1)
    assert p.parent == tmp_path and p.name.endswith("-b.obj") and p.read_bytes() == b"v 0 0 0\n"
    assert not list(tmp_path.glob("*.part"))


def test_draw_helpers():
    c = draw.roi_colors(np.array([0.0, 1.0, 0.5]))
    assert c.dtype == np.uint8 and c.shape == (3, 3)
    np.testing.assert_array_equal(c[0], draw.DIM_RGB.astype(np.uint8))
    np.testing.assert_array_equal(c[1], draw.ROI_RGB.astype(np.uint8))
    paths = np.random.default_rng(0).normal(size=(4, 10, 3))
    seg = draw.polyline_segments(paths)
    assert seg.shape == (4 * 9, 2, 3)
    np.testing.assert_allclose(seg[9, 0], paths[1, 0], rtol=1e-6)
    np.testing.assert_allclose(seg[8, 1], paths[0, 9], rtol=1e-6)
    # z-axis of a 90° rotation about x is -y.
    q = np.array([[np.cos(np.pi / 4), np.sin(np.pi / 4), 0, 0, 1, 2, 3]])
    z = draw.z_axis_segments(q, 2.0)
    np.testing.assert_allclose(z[0, 1] - z[0, 0], [0, -2, 0], atol=1e-6)
    cov = draw.coverage_colors(np.array([0.0, 0.5, 0.5]), np.array([0.5, 0.5, 0.0]), "difference")
    assert cov.shape == (3, 3) and cov[0, 2] > cov[0, 0] and cov[2, 0] > cov[2, 2]
    t = draw.metrics_table({"V": 1.5, "sdf_abs_mean": 0.0012, "roi_covered_fraction": 0.5}, "m")
    assert "1.20 mm" in t and "50.0 %" in t
