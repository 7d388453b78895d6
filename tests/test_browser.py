"""End-to-end test of the studio in a real browser (Debian chromium driven by playwright).

Opens the page, checks that the panel's tabs sit in one row, picks the built-in pot, paints by
clicking on the canvas at a pixel computed from the camera the server set (the brush sphere
shows on the Paint tab only), runs a small TSVEC plan and cancels it after live updates
arrived, starts a second one (only its own path is drawn, not the cancelled one's), replaces
it by a third that runs to the end, downloads the JSON trajectory and validates it with the
core's loader, checks the Plan tab's active-preset line, and saves a screenshot under
``artifacts/``.

Never skipped silently: chromium and playwright are test requirements (``.ci/run`` installs
them). With ``TSVEC_DOCS_SCREENSHOTS=1`` it also writes the screenshots of ``docs/app.md``
(``docs/img/studio_paint.png`` and ``docs/img/studio_plan.png``).
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from _chromium import CHROMIUM, launch

REPO = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO / "artifacts"
DOCS_SHOTS = os.environ.get("TSVEC_DOCS_SCREENSHOTS") == "1"

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def _wait(cond, timeout: float, what: str, poll: float = 0.1):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = cond()
        if v:
            return v
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    from app.studio.server import Studio, StudioOptions
    from tsvec_core._scene import SceneConfig
    from tsvec_core._sdf import SdfConfig

    data = tmp_path_factory.mktemp("studio-data")
    # Small everything so that preparation, compilation and plans take seconds (the docs
    # screenshots use a denser cloud and more particles).
    n_points, n_particles = (8000, 12) if DOCS_SHOTS else (2500, 6)
    s = Studio(
        StudioOptions(
            data_dir=data,
            port=0,
            scene_config=SceneConfig(n_points=n_points, n_eig=40, knn_k=16),
            sdf_config=SdfConfig(steps=300, width=64, depth=3, n_train_points=8000),
            initial_scene="",  # the browser picks the scene
            plan_defaults=dict(method="tsvec", n_particles=n_particles, iters=4000, steps=30),
            draw_hz=5.0,
        )
    )
    # The paper's update runs to the iteration cap ("robust" may converge and stop before the
    # test's Cancel); set before the scene loads, so that the JIT warm-up compiles this one.
    s.ui.variant_dd.value = "paper"
    yield s
    s.close()


def _launch(p, tmp):
    return launch(p, tmp, viewport={"width": 1280, "height": 800}, accept_downloads=True)


def _node_names(scene) -> set[str]:
    """Scene nodes the server sent (and not removed) to the browsers of this scene API
    (viser's registry; the browser's scene mirrors it)."""
    return set(scene._handle_from_node_name)


def _close_notifications(page) -> None:
    """Close the "Software WebGL rendering" note (headless chromium) before screenshots."""
    for b in page.locator(".mantine-Notification-closeButton").all():
        try:
            b.click(timeout=5_000)
        except Exception:
            pass


def _live_update_number(page) -> int:
    """The live panel's redraw counter as the browser shows it (-1 before the first one)."""
    txt = page.evaluate("() => document.body.innerText")
    m = re.findall(r"update #(\d+)", txt)
    return int(m[-1]) if m else -1


