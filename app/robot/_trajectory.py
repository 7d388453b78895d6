"""The planner's pose trajectory as the robot part needs it, read by the core's validating loader
(:func:`tsvec_core.load_trajectory`: JSON, NPZ or CSV, ``tsvec-trajectory`` v1).

``Ts_mesh_waypoint`` is (T, 7) ``wxyz_xyz`` in the **mesh frame and units** (the file's
coordinates); the quaternion is the tool orientation with its z-axis along the outward surface
normal.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tsvec_core import TsvecInputError, load_trajectory


@dataclass(frozen=True)
class PoseTrajectory:
    """A planned tool path: ``Ts_mesh_waypoint`` (T, 7) ``wxyz_xyz`` (unit quaternions), ``units``
    ("m", "mm", "cm", "unitless"), ``frame`` (the file's frame field), ``scene`` (name, sha256,
    ...)."""

    Ts_mesh_waypoint: np.ndarray
    units: str
    frame: str = "mesh"
    scene: dict = field(default_factory=dict)
    source: str = ""

    @property
    def positions(self) -> np.ndarray:
        """(T, 3) positions in mesh units."""
        return self.Ts_mesh_waypoint[:, 4:]


def read_trajectory(path: str | Path) -> PoseTrajectory:
    """Read a trajectory file; TsvecInputError (naming the file) when it is malformed."""
    traj = load_trajectory(path)
    T = np.asarray(traj.Ts_mesh_waypoint, float).copy()
    n = np.linalg.norm(T[:, :4], axis=1)
    if np.any(n < 1e-6):
        raise TsvecInputError(f"{path}: pose {int(np.argmin(n))} has a zero quaternion")
    T[:, :4] /= n[:, None]
    return PoseTrajectory(T, str(traj.units), str(traj.frame), dict(traj.scene), str(path))
