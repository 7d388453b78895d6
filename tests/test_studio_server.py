"""The studio server without a browser: scene loading, painting, plans, errors, downloads.

The real scene preparation and SDF training run (tiny settings); the optimiser itself is
replaced by a test-only fake of ``tsvec_core._plan.plan`` that streams snapshots quickly,
because compiling the real one takes ~30 s on this CPU (the browser test runs the real one).
"""

from __future__ import annotations

import json
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh

from tsvec_core._errors import TsvecInputError

BOX = (0.2, 0.1, 0.05)  # metres


def _wait(cond, timeout, what):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    from app.studio.server import Studio, StudioOptions
    from tsvec_core._scene import SceneConfig
    from tsvec_core._sdf import SdfConfig

    meshes = tmp_path_factory.mktemp("meshes")
    trimesh.creation.box(extents=BOX).export(meshes / "box.obj")
    trimesh.creation.icosphere(subdivisions=3, radius=0.5).export(meshes / "ball.obj")
    (meshes / "index.json").write_text(
        json.dumps(
            {
                "meshes": [
                    {"name": "box", "file": "box.obj", "units": "m", "label": "Box 20x10x5 cm"},
                    {"name": "ball", "file": "ball.obj", "label": "Ball"},
                ]
            }
        )
    )
    s = Studio(
        StudioOptions(
            data_dir=tmp_path_factory.mktemp("data"),
            port=0,
            mesh_dir=meshes,
            scene_config=SceneConfig(n_points=1200, n_eig=20, knn_k=12),
            sdf_config=SdfConfig(steps=40, width=32, depth=2, n_train_points=2000, batch=256),
            initial_scene="box",
            warmup=False,
            upload_cap_mb=0.5,
            draw_hz=20.0,
        )
    )
    notes: list[tuple[str, str, bool]] = []
    real_notify = s.notify

    def notify(title, body, *, error=False, client=None):
        notes.append((title, body, error))
        real_notify(title, body, error=error, client=client)

    s.notify = notify
    s.notes = notes
    assert s.wait_scene_ready(180), "the box scene did not get ready"
    yield s
    s.close()


class FakePlan:
    """Test-only stand-in for ``plan()``: straight segment across the ROI, V decreasing."""

    def __init__(self, chunks=5, dt=0.02, fail=None):
        self.chunks, self.dt, self.fail = chunks, dt, fail
        self.started = threading.Event()

    def __call__(self, problem, config, on_progress=None, *, units="unitless", **kw):
        from tsvec_core._plan import PlanResult

        self.started.set()
        if self.fail is not None:
            raise self.fail
        T, N = problem.steps, config.n_particles
        pts = np.asarray(problem.points)
        roi = np.asarray(problem.roi) > 0.1
        a, b = pts[roi][0], pts[roi][-1]
        pos = a + np.linspace(0, 1, T)[:, None] * (b - a)
        X = np.zeros((N, T, 7))
        X[..., 0] = 1.0
        X[..., 4:] = pos + 0.001 * np.arange(N)[:, None, None]
        status, it, hist = "max_iters", 0, []
        for k in range(self.chunks):
            time.sleep(self.dt)
            it = int((k + 1) * config.iters / self.chunks)
            V = np.full(N, 1.0 / (k + 1)) + np.arange(N)
            hist.append(V.min())
            terms = {"V_s": V[0] / 4, "V_a": V[0] / 4, "V_f": V[0] / 4, "V_e": V[0] / 4, "V": V[0]}
            snap = SimpleNamespace(
                iteration=it, total=config.iters, poses=X, V=V, terms=terms, best=0,
                elapsed=k * self.dt, V_history=np.array(hist), best_V=V, best_poses=X[0],
                phase="stein", method=config.method,
            )  # fmt: skip
            if on_progress is not None and on_progress(snap) is False:
                status = "cancelled"
                break
        V = np.full(N, hist[-1])
        return PlanResult(
            method=config.method, config=config, best_poses=X[0], best_index=0, particles=X,
            V=V, terms={"V": V}, V_history=np.array(hist), V_history_all=np.array(hist)[:, None],
            time_history=np.arange(len(hist)) * self.dt, iterations=it, status=status,
            message="", wall_time=len(hist) * self.dt,
            metrics={"V": float(V[0]), "V_e": 0.1, "sdf_abs_mean": 0.0, "path_length": 0.1,
                     "roi_covered_fraction": 0.5, "units": units},
            initial_poses=X,
        )  # fmt: skip


@pytest.fixture
def fake_plan(monkeypatch):
    import tsvec_core._plan

    def install(**kw):
        fp = FakePlan(**kw)
        monkeypatch.setattr(tsvec_core, "plan", fp)
        return fp

    return install


