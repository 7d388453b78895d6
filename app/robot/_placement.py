"""Object placement in the robot base frame, units to metres, and the pose → tool-target map.

A :class:`Placement` maps a point of the **mesh frame** (the mesh file's coordinates and units,
where trajectory files store the path) to the robot base frame::

    p_base = R_bm · (scale · p_mesh) + t_bm,          T_base_mesh = (R_bm, t_bm) as wxyz_xyz

i.e. the mesh is first scaled to metres (``scale``: "m" → 1, "mm" → 1e-3, "unitless" → a
physical size divided by the mesh's longest bounding-box side), then moved rigidly. Poses are
``wxyz_xyz`` arrays named by their frames (``Ts_mesh_waypoint``: the planned tool pose of each
waypoint in the mesh frame; ``Ts_base_tool``: the pen-tip targets). Placement files (and the
joint file's ``placement``) keep their key ``"T_base_object"`` for ``T_base_mesh``.

**Pen convention.** A planner pose has its z-axis along the *outward* surface normal and its
position on the surface. The pen tip goes to that position with the pen axis (tool z, flange →
tip) pointing *into* the surface, so the tool orientation is the pose rotated by π about its own
x-axis: ``R_tool = R_bm · R_pose · Rx(π)`` (tool x = pose x, tool y = −pose y, tool z = −pose z).
The flange then sits ``pen_length`` outside the surface along the normal: the arm stays outside.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tsvec_core import TsvecInputError, so3_matrix_from_wxyz, so3_wxyz_from_matrix

UNIT_SCALE = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}
# Rotation taking the mesh's "up" axis to base +z (π/2 about base x for +y: y → z, z → −y).
_UP_AXES = {
    "+z": np.eye(3),
    "+y": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),
    "-y": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),
    "+x": np.array([[0, 0, -1.0], [0, 1, 0], [1, 0, 0]]),
}
RX_PI = np.diag([1.0, -1.0, -1.0])

DEFAULT_DISTANCE = 0.5  # m, object centre in front of the base (+x)
# m, bottom of the object: on a 0.45 m stand on the robot's table. Lower, a horizontal pen on
# the side facing the robot drives the Panda's wrist into the table or a twisted, near-singular
# branch (see docs/robot.md); here the near side is within reach with joint-limit margin.
DEFAULT_BOTTOM_Z = 0.45


def unit_scale(units: str, *, size_m: float | None = None, extent: float | None = None) -> float:
    """Mesh units → metres: "m" → 1, "mm" → 1e-3, "unitless" → ``size_m / extent``.

    ``extent`` is the longest bounding-box side of the object in mesh units; ``size_m`` the
    physical length (m) the user gives it.
    """
    if units in UNIT_SCALE:
        return UNIT_SCALE[units]
    if units != "unitless":
        raise TsvecInputError(f"units: expected 'm', 'cm', 'mm' or 'unitless', got {units!r}")
    if size_m is None:
        raise TsvecInputError("units 'unitless': give the object's physical size (--size-m S)")
    if not (np.isfinite(size_m) and 0 < size_m <= 2.0):
        raise TsvecInputError(f"size_m: must be in (0, 2] m, got {size_m}")
    if extent is None or not extent > 0:
        raise TsvecInputError("units 'unitless': the object's extent is unknown or zero")
    return float(size_m) / float(extent)


@dataclass(frozen=True)
class Placement:
    """The object in the robot base frame.

    Attributes:
        T_base_mesh: (7,) SE(3) ``wxyz_xyz`` of the mesh frame (scaled to metres) in the base
            frame.
        scale: mesh units → metres.
    """

    T_base_mesh: np.ndarray
    scale: float = 1.0

    def __post_init__(self) -> None:
        T = np.asarray(self.T_base_mesh, float).reshape(-1)
        if T.shape != (7,) or not np.all(np.isfinite(T)) or np.linalg.norm(T[:4]) < 1e-9:
            raise TsvecInputError(f"placement: T_base_mesh must be a finite wxyz_xyz (7,), got {T}")
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise TsvecInputError(f"placement: scale must be positive, got {self.scale}")
        T = T.copy()
        T[:4] /= np.linalg.norm(T[:4])
        object.__setattr__(self, "T_base_mesh", T)
        object.__setattr__(self, "scale", float(self.scale))

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) R_bm."""
        return so3_matrix_from_wxyz(self.T_base_mesh[:4])

    @property
    def translation(self) -> np.ndarray:
        """(3,) t_bm (m)."""
        return self.T_base_mesh[4:].copy()

    def as_matrix(self) -> np.ndarray:
        """(4, 4) homogeneous T_base_mesh (rigid part; the scale is separate)."""
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.rotation, self.translation
        return T

    @staticmethod
    def from_matrix(T: np.ndarray, scale: float = 1.0) -> Placement:
        T = np.asarray(T, float)
        if T.shape != (4, 4):
            raise TsvecInputError(f"placement: expected a 4x4 matrix, got shape {T.shape}")
        return Placement(np.concatenate([so3_wxyz_from_matrix(T[:3, :3]), T[:3, 3]]), scale)

    def to_base(self, points_mesh: np.ndarray) -> np.ndarray:
        """(N, 3) mesh-frame points (mesh units) → (N, 3) base-frame points (m)."""
        return (self.scale * np.asarray(points_mesh, float)) @ self.rotation.T + self.translation

    def to_mesh(self, points_base: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`to_base`: (N, 3) base points (m) → mesh frame (mesh units)."""
        return ((np.asarray(points_base, float) - self.translation) @ self.rotation) / self.scale

    def moved(self, dxyz=(0.0, 0.0, 0.0), dyaw_deg: float = 0.0, pivot=None) -> Placement:
        """This placement yawed by ``dyaw_deg`` about the base z-axis through ``pivot`` (base
        frame, default the object origin) and then translated by ``dxyz`` (m, base frame)."""
        c, s = np.cos(np.deg2rad(dyaw_deg)), np.sin(np.deg2rad(dyaw_deg))
        Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        pivot = self.translation if pivot is None else np.asarray(pivot, float)
        T = np.eye(4)
        T[:3, :3] = Rz @ self.rotation
        T[:3, 3] = Rz @ (self.translation - pivot) + pivot + np.asarray(dxyz, float)
        return Placement.from_matrix(T, self.scale)

    def to_dict(self) -> dict:
        return {"T_base_object": [float(v) for v in self.T_base_mesh], "scale": self.scale}

    @staticmethod
    def from_dict(d: dict, where: str = "placement") -> Placement:
        if not isinstance(d, dict) or "T_base_object" not in d:
            raise TsvecInputError(f'{where}: expected an object with "T_base_object" (and "scale")')
        T = np.asarray(d["T_base_object"], float)
        scale = float(d.get("scale", 1.0))
        if T.shape == (4, 4):
            return Placement.from_matrix(T, scale)
        return Placement(T, scale)


def _rotated_bounds(bounds: np.ndarray, R: np.ndarray, scale: float) -> np.ndarray:
    b = np.asarray(bounds, float)
    corners = np.array(
        [[b[i, 0], b[j, 1], b[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    )
    c = (scale * corners) @ R.T
    return np.stack([c.min(0), c.max(0)])


def placement_at(
    bounds: np.ndarray,
    scale: float,
    center_xy: tuple[float, float] = (DEFAULT_DISTANCE, 0.0),
    bottom_z: float = DEFAULT_BOTTOM_Z,
    yaw_deg: float = 0.0,
    up_axis: str = "+y",
) -> Placement:
    """Stand the object upright (mesh ``up_axis`` → base +z), yaw it by ``yaw_deg`` about base z,
    and put its bounding-box centre at ``center_xy`` with its bottom at ``bottom_z`` (m).

    Args:
        bounds: (2, 3) mesh-frame bounding box (mesh units) of the object (or of the path).
    """
    if up_axis not in _UP_AXES:
        raise TsvecInputError(f"up_axis: expected one of {sorted(_UP_AXES)}, got {up_axis!r}")
    c, s = np.cos(np.deg2rad(yaw_deg)), np.sin(np.deg2rad(yaw_deg))
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ _UP_AXES[up_axis]
    rb = _rotated_bounds(bounds, R, scale)
    centre = 0.5 * (rb[0] + rb[1])
    t = np.array([center_xy[0] - centre[0], center_xy[1] - centre[1], bottom_z - rb[0, 2]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return Placement.from_matrix(T, scale)


def default_placement(bounds: np.ndarray, scale: float, *, up_axis: str = "+y") -> Placement:
    """The default: upright (mesh ``up_axis`` → base +z), bounding-box centre 0.5 m in front of
    the base (x = 0.5, y = 0), bottom at z = 0.45 m."""
    return placement_at(bounds, scale, up_axis=up_axis)


def parse_placement(
    text: str, bounds: np.ndarray, scale: float, *, up_axis: str = "+y"
) -> Placement:
    """Parse ``--placement``: a JSON file/string (:meth:`Placement.from_dict`, its ``scale``
    overridden by ``scale``) or ``"x,y,z,yaw_deg"``: bounding-box centre at (x, y) m, bottom at
    z m, yaw in degrees about base z (see :func:`placement_at`)."""
    text = text.strip()
    p = Path(text)
    if text.startswith("{") or (p.suffix == ".json" and p.exists()):
        try:
            d = json.loads(text if text.startswith("{") else p.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise TsvecInputError(f"--placement: not valid JSON ({e})") from None
        pl = Placement.from_dict(d, "--placement")
        return Placement(pl.T_base_mesh, scale)
    if p.suffix == ".json":
        raise TsvecInputError(f"--placement: file not found: {text}")
    parts = text.split(",")
    try:
        vals = [float(v) for v in parts]
    except ValueError:
        vals = []
    if len(vals) != 4 or not all(np.isfinite(vals)):
        raise TsvecInputError(f'--placement: expected "x,y,z,yaw_deg" or JSON, got {text!r}')
    x, y, z, yaw = vals
    return placement_at(bounds, scale, (x, y), z, yaw, up_axis)


def poses_to_tool_targets(placement: Placement, Ts_mesh_waypoint: np.ndarray) -> np.ndarray:
    """Planner poses → pen-tip targets in the base frame.

    Args:
        Ts_mesh_waypoint: (T, 7) ``wxyz_xyz`` planned poses in the mesh frame (mesh units),
            z outward.

    Returns:
        ``Ts_base_tool`` (T, 7) ``wxyz_xyz`` in the base frame (m): position
        ``placement.to_base(p)`` and orientation ``R_bm · R_pose · Rx(π)`` (tool z into the
        surface).
    """
    T = np.asarray(Ts_mesh_waypoint, float)
    R = placement.rotation @ so3_matrix_from_wxyz(T[:, :4]) @ RX_PI
    return np.concatenate([so3_wxyz_from_matrix(R), placement.to_base(T[:, 4:])], axis=1)
