"""Joint-trajectory export (JSON and CSV) and validating loaders.

JSON (``tsvec-joint-trajectory`` version 1)::

    {"format": "tsvec-joint-trajectory", "version": 1,
     "joint_names": [7 names], "t": [T] (s), "q": [T][7] (rad),
     "position_error_mm": [T], "orientation_error_deg": [T],
     "reachable": bool, "joint_limit_margin_rad": float, "max_velocity_ratio": float,
     "collisions": [[waypoint, robot_geom, "object" | "table", depth_m], ...],
     "tip_positions_base_m": [T][3], "pen_length_m": float,
     "placement": {"T_base_object": [wxyz_xyz], "scale": s} | null, "source": str}

CSV: header ``t,<joint names>,position_error_mm,orientation_error_deg``, one row per waypoint.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tsvec_core import TsvecInputError

from ._ik import IkResult
from ._placement import Placement

FORMAT = "tsvec-joint-trajectory"


@dataclass
class JointTrajectory:
    """A loaded joint trajectory. Arrays: ``t`` (T,), ``q`` (T, J), errors (T,)."""

    joint_names: tuple[str, ...]
    t: np.ndarray
    q: np.ndarray
    position_error_mm: np.ndarray
    orientation_error_deg: np.ndarray
    meta: dict = field(default_factory=dict)


def export_joint_json(
    path: str | Path,
    result: IkResult,
    joint_names: tuple[str, ...] | None = None,
    *,
    placement: Placement | None = None,
    pen_length: float | None = None,
    source: str = "",
) -> Path:
    """Write ``result`` as a ``tsvec-joint-trajectory`` JSON file (see the module docstring)."""
    names = list(joint_names or result.joint_names)
    doc = {
        "format": FORMAT,
        "version": 1,
        "joint_names": names,
        "t": result.t.tolist(),
        "q": result.q.tolist(),
        "position_error_mm": result.position_error_mm.tolist(),
        "orientation_error_deg": result.orientation_error_deg.tolist(),
        "reachable": bool(result.reachable),
        "joint_limit_margin_rad": float(result.joint_limit_margin),
        "max_velocity_ratio": float(result.max_velocity_ratio),
        "collisions": [[int(k), g, w, float(d)] for k, g, w, d in result.collisions],
        "tip_positions_base_m": result.tip_positions.tolist(),
        "pen_length_m": pen_length,
        "placement": placement.to_dict() if placement is not None else None,
        "source": source,
    }
    path = Path(path)
    path.write_text(json.dumps(doc, indent=1))
    return path


def export_joint_csv(
    path: str | Path, result: IkResult, joint_names: tuple[str, ...] | None = None
) -> Path:
    """Write ``t, q_1..q_7, position_error_mm, orientation_error_deg`` rows (full precision)."""
    names = list(joint_names or result.joint_names)
    path = Path(path)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", *names, "position_error_mm", "orientation_error_deg"])
        for k in range(len(result.t)):
            row = [result.t[k], *result.q[k], result.position_error_mm[k]]
            w.writerow([repr(float(v)) for v in (*row, result.orientation_error_deg[k])])
    return path


def _check(where: str, t, q, pe, oe, names) -> JointTrajectory:
    t, q = np.asarray(t, float), np.asarray(q, float)
    pe, oe = np.asarray(pe, float), np.asarray(oe, float)
    T = len(t)
    if T < 1 or t.ndim != 1:
        raise TsvecInputError(f"{where}: 't' must be a non-empty list of times")
    if q.shape != (T, len(names)):
        raise TsvecInputError(f"{where}: 'q' must have shape ({T}, {len(names)}), got {q.shape}")
    if pe.shape != (T,) or oe.shape != (T,):
        raise TsvecInputError(f"{where}: error columns must have length {T}")
    for name, a in (("t", t), ("q", q), ("position_error_mm", pe), ("orientation_error_deg", oe)):
        if not np.all(np.isfinite(a)):
            raise TsvecInputError(f"{where}: '{name}' has NaN or infinite values")
    if T > 1 and np.any(np.diff(t) < 0):
        raise TsvecInputError(f"{where}: 't' must be non-decreasing")
    return JointTrajectory(tuple(names), t, q, pe, oe)


def load_joint_json(path: str | Path) -> JointTrajectory:
    """Load and validate a file written by :func:`export_joint_json`."""
    where = str(path)
    try:
        doc = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise TsvecInputError(f"{where}: file not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise TsvecInputError(f"{where}: not a readable JSON file ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT or doc.get("version") != 1:
        raise TsvecInputError(f'{where}: not a "{FORMAT}" version 1 file')
    for key in ("joint_names", "t", "q", "position_error_mm", "orientation_error_deg"):
        if key not in doc:
            raise TsvecInputError(f'{where}: missing key "{key}"')
    names = doc["joint_names"]
    if not (isinstance(names, list) and names and all(isinstance(n, str) for n in names)):
        raise TsvecInputError(f"{where}: 'joint_names' must be a list of strings")
    try:
        jt = _check(
            where, doc["t"], doc["q"], doc["position_error_mm"], doc["orientation_error_deg"], names
        )
    except (TypeError, ValueError) as e:
        if isinstance(e, TsvecInputError):
            raise
        raise TsvecInputError(f"{where}: non-numeric values ({e})") from None
    jt.meta = {k: v for k, v in doc.items() if k not in ("t", "q")}
    return jt


def load_joint_csv(path: str | Path) -> JointTrajectory:
    """Load and validate a file written by :func:`export_joint_csv`."""
    where = str(path)
    try:
        with Path(path).open(newline="") as f:
            rows = list(csv.reader(f))
    except FileNotFoundError:
        raise TsvecInputError(f"{where}: file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise TsvecInputError(f"{where}: not readable ({e})") from None
    if len(rows) < 2:
        raise TsvecInputError(f"{where}: needs a header and at least one row")
    head = rows[0]
    if (
        len(head) < 4
        or head[0] != "t"
        or head[-2:] != ["position_error_mm", "orientation_error_deg"]
    ):
        raise TsvecInputError(
            f"{where}: header must be t,<joints>,position_error_mm,orientation_error_deg"
        )
    try:
        data = np.array([[float(v) for v in r] for r in rows[1:]], float)
    except ValueError as e:
        raise TsvecInputError(f"{where}: non-numeric value ({e})") from None
    if data.ndim != 2 or data.shape[1] != len(head):
        raise TsvecInputError(f"{where}: every row must have {len(head)} columns")
    if not math.isfinite(float(np.sum(np.abs(data)))):
        raise TsvecInputError(f"{where}: NaN or infinite values")
    return _check(where, data[:, 0], data[:, 1:-2], data[:, -2], data[:, -1], head[1:-2])
