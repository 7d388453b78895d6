"""The studio's drawing thread: the one thread that draws, updates the panels and persists.

GUI callbacks (viser's pool) and the worker (the thread that owns JAX) only store in the
session and *signal* here: :meth:`Pump.mark` names what became stale (``"points"``,
``"results"`` …; repeated marks coalesce, so a fast brush costs one redraw per pass) and
:meth:`Pump.post` queues an item that must be handled in order (a finished run to persist).
The thread hands both to one handler, then runs a periodic ``tick`` (the live plan at most
``1 / period`` times a second, the heartbeat). :meth:`Pump.sync` waits until everything
signalled before it has been handled (tests and scripts).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

log = logging.getLogger("tsvec.studio")

Handler = Callable[[set[str], list[Any]], None]


class Pump:
    """One daemon thread running ``handle(marks, items)`` and ``tick()`` (see module doc).

    Args:
        handle: called with the marks and items signalled since its last call.
        tick: called about every ``period`` seconds.
        period: seconds between ticks.
    """

    def __init__(self, handle: Handler, tick: Callable[[], None], period: float) -> None:
        self._handle = handle
        self._tick = tick
        self._period = float(period)
        self._cond = threading.Condition()
        self._marks: set[str] = set()
        self._items: list[Any] = []
        self._asked = 0  # signals so far
        self._done = 0  # signals handled
        self._stop = False
        self._thread = threading.Thread(target=self._loop, name="tsvec-pump", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop after the pass under way (waits up to ``timeout`` s for it)."""
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def mark(self, *what: str) -> None:
        """These views are stale: redraw them on the next pass."""
        with self._cond:
            self._marks.update(what)
            self._asked += 1
            self._cond.notify_all()

    def post(self, item: Any) -> None:
        """Handle ``item`` on the next pass (items keep their order)."""
        with self._cond:
            self._items.append(item)
            self._asked += 1
            self._cond.notify_all()

    def sync(self, timeout: float = 30.0) -> bool:
        """Block until everything marked or posted has been handled, including what the
        handler itself signals meanwhile (a selection after a run); False on timeout. From the
        drawing thread itself it returns True at once."""
        if threading.current_thread() is self._thread:
            return True
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._done < self._asked and not self._stop:
                left = deadline - time.monotonic()
                if left <= 0 or not self._thread.is_alive():
                    return False
                self._cond.wait(left)
            return self._done >= self._asked

    def _loop(self) -> None:
        next_tick = time.monotonic() + self._period
        while True:
            with self._cond:
                while not (self._marks or self._items or self._stop):
                    left = next_tick - time.monotonic()
                    if left <= 0:
                        break
                    self._cond.wait(left)
                if self._stop:
                    self._cond.notify_all()
                    return
                marks, items, ticket = self._marks, self._items, self._asked
                self._marks, self._items = set(), []
            if marks or items:
                try:
                    self._handle(marks, items)
                except Exception:
                    log.exception("drawing failed (continuing)")
            with self._cond:
                self._done = ticket
                self._cond.notify_all()
            if time.monotonic() >= next_tick:
                try:
                    self._tick()
                except Exception:
                    log.exception("live redraw failed (continuing)")
                next_tick = time.monotonic() + self._period
