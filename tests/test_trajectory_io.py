"""Trajectory files: round trips in every format and rejection of malformed files."""

import json
from types import SimpleNamespace

import numpy as np
import pytest

from tsvec_core import (
    SceneConfig,
    TrajectoryFile,
    TsvecInputError,
    load_trajectory,
    make_trajectory,
    prepare_scene,
    save_trajectory,
)


def _poses(T=20, seed=0):
    """(T, 7) random wxyz_xyz poses (the in-memory layout)."""
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(T, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.concatenate([q, rng.normal(size=(T, 3))], 1)


def _traj(**kw):
    base = dict(
        Ts_mesh_waypoint=_poses(),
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
    np.testing.assert_allclose(back.Ts_mesh_waypoint, t.Ts_mesh_waypoint, atol=1e-8)
    assert back.units == "m"
    if ext != "csv":
        assert back.method == "tsvec" and back.metrics["V"] == 0.1 and back.scene["name"] == "pot"
        np.testing.assert_allclose(back.particles, t.particles, atol=1e-8)
    assert not list(tmp_path.glob(".*tmp"))  # atomic write leaves no temp file


def test_json_schema(tmp_path):
    t = _traj()
    doc = json.loads(save_trajectory(tmp_path / "t.json", t).read_text())
    assert doc["format"] == "tsvec-trajectory" and doc["version"] == 1
    assert doc["frame"] == "mesh" and len(doc["poses"][0]) == 7
    assert {"method", "config", "metrics", "scene", "units"} <= set(doc)
    # The file's columns are [x, y, z, qw, qx, qy, qz] (memory: wxyz_xyz).
    T0 = t.Ts_mesh_waypoint[0]
    np.testing.assert_allclose(doc["poses"][0], np.concatenate([T0[4:], T0[:4]]), atol=1e-9)


def test_legacy_object_frame_name_reads_as_mesh(tmp_path):
    """Files written before the frame was called "mesh" said "object" for the same frame."""
    t = _traj()
    p = save_trajectory(tmp_path / "t.json", t)
    doc = json.loads(p.read_text())
    doc["frame"] = "object"
    p.write_text(json.dumps(doc))
    back = load_trajectory(p)
    assert back.frame == "mesh"
    np.testing.assert_allclose(back.Ts_mesh_waypoint, t.Ts_mesh_waypoint, atol=1e-9)


@pytest.mark.parametrize("ext", ["csv", "npz"])
def test_file_columns_are_xyz_then_quaternion(tmp_path, ext):
    """CSV and NPZ store the same rows as JSON (the on-disk format does not change)."""
    t = _traj()
    p = save_trajectory(tmp_path / f"t.{ext}", t)
    if ext == "csv":
        first = p.read_text().splitlines()[2].split(",")
        rows = np.array([[float(v) for v in first[1:]]])
    else:
        with np.load(p) as z:
            rows = z["poses"][:1]
    T0 = t.Ts_mesh_waypoint[0]
    np.testing.assert_allclose(rows[0], np.concatenate([T0[4:], T0[:4]]), atol=1e-8)


def test_scene_pose_transform_and_make_trajectory():
    rng = np.random.default_rng(0)
    pts = rng.uniform(size=(300, 3)) * [0.2, 0.1, 0.3] + [1.0, -2.0, 0.5]
    cfg = SceneConfig(n_points=300, n_eig=8, laplacian_neighbors=10, knn_k=10)
    scene = prepare_scene(pts, None, None, name="x", units="m", config=cfg)
    Ts_object_waypoint = _poses(5)
    Ts_mesh_waypoint = scene.poses_to_mesh(Ts_object_waypoint)
    np.testing.assert_allclose(
        Ts_mesh_waypoint[:, 4:], scene.offset + scene.scale * Ts_object_waypoint[:, 4:]
    )
    np.testing.assert_allclose(Ts_mesh_waypoint[:, :4], Ts_object_waypoint[:, :4])
    back = scene.poses_to_object(Ts_mesh_waypoint)
    np.testing.assert_allclose(back, Ts_object_waypoint, atol=1e-12)
    result = SimpleNamespace(
        best_poses=Ts_object_waypoint,
        particles=Ts_object_waypoint[None],
        method="gn",
        config={"iters": 1},
        metrics={"V": 1.0},
    )
    t = make_trajectory(result, scene, include_particles=True)
    assert t.particles.shape == (1, 5, 7) and t.scene["scale"] == scene.scale
    np.testing.assert_allclose(t.Ts_mesh_waypoint, Ts_mesh_waypoint)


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
    np.savez(p, format=np.array([{"x": 1}], dtype=object), poses=_poses()[:, [4, 5, 6, 0, 1, 2, 3]])
    with pytest.raises(TsvecInputError):
        load_trajectory(p)
