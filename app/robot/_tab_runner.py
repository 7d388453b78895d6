"""The Robot tab's jobs on their own :class:`app.studio.worker.Worker`: one user job at a time,
its state shown in the IK folder (buttons disabled, progress bar, status line).

``submit(name, compute, show)`` runs ``compute()`` on the worker thread, then ``show(value)``
from the worker's event listener (the same thread), so the GUI callback that submitted it
returns at once. A failure of either becomes the status line and a red notification.
Background work (the reachability map's warm-up) runs in its own slot, behind which a user job
simply waits.
"""

from __future__ import annotations

import logging
import threading
import time
import traceback
from collections.abc import Callable
from typing import Any, NamedTuple

from app.studio.worker import JobContext, JobEvent, Worker, describe_exception
from tsvec_core import TsvecInputError

from ._tab_ui import RobotWidgets

log = logging.getLogger("tsvec.studio.robot")

JOB_SLOT = "robot"  # the user's jobs: one at a time
BACKGROUND_SLOT = "background"


class _Shown(NamedTuple):
    """A job's payload: its value and the function that shows it."""

    show: Callable[[Any], None]
    value: Any


class JobRunner:
    """The tab's worker and the IK folder's job state.

    Args:
        ui: the tab's widgets (job buttons, progress bar, status line).
        notify: ``notify(title, body, *, error)`` (the studio's notifications).
    """

    def __init__(self, ui: RobotWidgets, notify: Callable[..., None]) -> None:
        self.ui, self._notify = ui, notify
        self._lock = threading.Lock()
        self._name, self._t0 = "", 0.0
        self.worker = Worker(self._on_event, name="tsvec-robot")

    def busy(self) -> bool:
        """Whether a user job runs or waits."""
        return self.worker.busy(JOB_SLOT)

    def submit(self, name: str, compute: Callable[[], Any], show: Callable[[Any], None]) -> int:
        """Queue a user job (returns its id); TsvecInputError while another one runs."""
        with self._lock:
            if self.busy():
                raise TsvecInputError(f"{self._name} is still running: wait for it to finish")
            self._name, self._t0 = name, time.monotonic()
            for b in self.ui.job_buttons:
                b.disabled = True
            self.ui.progress.visible = True
            self.ui.status_md.content = f"**{name}** …"
            return self.worker.submit(JOB_SLOT, name, lambda ctx: _Shown(show, compute()))

    def background(self, title: str, fn: Callable[[JobContext], Any]) -> int:
        """Queue background work (its failure is only logged)."""
        return self.worker.submit(BACKGROUND_SLOT, title, fn)

    def show_elapsed(self) -> None:
        """Refresh the status line of the running job ("Solve IK … 3 s")."""
        if self.busy() and self._name:
            elapsed = time.monotonic() - self._t0
            self.ui.status_md.content = f"**{self._name}** … {elapsed:.0f} s"

    def shutdown(self) -> None:
        """Ask the running job to stop, drop the waiting ones (does not wait)."""
        self.worker.shutdown(timeout=0.0)

    def _on_event(self, ev: JobEvent) -> None:
        if ev.slot != JOB_SLOT:
            if ev.kind == "error":
                log.warning("robot tab: %s failed (done later on demand): %s", ev.title, ev.message)
            return
        if ev.kind not in ("done", "error", "cancelled"):
            return
        try:
            if ev.kind == "done":
                ev.payload.show(ev.payload.value)
                status = f"**{ev.title}** done in {ev.elapsed:.1f} s."
            elif ev.kind == "error":
                status = f"**{ev.title}** failed: {ev.message}"
                self._notify(ev.title, ev.message, error=True)
            else:
                status = f"**{ev.title}** cancelled."
        except Exception as e:
            log.error("%s failed:\n%s", ev.title, traceback.format_exc())
            status = f"**{ev.title}** failed: {describe_exception(e)}"
            self._notify(ev.title, describe_exception(e), error=True)
        self.ui.status_md.content = status
        self.ui.progress.visible = False
        for b in self.ui.job_buttons:
            b.disabled = False
