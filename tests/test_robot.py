"""Robot replay: Panda + pen IK on a letter-like path on the pot, reachability, export, CLI."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import trimesh

from app.robot import (
    IkConfig,
    Placement,
    body_poses,
    check_reachability,
    default_placement,
    export_joint_csv,
    export_joint_json,
    ik_main,
    load_joint_csv,
    load_joint_json,
    load_panda,
    parse_placement,
    poses_to_tool_targets,
    replay_ik,
    robot_visuals,
    suggest_placement,
    unit_scale,
)
from app.robot._model import ASSET_DIR
from tsvec_core import so3_matrix_from_wxyz, so3_wxyz_from_matrix
from tsvec_core._errors import TsvecInputError

POT_R, POT_H = 0.11, 0.161


def _pot_mesh() -> trimesh.Trimesh:
    """Closed cylinder r = 0.11 m, h = 0.161 m, axis +Y in its mesh frame (like pot_cylinder)."""
    m = trimesh.creation.cylinder(radius=POT_R, height=POT_H, sections=128)
    m.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    return m


def _letter_poses(T: int = 100) -> np.ndarray:
    """An "S"-like stroke on the pot side facing −x of the mesh frame (the robot side in the
    default placement): ``Ts_mesh_waypoint`` (T, 7) wxyz_xyz, positions on the surface,
    z = outward normal, x = the pot axis."""
    u = np.linspace(0.0, 1.0, T)
    s = 0.04 * np.sin(2 * np.pi * u)  # arc length (m) around the axis
    h = 0.05 * (2 * u - 1) + 0.01 * np.sin(6 * np.pi * u)  # height along the axis
    phi = np.pi + s / POT_R
    p = np.stack([POT_R * np.cos(phi), h, POT_R * np.sin(phi)], 1)
    n = np.stack([np.cos(phi), np.zeros(T), np.sin(phi)], 1)
    x = np.tile([0.0, 1.0, 0.0], (T, 1))
    R = np.stack([x, np.cross(n, x), n], -1)
    return np.concatenate([so3_wxyz_from_matrix(R), p], 1)


@pytest.fixture(scope="module")
def pot():
    return _pot_mesh()


@pytest.fixture(scope="module")
def model(pot):
    return load_panda(0.10, object_mesh=pot, object_scale=1.0)


@pytest.fixture(scope="module")
def replay(model, pot):
    poses = _letter_poses()
    placement = default_placement(pot.bounds, 1.0)
    return poses, placement, replay_ik(model, placement, poses)


def test_assets_small_and_licensed():
    total = sum(f.stat().st_size for f in ASSET_DIR.rglob("*") if f.is_file())
    assert total < 15e6, total
    assert "Apache License" in (ASSET_DIR / "LICENSE").read_text()
    assert (ASSET_DIR / "CREDITS.md").is_file()


def test_pen_tool_frame():
    m = load_panda(0.15)
    R, p = m.tool_pose(m.q_home)
    m.forward(m.q_home)
    sid = m.model.site(m.flange_site).id
    flange_p = m.data.site_xpos[sid]
    flange_R = m.data.site_xmat[sid].reshape(3, 3)
    # tip = flange + pen_length along the flange z; tool z points from flange to tip
    np.testing.assert_allclose(p, flange_p + 0.15 * flange_R[:, 2], atol=1e-9)
    np.testing.assert_allclose((p - flange_p) / 0.15, R[:, 2], atol=1e-9)
    with pytest.raises(TsvecInputError, match="pen_length"):
        load_panda(-1.0)


def test_orientation_mapping_points_pen_into_surface(pot):
    poses = _letter_poses(10)
    pl = default_placement(pot.bounds, 1.0)
    tg = poses_to_tool_targets(pl, poses)
    R_pose = pl.rotation @ so3_matrix_from_wxyz(poses[:, :4])
    R_tool = so3_matrix_from_wxyz(tg[:, :4])
    np.testing.assert_allclose(R_tool[:, :, 2], -R_pose[:, :, 2], atol=1e-9)
    np.testing.assert_allclose(R_tool[:, :, 0], R_pose[:, :, 0], atol=1e-9)
    np.testing.assert_allclose(tg[:, 4:], pl.to_base(poses[:, 4:]), atol=1e-12)
    # default placement: the pot stands upright (mesh +y -> base +z), its side faces the robot
    c = pl.to_base(np.zeros((1, 3)))[0]
    assert abs(c[0] - 0.5) < 1e-9 and abs(c[1]) < 1e-9
    np.testing.assert_allclose(pl.rotation @ [0, 1, 0], [0, 0, 1], atol=1e-12)
    assert np.all(tg[:, 4] < c[0] - 0.1)  # the path is on the near side


def test_ik_tracks_letter_on_pot(replay, pot):
    poses, placement, res = replay
    assert res.q.shape == (len(poses), 7)
    assert res.reachable, res.summary()
    assert res.position_error_mm.max() < 1.0
    assert res.orientation_error_deg.max() < 1.0
    assert res.joint_limit_margin >= 0.0
    m = load_panda()
    assert np.all(res.q >= m.q_lower - 1e-9) and np.all(res.q <= m.q_upper + 1e-9)
    assert res.collisions == []
    assert res.max_velocity_ratio <= 1.0 + 1e-6
    assert np.all(np.diff(res.t) > 0)
    # time stamps follow the tool speed (0.05 m/s): duration ≈ path length / speed
    length = np.linalg.norm(np.diff(placement.to_base(poses[:, 4:]), axis=0), axis=1).sum()
    assert abs(res.t[-1] - length / 0.05) < 0.05 * res.t[-1]


def test_pen_tip_on_surface_along_replay(replay, model, pot):
    poses, placement, res = replay
    tips = np.array([model.tool_pose(q)[1] for q in res.q])  # forward kinematics of q(t)
    tips_mesh = placement.to_mesh(tips)
    # exact distance to the closed cylinder surface (side, caps) in its mesh frame
    radial = np.hypot(tips_mesh[:, 0], tips_mesh[:, 2])
    d_side = np.abs(radial - POT_R)
    assert np.all(np.abs(tips_mesh[:, 1]) < POT_H / 2)
    assert d_side.max() < 1e-3, d_side.max()
    # and the flange (pen base) is outside the pot, along the outward normal
    for q in res.q[::10]:
        model.forward(q)
        f = placement.to_mesh(model.data.site_xpos[model.model.site(model.flange_site).id][None])
        assert np.hypot(f[0, 0], f[0, 2]) > POT_R + 0.09


def test_collision_detected_when_pen_pushed_into_object(model, pot):
    poses = _letter_poses(20)
    pl = default_placement(pot.bounds, 1.0)
    # Move the object 5 cm toward the robot *after* planning: the pen shaft now goes through it.
    moved = pl.moved((-0.05, 0.0, 0.0))
    res = replay_ik(model, pl, poses)
    from app.robot import find_collisions

    hits = find_collisions(model, res.q, moved.T_base_mesh)
    assert hits and all(h[2] == "object" for h in hits)
    assert any(h[1] == "pen_shaft" for h in hits)


def test_unreachable_placement_reported(model, pot):
    poses = _letter_poses(30)
    far = default_placement(pot.bounds, 1.0).moved((2.5, 0.0, 0.0))  # object 3 m away
    rep = check_reachability(model, far, poses, max_iters_per_waypoint=10, max_iters_first=100)
    assert not rep.reachable
    assert len(rep.failing_waypoints) == len(poses)  # every waypoint named, none "tracked"
    assert rep.worst_position_error_mm > 1000.0
    assert not rep.result.waypoint_ok.any()
    assert "NO" in rep.result.summary()


def test_suggest_placement_fixes_a_bad_one(model, pot):
    poses = _letter_poses(40)
    bad = default_placement(pot.bounds, 1.0).moved((0.45, 0.0, 0.0))  # 0.95 m: too far
    assert not check_reachability(model, bad, poses, stride=4).reachable
    sug = suggest_placement(model, poses, bad, time_budget_s=60.0)
    assert sug.found, sug.report.summary()
    assert sug.report.reachable and len(sug.report.failing_waypoints) == 0
    assert sug.report.worst_position_error_mm < 1.0


def test_export_roundtrip(replay, tmp_path):
    _, placement, res = replay
    pj = export_joint_json(tmp_path / "j.json", res, placement=placement, pen_length=0.1)
    pc = export_joint_csv(tmp_path / "j.csv", res)
    doc = json.loads(pj.read_text())
    for key in ("joint_names", "t", "q", "position_error_mm", "orientation_error_deg"):
        assert key in doc
    for jt in (load_joint_json(pj), load_joint_csv(pc)):
        assert jt.joint_names == res.joint_names
        np.testing.assert_array_equal(jt.t, res.t)
        np.testing.assert_array_equal(jt.q, res.q)
        np.testing.assert_array_equal(jt.position_error_mm, res.position_error_mm)
        np.testing.assert_array_equal(jt.orientation_error_deg, res.orientation_error_deg)
    bad = dict(doc, q=doc["q"][:-1])
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(TsvecInputError, match="bad.json"):
        load_joint_json(tmp_path / "bad.json")
    (tmp_path / "bad.csv").write_text("t,a\n1,2\n")
    with pytest.raises(TsvecInputError, match="header"):
        load_joint_csv(tmp_path / "bad.csv")


def test_visuals_and_body_poses():
    m = load_panda()
    vis = dict(robot_visuals(m))
    assert set(vis) == {f"link{i}" for i in range(8)} | {"pen"}
    assert all(len(v.faces) > 0 and v.visual.face_colors.shape[1] == 4 for v in vis.values())
    q = m.q_home + 0.1
    poses = body_poses(m, q)
    # the pen body's pose puts its mesh tip (max z in the body frame) at the tool site
    wxyz, xyz = poses["pen"]
    tip_body = np.array([0, 0, vis["pen"].vertices[:, 2].max()])
    _, p_tool = m.tool_pose(q)
    np.testing.assert_allclose(so3_matrix_from_wxyz(wxyz) @ tip_body + xyz, p_tool, atol=1e-9)


def test_units_and_placement_parsing(pot):
    assert unit_scale("mm") == 1e-3 and unit_scale("m") == 1.0
    assert unit_scale("unitless", size_m=0.2, extent=2.0) == pytest.approx(0.1)
    with pytest.raises(TsvecInputError, match="size"):
        unit_scale("unitless", extent=1.0)
    pl = parse_placement("0.6,0.1,0.2,90", pot.bounds, 1.0)
    c = pl.to_base(np.zeros((1, 3)))[0]
    np.testing.assert_allclose(c, [0.6, 0.1, 0.2 + POT_H / 2], atol=1e-9)
    pl2 = parse_placement(json.dumps(pl.to_dict()), pot.bounds, 1.0)
    np.testing.assert_allclose(pl2.as_matrix(), pl.as_matrix(), atol=1e-12)
    with pytest.raises(TsvecInputError, match="placement"):
        parse_placement("1,2,3", pot.bounds, 1.0)
    with pytest.raises(TsvecInputError):
        Placement(np.zeros(7))


def _write_traj(path, poses, units="m"):
    """A trajectory file by hand (its rows are ``[x, y, z, qw, qx, qy, qz]``)."""
    doc = {
        "format": "tsvec-trajectory",
        "version": 1,
        "units": units,
        "frame": "object",
        "poses": np.concatenate([poses[:, 4:], poses[:, :4]], 1).tolist(),
        "method": "tsvec",
        "scene": {"name": "pot"},
    }
    path.write_text(json.dumps(doc))


def test_cli_ik(tmp_path, pot, capsys):
    poses = _letter_poses(40)
    traj = tmp_path / "traj.json"
    _write_traj(traj, poses)
    mesh = tmp_path / "pot.obj"
    pot.export(mesh)
    out, csvp = tmp_path / "joints.json", tmp_path / "joints.csv"
    rc = ik_main([str(traj), "--mesh", str(mesh), "--out", str(out), "--csv", str(csvp)])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "position error" in text and "reachable: yes" in text
    assert load_joint_json(out).q.shape == (40, 7) and load_joint_csv(csvp).q.shape == (40, 7)
    # mm trajectory: same path scaled, same joints
    _write_traj(tmp_path / "mm.json", np.concatenate([poses[:, :4], poses[:, 4:] * 1e3], 1), "mm")
    pot_mm = pot.copy()
    pot_mm.apply_scale(1e3)
    pot_mm.export(tmp_path / "pot_mm.obj")
    out_mm = tmp_path / "mm_joints.json"
    args = [str(tmp_path / "mm.json"), "--mesh", str(tmp_path / "pot_mm.obj"), "--out", str(out_mm)]
    assert ik_main(args) == 0
    np.testing.assert_allclose(load_joint_json(out_mm).q, load_joint_json(out).q, atol=1e-6)
    # bad input: exit 2 with one line
    (tmp_path / "broken.json").write_text("{not json")
    assert ik_main([str(tmp_path / "broken.json"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "broken.json" in err[0]
    assert ik_main([str(traj), "--out", str(out), "--placement", "nope"]) == 2
    _write_traj(tmp_path / "u.json", poses, "unitless")
    assert ik_main([str(tmp_path / "u.json"), "--out", str(out)]) == 2
    assert "size" in capsys.readouterr().err
    # unreachable: exit 1, files still written
    far = ["--placement", "3.0,0,0.45,0"]
    assert ik_main([str(traj), "--out", str(tmp_path / "far.json"), *far]) == 1
    assert not load_joint_json(tmp_path / "far.json").meta["reachable"]


MESH_DIR = Path(
    os.environ.get(
        "TSVEC_MESH_DIR", Path(__file__).resolve().parents[1] / ".." / "shared" / "meshes"
    )
)


@pytest.mark.skipif(not (MESH_DIR / "pot_cylinder.obj").exists(), reason="no shared meshes")
def test_shared_pot_mesh_matches_generated():
    m = trimesh.load(MESH_DIR / "pot_cylinder.obj", force="mesh")
    np.testing.assert_allclose(m.bounds, _pot_mesh().bounds, atol=2e-3)


def test_config_validation():
    with pytest.raises(TsvecInputError, match="tool_speed"):
        IkConfig(tool_speed=0.0)


# ------------------------------------------------------------------ placement search ---------
REPO = Path(__file__).resolve().parents[1]
POT_PLAN = REPO / "docs" / "data" / "pot_tsvec.json"  # a real TSVEC plan on the pot, mesh frame
POT_OBJ = REPO / "static_meshes" / "pot.obj"


@pytest.fixture(scope="module")
def pot_plan():
    from app.robot import read_trajectory

    traj = read_trajectory(POT_PLAN)
    mesh = trimesh.load(POT_OBJ, force="mesh")
    return traj, mesh, load_panda(0.10, object_mesh=mesh, object_scale=1.0)


def test_reachmap_fk_matches_mujoco():
    from app.robot._reachmap import _Chain

    m = load_panda(0.1)
    chain = _Chain.of(m)
    rng = np.random.default_rng(3)
    q = rng.uniform(m.q_lower, m.q_upper, size=(50, 7))
    org, axis = chain.fk(q)
    sid = m.model.site(m.flange_site).id
    for k in range(len(q)):
        m.forward(q[k])
        np.testing.assert_allclose(org["attachment"][k], m.data.site_xpos[sid], atol=1e-12)
        np.testing.assert_allclose(axis[k], m.data.site_xmat[sid].reshape(3, 3)[:, 2], atol=1e-12)


def test_reachmap_symmetry_and_disk_cache(tmp_path, monkeypatch):
    from app.robot import _reachmap as rmod

    monkeypatch.setenv("TSVEC_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(rmod, "_MAPS", {})
    m = load_panda(0.1)
    rm = rmod.reach_map(m, n_samples=50_000)
    files = list((tmp_path / "robot").glob("reachmap-*.npz"))
    assert len(files) == 1
    # A kept configuration turned by joint 1 reaches its own cell: the map is looked up in the
    # frame turned to the flange's azimuth.
    kept = rm.q[:200].astype(float)
    for dq1 in (0.0, 1.0, -2.0):
        q = kept.copy()
        q[:, 0] = dq1
        org, axis = rm.chain.fk(q)
        cnt, ids, phi = rm.lookup(org["attachment"], axis)
        assert np.all(cnt > 0)
    # a pose far out of reach is in no cell
    cnt, _, _ = rm.lookup(np.array([[2.0, 0.0, 0.5]]), np.array([[0.0, 0.0, -1.0]]))
    assert cnt[0] == 0
    # the disk copy is read back as is
    monkeypatch.setattr(rmod, "_MAPS", {})
    rm2 = rmod.reach_map(m, n_samples=50_000)
    np.testing.assert_array_equal(rm2.counts, rm.counts)
    np.testing.assert_array_equal(rm2.q, rm.q)


def test_object_distance_grid(pot):
    from app.robot._reachmap import ObjectDistance

    d = ObjectDistance.of(pot)
    pts = np.array([[0.0, 0.0, 0.0], [POT_R + 0.05, 0.0, 0.0], [0.0, 0.0, 5.0]])
    dist = d(pts)
    assert dist[0] == 0.0  # inside
    assert abs(dist[1] - 0.05) < 2 * d.cell  # 5 cm outside the side
    assert np.isinf(dist[2])  # off the grid: far


def test_stop_after_failures(model, pot):
    poses = _letter_poses(40)
    far = default_placement(pot.bounds, 1.0).moved((2.5, 0.0, 0.0))
    full = replay_ik(model, far, poses, max_iters_per_waypoint=10, max_iters_first=50)
    cut = replay_ik(
        model, far, poses, max_iters_per_waypoint=10, max_iters_first=50, stop_after_failures=3
    )
    assert not cut.reachable and cut.collisions == [] and cut.stopped and not full.stopped
    assert cut.iterations.sum() < full.iterations.sum() / 5  # it stopped early
    assert np.isinf(cut.position_error_mm[4:]).all()  # 4 failures (0..3) then stop
    np.testing.assert_array_equal(cut.q[:4], full.q[:4])  # same IK up to the stop


def test_is_better_and_measure(model, pot):
    from app.robot._reach import is_better, placement_measure

    poses = _letter_poses(30)
    good = check_reachability(model, default_placement(pot.bounds, 1.0), poses)
    far = check_reachability(
        model, default_placement(pot.bounds, 1.0).moved((2.5, 0.0, 0.0)), poses,
        max_iters_per_waypoint=5, max_iters_first=20,
    )  # fmt: skip
    assert placement_measure(good)[0] == 0 and placement_measure(far)[0] == 30
    assert is_better(good, far) and not is_better(far, good) and not is_better(good, good)


def test_suggestion_is_never_worse_than_the_start(model, pot):
    poses = _letter_poses(40)
    start = default_placement(pot.bounds, 1.0)
    # already reachable: no search, the start comes back
    sug = suggest_placement(model, poses, start)
    assert sug.found and not sug.improved and sug.verified == 0
    np.testing.assert_array_equal(sug.placement.T_base_mesh, start.T_base_mesh)
    # no time for any candidate: the (bad) start comes back, marked as not improved
    bad = start.moved((0.45, 0.0, 0.0))
    sug = suggest_placement(model, poses, bad, time_budget_s=0.0)
    assert not sug.improved and sug.verified == 0
    np.testing.assert_array_equal(sug.placement.T_base_mesh, bad.T_base_mesh)
    assert sug.report is sug.start_report


def test_auto_placement_beats_the_default_on_the_pot_plan(pot_plan):
    """The issue's case: the real pot plan leaves many waypoints unreachable at the default
    placement; the search (a few seconds) must find a placement with fewer, by the real IK."""
    from app.robot._reach import placement_measure

    traj, mesh, model = pot_plan
    start = default_placement(mesh.bounds, 1.0)
    sug = suggest_placement(model, traj.Ts_mesh_waypoint, start, time_budget_s=8.0)
    n0, _ = placement_measure(sug.start_report)
    n1, _ = placement_measure(sug.report)
    assert n0 > 0.2 * len(traj.Ts_mesh_waypoint)  # the default really is bad (67 of 200 here)
    assert sug.improved and n1 < 0.6 * n0, sug.summary()
    # the reported figures are the real IK's at the returned placement (not the proxy's)
    again = check_reachability(model, sug.placement, traj.Ts_mesh_waypoint)
    assert placement_measure(again)[0] == n1
    # upright (mesh +y still up) and the object stands on or above the table
    np.testing.assert_allclose(sug.placement.rotation @ [0, 1, 0], [0, 0, 1], atol=1e-9)
    assert sug.placement.to_base(np.asarray(mesh.vertices))[:, 2].min() >= -1e-6


def _unreachable_in_joint_file(path) -> int:
    d = json.loads(Path(path).read_text())
    pe, oe = np.asarray(d["position_error_mm"]), np.asarray(d["orientation_error_deg"])
    margin = np.asarray(d["joint_limit_margin_rad"])
    bad = set(np.flatnonzero((pe > 1.0) | (oe > 1.0) | (margin < -1e-9)).tolist())
    return len(bad | {c[0] for c in d["collisions"]})


def test_cli_placement_auto_default_and_exit_codes(tmp_path, capsys):
    # --help documents the three exit codes
    assert ik_main(["--help"]) == 0
    help_text = capsys.readouterr().out
    assert "exit codes:" in help_text
    for line in ("0  every waypoint reachable", "1  files written", "2  bad input"):
        assert line in help_text
    assert "--placement" in help_text and "auto" in help_text
    doc = (REPO / "docs" / "robot.md").read_text()
    assert "Exit codes" in doc and "--placement auto" in doc
    # the pot plan: "default" keeps the default placement, "auto" (the default) finds a better one
    out_d, out_a = tmp_path / "default.json", tmp_path / "auto.json"
    base = [str(POT_PLAN), "--mesh", str(POT_OBJ)]
    # (a built-in mesh by name: the same pot)
    by_name = [str(POT_PLAN), "--mesh", "builtin:pot", "--placement", "default"]
    assert ik_main([*by_name, "--out", str(out_d)]) == 1
    assert "built-in mesh" in capsys.readouterr().out
    rc = ik_main([*base, "--out", str(out_a), "--search-time", "8"])
    text = capsys.readouterr().out
    assert rc in (0, 1) and "placement search:" in text and "the search's (auto)" in text
    n_default, n_auto = _unreachable_in_joint_file(out_d), _unreachable_in_joint_file(out_a)
    assert n_auto < n_default, (n_auto, n_default)
    assert rc == (0 if n_auto == 0 else 1)
    pd = json.loads(out_d.read_text())["placement"]["T_base_object"]
    pa = json.loads(out_a.read_text())["placement"]["T_base_object"]
    assert not np.allclose(pd, pa)
    # bad input: exit 2, one line, nothing written
    for bad in (
        ["--placement", "nowhere"],
        ["--video", str(tmp_path / "v.mp4"), "--video-size", "12x7"],
        ["--video", str(tmp_path / "v.avi")],
        ["--search-time", "-1"],
        ["--mesh", "no_such_mesh"],
    ):
        out = tmp_path / "never.json"
        assert ik_main([*base, "--out", str(out), *bad]) == 2, bad
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("tsvec ik: error:"), err
        assert not out.exists() and not (tmp_path / "v.mp4").exists()


def _read_mp4(path):
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    w, h = meta["size"]
    frames = np.stack([np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in reader])
    return meta, frames


def test_video_of_the_replay(tmp_path, model, pot, capsys):
    from app.robot._video import VideoUnavailable, check_video_backend, render_replay

    try:
        backend = check_video_backend()
    except VideoUnavailable as e:
        pytest.skip(f"no offscreen video on this machine: {e}")
    poses = _letter_poses(30)
    pl = default_placement(pot.bounds, 1.0)
    res = replay_ik(model, pl, poses)
    path = tmp_path / "replay.mp4"
    info = render_replay(res, model, pl, path, size=(320, 240), fps=6, speed=2.0)
    assert info.backend == backend and path.stat().st_size > 10_000
    meta, frames = _read_mp4(path)
    assert meta["codec"] == "h264" and tuple(meta["size"]) == (320, 240)
    assert len(frames) == info.frames == int(res.t[-1] / 2.0 * 6) + 1
    # a real picture (not one flat colour) in which the arm moves
    assert frames[0].std() > 20
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 0.5
    # the CLI writes one too
    traj = tmp_path / "traj.json"
    _write_traj(traj, poses)
    mesh = tmp_path / "pot.obj"
    pot.export(mesh)
    video = tmp_path / "cli.mp4"
    args = [str(traj), "--mesh", str(mesh), "--out", str(tmp_path / "j.json"), "--video"]
    opts = ["--video-size", "160x120", "--video-speed", "8", "--video-fps", "10"]
    assert ik_main([*args, str(video), *opts]) == 0
    assert "wrote " + str(video) in capsys.readouterr().out
    _, cli_frames = _read_mp4(video)
    assert cli_frames.shape[1:] == (120, 160, 3) and len(cli_frames) >= 3
