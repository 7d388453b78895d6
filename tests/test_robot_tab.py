"""The studio's Robot tab without a browser: a real viser server on a free loopback port, the
tab built by ``add_robot_tab`` inside a real tab container, driven through its button callbacks.

The studio is a minimal :class:`app.studio.host.StudioHost` (the only interface the tab may use)
holding the pot scene (a real, small :class:`tsvec_core.Scene`) and a synthetic planned stroke
on its robot-facing side, so no planner or SDF runs here.
"""

from __future__ import annotations

import json
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh
import viser

from app.robot import load_joint_csv, load_joint_json
from app.robot._tab_object import placement_params
from app.robot._tab_text import index_ranges
from app.robot.studio_tab import RobotTab, add_robot_tab
from app.studio.host import StudioHost
from tsvec_core import SceneConfig, prepare_scene, so3_matrix_from_wxyz, so3_wxyz_from_matrix

POT_R, POT_H = 0.11, 0.161
T = 60


def _pot_mesh() -> trimesh.Trimesh:
    m = trimesh.creation.cylinder(radius=POT_R, height=POT_H, sections=96)
    m.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    return m  # axis +y, centred, metres


def _stroke_Ts_mesh_waypoint(n: int = T) -> np.ndarray:
    """An S-stroke on the pot's −x side (faces the robot at the default placement): (n, 7)
    wxyz_xyz tool poses in the mesh frame (m), z = outward normal."""
    u = np.linspace(0.0, 1.0, n)
    phi = np.pi + 0.04 * np.sin(2 * np.pi * u) / POT_R
    h = 0.05 * (2 * u - 1)
    p = np.stack([POT_R * np.cos(phi), h, POT_R * np.sin(phi)], 1)
    nrm = np.stack([np.cos(phi), np.zeros(n), np.sin(phi)], 1)
    x = np.tile([0.0, 1.0, 0.0], (n, 1))
    R = np.stack([x, np.cross(nrm, x), nrm], -1)
    return np.concatenate([so3_wxyz_from_matrix(R), p], 1)


class FakeClient:
    def __init__(self):
        self.files: list[tuple[str, bytes, bool]] = []
        self.camera = SimpleNamespace(up_direction=None, position=None, look_at=None)

    def send_file_download(self, name, data, save_immediately=False):
        self.files.append((name, data, save_immediately))


class MiniStudio:
    """A :class:`StudioHost` holding one scene and one run (what the tab may use of the studio)."""

    def __init__(
        self, server, mesh_m: trimesh.Trimesh, Ts_mesh_waypoint: np.ndarray, units: str = "m"
    ):
        self.server = server
        self.closed = threading.Event()
        pts = np.asarray(mesh_m.sample(500, seed=0))
        cfg = SceneConfig(n_points=500, n_eig=8, laplacian_neighbors=10, knn_k=10)
        scene = prepare_scene(pts, None, None, name="pot", units=units, mesh=mesh_m, config=cfg)
        self.prepared = SimpleNamespace(generation=1, scene=scene)
        self.run = SimpleNamespace(
            best_poses=scene.poses_to_object(Ts_mesh_waypoint),
            generation=1,
            label="#1 fake",
            run_id=1,
        )
        self.notes: list[tuple[str, str, bool]] = []
        self._cbs = []
        self.cameras_placed = []

    def notify(self, title, body, *, error=False, client=None):
        self.notes.append((title, body, error))

    def prepared_scene(self):
        return self.prepared

    def selected_run(self):
        return self.run

    def on_run_selected(self, cb):
        self._cbs.append(cb)

    def up_axis(self):
        return "+y"

    def on_up_axis_changed(self, cb):
        self._cbs.append(cb)

    def place_camera(self, client):
        self.cameras_placed.append(client)


def _click(button, client=None):
    """What viser does on a click: call the registered callbacks with an event."""
    for cb in list(button._impl.update_cb):
        cb(SimpleNamespace(client=client, client_id=None, target=button))


@pytest.fixture(scope="module")
def env():
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    studio = MiniStudio(server, _pot_mesh(), _stroke_Ts_mesh_waypoint())
    assert isinstance(studio, StudioHost)
    with server.gui.add_tab_group().add_tab("Robot", viser.Icon.ROBOT) as tab:
        rt = add_robot_tab(tab, studio)
    yield studio, rt
    rt.close()
    server.stop()


def _wait_idle(rt: RobotTab, timeout=60.0):
    t0 = time.monotonic()
    while rt.busy():
        assert time.monotonic() - t0 < timeout, "robot job did not finish"
        time.sleep(0.02)


