"""The studio's single background worker: it owns JAX, runs one job at a time, never dies.

GUI callbacks only *submit* jobs; they never compute. Each job has a ``slot`` (``"scene"``,
``"plan"``, ``"warmup"``, ...): submitting into a slot replaces the job waiting in that slot
(latest request wins) and asks the running job of that slot, or of any slot named in
``preempts``, to stop at its next check of :attr:`JobContext.cancelled`. Jobs report through
:class:`JobEvent` objects handed to one listener; payloads are immutable (numpy arrays are
published read-only), so the GUI thread can draw them without copying or locking.

Every exception a job raises becomes an ``"error"`` event with a one-line message (a
:class:`~tsvec_core._errors.TsvecInputError` message verbatim, anything else prefixed with its
type) and the traceback in the log; the thread keeps serving. A listener that raises is logged
and ignored. If the thread is ever gone (it should not be), the next :meth:`Worker.submit`
starts a new one.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import threading
import time
import traceback
from collections.abc import Callable, Iterable
from typing import Any, Literal

from tsvec_core import TsvecInputError

log = logging.getLogger("tsvec.studio.worker")

EventKind = Literal["started", "progress", "done", "cancelled", "error"]


@dataclasses.dataclass(frozen=True)
class JobEvent:
    """One report from the worker.

    Attributes:
        kind: ``started`` | ``progress`` | ``done`` | ``cancelled`` | ``error``.
        job_id: increasing id returned by :meth:`Worker.submit`.
        slot: the job's slot.
        title: human-readable job name ("Preparing scene 'pot'").
        payload: for ``progress`` whatever the job published; for ``done`` its return value;
            for ``cancelled`` the return value if the job returned one after noticing the cancel.
        message: status line (progress) or the error message (error).
        fraction: progress in [0, 1] or None when unknown.
        elapsed: seconds since the job started.
    """

    kind: EventKind
    job_id: int
    slot: str
    title: str
    payload: Any = None
    message: str = ""
    fraction: float | None = None
    elapsed: float = 0.0


class JobCancelled(Exception):
    """Raised by :meth:`JobContext.check_cancelled` to unwind a job that was asked to stop."""


class JobContext:
    """What a running job sees: its cancel flag and a way to publish progress."""

    def __init__(self, worker: Worker, job: _Job) -> None:
        self._worker = worker
        self._job = job

    @property
    def job_id(self) -> int:
        return self._job.job_id

    @property
    def cancelled(self) -> bool:
        """True once a newer request, :meth:`Worker.cancel` or shutdown asked this job to stop."""
        self._worker._beat()  # a job that looks at its flag is alive (see heartbeat_age)
        return self._job.cancel.is_set()

    def check_cancelled(self) -> None:
        """Raise :class:`JobCancelled` if the job was asked to stop."""
        if self.cancelled:
            raise JobCancelled()

    def progress(self, message: str = "", fraction: float | None = None, payload: Any = None):
        """Publish a progress event (cheap; the listener should only store it)."""
        self._worker._beat()
        self._worker._emit(
            self._job, "progress", payload=payload, message=message, fraction=fraction
        )


@dataclasses.dataclass
class _Job:
    job_id: int
    slot: str
    title: str
    fn: Callable[[JobContext], Any]
    preempts: frozenset[str]
    cancel: threading.Event = dataclasses.field(default_factory=threading.Event)
    t_start: float = 0.0


class Worker:
    """One daemon thread running submitted jobs in order (one pending job per slot).

    Args:
        on_event: called from the worker thread with every :class:`JobEvent`; keep it quick.
        name: thread name (shows in logs and ``py-spy``).
    """

    def __init__(self, on_event: Callable[[JobEvent], None], name: str = "tsvec-worker") -> None:
        self._on_event = on_event
        self._name = name
        self._cond = threading.Condition()
        self._pending: list[_Job] = []
        self._current: _Job | None = None
        self._ids = itertools.count(1)
        self._stop = False
        self._thread: threading.Thread | None = None
        self._last_beat = time.monotonic()
        self._ensure_thread()

    # ---- public --------------------------------------------------------------------------
    def submit(
        self,
        slot: str,
        title: str,
        fn: Callable[[JobContext], Any],
        *,
        preempts: Iterable[str] = (),
    ) -> int:
        """Queue ``fn(ctx)`` in ``slot``; returns the job id.

        The job waiting in the same slot is dropped (it gets a ``cancelled`` event without ever
        starting); the running job is asked to stop when its slot is ``slot`` or in ``preempts``.
        """
        with self._cond:
            if self._stop:
                raise RuntimeError("the worker has been shut down")
            job = _Job(next(self._ids), slot, title, fn, frozenset(preempts) | {slot})
            dropped = [j for j in self._pending if j.slot in job.preempts]
            self._pending = [j for j in self._pending if j.slot not in job.preempts]
            self._pending.append(job)
            if self._current is not None and self._current.slot in job.preempts:
                self._current.cancel.set()
            self._cond.notify_all()
        for j in dropped:
            self._emit(j, "cancelled", message="superseded by a newer request")
        self._ensure_thread()
        return job.job_id

    def cancel(self, slot: str | None = None) -> bool:
        """Stop the running job (of ``slot``, if given) and drop pending ones of that slot.

        Returns True if anything was cancelled.
        """
        with self._cond:
            dropped = [j for j in self._pending if slot is None or j.slot == slot]
            self._pending = [j for j in self._pending if not (slot is None or j.slot == slot)]
            hit = bool(dropped)
            if self._current is not None and (slot is None or self._current.slot == slot):
                self._current.cancel.set()
                hit = True
        for j in dropped:
            self._emit(j, "cancelled", message="cancelled before it started")
        return hit

    def busy(self, slot: str | None = None, exclude: int | None = None) -> bool:
        """True while a job (of ``slot``; other than job id ``exclude``) runs or waits."""
        with self._cond:
            jobs = ([self._current] if self._current else []) + self._pending
            return any((slot is None or j.slot == slot) and j.job_id != exclude for j in jobs)

    def current(self) -> tuple[int, str, str] | None:
        """``(job_id, slot, title)`` of the running job, or None."""
        with self._cond:
            j = self._current
            return None if j is None else (j.job_id, j.slot, j.title)

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Block until nothing runs or waits; False on timeout."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while self._current is not None or self._pending:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return False
                self._cond.wait(remaining)
            return True

    def shutdown(self, timeout: float = 5.0) -> None:
        """Cancel everything and stop the thread (waits up to ``timeout`` s for the job)."""
        with self._cond:
            self._stop = True
            if self._current is not None:
                self._current.cancel.set()
            dropped, self._pending = self._pending, []
            self._cond.notify_all()
        for j in dropped:
            self._emit(j, "cancelled", message="server shutting down")
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def heartbeat_age(self) -> float:
        """Seconds since the worker last showed life: it beats every second while idle and
        whenever the running job reports progress or checks its cancel flag. A large age with
        a job running means that job is stuck (health checks use it)."""
        return max(0.0, time.monotonic() - self._last_beat)

    def _beat(self) -> None:
        self._last_beat = time.monotonic()

    # ---- internals -----------------------------------------------------------------------
    def _ensure_thread(self) -> None:
        with self._cond:
            if self._stop or (self._thread is not None and self._thread.is_alive()):
                return
            self._thread = threading.Thread(target=self._loop, name=self._name, daemon=True)
            self._thread.start()

    def _emit(self, job: _Job, kind: EventKind, **kw: Any) -> None:
        elapsed = time.monotonic() - job.t_start if job.t_start else 0.0
        event = JobEvent(
            kind=kind, job_id=job.job_id, slot=job.slot, title=job.title, elapsed=elapsed, **kw
        )
        try:
            self._on_event(event)
        except Exception:
            log.exception("studio event listener failed on %s", event.kind)

    def _loop(self) -> None:
        while True:
            try:
                with self._cond:
                    while not self._pending and not self._stop:
                        self._beat()
                        self._cond.wait(1.0)
                    if self._stop:
                        return
                    job = self._pending.pop(0)
                    self._current = job
                    self._beat()
                self._run(job)
            except BaseException:  # noqa: BLE001 - the loop must survive anything a job does
                log.exception("studio worker loop error (continuing)")
            finally:
                with self._cond:
                    self._current = None
                    self._cond.notify_all()

    def _run(self, job: _Job) -> None:
        job.t_start = time.monotonic()
        self._emit(job, "started")
        ctx = JobContext(self, job)
        try:
            result = job.fn(ctx)
        except JobCancelled:
            self._emit(job, "cancelled", message="cancelled")
            return
        except TsvecInputError as e:
            self._emit(job, "error", message=str(e))
            return
        except BaseException as e:  # noqa: BLE001 - every failure must reach the user
            if isinstance(e, (KeyboardInterrupt, SystemExit)) and self._stop:
                return
            log.error("job %r failed:\n%s", job.title, traceback.format_exc())
            self._emit(job, "error", message=describe_exception(e))
            return
        if job.cancel.is_set():
            self._emit(job, "cancelled", payload=result, message="cancelled")
        else:
            self._emit(job, "done", payload=result)


def describe_exception(e: BaseException) -> str:
    """One line for the user: input errors verbatim, anything else with its type name."""
    if isinstance(e, TsvecInputError):
        return str(e)
    if isinstance(e, MemoryError):
        return "Out of memory: try fewer particles, fewer steps T or fewer scene points."
    text = str(e).strip().splitlines()[0] if str(e).strip() else ""
    return f"{type(e).__name__}: {text}" if text else type(e).__name__
