"""Trajectory files: round trips in every format and rejection of malformed files."""

import json
from types import SimpleNamespace

import numpy as np
import pytest

from tsvec_core import TrajectoryFile, TsvecInputError, load_trajectory, save_trajectory
from tsvec_core._trajectory_io import make_trajectory, mesh_to_object, object_to_mesh


def _poses(T=20, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(T, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.concatenate([rng.normal(size=(T, 3)), q], 1)


def _traj(**kw):
    base = dict(
        poses=_poses(),
        units="m",
        method="tsvec",
        config={"iters": 5},
        metrics={"V": 0.1, "V_e": 0.05},
        scene={"name": "pot", "sha256": "ab" * 32},
    )
    base.update(kw)
    return TrajectoryFile(**base)


@pytest.mark.parametrize("ext", ["json", "npz", "csv"])
def test_round_trip(tmp_path, ext):
    t = _traj(particles=np.stack([_poses(seed=1), _poses(seed=2)]) if ext != "csv" else None)
    p = save_trajectory(tmp_path / f"t.{ext}", t)
    back = load_trajectory(p)
    np.testing.assert_allclose(back.poses, t.poses, atol=1e-8)
    assert back.units == "m"
    if ext != "csv":
        assert back.method == "tsvec" and back.metrics["V"] == 0.1 and back.scene["name"] == "pot"
        np.testing.assert_allclose(back.particles, t.particles, atol=1e-8)
    assert not list(tmp_path.glob(".*tmp"))  # atomic write leaves no temp file


def test_json_schema(tmp_path):
    doc = json.loads(save_trajectory(tmp_path / "t.json", _traj()).read_text())
    assert doc["format"] == "tsvec-trajectory" and doc["version"] == 1
    assert doc["frame"] == "object" and len(doc["poses"][0]) == 7
    assert {"method", "config", "metrics", "scene", "units"} <= set(doc)


def test_object_mesh_transform_and_make_trajectory():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(5, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    wxyz_xyz = np.concatenate([q, rng.uniform(size=(5, 3))], 1)
    offset, scale = np.array([1.0, -2.0, 0.5]), 0.22
    rows = object_to_mesh(wxyz_xyz, offset, scale)
    np.testing.assert_allclose(rows[:, :3], offset + scale * wxyz_xyz[:, 4:])
    np.testing.assert_allclose(rows[:, 3:], q)
    np.testing.assert_allclose(mesh_to_object(rows, offset, scale), wxyz_xyz, atol=1e-12)
    result = SimpleNamespace(
        best_poses=wxyz_xyz,
        particles=wxyz_xyz[None],
        method="gn",
        config={"iters": 1},
        metrics={"V": 1.0},
    )
    scene = SimpleNamespace(offset=offset, scale=scale, units="m", name="x", sha256="0" * 64)
    t = make_trajectory(result, scene, include_particles=True)
    assert t.particles.shape == (1, 5, 7) and t.scene["scale"] == scale


def _write(tmp_path, name, content):
    p = tmp_path / name
    p.write_bytes(content if isinstance(content, bytes) else content.encode())
    return p


def _doc(**kw):
    d = _traj().to_document()
    d.update(kw)
    return json.dumps(d)


@pytest.mark.parametrize(
    "name,content,msg",
    [
        ("a.json", b"\x00\xff garbage", "JSON"),
        ("a.json", "[1, 2]", "not a JSON object"),
        ("a.json", _doc(format="other"), "format"),
        ("a.json", _doc(version=99), "version"),
        ("a.json", _doc(units="furlong"), "units"),
        ("a.json", _doc(poses=[[0, 0, 0, 1, 0, 0]]), "shape"),
        (
            "a.json",
            _doc(poses=[[0, 0, 0, 1, 0, 0, 0], [0, 0, float("nan"), 1, 0, 0, 0]]).replace(
                "NaN", "NaN"
            ),
            "NaN",
        ),
        ("a.json", _doc(poses=[[0, 0, 0, 2, 0, 0, 0], [0, 0, 0, 1, 0, 0, 0]]), "quaternion"),
        ("a.json", _doc(poses="abc"), "numeric"),
        ("a.json", _doc(metrics=[1]), "metrics"),
        ("a.npz", b"PK\x03\x04 not really", "NPZ"),
        ("a.csv", "x,y\n1,2\n", "header"),
        ("a.txt", "whatever", "extension"),
    ],
)
def test_rejects_malformed(tmp_path, name, content, msg):
    p = _write(tmp_path, name, content)
    with pytest.raises(TsvecInputError) as exc:
        load_trajectory(p)
    assert msg in str(exc.value) and str(p) in str(exc.value)


def test_missing_file(tmp_path):
    with pytest.raises(TsvecInputError, match="no such file"):
        load_trajectory(tmp_path / "none.json")


def test_npz_never_unpickles(tmp_path):
    p = tmp_path / "evil.npz"
    np.savez(p, format=np.array([{"x": 1}], dtype=object), poses=_poses())
    with pytest.raises(TsvecInputError):
        load_trajectory(p)