def test_tab_draws_robot_object_and_default_placement(env):
    studio, rt = env
    assert isinstance(rt, RobotTab)
    assert not rt.drawing.root.visible  # hidden until the tab is used (heavy for software WebGL)
    assert set(rt.drawing.arm) == {f"link{i}" for i in range(8)} | {"pen"}
    assert all(name.startswith("/robot/arm/") for name in (h.name for h in rt.drawing.arm.values()))
    # default placement: bbox centre 0.5 m in front, bottom at 0.45 m, upright
    pl = rt.placement()
    x, y, z, yaw = placement_params(pl, rt.placing.obj.bounds, "+y")
    np.testing.assert_allclose([x, y, z, yaw], [0.5, 0.0, 0.45, 0.0], atol=1e-9)
    np.testing.assert_allclose(pl.rotation @ [0, 1, 0], [0, 0, 1], atol=1e-12)
    assert pl.scale == 1.0  # units "m"
    # the planned path is drawn on the pot's near side, in the base frame
    names = set(studio.server.scene._handle_from_node_name)
    assert {"/robot", "/robot/object", "/robot/object/mesh", "/robot/path", "/robot/gizmo"} <= names
    # the robot root frame is beside the studio's unit cube (x < -1 with up +y)
    assert rt.drawing.root.position[0] < -1.0


def test_solve_ik_via_button_replay_and_download(env, tmp_path):
    studio, rt = env
    rt.reset_placement()
    _click(rt.ui.solve_btn)
    _wait_idle(rt)
    rep = rt.replay
    assert rep is not None, studio.notes
    assert rt.drawing.root.visible  # a Robot-tab action shows the robot scene
    res = rep.result
    assert res.q.shape == (T, 7)
    assert res.reachable, res.summary()
    assert res.position_error_mm.max() < 1.0 and res.orientation_error_deg.max() < 1.0
    # the tip trace follows the planned path within 1 mm (base frame)
    targets = rt.placement().to_base(_stroke_Ts_mesh_waypoint()[:, 4:])
    assert np.linalg.norm(res.tip_positions - targets, axis=1).max() < 1e-3
    assert "position error max / mean" in rt.ui.errors_md.content
    assert "| reachable | yes |" in rt.ui.errors_md.content
    # scrubbing moves the drawn links to the forward-kinematics poses of that waypoint
    k = T // 2
    rt.ui.scrub.value = k  # what a drag of the slider does (fires on_update)
    assert rt.frame == k
    i7 = rep.body_names.index("link7")
    np.testing.assert_allclose(rt.drawing.arm["link7"].position, rep.body_xyz[k, i7], atol=1e-6)
    np.testing.assert_allclose(rt.drawing.arm["link7"].wxyz, rep.body_wxyz[k, i7], atol=1e-6)
    # the pen tip of the drawn pen body sits on the path point
    wxyz, xyz = rt.drawing.arm["pen"].wxyz, rt.drawing.arm["pen"].position
    pen_mesh = dict(rt.drawing.model._cache["visuals"])["pen"]
    tip_local = np.array([0, 0, pen_mesh.vertices[:, 2].max()])
    tip = so3_matrix_from_wxyz(np.asarray(wxyz)) @ tip_local + np.asarray(xyz)
    assert np.linalg.norm(tip - targets[k]) < 1e-3
    # Play advances frames in the player thread; Pause stops
    rt.ui.speed.value = 10.0
    rt.ui.scrub.value = 0
    _click(rt.ui.play_btn)
    t0 = time.monotonic()
    while rt.frame == 0 and time.monotonic() - t0 < 5:
        time.sleep(0.02)
    assert rt.frame > 0 and rt.playing
    _click(rt.ui.pause_btn)
    assert not rt.playing
    # "Download joint trajectory": JSON and CSV, loadable by app.robot's validating loaders
    client = FakeClient()
    for fmt in ("json", "csv"):
        rt.ui.fmt_dd.value = fmt
        _click(rt.ui.download_btn, client)
    assert [f[2] for f in client.files] == [True, True]
    (tmp_path / "j.json").write_bytes(client.files[0][1])
    (tmp_path / "j.csv").write_bytes(client.files[1][1])
    doc = json.loads(client.files[0][1])
    assert client.files[0][0].endswith(".json") and doc["pen_length_m"] == pytest.approx(0.1)
    for jt in (load_joint_json(tmp_path / "j.json"), load_joint_csv(tmp_path / "j.csv")):
        np.testing.assert_array_equal(jt.q, res.q)
        np.testing.assert_array_equal(jt.t, res.t)
        assert len(jt.joint_names) == 7


