"""The Robot tab's player: one 30 Hz thread that animates the replay and runs the tab's polls.

The player holds the playback state (which replay, playing or not, the simulated time, the
frame shown) under its own lock; it never draws itself but calls ``show(k)`` when the frame to
show changes and ``poll()`` every half second (the tab follows the studio's scene there). It
stops when ``stop`` is set.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

log = logging.getLogger("tsvec.studio.robot")

FPS = 30.0
POLL_S = 0.5


class Player:
    """Playback state and its thread.

    Args:
        stop: set to end the thread.
        show: ``show(k)`` draws waypoint ``k`` (called from the thread).
        poll: called every :data:`POLL_S` seconds from the thread.
        speed: the playback speed factor now (the GUI's slider).
        loop: whether to start over at the end (the GUI's checkbox).
    """

    def __init__(
        self,
        stop: threading.Event,
        show: Callable[[int], None],
        poll: Callable[[], None],
        speed: Callable[[], float],
        loop: Callable[[], bool],
    ) -> None:
        self._stop = stop
        self._show, self._poll, self._speed, self._loop = show, poll, speed, loop
        self._lock = threading.RLock()
        self.replay: Any = None  # a Replay (anything with .result.t)
        self.frame = 0
        self._playing = False
        self._sim_t = 0.0
        self._thread = threading.Thread(target=self._run, name="tsvec-robot-player", daemon=True)

    def start(self) -> None:
        self._thread.start()

    @property
    def playing(self) -> bool:
        return self._playing

    def load(self, replay: Any) -> None:
        """A new replay (or None), stopped at its start."""
        with self._lock:
            self.replay, self._playing, self._sim_t = replay, False, 0.0

    def seek(self, k: int) -> int:
        """Jump to waypoint ``k`` (clipped); returns it. The caller draws it."""
        with self._lock:
            rep = self.replay
            if rep is None:
                return self.frame
            t = rep.result.t
            k = int(np.clip(k, 0, len(t) - 1))
            self._sim_t = float(t[k])
            return k

    def play(self) -> bool:
        """Start playing (from the start when at the end); False when there is no replay."""
        with self._lock:
            rep = self.replay
            if rep is None:
                return False
            t = rep.result.t
            self._sim_t = 0.0 if self.frame >= len(t) - 1 else float(t[self.frame])
            self._playing = True
            return True

    def pause(self) -> None:
        with self._lock:
            self._playing = False

    def _advance(self, dt: float) -> int | None:
        """The frame to show after ``dt`` s of playback, or None when nothing changes."""
        with self._lock:
            rep = self.replay
            if rep is None or not self._playing:
                return None
            t = rep.result.t
            self._sim_t += dt * float(self._speed())
            if self._sim_t > t[-1]:
                if self._loop() and t[-1] > 0:
                    self._sim_t = 0.0
                else:
                    self._sim_t = float(t[-1])
                    self._playing = False
            k = int(np.searchsorted(t, self._sim_t, side="right") - 1)
            return k if k != self.frame else None

    def _run(self) -> None:
        last = time.monotonic()
        last_poll = 0.0
        while not self._stop.wait(1.0 / FPS):
            now = time.monotonic()
            dt, last = now - last, now
            try:
                if now - last_poll > POLL_S:
                    last_poll = now
                    self._poll()
                k = self._advance(dt)
                if k is not None:
                    self._show(k)
            except Exception:
                log.exception("robot player (continuing)")
