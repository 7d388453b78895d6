"""The studio's results directory: every finished plan, written atomically, listed after restarts.

Layout (``DATA_DIR/results/``)::

    results/
      20250101-120000-0001-pot-tsvec/     one finished (or cancelled / diverged) plan
        trajectory.json                   tsvec-trajectory v1, mesh frame and units, with particles
        metrics.json                      the core's metrics + iterations, seconds, status, message
        config.json                       the plan request (method, particles, …, weights) and the
                                          core's PlanConfig, the scene (name, units, basis key)
        roi.ply                           the ROI as a benchmark-format colored PLY (mesh frame)
        arrays.npz                        best/particle poses in the object frame, ROI, coverage,
                                          target density, V history (plain arrays, no pickle)
        joint_trajectory.json             only when the robot tab saved one (save_joint_result)
        manifest.json                     written LAST: format, id, created, files with sizes
      .tmp-…/                             a run being written (removed at start if left over)
      .quarantine/<id>/, <id>.reason.txt  run folders that failed their checks at start

Atomicity: a run is written into ``.tmp-<id>-<random>/`` (each file fsynced), the manifest last,
then the folder is fsynced and renamed to ``<id>`` and the parent fsynced. A crash or ``kill -9``
at any point leaves either a complete run folder or a ``.tmp-`` folder; :meth:`ResultStore.recover`
(called when the store opens) deletes ``.tmp-`` folders and ``.*.tmp`` files, and moves to
``.quarantine/`` (never deletes) run folders whose manifest is missing, unreadable, names another
id (renamed or copied folder) or lists a file that is missing or differs in size or sha256. Each
stored file is checked against its sha256 again when it is read (downloads). Files added later
(the joint trajectory) are written as ``.name.tmp`` + fsync + rename, then the manifest is
replaced the same way, so the manifest only ever lists complete files.

Nothing here unpickles: ``np.load(..., allow_pickle=False)``.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import hashlib
import io
import json
import logging
import os
import re
import shutil
import threading
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from tsvec_core import TsvecInputError, to_jsonable, utc_now

log = logging.getLogger("tsvec.studio.results")

MANIFEST = "manifest.json"
QUARANTINE = ".quarantine"  # run folders that failed their checks at start (kept, not listed)
FORMAT = "tsvec-result"
VERSION = 1
_ID_RE = re.compile(r"^[0-9]{8}-[0-9]{6}-[0-9]{4}-[A-Za-z0-9_.-]{1,80}$")
_FILE_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")
_SAFE = re.compile(r"[^A-Za-z0-9_-]+")


def _fsync_dir(path: Path) -> None:
    """Make a rename or a new entry in ``path`` durable (no-op where directories cannot be
    opened, e.g. Windows)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via ``.name.tmp`` + fsync + rename (+ fsync of the folder)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:6]}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def check_file_name(name: str) -> str:
    """A result file name must be one plain component (no separators, ``..``, NUL)."""
    if not isinstance(name, str) or not _FILE_RE.match(name) or ".." in name:
        raise TsvecInputError(f"result file name {name!r} is not a plain file name")
    return name


