"""The planner's pose trajectory as the robot part needs it, read by the core's validating loader
(:func:`tsvec_core._trajectory_io.load_trajectory`: JSON, NPZ or CSV, ``tsvec-trajectory`` v1).

``poses`` rows are ``[x, y, z, qw, qx, qy, qz]`` in the **mesh frame and units**; the quaternion
is the tool orientation with its z-axis along the outward surface normal.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tsvec_core import TsvecInputError, load_trajectory


@dataclass(frozen=True)
class PoseTrajectory:
    """A planned tool path: ``poses`` (T, 7) ``[x, y, z, qw, qx, qy, qz]`` (unit quaternions),
    ``units`` ("m", "mm", "cm", "unitless"), ``frame``, ``scene`` (name, sha256, ...)."""

    poses: np.ndarray
    units: str
    frame: str = "object"
    scene: dict = field(default_factory=dict)
    source: str = ""

    @property
    def positions(self) -> np.ndarray:
        """(T, 3) positions in mesh units."""
        return self.poses[:, :3]

    @property
    def wxyz_xyz(self) -> np.ndarray:
        """(T, 7) jaxlie ``wxyz_xyz`` order."""
        return np.concatenate([self.poses[:, 3:], self.poses[:, :3]], axis=1)


def read_trajectory(path: str | Path) -> PoseTrajectory:
    """Read a trajectory file; TsvecInputError (naming the file) when it is malformed."""
    traj = load_trajectory(path)
    poses = np.asarray(traj.poses, float).copy()
    n = np.linalg.norm(poses[:, 3:], axis=1)
    if np.any(n < 1e-6):
        raise TsvecInputError(f"{path}: pose {int(np.argmin(n))} has a zero quaternion")
    poses[:, 3:] /= n[:, None]
    return PoseTrajectory(poses, str(traj.units), str(traj.frame), dict(traj.scene), str(path))