def test_unreachable_placement_reported(env):
    studio, rt = env
    rt.set_placement(3.0, 0.0, 0.45, 0.0)  # 3 m in front: out of reach
    assert "Placement changed" in rt.ui.errors_md.content  # the old solve is marked stale
    _click(rt.ui.check_btn)
    _wait_idle(rt)
    rep = rt.report
    assert rep is not None and not rep.reachable
    assert len(rep.failing_waypoints) == T
    md = rt.ui.report_md.content
    assert "not reachable" in md and f"{T} of {T} waypoints unreachable" in md
    assert f"0–{T - 1}" in md  # the unreachable waypoints are named
    assert "/robot/bad" in studio.server.scene._handle_from_node_name


def test_suggest_placement_runs_in_background(env):
    studio, rt = env
    rt.set_placement(0.95, 0.0, 0.45, 0.0)  # too far; a small move fixes it
    rt.suggest_budget_s = 30.0
    t0 = time.monotonic()
    _click(rt.ui.suggest_btn)
    assert time.monotonic() - t0 < 0.5  # the callback returns at once
    assert rt.busy()
    # a second job while one runs is refused with a notification, not an exception
    n = len(studio.notes)
    _click(rt.ui.solve_btn)
    assert any("still running" in b and e for _, b, e in studio.notes[n:])
    _wait_idle(rt, 60)
    assert rt.report is not None and rt.report.reachable, rt.ui.report_md.content
    moved = [float(h.value) for h in rt.ui.placement_numbers]
    assert not np.allclose(moved, [0.95, 0.0, 0.45, 0.0])  # the suggestion was applied
    # ... and the widgets now describe the reachable placement that was found
    np.testing.assert_allclose(
        rt.placement().T_base_mesh, rt.report.placement.T_base_mesh, atol=1e-6
    )
    assert "applied" in rt.ui.report_md.content


def test_errors_become_notifications(env):
    studio, rt = env
    run = studio.run
    try:
        studio.run = None
        n = len(studio.notes)
        _click(rt.ui.solve_btn)
        assert any(t == "Solve IK" and e and "no run" in b for t, b, e in studio.notes[n:])
    finally:
        studio.run = run
    n = len(studio.notes)
    rt.ui.pen_num.value = 0.9  # outside (0.02, 0.5]
    try:
        _click(rt.ui.solve_btn)
    finally:
        rt.ui.pen_num.value = 0.10
    assert any("Pen length" in b and e for _, b, e in studio.notes[n:])
    assert not rt.busy()


def test_unitless_scene_needs_size(tmp_path):
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        mesh = _pot_mesh()
        mesh.apply_scale(10.0)  # a "unitless" pot 2.2 long
        Ts_mesh_waypoint = _stroke_Ts_mesh_waypoint(10)
        Ts_mesh_waypoint[:, 4:] *= 10.0
        studio = MiniStudio(server, mesh, Ts_mesh_waypoint, units="unitless")
        with server.gui.add_tab_group().add_tab("Robot") as tab:
            rt = add_robot_tab(tab, studio)
        try:
            assert rt.ui.size_num.visible
            rt.ui.size_num.value = 0.22  # the user says: 22 cm along the longest side
            assert rt.scale() == pytest.approx(0.22 / 2.2)
            pl = rt.placement()
            ext = np.ptp(pl.to_base(np.asarray(mesh.vertices)), axis=0)
            assert max(ext) == pytest.approx(0.22, rel=1e-9)
        finally:
            rt.close()
    finally:
        server.stop()


def test_index_ranges():
    assert index_ranges(np.array([0, 1, 2, 5, 7, 8])) == "0–2, 5, 7–8"
    assert index_ranges(np.array([], int)) == "none"


def test_real_studio_builds_the_robot_tab(tmp_path):
    """The real Studio finds the hook and builds the tab (no scene: fast)."""
    from app.studio.server import Studio, StudioOptions

    s = Studio(StudioOptions(data_dir=tmp_path, port=0, initial_scene="", warmup=False))
    try:
        assert isinstance(s._robot_tab, RobotTab)
        assert "link7" in s._robot_tab.drawing.arm
        n = len(threading.enumerate())
        assert n > 0
    finally:
        s._robot_tab.close()
        s.close()