class ResultStore:
    """Finished plans under ``root`` (thread-safe; one writer process per folder).

    Args:
        root: the results folder (created if missing); stale partial runs are removed.
    """

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._seq = 0
        self.quarantined_at_start: list[tuple[str, str]] = []  # (folder, why)
        self.removed_at_start = self.recover()

    # ---- crash recovery ---------------------------------------------------------------------
    def recover(self) -> list[str]:
        """Clean up after interrupted writes and set damaged runs aside; returns the names of
        the leftovers removed.

        Removed (our own crash leftovers): ``.tmp-*`` folders and ``.*.tmp`` files. A run
        folder whose manifest is missing, unreadable, names another id (the folder was renamed
        or copied) or lists a file that is missing or differs in size or sha256 is **never
        deleted**: it is moved to ``.quarantine/`` with a ``.reason.txt`` beside it
        (:attr:`quarantined_at_start`). Anything else in ``root`` is left alone (and logged).
        """
        removed: list[str] = []
        for entry in sorted(self.root.iterdir()):
            name = entry.name
            if name == QUARANTINE:
                continue
            if entry.is_dir() and not entry.is_symlink():
                if name.startswith(".tmp-"):
                    shutil.rmtree(entry, ignore_errors=True)
                    removed.append(name)
                elif _ID_RE.match(name):
                    m, why = self._check_run(entry, verify=True)
                    if m is None:
                        self._quarantine(entry, why)
                    else:
                        for f in entry.iterdir():
                            if f.name.startswith(".") and f.name.endswith(".tmp"):
                                f.unlink(missing_ok=True)
                                removed.append(f"{name}/{f.name}")
                else:
                    log.warning("results: ignoring unknown folder %s", entry)
            elif name.startswith(".") and name.endswith(".tmp"):
                entry.unlink(missing_ok=True)
                removed.append(name)
        if removed:
            log.warning("results: removed %d partial entries: %s", len(removed), removed)
        return removed

    def _quarantine(self, run_dir: Path, why: str) -> None:
        """Move a run folder that cannot be trusted to ``.quarantine/`` (kept, not listed)."""
        qdir = self.root / QUARANTINE
        qdir.mkdir(exist_ok=True)
        dest = qdir / run_dir.name
        k = 1
        while dest.exists() or dest.with_name(dest.name + ".reason.txt").exists():
            dest = qdir / f"{run_dir.name}.{k}"
            k += 1
        try:
            os.rename(run_dir, dest)
            dest.with_name(dest.name + ".reason.txt").write_text(f"{_now()} {why}\n")
        except OSError as e:
            log.error("results: cannot quarantine %s (%s): %s", run_dir.name, why, e)
            return
        self.quarantined_at_start.append((run_dir.name, why))
        log.warning(
            "results: %s set aside in %s/: %s",
            run_dir.name,
            QUARANTINE,
            why,
            extra={"event": "result_quarantined", "result_id": run_dir.name, "why": why},
        )

    def _check_run(self, run_dir: Path, *, verify: bool) -> tuple[dict[str, Any] | None, str]:
        """``(manifest, "")`` for a complete run folder, else ``(None, why)``. ``verify``
        also compares every file's sha256 with the manifest."""
        try:
            m = json.loads((run_dir / MANIFEST).read_text(encoding="utf-8"))
        except FileNotFoundError:
            return None, "no manifest.json"
        except (OSError, UnicodeDecodeError, ValueError):
            return None, "manifest.json is unreadable"
        if not isinstance(m, dict) or m.get("format") != FORMAT:
            return None, "manifest.json is not a tsvec-result manifest"
        if m.get("id") != run_dir.name:
            return None, (
                f"its manifest belongs to {str(m.get('id'))[:100]!r} (the folder was renamed or "
                "copied)"
            )
        files = m.get("files")
        if not isinstance(files, dict):
            return None, "manifest.json lists no files"
        for fname, info in files.items():
            try:
                check_file_name(fname)
                size = (run_dir / fname).stat().st_size
                if size != int(info["bytes"]):
                    return None, f"{fname} has {size} bytes, the manifest says {info['bytes']}"
                if verify and info.get("sha256") and _sha256(run_dir / fname) != info["sha256"]:
                    return None, f"{fname} does not match its sha256 (damaged or edited)"
            except FileNotFoundError:
                return None, f"{fname} is missing"
            except (OSError, KeyError, TypeError, ValueError, TsvecInputError):
                return None, f"manifest entry {str(fname)[:100]!r} is malformed"
        return m, ""

    def _read_manifest(self, run_dir: Path) -> dict[str, Any] | None:
        """The manifest of a run folder if it is valid and every file it lists is complete."""
        return self._check_run(run_dir, verify=False)[0]

    # ---- writing ----------------------------------------------------------------------------
    def new_id(self, scene: str, method: str) -> str:
        with self._lock:
            self._seq += 1
            seq = self._seq
        stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        tail = _SAFE.sub("_", f"{scene}-{method}")[:60].strip("_") or "run"
        rid = f"{stamp}-{seq % 10000:04d}-{tail}"
        while (self.root / rid).exists():  # two stores in one second: bump the counter
            with self._lock:
                self._seq += 1
                seq = self._seq
            rid = f"{stamp}-{seq % 10000:04d}-{tail}"
        return rid

    def save_run(self, result_id: str, files: dict[str, bytes], meta: dict[str, Any]) -> Path:
        """Write a complete run folder atomically; returns its path.

        Args:
            result_id: from :meth:`new_id`.
            files: file name -> bytes (plain names only).
            meta: JSON-able fields stored in the manifest (scene, method, status, metrics, …).
        """
        if not _ID_RE.match(result_id):
            raise TsvecInputError(f"result id {result_id!r} is malformed")
        final = self.root / result_id
        tmp = self.root / f".tmp-{result_id}-{uuid.uuid4().hex[:6]}"
        tmp.mkdir()
        try:
            listing = {}
            for name, data in files.items():
                check_file_name(name)
                if name == MANIFEST:
                    raise TsvecInputError("a result file may not be called manifest.json")
                with open(tmp / name, "wb") as f:
                    f.write(data)
                    f.flush()
                    os.fsync(f.fileno())
                listing[name] = {"bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}
            manifest = {
                **meta,
                "format": FORMAT,
                "version": VERSION,
                "id": result_id,
                "created": meta.get("created") or _now(),
                "files": listing,
            }
            with open(tmp / MANIFEST, "wb") as f:
                f.write(json.dumps(_jsonable(manifest), indent=1).encode())
                f.flush()
                os.fsync(f.fileno())
            _fsync_dir(tmp)
            os.rename(tmp, final)
            _fsync_dir(self.root)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return final

    def add_file(self, result_id: str, name: str, data: bytes) -> Path:
        """Add (or replace) one file of an existing run, then list it in the manifest."""
        check_file_name(name)
        if name == MANIFEST:
            raise TsvecInputError("cannot replace manifest.json")
        run_dir = self.run_dir(result_id)
        with self._lock:
            m = self._read_manifest(run_dir)
            if m is None:
                raise TsvecInputError(f"result {result_id} has no valid manifest")
            write_atomic(run_dir / name, data)
            m["files"][name] = {"bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}
            write_atomic(run_dir / MANIFEST, json.dumps(_jsonable(m), indent=1).encode())
        return run_dir / name

    # ---- reading ----------------------------------------------------------------------------
    def run_dir(self, result_id: str) -> Path:
        if not isinstance(result_id, str) or not _ID_RE.match(result_id):
            raise TsvecInputError(f"result id {result_id!r} is malformed")
        return self.root / result_id

    def list(self) -> list[dict[str, Any]]:
        """Manifests of all complete runs, oldest first."""
        out = []
        for entry in self.root.iterdir():
            if entry.is_dir() and _ID_RE.match(entry.name):
                m = self._read_manifest(entry)
                if m is not None:
                    out.append(m)
        out.sort(key=lambda m: m["id"])
        return out

    def file_path(self, result_id: str, name: str) -> Path:
        """Path of a listed file of a run, checked against its sha256 (TsvecInputError for
        anything not in its manifest or damaged since; the message names no server path)."""
        check_file_name(name)
        run_dir = self.run_dir(result_id)
        m = self._read_manifest(run_dir)
        if m is None or name not in m["files"]:
            raise TsvecInputError(f"stored result {result_id} has no file {name!r}")
        want = m["files"][name].get("sha256") if isinstance(m["files"][name], dict) else None
        if want and _sha256(run_dir / name) != want:
            raise TsvecInputError(
                f"stored result {result_id}: {name} does not match its sha256 (damaged on disk "
                "since it was saved)"
            )
        return run_dir / name

    def load_arrays(self, result_id: str) -> dict[str, np.ndarray]:
        with np.load(self.file_path(result_id, "arrays.npz"), allow_pickle=False) as z:
            return {k: np.asarray(z[k]) for k in z.files}


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def npz_bytes(**arrays: np.ndarray) -> bytes:
    """Plain numeric arrays as ``.npz`` bytes (refuses object arrays, so no pickle is written)."""
    for k, a in arrays.items():
        if np.asarray(a).dtype == object:
            raise TypeError(f"array {k} has dtype object")
    buf = io.BytesIO()
    np.savez_compressed(buf, **{k: np.asarray(a) for k, a in arrays.items()})
    return buf.getvalue()


_now = utc_now
_jsonable = to_jsonable


# ---- studio runs <-> result folders ----------------------------------------------------------
REQUEST_FIELDS = (  # config.json "request": these PlanConfig fields, then steps, sdf_eval, weights
    "method",
    "n_particles",
    "iters",
    "kernel_length",
    "step",
    "seed",
    "init_noise",
    "report_every",
)


def request_document(req: Any) -> dict[str, Any]:
    """config.json's ``request`` of a :class:`~app.studio.jobs.PlanRequest` (the format that
    :func:`restore_run` reads back)."""
    doc = {k: getattr(req.config, k) for k in REQUEST_FIELDS}
    doc.update(
        steps=int(req.steps), sdf_eval=str(req.sdf_eval), weights=dataclasses.asdict(req.weights)
    )
    return doc


def request_from_document(doc: dict[str, Any], roi: np.ndarray, variant: str) -> Any:
    """The :class:`~app.studio.jobs.PlanRequest` that :func:`request_document` wrote (its
    scene not bound yet: ``generation`` -1)."""
    from tsvec_core import PlanConfig, Weights

    from .jobs import PlanRequest

    types = {"method": str, "seed": int, "n_particles": int, "iters": int}
    fields = {k: types.get(k, float)(doc[k]) for k in REQUEST_FIELDS}
    method = fields.pop("method")
    config = dataclasses.replace(PlanConfig.fast(method), variant=variant, **fields)
    weights = Weights(**{str(k): float(v) for k, v in dict(doc["weights"]).items()})
    # Results saved before the SDF evaluation was a choice were planned on the network.
    return PlanRequest(generation=-1, roi=roi, config=config, weights=weights,
                       steps=int(doc["steps"]),
                       sdf_eval=str(doc.get("sdf_eval", "network")))  # fmt: skip


def run_files(run: Any, scene: Any, source: Any = None) -> tuple[dict[str, bytes], dict[str, Any]]:
    """The files and manifest fields of a finished studio run on its (current) scene.

    Args:
        run: an :class:`app.studio.jobs.RunRecord` with its ``result`` (PlanResult).
        scene: the run's scene (tsvec_core Scene; its units/offset/scale give the mesh frame).
        source: the scene's :class:`~app.studio.catalog.SceneSource` (recorded for the user).
    """
    import tempfile

    from tsvec_core import make_trajectory, save_colored_ply, trajectory_bytes

    req = run.request
    sc = scene.with_roi(req.roi)
    traj = make_trajectory(run.result, sc, include_particles=True)
    scene_meta = {
        "name": str(sc.name),
        "units": str(sc.units),
        "offset": np.asarray(sc.offset, np.float64).tolist(),
        "scale": float(sc.scale),
        "basis_key": str(sc.basis_key),
        "sha256": str(sc.sha256),
        "n_points": int(len(sc.points)),
    }
    if source is not None:
        scene_meta.update(
            source_key=str(source.key), source_label=str(source.label), source_kind=source.kind
        )
    status = {
        "status": str(run.status),
        "cancelled": bool(run.cancelled),
        "message": str(run.message),
        "iterations": int(run.iterations),
        "seconds": float(run.seconds),
    }
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "roi.ply"
        pts_mesh = np.asarray(sc.points) * float(sc.scale) + np.asarray(sc.offset)
        save_colored_ply(out, pts_mesh, np.asarray(sc.normals), np.asarray(req.roi))
        roi_ply = out.read_bytes()
    files = {
        "trajectory.json": trajectory_bytes(traj, "json"),
        "metrics.json": json.dumps(_jsonable({**run.metrics, **status}), indent=1).encode(),
        "config.json": json.dumps(
            _jsonable(
                {
                    "request": request_document(req),
                    "plan_config": req.config.to_dict(),
                    "scene": scene_meta,
                }
            ),
            indent=1,
        ).encode(),
        "roi.ply": roi_ply,
        "arrays.npz": npz_bytes(
            best_poses=np.asarray(run.best_poses, np.float64),
            particles=np.asarray(run.particles, np.float32),
            roi=np.asarray(req.roi, np.float32),
            coverage=np.asarray(run.coverage, np.float64),
            target_density=np.asarray(run.target_density, np.float64),
            V_history=np.asarray(run.V_history, np.float64),
        ),
    }
    meta = {
        "scene": scene_meta,
        "method": str(req.method),
        **status,
        "metrics": {k: v for k, v in run.metrics.items() if isinstance(v, int | float)},
    }
    return files, meta


def restore_run(store: ResultStore, manifest: dict[str, Any], run_id: int) -> Any:
    """A :class:`~app.studio.jobs.RunRecord` for a stored run (a StoredResult, generation -1:
    the studio binds it to the current scene when the scene's basis key matches)."""
    from .jobs import RunRecord, StoredResult

    rid = manifest["id"]
    arrays = store.load_arrays(rid)
    cfg = json.loads(store.file_path(rid, "config.json").read_text(encoding="utf-8"))
    metrics = json.loads(store.file_path(rid, "metrics.json").read_text(encoding="utf-8"))
    variant = str(dict(cfg.get("plan_config") or {}).get("variant", "robust"))
    req = request_from_document(cfg["request"], _ro(arrays["roi"].astype(np.float32)), variant)
    status_keys = ("status", "cancelled", "message", "iterations", "seconds")
    result = StoredResult(
        result_id=str(rid),
        best_poses=_ro(arrays["best_poses"].astype(np.float64)),
        particles=_ro(arrays["particles"]),
        V_history=_ro(arrays["V_history"]),
        iterations=int(manifest.get("iterations", 0)),
        status=str(manifest.get("status", "")),
        message=str(manifest.get("message", "")),
        metrics={
            k: float(v)
            for k, v in metrics.items()
            if k not in status_keys and isinstance(v, int | float) and not isinstance(v, bool)
        },
    )
    return RunRecord(
        run_id=run_id,
        job_id=-1,
        generation=-1,
        scene_name=str(cfg["scene"]["name"]),
        request=req,
        result=result,
        seconds=float(manifest.get("seconds", 0.0)),
        cancelled=bool(manifest.get("cancelled", False)),
        coverage=_ro(arrays["coverage"]),
        target_density=_ro(arrays["target_density"]),
    )


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a
