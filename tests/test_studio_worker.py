"""The studio worker: submit, cancel, latest wins, progress publishing, errors never kill it."""

from __future__ import annotations

import threading
import time

import pytest

from app.studio.worker import JobEvent, Worker
from tsvec_core._errors import TsvecInputError


class Recorder:
    def __init__(self):
        self.events: list[JobEvent] = []
        self.lock = threading.Lock()

    def __call__(self, ev: JobEvent):
        with self.lock:
            self.events.append(ev)

    def kinds(self, job_id):
        with self.lock:
            return [e.kind for e in self.events if e.job_id == job_id]

    def final(self, job_id):
        ks = self.kinds(job_id)
        return ks[-1] if ks else None


def fake_plan(n_chunks=50, dt=0.01, started=None):
    """A test-only stand-in for plan(): publishes one snapshot per chunk, honours cancel."""

    def fn(ctx):
        if started is not None:
            started.set()
        for i in range(n_chunks):
            if ctx.cancelled:
                return {"iterations": i, "cancelled": True}
            time.sleep(dt)
            ctx.progress(f"chunk {i}", (i + 1) / n_chunks, payload={"iteration": i})
        return {"iterations": n_chunks, "cancelled": False}

    return fn


@pytest.fixture
def worker():
    rec = Recorder()
    w = Worker(rec)
    yield w, rec
    w.shutdown()


def test_submit_runs_and_publishes_progress(worker):
    w, rec = worker
    jid = w.submit("plan", "plan", fake_plan(5))
    assert w.wait_idle(5)
    assert rec.kinds(jid) == ["started"] + ["progress"] * 5 + ["done"]
    done = [e for e in rec.events if e.kind == "done"][0]
    assert done.payload == {"iterations": 5, "cancelled": False}
    fr = [e.fraction for e in rec.events if e.kind == "progress"]
    assert fr == sorted(fr) and fr[-1] == pytest.approx(1.0)


def test_cancel_stops_running_job(worker):
    w, rec = worker
    started = threading.Event()
    jid = w.submit("plan", "plan", fake_plan(1000, started=started))
    assert started.wait(5)
    time.sleep(0.05)
    assert w.cancel("plan")
    assert w.wait_idle(5)
    assert rec.final(jid) == "cancelled"
    ev = [e for e in rec.events if e.job_id == jid and e.kind == "cancelled"][0]
    assert ev.payload["cancelled"] and ev.payload["iterations"] < 1000


def test_latest_request_wins(worker):
    w, rec = worker
    started = threading.Event()
    a = w.submit("plan", "a", fake_plan(1000, started=started))
    assert started.wait(5)
    b = w.submit("plan", "b", fake_plan(1000))  # waits; a is asked to stop
    c = w.submit("plan", "c", fake_plan(3))  # replaces b before it starts
    assert w.wait_idle(5)
    assert rec.final(a) == "cancelled"
    assert rec.kinds(b) == ["cancelled"], "a superseded pending job never starts"
    assert rec.final(c) == "done"


def test_other_slots_are_not_preempted_unless_asked(worker):
    w, rec = worker
    started = threading.Event()
    scene = w.submit("scene", "scene", fake_plan(20, started=started))
    assert started.wait(5)
    plan = w.submit("plan", "plan", fake_plan(2))
    assert w.wait_idle(5)
    assert rec.final(scene) == "done" and rec.final(plan) == "done"
    # Jobs ran in order: the plan started after the scene finished.
    order = [(e.job_id, e.kind) for e in rec.events if e.kind in ("started", "done")]
    assert order == [(scene, "started"), (scene, "done"), (plan, "started"), (plan, "done")]
    # A new scene preempts a running plan when it says so.
    started2 = threading.Event()
    p2 = w.submit("plan", "plan", fake_plan(1000, started=started2))
    assert started2.wait(5)
    s2 = w.submit("scene", "scene", fake_plan(1), preempts=("plan",))
    assert w.wait_idle(5)
    assert rec.final(p2) == "cancelled" and rec.final(s2) == "done"


def test_errors_reach_listener_and_worker_survives(worker):
    w, rec = worker

    def bad_input(ctx):
        raise TsvecInputError("n_particles must be >= 1, got 0")

    def crash(ctx):
        raise ZeroDivisionError("division by zero")

    def oom(ctx):
        raise MemoryError()

    j1 = w.submit("plan", "x", bad_input)
    assert w.wait_idle(5)
    j2 = w.submit("plan", "y", crash)
    assert w.wait_idle(5)
    j3 = w.submit("plan", "z", oom)
    assert w.wait_idle(5)
    msgs = {e.job_id: e.message for e in rec.events if e.kind == "error"}
    assert msgs[j1] == "n_particles must be >= 1, got 0"
    assert msgs[j2] == "ZeroDivisionError: division by zero"
    assert "Out of memory" in msgs[j3]
    j4 = w.submit("plan", "ok", fake_plan(2))
    assert w.wait_idle(5) and rec.final(j4) == "done" and w.alive


def test_listener_exception_does_not_kill_worker():
    calls = []

    def listener(ev):
        calls.append(ev.kind)
        raise RuntimeError("listener bug")

    w = Worker(listener)
    try:
        w.submit("plan", "p", fake_plan(2))
        assert w.wait_idle(5)
        w.submit("plan", "p", fake_plan(1))
        assert w.wait_idle(5)
        assert calls.count("done") == 2 and w.alive
    finally:
        w.shutdown()


def test_shutdown_cancels_and_rejects(worker):
    w, rec = worker
    started = threading.Event()
    jid = w.submit("plan", "p", fake_plan(10_000, started=started))
    assert started.wait(5)
    w.shutdown(timeout=5)
    assert not w.alive and rec.final(jid) == "cancelled"
    with pytest.raises(RuntimeError):
        w.submit("plan", "p", fake_plan(1))