def _top_ray(studio):
    pts = np.asarray(studio.session.prepared.scene.points)
    c = 0.5 * (pts.min(0) + pts.max(0))
    return c + np.array([0.0, 0.0, 2.0]), np.array([0.0, 0.0, -1.0]), pts


def _paint_top(studio, radius=0.15):
    studio.session.editor.clear()
    studio.ui.radius_units.value = "object units"
    studio.ui.radius.value = radius
    o, d, _ = _top_ray(studio)
    return studio.brush.paint_ray(o, d)


def test_scene_is_loaded_unpainted(studio):
    p = studio.session.prepared
    assert p.scene.name == "box" and p.scene.units == "m"
    assert p.scene.scale == pytest.approx(0.2, rel=1e-6)
    assert p.sdf is not None and studio.session.editor.n_painted == 0
    assert "1200 points" in studio.ui.scene_md.content
    assert "200.00 mm × 100.00 mm × 50.00 mm" in studio.ui.scene_md.content
    assert studio.ui.units_dd.value == "m"


def test_paint_hit_radius_erase_undo(studio):
    o, d, pts = _top_ray(studio)
    n = _paint_top(studio, radius=0.1)
    hit = studio.session.picker.pick(o, d)
    assert hit.point[2] == pytest.approx(pts[:, 2].max(), abs=1e-6)
    painted = np.asarray(studio.session.editor.roi) > 0.1
    dist = np.linalg.norm(pts - hit.point, axis=1)
    assert n == painted.sum() > 5
    np.testing.assert_array_equal(
        painted, (dist <= 0.1) & (studio.session.prepared.scene.normals[:, 2] > 0)
    )
    # Brush in mm: 10 mm on a 200 mm box is 0.05 object units.
    studio.ui.radius_units.value = "mm"
    studio.ui.radius.value = 10.0
    assert studio.brush.radius_object() == pytest.approx(0.05)
    studio.brush.paint_ray(o, d, erase=True)
    after = np.asarray(studio.session.editor.roi) > 0.1
    assert not after[dist <= 0.05].any() and after[(dist > 0.06) & painted].all()
    # A miss changes nothing.
    assert studio.brush.paint_ray(o + np.array([5.0, 0, 0]), d) == 0
    studio.ui.edit_group.value = "Undo"  # a server-side click on the button group's "Undo"
    assert (np.asarray(studio.session.editor.roi) > 0.1).sum() == n
    studio.ui.radius_units.value = "object units"


def test_rect_select_uses_the_clients_camera(studio):
    from app.studio.painting import CameraView

    studio.session.editor.clear()
    _, _, pts = _top_ray(studio)
    c = 0.5 * (pts.min(0) + pts.max(0))
    cam = CameraView.look_at(c + [0, 0, 2.0], c, up=[0, 1, 0], fov=0.8, aspect=1.5)
    event = SimpleNamespace(
        client=SimpleNamespace(
            camera=SimpleNamespace(
                position=cam.position, wxyz=cam.wxyz, fov=cam.fov, aspect=cam.aspect
            )
        ),
        screen_min=(0.0, 0.0),
        screen_max=(0.5, 1.0),
    )
    studio.ui.paint_mode.value = "Paint"
    studio.brush.on_rect(event)
    sel = np.asarray(studio.session.editor.roi) > 0.1
    top = pts[:, 2] > pts[:, 2].max() - 1e-6
    assert sel.sum() > 20
    # Left half of the image = -x half; only the visible top face.
    assert np.all(top[sel]) and np.all(pts[sel, 0] <= c[0] + 1e-6)
    studio.ui.paint_mode.value = "Erase"
    studio.brush.on_rect(event)
    assert studio.session.editor.n_painted == 0
    studio.ui.paint_mode.value = "Paint"


def test_empty_roi_and_bad_params_are_refused(studio):
    studio.session.editor.clear()
    with pytest.raises(TsvecInputError, match="region of interest is empty: paint"):
        studio.planner.submit_plan(studio.planner.plan_request())
    # Through the button callback: a notification, no exception, no job.
    before = len(studio.notes)
    studio.ui.plan_btn.value = True  # server-side click runs the callback synchronously
    assert any("paint" in b for _, b, e in studio.notes[before:] if e)
    assert not studio.worker.busy("plan")
    _paint_top(studio)
    import dataclasses

    for field, bad in (("n_particles", 0), ("iters", -5), ("kernel_length", float("nan"))):
        req = studio.planner.plan_request().replace(**{field: bad})
        with pytest.raises(TsvecInputError, match=field):
            studio.planner.submit_plan(req)
    req = studio.planner.plan_request().replace(
        weights=dataclasses.replace(studio.planner.plan_request().weights, smooth=-1.0)
    )
    with pytest.raises(TsvecInputError, match="smooth"):
        studio.planner.submit_plan(req)