def test_studio_in_browser(studio):
    from playwright.sync_api import sync_playwright

    from app.studio.painting import CameraView
    from tsvec_core._trajectory_io import load_trajectory

    assert Path(CHROMIUM).exists(), f"chromium not found at {CHROMIUM} (.ci/run installs it)"
    pot = next((s for s in studio.scenes.sources if s.kind == "builtin" and "pot" in s.name), None)
    assert pot is not None, "static_meshes/ has no pot"
    ARTIFACTS.mkdir(exist_ok=True)
    t_start = time.monotonic()
    tmp = tempfile.mkdtemp(prefix="tsvec-chromium-")
    try:
        with sync_playwright() as p:
            ctx = _launch(p, tmp)
            page = ctx.new_page()
            page.goto(studio.url)
            page.get_by_role("button", name="Load scene").wait_for(timeout=60_000)

            # ---- the panel's tabs fit one row (a Robot tab on a second row was a bug) ------
            want = ["Scene", "Paint", "Plan", "Runs", "Robot"][: len(studio.tabs.labels)]
            tabs = page.get_by_role("tab")
            _wait(lambda: tabs.count() >= len(want), 30, "the tab strip")
            names = [
                (tabs.nth(i).get_attribute("title") or "").strip() for i in range(tabs.count())
            ]
            assert names[: len(want)] == want, names
            # All tabs' tops in one snapshot of the layout (measured one by one, the panel above
            # them could change height in between), waited for while the panel settles.
            tops_js = "n => [...document.querySelectorAll('[role=tab]')].slice(0, n)" + (
                ".map(e => e.getBoundingClientRect().top)"
            )
            tops: list = []

            def one_row():
                tops[:] = page.evaluate(tops_js, len(want))
                return len(tops) == len(want) and max(tops) - min(tops) < 2

            try:
                _wait(one_row, 10, "the tabs on one row")
            except AssertionError as e:
                raise AssertionError(f"{e}: tab tops {tops}") from None
            # The hidden tab reporter (app/studio/tabs.py) says which tab this browser shows.
            client = _wait(
                lambda: next(iter(studio.server.get_clients().values()), None), 10, "client"
            )
            _wait(lambda: studio.tabs.get(client.client_id) == "Scene", 30, "the tab report")
            assert not page.get_by_text("tsvec-active-tab").first.is_visible()

            # ---- pick the built-in pot --------------------------------------------------
            page.get_by_label("Scene", exact=True).first.click()
            page.get_by_role("option", name=pot.label, exact=True).click()
            page.get_by_role("button", name="Load scene").click()
            _wait(
                lambda: (
                    studio.session.prepared is not None
                    and studio.shown_generation == studio.session.prepared.generation
                ),
                120,
                "the pot's points",
            )
            assert studio.session.prepared.source.key == pot.key

            # ---- set a known camera and paint by clicking on the canvas ------------------
            pts = np.asarray(studio.session.prepared.scene.points)
            center = 0.5 * (pts.min(0) + pts.max(0))
            up = np.array([0.0, 1.0, 0.0])
            eye = center + np.array([0.0, 0.3, 1.3])

            def camera_is_set() -> bool:
                # The browser echoes camera changes asynchronously (and may still be echoing
                # the studio's own placement), so set the pose until the echo matches.
                client.camera.up_direction = tuple(up)
                client.camera.position = tuple(eye)
                client.camera.look_at = tuple(center)
                time.sleep(1.0)
                return bool(np.allclose(client.camera.position, eye, atol=1e-3))

            _wait(camera_is_set, 20, "the browser to take the camera pose", poll=0.0)
            # A point on the front of the pot's wall, a bit above the middle.
            target = np.array([center[0], center[1] + 0.1, pts[:, 2].max()])

            def camera_sees_target():
                # The orientation may arrive a moment after the position (loaded machine).
                c = CameraView.from_viser(client.camera)
                h = studio.session.picker.pick(*c.ray(tuple(c.project(target[None])[0][0])))
                ok = h is not None and np.linalg.norm(h.point - target) < 0.02
                return (c, h) if ok else None

            cam, hit = _wait(camera_sees_target, 10, "the camera to look at the pot's wall")
            np.testing.assert_allclose(cam.position, eye, atol=1e-3)
            uv = cam.project(hit.point[None])[0][0]
            box = page.locator("canvas").first.bounding_box()
            x, y = box["x"] + uv[0] * box["width"], box["y"] + uv[1] * box["height"]
            page.get_by_role("tab", name="Paint").click()
            _wait(lambda: studio.tabs.get(client.client_id) == "Paint", 30, "the Paint tab")
            studio.ui.radius.value = 0.12
            page.mouse.click(x, y)
            _wait(lambda: studio.session.editor.n_painted > 0, 10, "painted points after the click")
            painted = pts[np.asarray(studio.session.editor.roi) > 0.1]
            # The brush landed where the pixel says: every painted point is within the radius
            # of the predicted hit, up to 0.01 object units (~3 px: the click is rounded to
            # whole pixels and the browser's camera state to float32).
            d = np.linalg.norm(painted - hit.point, axis=1)
            assert d.max() <= 0.12 + 0.01 and len(painted) >= 20, (d.max(), len(painted))
            time.sleep(0.4)  # the viewer throttles clicks
            page.mouse.click(x + 40, y)  # a second dab next to it
            _wait(lambda: studio.session.editor.n_painted > len(painted), 10, "the second dab")
            # The brush sphere is in this browser's scene on the Paint tab; the ROI patch too.
            assert "/paint/cursor" in _node_names(client.scene)
            assert "/scene/roi" in _node_names(studio.server.scene)
            if DOCS_SHOTS:
                studio.ui.radius.value = studio.brush.default_radius()
                for k in range(1, 7):  # a band of dabs for the picture (clicks are throttled)
                    time.sleep(0.4)
                    page.mouse.click(x - 45 * k + 150, y + 6 * k - 20)
                time.sleep(1.5)
                _close_notifications(page)
                time.sleep(0.5)
                page.screenshot(path=str(REPO / "docs" / "img" / "studio_paint.png"))

            # ---- plan #1: watch live updates arrive, then cancel -------------------------
            _wait(studio.wait_scene_ready, 180, "the SDF")
            page.get_by_role("tab", name="Plan").click()
            # Another tab: the brush sphere leaves this browser's scene, clicks do not paint.
            _wait(lambda: "/paint/cursor" not in _node_names(client.scene), 30, "no cursor")
            assert studio.tabs.get(client.client_id) == "Plan"
            n_roi = studio.session.editor.n_painted
            time.sleep(0.4)  # the viewer throttles clicks
            page.mouse.click(x - 80, y)  # unpainted surface, but not the Paint tab
            time.sleep(1.5)
            assert studio.session.editor.n_painted == n_roi, "a click painted outside the Paint tab"
            page.get_by_role("button", name="Plan", exact=True).click()
            n0 = _wait(
                lambda: _live_update_number(page) >= 1 and _live_update_number(page),
                150,
                "the first streamed particle update in the page",
            )
            _wait(lambda: _live_update_number(page) >= n0 + 1, 30, "a second streamed update")
            assert studio.draw_count >= 2
            if DOCS_SHOTS:
                time.sleep(2.5)
                _close_notifications(page)
                page.screenshot(path=str(REPO / "docs" / "img" / "studio_plan.png"))
            plot = page.get_by_text("V against iteration", exact=True).locator("..")
            plot.scroll_into_view_if_needed()
            plot.screenshot(path=str(ARTIFACTS / "browser_vplot.png"))  # its top tick label
            page.get_by_role("button", name="Cancel", exact=True).click()
            _wait(lambda: len(studio.session.runs) >= 1, 60, "the cancelled run")
            first = studio.session.runs[0]
            assert first.cancelled and first.iterations < 4000, (first.status, first.iterations)
            # The cancelled run is shown as a result (its best path).
            _wait(lambda: "/result/best" in _node_names(studio.server.scene), 10, "its path")
            assert not {n for n in _node_names(studio.server.scene) if n.startswith("/plan/")}

            # ---- plan #2: only the new run's path is drawn (not the cancelled one's) -------
            shown = _live_update_number(page)
            page.get_by_role("button", name="Plan", exact=True).click()
            _wait(lambda: _live_update_number(page) > shown, 120, "plan #2's first update")
            nodes = _node_names(studio.server.scene)
            assert {"/plan/particles", "/plan/best"} <= nodes, nodes
            assert not {n for n in nodes if n.startswith("/result")}, nodes

            # ---- plan #3 replaces #2 (latest wins) and runs to the end ---------------------
            studio.ui.iters.value = 30
            page.get_by_role("button", name="Plan", exact=True).click()
            _wait(lambda: len(studio.session.runs) >= 3, 120, "the finished run")
            assert studio.session.runs[1].cancelled
            run = studio.session.runs[2]
            assert not run.cancelled and run.iterations == 30, (run.status, run.iterations)
            assert np.all(np.isfinite(run.best_poses))
            # Its result replaces the live drawing (_add_run lists the run, then redraws).
            _wait(lambda: "/result/best" in _node_names(studio.server.scene), 10, "its path")
            nodes = _node_names(studio.server.scene)
            assert not {n for n in nodes if n.startswith("/plan/")}, nodes

            # ---- download the JSON and validate it ---------------------------------------
            page.get_by_role("tab", name="Runs").click()
            with page.expect_download(timeout=30_000) as dl:
                page.get_by_role("button", name="Download trajectory", exact=True).click()
            out = ARTIFACTS / "browser_trajectory.json"
            dl.value.save_as(str(out))
            traj = load_trajectory(out)
            T = traj.Ts_mesh_waypoint
            assert T.shape == (30, 7) and np.all(np.isfinite(T))
            assert traj.method == "tsvec"
            # Mesh frame, metres: the pot is 0.22 m wide, so positions lie within ~0.2 m of it.
            sc = studio.session.prepared.scene
            expect = sc.to_mesh(np.asarray(run.best_poses)[:, 4:])
            np.testing.assert_allclose(T[:, 4:], expect, atol=1e-5)
            page.screenshot(path=str(ARTIFACTS / "browser_studio.png"))

            # ---- the Plan tab names the active preset --------------------------------------
            page.get_by_role("tab", name="Plan").click()
            body = lambda: page.evaluate("() => document.body.innerText")  # noqa: E731
            assert "Preset: custom" in body()  # the test's small settings are no preset
            page.get_by_role("button", name="Fast (CPU)", exact=True).click()
            _wait(lambda: "Preset: Fast (CPU) for TSVEC" in body(), 20, "the preset line")
            particles = page.get_by_label("Particles", exact=True)
            particles.fill(str(int(studio.ui.n_particles.value) + 1))
            particles.press("Tab")
            _wait(lambda: "Particles edited" in body(), 20, "the preset line after an edit")
            assert "Preset: custom (Fast (CPU) with Particles edited)" in body()
            ctx.close()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"browser test took {time.monotonic() - t_start:.1f} s")
