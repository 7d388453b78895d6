"""Reader for the planner's pose trajectory (``tsvec-trajectory`` JSON, version 1).

Uses ``tsvec_core._trajectory_io.load_trajectory`` when that module exists and returns poses;
otherwise (and as the reference for what is needed here) a small validating reader:

```json
{"format": "tsvec-trajectory", "version": 1, "units": "m" | "mm" | "unitless",
 "frame": "object", "poses": [[x, y, z, qw, qx, qy, qz], ...], ...}
```

``poses`` are in the **mesh frame and units** (see docs/architecture.md); the quaternion is the
tool orientation with its z-axis along the outward surface normal.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tsvec_core._errors import TsvecInputError

UNITS = ("m", "mm", "unitless")


@dataclass(frozen=True)
class PoseTrajectory:
    """A planned tool path. ``poses`` rows are ``[x, y, z, qw, qx, qy, qz]`` as in the file
    (quaternions normalised); :attr:`wxyz_xyz` gives the jaxlie order."""

    poses: np.ndarray  # (T, 7) [x, y, z, qw, qx, qy, qz], mesh frame and units
    units: str
    frame: str = "object"
    scene: dict = field(default_factory=dict)
    source: str = ""

    @property
    def positions(self) -> np.ndarray:
        """(T, 3) positions in mesh units."""
        return self.poses[:, :3]

    @property
    def wxyz(self) -> np.ndarray:
        """(T, 4) unit quaternions (wxyz)."""
        return self.poses[:, 3:]

    @property
    def wxyz_xyz(self) -> np.ndarray:
        """(T, 7) jaxlie ``wxyz_xyz`` order."""
        return np.concatenate([self.wxyz, self.positions], axis=1)


def validate_poses(poses: object, where: str) -> np.ndarray:
    """Check and normalise a (T, 7) ``[x,y,z,qw,qx,qy,qz]`` array; raise naming ``where``."""
    try:
        arr = np.asarray(poses, dtype=float)
    except (TypeError, ValueError) as e:
        raise TsvecInputError(f"{where}: poses are not a numeric (T, 7) array ({e})") from None
    if arr.ndim != 2 or arr.shape[1] != 7 or arr.shape[0] < 1:
        raise TsvecInputError(f"{where}: poses must have shape (T, 7) with T >= 1, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise TsvecInputError(f"{where}: poses contain NaN or infinite values")
    n = np.linalg.norm(arr[:, 3:], axis=1)
    if np.any(n < 1e-6):
        raise TsvecInputError(f"{where}: pose {int(np.argmin(n))} has a zero quaternion")
    arr = arr.copy()
    arr[:, 3:] /= n[:, None]
    return arr


def _read_own(path: Path) -> PoseTrajectory:
    where = str(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise TsvecInputError(f"{where}: file not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise TsvecInputError(f"{where}: not a readable JSON file ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != "tsvec-trajectory":
        raise TsvecInputError(f'{where}: not a tsvec trajectory ("format" != "tsvec-trajectory")')
    if doc.get("version") != 1:
        raise TsvecInputError(f"{where}: unsupported version {doc.get('version')!r} (expected 1)")
    units = doc.get("units")
    if units not in UNITS:
        raise TsvecInputError(f"{where}: units must be one of {UNITS}, got {units!r}")
    if "poses" not in doc:
        raise TsvecInputError(f'{where}: missing key "poses"')
    poses = validate_poses(doc["poses"], where)
    scene = doc.get("scene") if isinstance(doc.get("scene"), dict) else {}
    return PoseTrajectory(poses, units, str(doc.get("frame", "object")), scene, where)


def read_trajectory(path: str | Path) -> PoseTrajectory:
    """Read and validate a ``tsvec-trajectory`` v1 JSON file.

    Raises:
        TsvecInputError: the file is missing, not JSON, of another format/version, or its poses
            are not a finite (T, 7) array with non-zero quaternions.
    """
    path = Path(path)
    try:  # the core loader, once it exists, is the authority on the format
        from tsvec_core._trajectory_io import load_trajectory  # type: ignore[import-not-found]
    except ImportError:
        return _read_own(path)
    traj = load_trajectory(path)
    poses = getattr(traj, "poses", None)
    units = getattr(traj, "units", None)
    if poses is None or units is None:  # unknown shape of the core result: use ours
        return _read_own(path)
    scene = getattr(traj, "scene", None)
    return PoseTrajectory(
        validate_poses(np.asarray(poses), str(path)),
        str(units),
        str(getattr(traj, "frame", "object")),
        scene if isinstance(scene, dict) else {},
        str(path),
    )