def test_plan_streams_cancel_latest_wins_and_download(studio, fake_plan, tmp_path):

    from tsvec_core._trajectory_io import load_trajectory

    _paint_top(studio)
    n_runs = len(studio.session.runs)
    slow = fake_plan(chunks=400, dt=0.02)
    req = studio.planner.plan_request().replace(iters=400, steps=12, n_particles=3)
    studio.planner.submit_plan(req)
    draws0 = studio.draw_count
    _wait(lambda: studio.draw_count >= draws0 + 2, 20, "two live redraws")
    assert "Iteration" in studio.ui.live_md.content and "best V" in studio.ui.live_md.content
    assert not studio.ui.cancel_btn.disabled
    # Latest wins: a second Plan stops the first at its next chunk.
    fast = fake_plan(chunks=3, dt=0.01)
    studio.planner.submit_plan(req.replace(iters=30))
    assert studio.wait_idle(30)
    assert fast.started.is_set() and slow.started.is_set()
    first, second = studio.session.runs[n_runs], studio.session.runs[n_runs + 1]
    assert first.cancelled and first.iterations < 400
    assert not second.cancelled and second.iterations == 30
    assert studio.selected_run() is second and studio.ui.cancel_btn.disabled
    assert studio.ui.run_dd.value == second.label and "(cancelled)" in first.label
    assert f"#{second.run_id}" in studio.ui.compare_md.content
    assert "ROI covered" in studio.ui.metrics_md.content
    # Coverage heat map data: a density on the cloud.
    assert second.coverage.shape == (len(studio.session.prepared.scene.points),)
    assert second.coverage.sum() == pytest.approx(1.0)
    studio.ui.color_dd.value = "Coverage − target"
    studio.ui.color_dd.value = "ROI"
    # Downloads in all three formats load back with the core's loader (mesh frame, metres).
    sc = studio.session.prepared.scene
    for fmt in ("json", "csv", "npz"):
        name, data = studio.planner.trajectory_file(second, fmt)
        assert name.endswith(f".{fmt}") and "box" in name
        (tmp_path / name).write_bytes(data)
        traj = load_trajectory(tmp_path / name)
        expect = sc.to_mesh(np.asarray(second.best_poses)[:, 4:])
        np.testing.assert_allclose(traj.Ts_mesh_waypoint[:, 4:], expect, atol=1e-6)
        assert traj.units == "m"
    # Cancel button.
    third = fake_plan(chunks=1000, dt=0.02)
    studio.planner.submit_plan(req)
    assert third.started.wait(10)
    draws = studio.draw_count
    _wait(lambda: studio.draw_count > draws, 10, "the third plan's first redraw")
    studio.ui.cancel_btn.value = True
    assert studio.wait_idle(30)
    assert studio.session.runs[-1].cancelled


def test_plan_errors_keep_previous_result(studio, fake_plan):
    _paint_top(studio)
    fake_plan(chunks=2, dt=0.0)
    studio.planner.submit_plan(studio.planner.plan_request())
    assert studio.wait_idle(30)
    good = studio.selected_run()
    n_runs = len(studio.session.runs)
    before = len(studio.notes)
    fake_plan(fail=RuntimeError("cyipopt is not installed"))
    studio.planner.submit_plan(studio.planner.plan_request())
    assert studio.wait_idle(30)
    errs = [b for t, b, e in studio.notes[before:] if e]
    assert errs == ["RuntimeError: cyipopt is not installed"]
    assert len(studio.session.runs) == n_runs and studio.selected_run() is good
    assert studio.worker.alive and "Ready." in studio.ui.status.content


def test_bad_uploads_leave_the_scene(studio):
    scene_before = studio.session.prepared
    with pytest.raises(TsvecInputError, match="unsupported file type"):
        studio.scenes.upload_mesh("evil.exe", b"MZ...")
    with pytest.raises(TsvecInputError, match="over the 0.5 MB limit"):
        studio.scenes.upload_mesh("big.obj", b"v 0 0 0\n" * 100_000)
    # Parse errors are refused at once (the file is parsed before anything is queued).
    with pytest.raises(TsvecInputError, match="upload 'garbage.obj'"):
        studio.scenes.upload_mesh("../../garbage.obj", b"\x00\xff not a mesh \x00" * 10)
    assert studio.wait_idle(60)
    assert studio.session.prepared is scene_before
    assert not any(".." in p.name for p in studio.upload_dir.iterdir())


