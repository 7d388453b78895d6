"""Trajectory files: versioned JSON (``tsvec-trajectory`` v1), CSV and NPZ, and a validating loader.

In memory a trajectory is ``Ts_mesh_waypoint`` (T, 7) ``wxyz_xyz`` like every pose of the
project: the tool pose of each waypoint in the **mesh frame** (the coordinates and units of the
mesh file, not the planner's normalised object frame; :meth:`~tsvec_core.Scene.poses_to_mesh`
maps between the two), its z-axis along the outward surface normal. Only the writers and the
reader here choose the file's column order, rows ``[x, y, z, qw, qx, qy, qz]``; files say
``frame: "mesh"`` (files written before said ``"object"`` for the same frame; the reader maps
that name to ``"mesh"``). See docs/trajectory-format.md for the schema.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ._errors import TsvecInputError

FORMAT = "tsvec-trajectory"
VERSION = 1
UNITS = ("m", "mm", "cm", "unitless")
MAX_FILE_BYTES = 256 * 1024 * 1024
CSV_HEADER = "index,x,y,z,qw,qx,qy,qz"


#: The frame every trajectory file is in: the mesh file's coordinates and units.
MESH_FRAME = "mesh"
# Files written before the frame was called "mesh" name the same frame "object".
_LEGACY_FRAME_NAMES = {"object": MESH_FRAME}


def _frame_name(name: Any) -> str:
    name = str(name)
    return _LEGACY_FRAME_NAMES.get(name, name)


@dataclasses.dataclass(frozen=True)
class TrajectoryFile:
    """Contents of a trajectory file.

    Attributes:
        Ts_mesh_waypoint: (T, 7) ``wxyz_xyz`` tool poses in the mesh frame and ``units``.
        particles: optional (N, T, 7) ``wxyz_xyz``, mesh frame, every particle's trajectory.
        frame: the file's ``frame`` field, ``"mesh"`` (:data:`MESH_FRAME`).
    """

    Ts_mesh_waypoint: np.ndarray
    units: str = "unitless"
    frame: str = "mesh"
    method: str = ""
    config: dict[str, Any] = dataclasses.field(default_factory=dict)
    metrics: dict[str, Any] = dataclasses.field(default_factory=dict)
    scene: dict[str, Any] = dataclasses.field(default_factory=dict)
    particles: np.ndarray | None = None
    created: str = ""
    version: int = VERSION

    def to_document(self) -> dict[str, Any]:
        doc: dict[str, Any] = {
            "format": FORMAT,
            "version": self.version,
            "units": self.units,
            "frame": self.frame,
            "poses": _file_rows(self.Ts_mesh_waypoint).round(9).tolist(),
            "method": self.method,
            "config": to_jsonable(self.config),
            "metrics": to_jsonable(self.metrics),
            "scene": to_jsonable(self.scene),
            "created": self.created or utc_now(),
        }
        if self.particles is not None:
            doc["particles"] = _file_rows(self.particles).round(9).tolist()
        return doc


def utc_now() -> str:
    """Current UTC time, ISO 8601 to the second (file time stamps)."""
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def to_jsonable(x: Any) -> Any:
    """Plain JSON types for numpy scalars/arrays, tuples and dicts; NaN/inf -> null."""
    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [to_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return to_jsonable(x.tolist())
    if isinstance(x, np.generic):
        return to_jsonable(x.item())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if x is None or isinstance(x, str | int | float | bool):
        return x
    return str(x)


def _file_rows(Ts: np.ndarray) -> np.ndarray:
    """``wxyz_xyz`` (…, 7) -> the files' column order ``[x, y, z, qw, qx, qy, qz]``."""
    a = np.asarray(Ts, np.float64)
    return np.concatenate([a[..., 4:], a[..., :4]], axis=-1)


def _poses_from_rows(rows: np.ndarray) -> np.ndarray:
    """The files' rows ``[x, y, z, qw, qx, qy, qz]`` (…, 7) -> ``wxyz_xyz``."""
    a = np.asarray(rows, np.float64)
    return np.concatenate([a[..., 3:], a[..., :3]], axis=-1)


