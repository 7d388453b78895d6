"""What the studio's drawing thread does: scene nodes, panels and persistence, from the session.

:class:`Views` is the handler of the studio's :class:`~app.studio.pump.Pump`: GUI callbacks and
the worker store in the :class:`~app.studio.session.Session` and signal (a *mark* names a stale
view, an *item* is an event to handle in order); here, on that one thread, the scene nodes are
drawn (app/studio/render.py), the panels written (app/studio/draw.py) and finished runs saved
(app/studio/results.py). Nothing else draws the studio's scene nodes, so no node is replaced
while another thread still configures it.
"""

from __future__ import annotations

import json
import logging
import time
import traceback
from typing import Any

import numpy as np

from tsvec_core import PlanResult

from . import draw, render
from .catalog import UNITS
from .jobs import RunRecord
from .results import ResultStore, run_files, write_atomic
from .session import Session
from .tabs import ActiveTabs
from .ui import StudioUI
from .worker import Worker, describe_exception

log = logging.getLogger("tsvec.studio")


class Views:
    """The drawing thread's state and handlers (one instance per studio; see module doc).

    Args:
        studio: the :class:`~app.studio.server.Studio` (its server, ui, session, worker,
            results, options; :meth:`Studio.notify`, :meth:`Studio.maybe_warm_up`, the
            run-selected and up-axis callbacks).
    """

    def __init__(self, studio: Any) -> None:
        self.studio = studio
        self.server = studio.server
        self.ui: StudioUI = studio.ui
        self.session: Session = studio.session
        self.worker: Worker = studio.worker
        self.results: ResultStore | None = studio.results
        self.tabs: ActiveTabs = studio.tabs
        self.options = studio.options
        self.draw_count = 0  # live particle redraws sent to the browsers (tests read it)
        self.shown_generation = 0  # generation of the scene whose geometry is on screen
        self._patch: tuple[int, draw.RoiPatch | None] = (0, None)  # per scene generation
        self._drawn_seq = 0
        self._drawn_live: Any = None  # the snapshot on screen (status line and panel agree)
        self._last_status = 0.0
        self._last_beat = 0.0

    # ================================================================== dispatch ==============
    def handle(self, marks: set[str], items: list[Any]) -> None:
        """One pass: the items in order (each may mark more views), then the marked views.
        A step that fails is logged and skipped; the others still run."""
        marks = set(marks)
        for item in items:
            kind, *args = item
            _guarded(f"item {kind}", getattr(self, f"_on_{kind}"), marks, *args)
        points = "results" not in marks and bool(marks & {"geometry", "roi"})
        steps = (
            ("up", self._apply_up),
            ("plan_state", self._cancel_state),
            ("clear_plan", lambda: render.clear_plan(self.server.scene)),
            ("geometry", self._draw_mesh),
            ("roi", self._roi_md),
            ("cursor", self._draw_cursor),
            ("results", self._draw_results),  # draws the points too
            ("points", self._draw_points),
            ("scene_md", self._scene_md),
            ("live", lambda: self.redraw_live(force=True)),
            ("status", self._status),
        )
        for name, step in steps:
            if name in marks or (name == "points" and points):
                _guarded(name, step)

    def tick(self) -> None:
        """Periodic: the newest live snapshot, the heartbeat, stalled uploads, the status."""
        self.redraw_live()
        now = time.monotonic()
        hb = float(self.options.heartbeat_s)
        if hb > 0 and now - self._last_beat >= hb:
            self._last_beat = now
            write_atomic(self.studio.data_dir / "status.json",
                         json.dumps(self.studio.health()).encode())  # fmt: skip
        self.studio.drop_stalled_uploads()
        if self.worker.current() is not None and now - self._last_status > 1.0:
            self._status()

    def _scene_md(self) -> None:
        self.ui.scene_md.content = draw.scene_markdown(self.session.prepared)

    # ================================================================== items =================
    def _on_text(self, marks: set[str], handle: Any, text: str) -> None:
        handle.content = text

    def _on_scene(self, marks: set[str], generation: int) -> None:
        """A new scene became current: its widgets, geometry, panels and cameras."""
        p = self.session.current(generation)
        if p is None:
            return
        sc = p.scene
        units = str(getattr(sc, "units", "unitless"))
        self.ui.units_dd.value = units if units in UNITS else "unitless"
        self.ui.size_num.value = float(sc.scale)
        self.studio.brush.fit_radius_slider()
        picker = self.session.picker
        if picker is not None:  # dots about as wide as the point spacing (viser's point_size
            # is about a dot's radius)
            self.ui.point_size.value = float(np.clip(round(0.45 * picker.spacing, 3), 0.001, 0.03))
        self.ui.source_dd.value = p.source.label
        scene = self.server.scene
        render.clear_plan(scene)
        render.clear_result(scene)
        with self.session.lock:
            self.session.cursor = None
        for c in list(self.server.get_clients().values()):
            render.cursor(c.scene, None)
        for c in self.server.get_clients().values():
            self.studio.place_camera(c)
        marks.update(("geometry", "scene_md", "roi", "results"))
        self.shown_generation = p.generation

    def _on_scene_ready(self, marks: set[str], generation: int) -> None:
        """The scene of ``generation`` has its SDF: its panel, the ready flag, the warm-up."""
        if self.session.current(generation) is None:
            return
        self.ui.scene_md.content = draw.scene_markdown(self.session.prepared)
        self.session.scene_ready.set()
        self.studio.planner.maybe_warm_up()

    def _on_run(self, marks: set[str], run: RunRecord, select: bool) -> None:
        """A finished run: save it, cap the list, show it (select it unless told not to)."""
        if isinstance(run.result, PlanResult):
            self._persist(run)
        self.session.cap_runs(
            max(1, int(self.options.max_runs)), float(self.options.max_runs_mb) * 1e6
        )
        with self.session.lock:
            live = self.session.live
        if live is not None and live.job_id != run.job_id:
            # A newer plan already streams (this run was cancelled by it, and its event came
            # after the new plan's first drawing): list this run, but do not draw it over the
            # live plan, whose own result replaces the drawing when it ends.
            self._run_list(select_run=None)
            return
        render.clear_plan(self.server.scene)
        if not run.cancelled:
            self.ui.plan_progress.value = 100.0
        self.ui.live_md.content = draw.finished_markdown(run)
        self._run_list(select_run=run if select else None)

    def _on_selected(self, marks: set[str], run: RunRecord | None, changed: bool) -> None:
        self.ui.download_btn.disabled = run is None
        marks.add("results")
        if changed:
            for cb in list(self.studio.run_selected_callbacks):
                try:
                    cb(run)
                except Exception:
                    log.exception("run-selected callback failed")

    def _on_runs_restored(self, marks: set[str]) -> None:
        runs = self.session.run_list()
        if runs:
            self._run_list(select_run=runs[-1])

    def _on_connect(self, marks: set[str], client: Any) -> None:
        if client.client_id not in self.server.get_clients():
            return  # it left before this pass
        try:
            self.studio.place_camera(client)
        except Exception:
            log.exception("placing the camera of a new client")

    def _on_tab(self, marks: set[str], client: Any, label: str) -> None:
        """A browser selected another tab: the brush shows on the Paint tab only."""
        cursor = self.session.cursor
        if label == "Paint" and cursor is not None:
            render.cursor(client.scene, cursor[0], cursor[1])
        else:
            render.cursor(client.scene, None)

    def _on_notify(self, marks: set[str], title: str, body: str) -> None:
        self.studio.notify(title, body, error=True)

    def _on_status(self, marks: set[str], finished: int | None) -> None:
        self._status(finished)

    # ================================================================== runs ==================
    def _run_list(self, select_run: RunRecord | None) -> None:
        runs = self.session.run_list()
        self.ui.run_dd.options = [r.label for r in runs]
        if select_run is not None:
            self.ui.run_dd.value = select_run.label  # fires on_update -> select
            self.studio.planner.select_run(select_run)
        elif self.session.selected is not None:
            self.ui.run_dd.value = self.session.selected.label
        self.ui.compare_md.content = draw.compare_table(runs[-8:], self.session.units_of)

    def _persist(self, run: RunRecord) -> None:
        """Write a finished run to ``results/`` (a failure is logged and shown; the run stays
        in the session)."""
        prepared = self.session.current(run.generation)
        if prepared is None or self.results is None:
            return
        try:
            files, manifest = run_files(run, prepared.scene, prepared.source)
            rid = self.results.new_id(run.scene_name, run.request.method)
            self.results.save_run(rid, files, manifest)
            self.session.set_result_id(run.run_id, rid)
            log.info("result saved", extra={"event": "result_saved", "result_id": rid,
                                            "run": run.run_id})  # fmt: skip
        except Exception as e:
            log.error("saving run %d failed:\n%s", run.run_id, traceback.format_exc())
            why = e.strerror if isinstance(e, OSError) and e.strerror else describe_exception(e)
            self.studio.notify(
                "Results",
                f"could not save run #{run.run_id}: {why} (the results folder; the server "
                "log has the details). The run stays in this session.",
                error=True,
            )

    # ================================================================== drawing ===============
    def _apply_up(self) -> None:
        up = str(self.ui.up_dd.value)
        self.server.scene.set_up_direction(up)
        for c in self.server.get_clients().values():
            self.studio.place_camera(c)
        for cb in list(self.studio.up_axis_callbacks):
            try:
                cb(up)
            except Exception:
                log.exception("up-axis callback failed")

    def redraw_live(self, force: bool = False) -> None:
        """The newest plan snapshot, if it is not on screen yet (``force``: anyway)."""
        s = self.session
        with s.lock:
            live, seq = s.live, s.live_seq
            if live is None or (seq == self._drawn_seq and not force):
                return
            self._drawn_seq = seq
        new_job = self._drawn_live is None or self._drawn_live.job_id != live.job_id
        self._drawn_live = live
        snap = live.snapshot
        poses = self._lifted(np.asarray(snap.poses))
        # The best iterate so far (what the run returns), not the best particle's current one.
        best = poses[snap.best] if snap.best_poses is None else self._lifted(snap.best_poses)
        with self.server.atomic():
            if new_job:
                # A new plan is drawing: the previous run's path (e.g. a cancelled one, drawn
                # in the same orange) must not stay over it; it comes back when selected.
                render.clear_result(self.server.scene)
            particles = poses[..., 4:] if self.ui.show_particles.value else None
            render.live_plan(self.server.scene, particles, best[:, 4:])
        self.draw_count += 1
        self.ui.plan_progress.value = float(
            np.clip(100 * snap.iteration / max(1, snap.total), 0, 100)
        )
        self.ui.live_md.content = draw.live_markdown(live, self.draw_count)
        curve = draw.v_curve(live.V_history)
        if curve is not None:
            self.ui.vplot.data = curve
        self._status()  # the status line's V from this same snapshot

    def _lifted(self, poses: np.ndarray) -> np.ndarray:
        """Poses (..., 7) with positions lifted 1.5 point spacings off the surface (display)."""
        picker = self.session.picker
        out = np.array(poses, dtype=np.float64)
        if picker is not None:
            out[..., 4:] = picker.lift(out[..., 4:], 1.5 * picker.spacing)
        return out

    def _draw_mesh(self) -> None:
        p = self.session.prepared
        if p is None:
            return
        mesh = getattr(p.scene, "mesh", None)
        if mesh is not None and self.ui.show_mesh.value:
            render.mesh(self.server.scene, mesh.vertices, mesh.faces)
        else:
            render.mesh(self.server.scene, None, None)

    def _heat(self, p: Any) -> Any:
        """The selected run when the points show its coverage (not the ROI), else None."""
        run = self.session.selected
        same = run is not None and p is not None and run.generation == p.generation
        return run if same and self.ui.color_dd.value != "ROI" else None

    def _draw_points(self) -> None:
        """The cloud (ROI or coverage colors) and the painted region."""
        s = self.session
        with s.lock:
            p, editor, picker = s.prepared, s.editor, s.picker
        if p is None:
            return
        scene = self.server.scene
        run = self._heat(p)
        roi = None if run is not None or editor is None else editor.roi  # no patch on a heat map
        patch = self._roi_patch(p, picker) if self.ui.show_mesh.value else None
        render.roi_region(scene, roi, picker, patch)
        if run is not None:
            mode = "difference" if "target" in self.ui.color_dd.value else "coverage"
            colors = draw.coverage_colors(run.coverage, run.target_density, mode)
        else:
            colors = draw.roi_colors(editor.roi if editor is not None else np.zeros(0))
        show = self.ui.show_points.value
        render.cloud(scene, p.scene.points if show else None, p.scene.normals, colors,
                     float(self.ui.point_size.value),
                     picker.surface_spacing if picker is not None else 0.0)  # fmt: skip

    def _roi_patch(self, p: Any, picker: Any) -> draw.RoiPatch | None:
        """The ROI patch of the current scene, built once per scene (None without a mesh)."""
        if self._patch[0] != p.generation:
            patch = None
            if picker is not None and picker.mesh is not None:
                try:
                    patch = draw.RoiPatch(picker.mesh, picker.points, picker.surface_spacing)
                except Exception:  # drawing aid only: the painted points still show the ROI
                    log.exception("ROI patch of %s", p.scene.name)
            self._patch = (p.generation, patch)
        return self._patch[1]

    def _roi_md(self) -> None:
        editor = self.session.editor
        text = "" if editor is None else draw.roi_markdown(editor.n_painted, len(editor.roi))
        if self.ui.roi_md.content != text:
            self.ui.roi_md.content = text

    def _draw_cursor(self, clients: list | None = None) -> None:
        """The brush sphere at the last painted spot, in the browsers that show the Paint tab
        (per-browser nodes: another browser on another tab does not see it)."""
        cursor = self.session.cursor
        if cursor is None:
            return
        for c in clients if clients is not None else list(self.server.get_clients().values()):
            if self.tabs.shows(c.client_id, "Paint"):
                render.cursor(c.scene, cursor[0], cursor[1])

    def _draw_results(self) -> None:
        s = self.session
        with s.lock:
            run, p = s.selected, s.prepared
        runs = s.run_list()
        scene = self.server.scene
        render.clear_result(scene)
        self._draw_points()
        if run is None or p is None:
            self.ui.metrics_md.content = draw.run_markdown(None, "", None, False)
            return
        same_scene = run.generation == p.generation
        self.ui.metrics_md.content = draw.run_markdown(
            run, s.units_of(run), s.meta(run.run_id).result_id, same_scene
        )
        if not same_scene:
            return
        overlay = []
        if self.ui.overlay.value:
            overlay = [(r.run_id, self._lifted(np.asarray(r.best_poses))[:, 4:])
                       for r in runs if r.generation == p.generation]  # fmt: skip
        render.run_result(
            scene,
            self._lifted(np.asarray(run.best_poses)),
            overlay=overlay,
            show_best=bool(self.ui.show_best.value),
            show_frames=bool(self.ui.show_frames.value),
        )

    def _cancel_state(self) -> None:
        """Cancel is enabled while a plan runs or waits: asked of the worker each time (not a
        flag that two threads write), less the plan whose end was just reported (the worker
        still lists it as running while it reports)."""
        busy = self.worker.busy("plan", exclude=self.session.plan_ended)
        if self.ui.cancel_btn.disabled == busy:
            self.ui.cancel_btn.disabled = not busy

    def _status(self, finished: int | None = None) -> None:
        """The status line and the job progress bar (``finished``: that job just ended)."""
        s = self.session
        p = s.prepared
        jobs, seen = s.job_reports()
        cur = self.worker.current()
        if cur is not None and cur[0] == finished:
            cur = None  # the event that triggered this update ended that job
        busy = None
        if cur is not None:
            ev = jobs.get(cur[1])
            ev = ev if ev is not None and ev.job_id == cur[0] else None
            now = time.monotonic()
            elapsed = 0.0 if ev is None else ev.elapsed + now - seen.get(cur[1], now)
            busy, frac = draw.busy_line(cur, ev, elapsed, self._drawn_live)
            self.ui.job_progress.visible = True
            self.ui.job_progress.animated = frac is None
            pct = 100.0 if frac is None else float(np.clip(100 * frac, 0, 100))
            self.ui.job_progress.value = pct
        else:
            self.ui.job_progress.visible = False
        self._last_status = time.monotonic()
        self._cancel_state()
        self.ui.status.content = draw.status_markdown(
            None if p is None else str(p.scene.name),
            p is not None and p.sdf is not None,
            s.warm_seconds,
            busy,
        )


def _guarded(what: str, fn: Any, *args: Any) -> None:
    """``fn(*args)``; an exception is logged (the drawing thread goes on)."""
    try:
        fn(*args)
    except Exception:
        log.exception("drawing: %s failed (continuing)", what)
