"""A user's default plan in the real studio, in a real browser, timed and looked at.

Starts the studio with its defaults (the built-in pot, default preparation), opens it in
headless Debian chromium, paints a band of brush dabs on the pot's side, presses "Fast (CPU)"
and "Plan" on the Plan tab, waits for the run to finish, and prints: the painted points, the
seconds from Plan to the result, iterations and status, the returned V against the lowest V the
panel showed, ROI coverage, distance from the surface and misalignment; then it solves the
Robot tab's IK, replays it and prints its report. Screenshots go to ``--shots`` (painting,
result, robot).

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_studio_browser.py --shots artifacts/user

Needs chromium and playwright (``scripts/install.sh --ci --with-browser``). Numbers in
docs/benchmark.md ("The studio's default plan on the pot").
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def _wait(cond, timeout: float, what: str, poll: float = 0.1):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = cond()
        if v:
            return v
        time.sleep(poll)
    raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shots", default="artifacts/user", help="screenshot folder")
    ap.add_argument("--dabs", type=int, default=8, help="brush dabs in the painted band")
    a = ap.parse_args()
    from tsvec_core import use_cpu_devices

    use_cpu_devices(spare=1)  # as `tsvec serve` does (one core left to the browser)
    import numpy as np
    from playwright.sync_api import sync_playwright

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from _chromium import launch  # the tests' one way to start Debian's chromium

    from app import defaults
    from app.studio.painting import CameraView
    from app.studio.server import Studio, StudioOptions

    defaults.enable_jax_cache()  # as `tsvec serve` does
    defaults.enable_executable_cache()
    defaults.enable_native_cache()  # the C++ kernels: built here on a cold start

    shots = Path(a.shots)
    shots.mkdir(parents=True, exist_ok=True)
    data = Path(tempfile.mkdtemp(prefix="tsvec-user-"))
    studio = Studio(StudioOptions(data_dir=data, port=0))
    tmp = tempfile.mkdtemp(prefix="tsvec-chromium-")
    try:
        t0 = time.monotonic()
        _wait(studio.wait_scene_ready, 900, "the default scene")
        print(f"scene ready after {time.monotonic() - t0:.1f} s (load {os.getloadavg()[0]:.1f})")
        with sync_playwright() as p:
            ctx = launch(p, tmp, viewport={"width": 1280, "height": 800})
            page = ctx.new_page()
            page.goto(studio.url)
            page.get_by_role("button", name="Load scene").wait_for(timeout=60_000)
            client = _wait(lambda: next(iter(studio.server.get_clients().values()), None), 30,
                           "the browser")  # fmt: skip
            pts = np.asarray(studio.session.prepared.scene.points)
            center = 0.5 * (pts.min(0) + pts.max(0))
            eye = center + np.array([0.0, 0.3, 1.3])

            def camera_is_set() -> bool:
                client.camera.up_direction = (0.0, 1.0, 0.0)
                client.camera.position = tuple(eye)
                client.camera.look_at = tuple(center)
                time.sleep(1.0)
                return bool(np.allclose(client.camera.position, eye, atol=1e-3))

            _wait(camera_is_set, 30, "the camera", poll=0.0)
            target = np.array([center[0], center[1] + 0.1, pts[:, 2].max()])
            cam = CameraView.from_viser(client.camera)
            box = page.locator("canvas").first.bounding_box()
            page.get_by_role("tab", name="Paint").click()
            time.sleep(1.0)
            for k in range(a.dabs):  # a band across the pot's front
                p3 = target + np.array([-0.18 + 0.36 * k / max(a.dabs - 1, 1), 0.0, 0.0])
                uv = cam.project(p3[None])[0][0]
                page.mouse.click(box["x"] + uv[0] * box["width"], box["y"] + uv[1] * box["height"])
                time.sleep(0.5)  # the viewer throttles clicks
            time.sleep(2.0)  # the last dabs' callbacks
            n_roi = int(studio.session.editor.n_painted)
            page.screenshot(path=str(shots / "paint.png"))
            print(f"painted {n_roi} points with {a.dabs} dabs of the default brush")
            page.get_by_role("tab", name="Plan").click()
            page.get_by_role("button", name="Fast (CPU)", exact=True).click()
            time.sleep(1.0)
            n_runs = len(studio.session.runs)
            shown: list[float] = []
            t_plan = time.monotonic()
            page.get_by_role("button", name="Plan", exact=True).click()
            t_first = None  # the first live snapshot (particles and best V) in the browser
            while len(studio.session.runs) == n_runs and time.monotonic() - t_plan < 900:
                txt = page.evaluate("() => document.body.innerText")
                shown += [float(v) for v in re.findall(r"best V = ([0-9.eE+-]+)", txt)]
                if shown and t_first is None:
                    t_first = time.monotonic() - t_plan
                time.sleep(0.2)
            wall = time.monotonic() - t_plan
            if t_first is not None:
                print(f"first particles shown {t_first:.1f} s after Plan")
            run = studio.session.runs[-1]
            page.screenshot(path=str(shots / "result.png"))
            m = run.metrics
            size = float(studio.session.prepared.scene.scale)
            req = run.request
            print(
                f"plan: {req.method} {req.config.n_particles} particles, T = {req.steps}, "
                f"{run.iterations} iterations, {run.status}, {wall:.1f} s from Plan to the "
                f"result (plan() {run.seconds:.1f} s)"
            )
            low = min(shown) if shown else float("nan")
            print(f"V returned {m['V']:.5g}; lowest V shown {low:.5g}")
            dist = (100 * m["sdf_abs_mean"] / size, 100 * m["sdf_abs_max"] / size)
            print(
                f"ROI covered {100 * m['roi_covered_fraction']:.0f} %, time over ROI "
                f"{100 * m['time_over_roi_fraction']:.0f} %, distance to surface mean "
                f"{dist[0]:.3f} % / max {dist[1]:.3f} % of the object size, misalignment "
                f"mean {m['align_deg_mean']:.1f} deg"
            )
            if studio._robot_tab is not None:  # replay it on the Panda, as the user would
                page.get_by_role("tab", name="Robot").click()
                t_ik = time.monotonic()
                page.get_by_role("button", name="Solve IK", exact=True).click()
                play = page.get_by_role("button", name="Play", exact=True)
                _wait(lambda: play.is_enabled(), 600, "the IK solution (Play enabled)", poll=0.5)
                print(f"robot: IK solved in {time.monotonic() - t_ik:.1f} s")
                play.click()
                time.sleep(4.0)
                page.screenshot(path=str(shots / "robot.png"))
                report = studio._robot_tab.ui.errors_md.content
                print("robot report:", " ".join(report.split())[:600])
            ctx.close()
    finally:
        studio.close()
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.rmtree(data, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