def make_trajectory(result: Any, scene: Any, *, include_particles: bool = False) -> TrajectoryFile:
    """Trajectory file contents for a :class:`~tsvec_core.PlanResult` on a
    :class:`~tsvec_core.Scene` (object-frame poses mapped to the mesh frame)."""
    offset, scale = np.asarray(scene.offset, np.float64), float(scene.scale)
    particles = scene.poses_to_mesh(result.particles) if include_particles else None
    return TrajectoryFile(
        Ts_mesh_waypoint=scene.poses_to_mesh(result.best_poses),
        units=str(scene.units),
        method=result.method,
        config=result.config.to_dict()
        if hasattr(result.config, "to_dict")
        else dict(result.config),
        metrics=dict(result.metrics),
        scene={
            "name": str(scene.name),
            "sha256": str(scene.sha256),
            "offset": offset.tolist(),
            "scale": scale,
        },
        particles=particles,
        created=utc_now(),
    )


def trajectory_bytes(traj: TrajectoryFile, fmt: str = "json") -> bytes:
    """Serialise to ``json``, ``csv`` or ``npz`` bytes (for downloads)."""
    if fmt == "json":
        return json.dumps(traj.to_document(), indent=1).encode()
    if fmt == "csv":
        lines = [
            f"# {FORMAT} v{traj.version}; units={traj.units}; frame={traj.frame}; "
            f"method={traj.method}; scene={traj.scene.get('name', '')}",
            CSV_HEADER,
        ]
        for i, row in enumerate(_file_rows(traj.Ts_mesh_waypoint)):
            lines.append(f"{i}," + ",".join(f"{v:.9g}" for v in row))
        return ("\n".join(lines) + "\n").encode()
    if fmt == "npz":
        buf = io.BytesIO()
        arrays: dict[str, Any] = {
            "format": np.array(FORMAT),
            "version": np.array(traj.version),
            "poses": _file_rows(traj.Ts_mesh_waypoint),
            "units": np.array(traj.units),
            "frame": np.array(traj.frame),
            "method": np.array(traj.method),
            "meta_json": np.array(
                json.dumps(
                    {
                        "config": to_jsonable(traj.config),
                        "metrics": to_jsonable(traj.metrics),
                        "scene": to_jsonable(traj.scene),
                        "created": traj.created,
                    }
                )
            ),
        }
        if traj.particles is not None:
            arrays["particles"] = _file_rows(traj.particles)
        np.savez_compressed(buf, **arrays)
        return buf.getvalue()
    raise TsvecInputError(f"unknown trajectory format {fmt!r}: use json, csv or npz")


def save_trajectory(path: str | Path, traj: TrajectoryFile, fmt: str | None = None) -> Path:
    """Write atomically (temporary file + rename); format from ``fmt`` or the extension."""
    path = Path(path)
    fmt = fmt or path.suffix.lower().lstrip(".")
    data = trajectory_bytes(traj, fmt)
    tmp = path.with_name(f".{path.name}.tmp")
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        import os

        os.fsync(fh.fileno())
    tmp.replace(path)
    return path


