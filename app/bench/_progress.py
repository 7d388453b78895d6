"""The benchmark's status lines: which run, its iteration and V, and the ETA (in process:
:class:`Progress`; on Ray: :class:`RayProgress`)."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np


class Progress:
    """One status line per chunk on stderr: which run, its iteration and V, and the ETA.

    The ETA sums, over the runs still to do, the mean measured wall time of finished runs of the
    same method (the profile's estimate until one has finished), minus the elapsed part of the
    current run.
    """

    def __init__(self, plan_list: list[tuple[str, str, int]], estimate: dict[str, float], stream):
        self.todo = list(plan_list)
        self.estimate = dict(estimate)
        self.measured: dict[str, list[float]] = {}
        self.stream = stream
        self.t0 = time.perf_counter()
        self.done = 0
        self.current: tuple[str, str, int] | None = None
        self.run_t0 = 0.0
        self._last = 0.0

    def _cost(self, method: str) -> float:
        m = self.measured.get(method)
        return float(np.mean(m)) if m else float(self.estimate.get(method, 30.0))

    def eta(self) -> float:
        rest = sum(self._cost(m) for (_, m, _) in self.todo)
        if self.current is not None:
            rest += max(self._cost(self.current[1]) - (time.perf_counter() - self.run_t0), 0.0)
        return rest

    def start(self, key: tuple[str, str, int]) -> None:
        self.current = key
        if key in self.todo:
            self.todo.remove(key)
        self.run_t0 = time.perf_counter()
        self._print(f"start {key[0]} {key[1]} seed {key[2]}", force=True)

    def update(self, snap) -> None:
        V = float(np.min(snap.V))
        self._print(f"{snap.iteration}/{snap.total} it, V={V:.4g}")

    def finish(self, seconds: float, V: float, status: str, compile_s: float = 0.0) -> None:
        """A run ended; ``compile_s`` (its JIT compilation, first run of a method only) is left
        out of the method's measured cost, so the ETA of the later runs does not count it."""
        assert self.current is not None
        self.measured.setdefault(self.current[1], []).append(max(seconds - compile_s, 0.0))
        self.done += 1
        key = self.current
        self.current = None
        how = f" ({compile_s:.1f} s of it compiling)" if compile_s > 0 else ""
        self._print(
            f"done {key[0]} {key[1]} s{key[2]} in {seconds:.1f} s{how}, V={V:.4g} ({status})",
            force=True,
        )

    def skip(self, key: tuple[str, str, int]) -> None:
        if key in self.todo:
            self.todo.remove(key)

    def _print(self, msg: str, force: bool = False) -> None:
        now = time.perf_counter()
        if not force and now - self._last < 2.0:
            return
        self._last = now
        total = self.done + len(self.todo) + (self.current is not None)
        cur = self.current
        head = f"[{self.done + (cur is not None)}/{total}]"
        if cur is not None:
            head += f" {cur[0]} {cur[1]} s{cur[2]}"
        el = now - self.t0
        self.stream.write(
            f"{head}: {msg} | elapsed {format_seconds(el)}, ETA {format_seconds(self.eta())}\n"
        )
        self.stream.flush()


def format_seconds(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}h{(s % 3600) // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


class RayProgress:
    """Status line: runs done / running / queued, the newest event, elapsed time and ETA.

    ETA = (mean measured time of the finished runs of each method — the profile's estimate before
    one finished — summed over queued runs, plus the rest of each running run) divided by the
    number of runs the cluster runs at once.
    """

    def __init__(
        self, todo: list[tuple[str, str, int]], estimate: dict[str, float], slots: int, stream
    ) -> None:
        self.todo = list(todo)
        self.estimate = dict(estimate)
        self.slots = max(int(slots), 1)
        self.stream = stream
        self.t0 = time.perf_counter()
        self.finished: set[tuple[str, str, int]] = set()
        self.failed: set[tuple[str, str, int]] = set()
        self.measured: dict[str, list[float]] = {}
        self.running: dict[tuple[str, str, int], dict[str, Any]] = {}
        self.preparing = 0
        self._last = 0.0

    def _cost(self, method: str) -> float:
        m = self.measured.get(method)
        return float(np.mean(m)) if m else float(self.estimate.get(method, 30.0))

    def counts(self) -> tuple[int, int, int]:
        done = len(self.finished)
        running = len([k for k in self.running if k not in self.finished])
        return done, running, len(self.todo) - done - running

    def eta(self) -> float:
        rest = 0.0
        for k in self.todo:
            if k in self.finished:
                continue
            r = self.running.get(k)
            rest += max(self._cost(k[1]) - (r["elapsed"] if r else 0.0), 0.0)
        _, running, queued = self.counts()
        return rest / max(min(self.slots, running + queued), 1)

    def set_running(self, snapshot: dict[tuple[str, str, int], dict[str, Any]]) -> None:
        self.running = {tuple(k): v for k, v in snapshot.items()}

    def finish(self, key: tuple[str, str, int], seconds: float, V: float, status: str) -> None:
        self.finished.add(key)
        if status == "failed":
            self.failed.add(key)
        else:
            self.measured.setdefault(key[1], []).append(seconds)
        self.print(f"done {key[0]} {key[1]} s{key[2]} in {seconds:.1f} s, V={V:.4g} ({status})")

    def print(self, msg: str = "", force: bool = True) -> None:
        now = time.perf_counter()
        if not force and now - self._last < 10.0:
            return
        self._last = now
        done, running, queued = self.counts()
        fail = f" ({len(self.failed)} failed)" if self.failed else ""
        head = f"[ray] {done}/{len(self.todo)} done{fail}, {running} running, {queued} queued"
        if self.preparing:
            head += f", {self.preparing} scenes to prepare"
        if not msg:
            cur = [
                f"{k[0]} {k[1]} s{k[2]} {v['it']}/{v['total'] or '?'}"
                for k, v in sorted(self.running.items())
                if k not in self.finished
            ]
            msg = "running " + ", ".join(cur[:4]) + (" …" if len(cur) > 4 else "") if cur else ""
        el = _fmt_or_unknown(now - self.t0)
        msg = f": {msg}" if msg else ""
        self.stream.write(f"{head}{msg} | elapsed {el}, ETA {_fmt_or_unknown(self.eta())}\n")
        self.stream.flush()


def _fmt_or_unknown(s: float) -> str:
    return format_seconds(s) if math.isfinite(s) else "?"