def test_reports_replace_stale_text(env):
    """Each job's report replaces the previous one (no suggestion text above later results)."""
    studio, rt = env
    rt.set_placement(0.95, 0.0, 0.45, 0.0)
    _click(rt.ui.suggest_btn)
    _wait_idle(rt, 60)
    assert rt.ui.report_md.content.startswith("**Suggestion applied**"), rt.ui.report_md.content
    _click(rt.ui.solve_btn)
    _wait_idle(rt)
    md = rt.ui.report_md.content
    assert "Solve IK" in md and "Suggestion" not in md
    _click(rt.ui.check_btn)
    _wait_idle(rt)
    md = rt.ui.report_md.content
    assert "Check reachability" in md and "Solve IK" not in md
    rt.set_placement(0.6, 0.1, 0.45, 10.0)  # moving the object makes the report stale
    assert rt.ui.report_md.content.startswith("_Placement changed")
    assert rt.report is None


def test_suggestion_not_applied_when_not_better(env, monkeypatch):
    """A search result that does not beat the current placement leaves the numbers alone."""
    import app.robot._tab_jobs as tabmod
    from app.robot import PlacementSuggestion
    from app.robot._reach import check_reachability as real_check

    studio, rt = env
    rt.set_placement(0.7, 0.0, 0.45, 0.0)
    before = [float(h.value) for h in rt.ui.placement_numbers]
    worse_pl = rt.placement().moved((2.0, 0.0, 0.0))

    def fake_search(model, poses, start, config=None, **kw):
        start_rep = real_check(model, start, poses, config)
        worse = real_check(model, worse_pl, poses, config, max_iters_per_waypoint=3)
        assert len(worse.failing_waypoints) > len(start_rep.failing_waypoints)
        # A search whose best candidate is worse than the start: improved=False. (The real one
        # then returns the start; this one hands over the worse candidate to prove that the
        # tab goes by ``improved`` and never applies it.)
        return PlacementSuggestion(
            worse_pl, worse, start_rep, False, False, np.array([2.0, 0, 0]), 0.0, 10, 3, 0.1
        )

    monkeypatch.setattr(tabmod, "suggest_placement", fake_search)
    _click(rt.ui.suggest_btn)
    _wait_idle(rt, 60)
    after = [float(h.value) for h in rt.ui.placement_numbers]
    assert after == before
    md = rt.ui.report_md.content
    assert ("No better placement found" in md) or ("Already reachable" in md), md
    assert "applied" not in md.split("\n")[0]
    # the report shown is the current placement's, not the rejected candidate's
    np.testing.assert_allclose(
        rt.report.placement.T_base_mesh, rt.placement().T_base_mesh, atol=1e-9
    )


def test_suggestion_reuses_the_last_check(env, monkeypatch):
    """A check at the same placement and settings is handed to the search as its start."""
    import app.robot._tab_jobs as tabmod

    studio, rt = env
    rt.set_placement(0.95, 0.0, 0.45, 0.0)
    _click(rt.ui.check_btn)
    _wait_idle(rt)
    checked = rt.report
    seen = {}
    real = tabmod.suggest_placement

    def spy(*a, **kw):
        seen["start_report"] = kw.get("start_report")
        return real(*a, **kw)

    monkeypatch.setattr(tabmod, "suggest_placement", spy)
    _click(rt.ui.suggest_btn)
    _wait_idle(rt, 60)
    assert seen["start_report"] is checked


def test_solve_ik_auto_placement(env):
    """Solve IK at an out-of-reach placement: with Auto placement (the default) the search runs
    and its better placement is applied and replayed; without it nothing moves."""
    studio, rt = env
    assert rt.ui.auto_place.value  # on by default
    try:
        rt.ui.auto_place.value = False
        rt.set_placement(0.95, 0.0, 0.45, 0.0)
        _click(rt.ui.solve_btn)
        _wait_idle(rt, 60)
        assert not rt.replay.result.reachable
        assert [float(h.value) for h in rt.ui.placement_numbers] == [0.95, 0.0, 0.45, 0.0]
        rt.ui.auto_place.value = True
        _click(rt.ui.solve_btn)
        _wait_idle(rt, 60)
        res = rt.replay.result
        assert res.reachable, rt.ui.report_md.content
        assert rt.ui.report_md.content.startswith("**Auto placement applied**")
        moved = [float(h.value) for h in rt.ui.placement_numbers]
        assert not np.allclose(moved, [0.95, 0.0, 0.45, 0.0])
        # the replay is at the placement the numbers now show (not marked stale)
        np.testing.assert_allclose(
            rt.placement().T_base_mesh, rt.replay.placement.T_base_mesh, atol=1e-9
        )
        assert "Placement changed" not in rt.ui.errors_md.content
    finally:
        rt.ui.auto_place.value = True