def _validate_poses(name: str, poses: Any, where: str, ndim: int = 2) -> np.ndarray:
    """A file's pose rows ``[x, y, z, qw, qx, qy, qz]`` checked -> ``wxyz_xyz`` (unit quats)."""
    try:
        arr = np.asarray(poses, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TsvecInputError(f"{where}: '{name}' is not a numeric array") from exc
    if arr.ndim != ndim or arr.shape[-1] != 7 or arr.shape[-2] < 2:
        want = "(T, 7)" if ndim == 2 else "(N, T, 7)"
        raise TsvecInputError(
            f"{where}: '{name}' must have shape {want} with T >= 2, got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise TsvecInputError(f"{where}: '{name}' contains NaN or infinite values")
    qn = np.linalg.norm(arr[..., 3:], axis=-1)
    bad = np.abs(qn - 1.0) > 1e-3
    if bad.any():
        i = int(np.argmax(bad.reshape(-1)))
        raise TsvecInputError(
            f"{where}: '{name}' row {i} has a quaternion of norm {qn.reshape(-1)[i]:.6g}, not 1"
        )
    arr[..., 3:] /= qn[..., None]
    return _poses_from_rows(arr)


def _from_document(doc: Any, where: str) -> TrajectoryFile:
    if not isinstance(doc, dict):
        raise TsvecInputError(f"{where}: not a JSON object")
    if doc.get("format") != FORMAT:
        raise TsvecInputError(f"{where}: 'format' must be {FORMAT!r}, got {doc.get('format')!r}")
    if doc.get("version") != VERSION:
        raise TsvecInputError(
            f"{where}: unsupported version {doc.get('version')!r} (reads {VERSION})"
        )
    units = doc.get("units")
    if units not in UNITS:
        raise TsvecInputError(f"{where}: 'units' must be one of {UNITS}, got {units!r}")
    if "poses" not in doc:
        raise TsvecInputError(f"{where}: missing 'poses'")
    poses = _validate_poses("poses", doc["poses"], where)
    particles = doc.get("particles")
    if particles is not None:
        particles = _validate_poses("particles", particles, where, ndim=3)
        if particles.shape[1] != poses.shape[0]:
            raise TsvecInputError(f"{where}: 'particles' horizon differs from 'poses'")
    for key in ("config", "metrics", "scene"):
        if not isinstance(doc.get(key, {}), dict):
            raise TsvecInputError(f"{where}: '{key}' must be an object")
    return TrajectoryFile(
        Ts_mesh_waypoint=poses,
        units=units,
        frame=_frame_name(doc.get("frame", MESH_FRAME)),
        method=str(doc.get("method", "")),
        config=doc.get("config", {}),
        metrics=doc.get("metrics", {}),
        scene=doc.get("scene", {}),
        particles=particles,
        created=str(doc.get("created", "")),
    )


def load_trajectory(path: str | Path) -> TrajectoryFile:
    """Read and validate a JSON, NPZ or CSV trajectory file; TsvecInputError if malformed."""
    path = Path(path)
    where = str(path)
    if not path.is_file():
        raise TsvecInputError(f"{where}: no such file")
    if path.stat().st_size > MAX_FILE_BYTES:
        raise TsvecInputError(f"{where}: larger than {MAX_FILE_BYTES >> 20} MiB")
    suffix = path.suffix.lower()
    if suffix == ".json":
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise TsvecInputError(f"{where}: not valid JSON ({exc})") from exc
        return _from_document(doc, where)
    if suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta_json"])) if "meta_json" in z else {}
                doc = {
                    "format": str(z["format"]),
                    "version": int(z["version"]),
                    "units": str(z["units"]),
                    "frame": str(z["frame"]),
                    "method": str(z["method"]),
                    "poses": z["poses"],
                    "particles": z["particles"] if "particles" in z else None,
                    **meta,
                }
        except TsvecInputError:
            raise
        except Exception as exc:
            raise TsvecInputError(f"{where}: not a tsvec NPZ trajectory ({exc})") from exc
        return _from_document(doc, where)
    if suffix == ".csv":
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError as exc:
            raise TsvecInputError(f"{where}: not a text file") from exc
        lines = [ln for ln in text.splitlines() if ln.strip()]
        meta = {}
        if lines and lines[0].startswith("#"):
            for part in lines[0][1:].split(";"):
                if "=" in part:
                    k, v = part.split("=", 1)
                    meta[k.strip()] = v.strip()
            lines = lines[1:]
        if not lines or lines[0].strip() != CSV_HEADER:
            raise TsvecInputError(f"{where}: CSV header must be '{CSV_HEADER}'")
        try:
            rows = np.array([[float(v) for v in ln.split(",")[1:]] for ln in lines[1:]])
        except ValueError as exc:
            raise TsvecInputError(f"{where}: CSV has a non-numeric value ({exc})") from exc
        doc = {
            "format": FORMAT,
            "version": VERSION,
            "units": meta.get("units", "unitless"),
            "frame": meta.get("frame", MESH_FRAME),
            "method": meta.get("method", ""),
            "poses": rows,
        }
        return _from_document(doc, where)
    raise TsvecInputError(f"{where}: unknown extension {suffix!r} (use .json, .npz or .csv)")
