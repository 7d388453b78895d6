"""End-to-end test of the studio in a real browser (Debian chromium driven by playwright).

Opens the page, picks the built-in pot, paints by clicking on the canvas at a pixel computed
from the camera the server set, runs a small TSVEC plan and cancels it after live updates
arrived, runs a second one to the end, downloads the JSON trajectory and validates it with the
core's loader, and saves a screenshot under ``artifacts/``.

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

REPO = Path(__file__).resolve().parents[1]
CHROMIUM = os.environ.get("TSVEC_CHROMIUM", "/usr/bin/chromium")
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
    yield s
    s.close()


def _launch(p, tmp):
    args = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
    ]
    # playwright takes the profile folder as an argument (it refuses --user-data-dir in args).
    return p.chromium.launch_persistent_context(
        tmp,
        executable_path=CHROMIUM,
        headless=True,
        args=args,
        viewport={"width": 1280, "height": 800},
        accept_downloads=True,
    )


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
    pot = next((s for s in studio.sources if s.kind == "builtin" and "pot" in s.name), None)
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

            # ---- pick the built-in pot --------------------------------------------------
            page.get_by_label("Scene", exact=True).first.click()
            page.get_by_role("option", name=pot.label, exact=True).click()
            page.get_by_role("button", name="Load scene").click()
            _wait(
                lambda: (
                    studio.prepared is not None
                    and studio.shown_generation == studio.prepared.generation
                ),
                120,
                "the pot's points",
            )
            assert studio.prepared.source.key == pot.key

            # ---- set a known camera and paint by clicking on the canvas ------------------
            client = _wait(
                lambda: next(iter(studio.server.get_clients().values()), None), 10, "client"
            )
            pts = np.asarray(studio.prepared.scene.points)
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
            cam = CameraView.from_viser(client.camera)
            np.testing.assert_allclose(cam.position, eye, atol=1e-3)
            # A point on the front of the pot's wall, a bit above the middle.
            target = np.array([center[0], center[1] + 0.1, pts[:, 2].max()])
            hit = studio.picker.pick(*cam.ray(tuple(cam.project(target[None])[0][0])))
            assert hit is not None and np.linalg.norm(hit.point - target) < 0.02
            uv = cam.project(hit.point[None])[0][0]
            box = page.locator("canvas").first.bounding_box()
            x, y = box["x"] + uv[0] * box["width"], box["y"] + uv[1] * box["height"]
            page.get_by_role("tab", name="Paint").click()
            studio._radius.value = 0.12
            page.mouse.click(x, y)
            _wait(lambda: studio.editor.n_painted > 0, 10, "painted points after the click")
            painted = pts[np.asarray(studio.editor.roi) > 0.1]
            # The brush landed where the pixel says: every painted point is within the radius
            # of the predicted hit, up to 0.01 object units (~3 px: the click is rounded to
            # whole pixels and the browser's camera state to float32).
            d = np.linalg.norm(painted - hit.point, axis=1)
            assert d.max() <= 0.12 + 0.01 and len(painted) >= 20, (d.max(), len(painted))
            time.sleep(0.4)  # the viewer throttles clicks
            page.mouse.click(x + 40, y)  # a second dab next to it
            _wait(lambda: studio.editor.n_painted > len(painted), 10, "the second dab")
            if DOCS_SHOTS:
                for k in range(1, 9):  # a band of dabs for the picture (clicks are throttled)
                    time.sleep(0.4)
                    page.mouse.click(x - 45 * k + 150, y + 6 * k - 20)
                time.sleep(1.5)
                page.screenshot(path=str(REPO / "docs" / "img" / "studio_paint.png"))

            # ---- plan #1: watch live updates arrive, then cancel -------------------------
            _wait(studio.wait_scene_ready, 180, "the SDF")
            page.get_by_role("tab", name="Plan").click()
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
                page.screenshot(path=str(REPO / "docs" / "img" / "studio_plan.png"))
            page.get_by_role("button", name="Cancel", exact=True).click()
            _wait(lambda: len(studio.runs) >= 1, 60, "the cancelled run")
            assert studio.runs[0].cancelled and studio.runs[0].iterations < 4000

            # ---- plan #2: a short run to the end ------------------------------------------
            studio._iters.value = 30
            page.get_by_role("button", name="Plan", exact=True).click()
            _wait(lambda: len(studio.runs) >= 2, 120, "the finished run")
            run = studio.runs[1]
            assert not run.cancelled and run.iterations == 30, (run.status, run.iterations)
            assert np.all(np.isfinite(run.best_poses))

            # ---- download the JSON and validate it ---------------------------------------
            page.get_by_role("tab", name="Results").click()
            with page.expect_download(timeout=30_000) as dl:
                page.get_by_role("button", name="Download trajectory", exact=True).click()
            out = ARTIFACTS / "browser_trajectory.json"
            dl.value.save_as(str(out))
            traj = load_trajectory(out)
            assert traj.poses.shape == (30, 7) and np.all(np.isfinite(traj.poses))
            assert traj.method == "tsvec"
            # Mesh frame, metres: the pot is 0.22 m wide, so positions lie within ~0.2 m of it.
            sc = studio.prepared.scene
            expect = np.asarray(run.best_poses)[:, 4:] * float(sc.scale) + np.asarray(sc.offset)
            np.testing.assert_allclose(traj.poses[:, :3], expect, atol=1e-5)
            page.screenshot(path=str(ARTIFACTS / "browser_studio.png"))
            ctx.close()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"browser test took {time.monotonic() - t_start:.1f} s")
