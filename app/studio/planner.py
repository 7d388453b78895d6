"""The Plan and Runs tabs' actions: plans submitted, runs selected, exported and restored.

GUI callbacks land here (viser's pool): they read the Plan tab into a :class:`PlanRequest`,
check it (the studio's caps and the core's own check, app/studio/jobs.py) and submit it to
the worker; selecting a run stores it in the session and signals the drawing thread.
Trajectories of a run are served from memory, or from ``results/`` for a run restored there.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from tsvec_core import TsvecInputError

from .catalog import safe_upload_name
from .jobs import PlanRequest, RunRecord, run_plan, validate_request, warm_up
from .pump import Pump
from .results import ResultStore, restore_run
from .session import RunMeta, Session
from .ui import TRAJECTORY_FORMATS, StudioUI, read_plan
from .worker import Worker, describe_exception

log = logging.getLogger("tsvec.studio")


class Planner:
    """Plans and runs (see module doc).

    Args:
        ui, session, pump, worker: the studio's widgets, state, drawing thread and JAX thread.
        results: the results folder (None: runs are not saved).
        notify: the studio's ``notify(title, body, *, error, client)``.
        options: the studio's options (``warmup``, ``max_runs``).
    """

    def __init__(
        self,
        ui: StudioUI,
        session: Session,
        pump: Pump,
        worker: Worker,
        results: ResultStore | None,
        notify: Callable[..., None],
        options: Any,
    ) -> None:
        self._ui, self._session, self._pump, self._worker = ui, session, pump, worker
        self._results, self._notify, self._options = results, notify, options

    def wire(self, guard: Callable[[str], Callable]) -> None:
        """Attach the Plan and Runs tabs' callbacks."""
        g, ui = guard, self._ui
        ui.plan_btn.on_click(g("Plan")(lambda e: self.submit_plan(self.plan_request())))
        ui.cancel_btn.on_click(g("Cancel")(self.on_cancel))
        ui.run_dd.on_update(g("Run")(lambda e: self.select_label(ui.run_dd.value)))
        ui.download_btn.on_click(g("Download trajectory")(self.on_download))

    def plan_request(self) -> PlanRequest:
        """The Plan tab's values and the current ROI as an immutable request."""
        with self._session.lock:
            editor, gen = self._session.editor, self._session.generation
        if editor is None:
            raise TsvecInputError("no scene loaded yet")
        config, weights, steps = read_plan(self._ui)
        return PlanRequest(generation=gen, roi=editor.roi, config=config, weights=weights,
                           steps=steps, sdf_eval=str(self._ui.sdf_eval_dd.value))  # fmt: skip

    def submit_plan(self, req: PlanRequest) -> int:
        """Queue a plan (latest wins: a running plan is cancelled at its next chunk)."""
        p = self._session.current(req.generation)
        if p is None:
            raise TsvecInputError("the scene is still loading: wait until its points appear")
        validate_request(req, len(p.scene.points))
        run_id = 0  # provisional: the session numbers runs in finishing order

        def job(ctx):
            prepared = self._session.current(req.generation)
            if prepared is None:
                raise TsvecInputError("the scene changed after Plan was pressed: press Plan again")
            return run_plan(ctx, prepared, req, run_id=run_id, publish=self._session.publish_live)

        if self._worker.busy("plan"):
            # The session is shared: a Plan from any browser replaces the one running.
            self._notify(
                "Plan",
                "A newer Plan request replaces the running plan (latest wins); what it reached "
                "is kept as a (cancelled) run.",
            )
        queued = self._worker.busy("scene")
        jid = self._worker.submit("plan", f"Plan ({req.method})", job, preempts=("warmup",))
        self._pump.mark("plan_state")  # the Cancel button
        if queued:
            self._pump.post(("text", self._ui.live_md,
                            "_Queued: starts when the scene's SDF is ready._"))  # fmt: skip
        return jid

    def on_cancel(self, event) -> None:
        if not self._worker.cancel("plan"):
            self._notify("Cancel", "No plan is running.", client=event.client)

    def maybe_warm_up(self) -> None:
        """Compile the planner for the Plan tab's shapes in the background (once per shapes)."""
        p = self._session.prepared
        if p is None or p.sdf is None or not self._options.warmup:
            return
        try:
            req = dataclasses.replace(self.plan_request(), generation=p.generation)
        except Exception:
            return
        cfg = req.config
        key = (len(p.scene.points), np.asarray(p.scene.evecs).shape[1], cfg.method,
               cfg.n_particles, req.steps, req.sdf_eval)  # fmt: skip
        if self._session.warm_key == key:
            return

        def job(ctx):
            prepared = self._session.current(req.generation)
            if prepared is None:
                return None
            return key, warm_up(ctx, prepared, req)

        title = f"Warming up the JIT ({cfg.method}, {cfg.n_particles} particles, T={req.steps})"
        self._worker.submit("warmup", title, job)

    # ---- runs -------------------------------------------------------------------------
    def select_label(self, label: str) -> None:
        run = self._session.run_by_label(label)
        if run is not None:
            self.select_run(run)

    def select_run(self, run: RunRecord | None) -> None:
        """Select a run (None: none); the Runs tab and the scene follow."""
        changed = self._session.select(run)
        self._pump.post(("selected", run, changed))

    def trajectory_file(self, run: RunRecord, fmt: str) -> tuple[str, bytes]:
        """``(file name, bytes)`` of a run's trajectory in ``json`` | ``csv`` | ``npz``."""
        from tsvec_core import load_trajectory, make_trajectory, trajectory_bytes

        if fmt not in TRAJECTORY_FORMATS:
            raise TsvecInputError(f"format '{fmt}' is not one of {', '.join(TRAJECTORY_FORMATS)}")
        if run.stored:  # restored from the results folder
            if self._results is None:
                raise TsvecInputError("this run has no stored trajectory")
            rid = run.result.result_id
            traj = load_trajectory(self._results.file_path(rid, "trajectory.json"))
            if fmt == "csv":
                traj = dataclasses.replace(traj, particles=None)
            data = trajectory_bytes(traj, fmt)
            return f"{run.scene_name}_{rid}_{run.request.method}.{fmt}".replace("/", "_"), data
        p = self._session.current(run.generation)
        if p is None:
            raise TsvecInputError(
                "this run belongs to another scene: reload that scene to download it"
            )
        scene = p.scene.with_roi(run.request.roi)
        traj = make_trajectory(run.result, scene, include_particles=fmt != "csv")
        data = trajectory_bytes(traj, fmt)
        return f"{scene.name}_run{run.run_id}_{run.request.method}.{fmt}", data

    def on_download(self, event) -> None:
        run = self._session.selected
        if run is None:
            raise TsvecInputError("no run to download: press Plan first")
        name, data = self.trajectory_file(run, self._ui.format_dd.value)
        event.client.send_file_download(safe_upload_name(name), data, save_immediately=True)

    def save_joint_result(self, run: RunRecord | int, data: bytes, name: str = "") -> Path:
        """Store a joint trajectory (robot tab) beside a run's saved result; returns its path.

        Args:
            run: the RunRecord (or its ``run_id``) the joint trajectory was computed from.
            data: the file's bytes.
            name: file name (default ``joint_trajectory.json``); one plain component.
        Raises TsvecInputError when the run has no saved result or the name is not plain.
        """
        run_id = run if isinstance(run, int) else run.run_id
        rid = self._session.meta(run_id).result_id
        if self._results is None or not rid:
            raise TsvecInputError(f"run #{run_id} has no saved result to attach a joint file to")
        return self._results.add_file(rid, name or "joint_trajectory.json", bytes(data))

    def result_id_of(self, run: RunRecord) -> str | None:
        """The ``results/`` folder name of a run, if it was saved."""
        return self._session.meta(run.run_id).result_id

    def restore_results(self) -> None:
        """List the newest stored results as runs (their scene binds when it is loaded)."""
        if self._results is None:
            return
        restored = 0
        for m in self._results.list()[-max(1, int(self._options.max_runs)) :]:
            scene = m.get("scene", {})
            meta = RunMeta(basis_key=scene.get("basis_key"),
                           units=scene.get("units", "unitless"), result_id=m["id"])  # fmt: skip
            try:
                self._session.restore_run(lambda rid, m=m: restore_run(self._results, m, rid), meta)
            except Exception as e:  # a damaged folder must not stop the studio
                log.warning("results: cannot restore %s: %s", m.get("id"), describe_exception(e))
                continue
            restored += 1
        if restored:
            self._pump.post(("runs_restored",))
        log.info("results restored", extra={
            "event": "results_restored", "count": restored,
            "removed_partial": len(self._results.removed_at_start),
            "quarantined": len(self._results.quarantined_at_start), "dir": str(self._results.root),
        })  # fmt: skip