def test_roi_export_import_round_trip(studio):
    _paint_top(studio, radius=0.2)
    roi = np.asarray(studio.session.editor.roi).copy()
    name, data = studio.brush.roi_file()
    assert name == "box_roi.ply" and data.startswith(b"ply")
    studio.session.editor.clear()
    n = studio.brush.import_roi(name, data)
    np.testing.assert_allclose(studio.session.editor.roi, roi, atol=1 / 255)
    assert n == int((roi > 0.1).sum())
    assert studio.session.editor.undo() and studio.session.editor.n_painted == 0
    with pytest.raises(TsvecInputError, match="expected a colored .ply"):
        studio.brush.import_roi("roi.obj", b"v 0 0 0")


def test_units_edit_rescales_exports_only(studio):
    studio.ui.units_dd.value = "mm"
    studio.ui.size_num.value = 200.0
    studio.scenes.apply_units()
    assert studio.sync()  # the panels are written by the drawing thread
    sc = studio.session.prepared.scene
    assert sc.units == "mm" and sc.scale == pytest.approx(200.0)
    assert "200.00 mm × 100.00 mm × 50.00 mm" in studio.ui.scene_md.content
    studio.ui.units_dd.value = "m"
    studio.ui.size_num.value = 0.2
    studio.scenes.apply_units()
    assert studio.session.prepared.scene.scale == pytest.approx(0.2)


def test_latest_scene_load_wins(studio):
    a = studio.scenes.source_by_label("Ball")
    b = studio.scenes.source_by_label("box")
    studio.scenes.load_source(a)
    studio.scenes.load_source(b)
    assert studio.wait_idle(180)
    assert studio.session.prepared.source.name == "box" and studio.session.prepared.sdf is not None


def test_studio_is_the_hosts_interface(studio):
    """The Robot tab sees only app/studio/host.py's StudioHost: the studio provides all of it."""
    from app.studio.host import StudioHost

    assert isinstance(studio, StudioHost)
    assert studio.prepared_scene() is studio.session.prepared
    assert studio.selected_run() is studio.session.selected
    assert studio.up_axis() == studio.ui.up_dd.value and not studio.closed.is_set()
    seen = []
    studio.on_up_axis_changed(seen.append)
    studio.ui.up_dd.value = "+z"
    assert studio.sync() and seen == ["+z"]
    studio.ui.up_dd.value = "+y"
    assert studio.sync() and seen == ["+z", "+y"]


def test_sdf_evaluation_choice_reaches_the_problem_and_the_saved_config(
    studio, fake_plan, monkeypatch
):
    import tsvec_core
    from app import defaults

    seen: list[str] = []
    real = tsvec_core.make_problem

    def spy(*a, **kw):
        seen.append(kw["sdf_eval"])
        return real(*a, **kw)

    monkeypatch.setattr(tsvec_core, "make_problem", spy)  # jobs.py imports it at call time
    _paint_top(studio)
    assert studio.ui.sdf_eval_dd.value == defaults.SDF_EVAL
    studio.ui.sdf_eval_dd.value = "network"
    try:
        fake_plan(chunks=2, dt=0.0)
        n_saved = len(studio.results.list())
        studio.planner.submit_plan(studio.planner.plan_request().replace(steps=12))
        assert studio.wait_idle(30)
        assert seen == ["network"]
        run = studio.selected_run()
        assert run.request.sdf_eval == "network"
        _wait(lambda: "SDF evaluation" in studio.ui.metrics_md.content, 10, "the run's metrics")
        _wait(lambda: len(studio.results.list()) > n_saved, 20, "the run saved")
        rid = studio.results.list()[-1]["id"]
        doc = json.loads(studio.results.file_path(rid, "config.json").read_text())
        assert doc["request"]["sdf_eval"] == "network"
    finally:
        studio.ui.sdf_eval_dd.value = defaults.SDF_EVAL


def test_method_menu_shows_only_the_methods_settings(studio):
    from tsvec_core import METHODS

    ui = studio.ui
    stein = (ui.kernel, ui.step, ui.variant_dd)
    method, numbers = ui.method_dd.value, {k: h.value for k, h in ui.plan_numbers().items()}
    try:
        for m, spec in METHODS.items():
            ui.method_dd.value = m
            assert all(h.visible == spec.stein for h in stein), m
            assert ui.n_particles.visible == spec.particles, m
            assert ui.init_noise.visible == spec.particles, m
            assert f"for {spec.label} —" in ui.preset_md.content, (m, ui.preset_md.content)
    finally:
        ui.method_dd.value = method
        for k, v in numbers.items():
            ui.plan_numbers()[k].value = v
    assert METHODS[method].stein and METHODS[method].particles  # the fixture plans with tsvec
    assert all(h.visible for h in (*stein, ui.n_particles, ui.init_noise))
