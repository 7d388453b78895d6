"""The studio's shared session state, with its own lock: no viser, no drawing, no threads.

One :class:`Session` holds what every browser sees: the prepared scene (one per load
*generation*), its picker and ROI editor, the runs and the selected one, the newest live plan
snapshot, and the last report of each worker slot. GUI callbacks and the worker store here and
return; the studio's drawing thread reads it (app/studio/server.py). Every method takes the lock
for the whole of its change, so a reader never sees half an update; values handed out are
immutable (frozen dataclasses, read-only arrays) or copies.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable
from typing import Literal

import numpy as np

from tsvec_core import TsvecInputError

from .jobs import LiveSnapshot, PreparedScene, RunRecord
from .painting import RoiEditor, SurfacePicker
from .worker import JobEvent

Installed = Literal["new", "sdf", "stale"]


@dataclasses.dataclass
class RunMeta:
    """What the session knows of a run beyond its record.

    Attributes:
        basis_key: the scene's basis key (a restored run binds to a scene with the same one).
        units: the scene's units when the run was made.
        result_id: its ``results/`` folder once saved (None: not saved).
    """

    basis_key: str | None
    units: str = "unitless"
    result_id: str | None = None


class Session:
    """The shared state of one studio (thread-safe; see the module docstring)."""

    def __init__(self) -> None:
        self.lock = threading.RLock()
        self.generation = 0  # of the newest load request
        self.prepared: PreparedScene | None = None
        self.picker: SurfacePicker | None = None
        self.editor: RoiEditor | None = None
        self.runs: list[RunRecord] = []
        self.selected: RunRecord | None = None
        self.live: LiveSnapshot | None = None
        self.live_seq = 0  # bumped by every published snapshot
        self.jobs: dict[str, JobEvent] = {}  # slot -> its last event
        self.job_seen: dict[str, float] = {}  # slot -> when that event arrived
        self.warm_key: tuple | None = None
        self.warm_seconds: float | None = None
        self.plan_ended: int | None = None  # the last plan job that reported its end
        self.scene_ready = threading.Event()  # the current scene has its SDF and is drawn
        self.cursor: tuple[np.ndarray, float] | None = None  # the brush's last spot, radius
        self._meta: dict[int, RunMeta] = {}
        self._next_run_id = 1

    # ---- scene -------------------------------------------------------------------------
    def next_generation(self) -> int:
        """A new load request: returns its generation (older loads become stale)."""
        with self.lock:
            self.generation += 1
            return self.generation

    def install_scene(self, prepared: PreparedScene) -> Installed:
        """Make a freshly prepared scene current (paintable).

        Returns ``"stale"`` when a newer load was requested meanwhile (nothing changes),
        ``"sdf"`` for the second report of the current load (now with its SDF; a units edit made
        while the SDF trained is kept) and ``"new"`` for a new scene: new picker, an ROI from
        the file (benchmark scene, colored cloud) or unpainted (a mesh), no live plan, and the
        runs of the same points bound to it.
        """
        with self.lock:
            if prepared.generation != self.generation:
                return "stale"
            if self.prepared is not None and self.prepared.generation == prepared.generation:
                self.prepared = dataclasses.replace(prepared, scene=self.prepared.scene)
                return "sdf"
        sc = prepared.scene
        picker = SurfacePicker(
            np.asarray(sc.points),
            None if sc.normals is None else np.asarray(sc.normals),
            getattr(sc, "mesh", None),
        )
        # A mesh starts unpainted (the core's default ROI is "everything").
        roi0 = np.asarray(sc.roi, dtype=np.float32) if prepared.roi_from_file else None
        editor = RoiEditor(len(sc.points), roi0)
        with self.lock:
            if prepared.generation != self.generation:
                return "stale"
            self.prepared, self.picker, self.editor = prepared, picker, editor
            self.scene_ready.clear()
            self.live = None
            self._rebind_runs(prepared)
        return "new"

    def rescale(self, prepared: PreparedScene, units: str, size: float) -> None:
        """Give the scene ``prepared`` new units and a longest side of ``size`` of them.

        Rescaling the mesh frame leaves the object frame (and so the basis, SDF and any planned
        poses) unchanged: only offset, scale and the unit label change."""
        sc = prepared.scene
        k = size / float(sc.scale)
        new_scene = dataclasses.replace(
            sc, units=units, scale=float(size), offset=np.asarray(sc.offset) * k
        )
        with self.lock:
            if self.prepared is not prepared:
                raise TsvecInputError("the scene changed meanwhile; apply again")
            self.prepared = dataclasses.replace(prepared, scene=new_scene)

    def current(self, generation: int) -> PreparedScene | None:
        """The prepared scene if it is still that of ``generation``, else None."""
        with self.lock:
            p = self.prepared
        return p if p is not None and p.generation == generation else None

    # ---- worker reports ----------------------------------------------------------------
    def note_job(self, ev: JobEvent) -> None:
        with self.lock:
            self.jobs[ev.slot] = ev
            self.job_seen[ev.slot] = time.monotonic()

    def job_reports(self) -> tuple[dict[str, JobEvent], dict[str, float]]:
        with self.lock:
            return dict(self.jobs), dict(self.job_seen)

    def publish_live(self, snap: LiveSnapshot) -> None:
        with self.lock:
            self.live = snap
            self.live_seq += 1

    def drop_live(self, job_id: int) -> None:
        """Forget the live snapshot of job ``job_id`` (it ended with nothing to show)."""
        with self.lock:
            if self.live is not None and self.live.job_id == job_id:
                self.live = None

    # ---- runs --------------------------------------------------------------------------
    def add_run(self, run: RunRecord, meta: RunMeta | None = None) -> tuple[RunRecord, bool]:
        """List a finished run under the next run number; returns it and whether it should be
        selected. A diverged run is listed (its last finite state) but the previous result stays
        selected: the user asked for a plan, not for a broken one to replace a good one."""
        with self.lock:
            run = dataclasses.replace(run, run_id=self._next_run_id)
            self._next_run_id += 1
            self.runs.append(run)
            self.live = None
            if meta is None:
                p = self.prepared
                ok = p is not None and p.generation == run.generation
                meta = RunMeta(
                    basis_key=str(p.scene.basis_key) if ok else None,
                    units=str(p.scene.units) if ok else "unitless",
                )
            self._meta[run.run_id] = meta
            select = not (run.status == "diverged" and self.selected is not None)
            return run, select

    def restore_run(self, make: Callable[[int], RunRecord], meta: RunMeta) -> RunRecord:
        """List a stored run: ``make(run_id)`` builds its record under the next run number."""
        with self.lock:
            run = make(self._next_run_id)
            self._next_run_id += 1
            self.runs.append(run)
            self._meta[run.run_id] = meta
            return run

    def cap_runs(self, max_runs: int, max_bytes: float) -> None:
        """Keep at most ``max_runs`` runs and ``max_bytes`` of their arrays in memory."""
        with self.lock:
            while len(self.runs) > 1 and (
                len(self.runs) > max_runs or sum(_run_nbytes(r) for r in self.runs) > max_bytes
            ):
                old = self.runs.pop(0)
                self._meta.pop(old.run_id, None)
                if self.selected is old:
                    self.selected = None

    def _rebind_runs(self, prepared: PreparedScene) -> None:
        """Runs (stored or earlier in the session) of the same points join a newly loaded scene
        (the caller holds the lock)."""
        key = str(prepared.scene.basis_key)
        n = len(prepared.scene.points)
        for i, r in enumerate(self.runs):
            meta = self._meta.get(r.run_id)
            if (
                r.generation != prepared.generation
                and meta is not None
                and meta.basis_key == key
                and r.request.roi.shape == (n,)
            ):
                new = dataclasses.replace(
                    r,
                    generation=prepared.generation,
                    request=dataclasses.replace(r.request, generation=prepared.generation),
                )
                self.runs[i] = new
                if self.selected is r:
                    self.selected = new

    def select(self, run: RunRecord | None) -> bool:
        """Select ``run`` (None: no run); returns whether the selection changed."""
        with self.lock:
            changed = run is not self.selected
            self.selected = run
            return changed

    def run_by_label(self, label: str) -> RunRecord | None:
        with self.lock:
            return next((r for r in self.runs if r.label == label), None)

    def run_list(self) -> list[RunRecord]:
        with self.lock:
            return list(self.runs)

    def meta(self, run_id: int) -> RunMeta:
        """A copy of a run's meta (an empty one for a run no longer listed)."""
        with self.lock:
            m = self._meta.get(run_id)
            return dataclasses.replace(m) if m is not None else RunMeta(basis_key=None)

    def set_result_id(self, run_id: int, result_id: str) -> None:
        with self.lock:
            if run_id in self._meta:
                self._meta[run_id].result_id = result_id

    def units_of(self, run: RunRecord) -> str:
        """The units a run's lengths are shown in: its scene's now (a units edit applies),
        else those it was made in."""
        with self.lock:
            p = self.prepared
            meta = self._meta.get(run.run_id)
        if p is not None and p.generation == run.generation:
            return str(p.scene.units)
        return meta.units if meta is not None else "unitless"


def _run_nbytes(run: RunRecord) -> int:
    """Approximate memory of a run's arrays (record + its result)."""
    total = 0
    for obj in (run, run.result):
        for v in vars(obj).values() if hasattr(obj, "__dict__") else ():
            if isinstance(v, np.ndarray):
                total += v.nbytes
            elif hasattr(v, "nbytes") and isinstance(getattr(v, "nbytes", None), int):
                total += int(v.nbytes)
    return total
