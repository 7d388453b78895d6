"""The studio's scene and run as the Robot tab sees them: mesh frame and units, and the upright
placement's numbers (pure functions, no GUI).

Frames: the studio plans in the scene's normalised **object** frame (``[0, 1]^3``); the robot
works in the **mesh** frame (the mesh file's coordinates and units), which
:meth:`tsvec_core.Scene.to_mesh` / :meth:`~tsvec_core.Scene.poses_to_mesh` map to.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import trimesh

from tsvec_core import TsvecInputError, so3_matrix_from_wxyz

from ._placement import _UP_AXES, Placement


@dataclasses.dataclass(frozen=True)
class RobotObject:
    """The studio's current scene in the mesh frame.

    Attributes:
        key: (generation, id(scene)): changes on a new scene and on a units edit (which makes
            a new Scene).
        generation: the studio's scene generation (runs carry theirs).
        name, units: of the scene.
        mesh: the mesh in the mesh frame and units (None for a cloud without mesh).
        points: (P, 3) scene points in the mesh frame (drawn when there is no mesh).
        bounds: (2, 3) bounding box in mesh units; extent: its longest side.
        scene: the :class:`tsvec_core.Scene` (maps object-frame poses to the mesh frame);
            holding it also keeps ``id(scene)`` of the key from being reused.
    """

    key: tuple
    generation: int
    name: str
    units: str
    mesh: trimesh.Trimesh | None
    points: np.ndarray
    bounds: np.ndarray
    extent: float
    scene: Any = dataclasses.field(repr=False, default=None)


def scene_key(prepared: Any) -> tuple | None:
    """The :attr:`RobotObject.key` a ``PreparedScene`` would give (None without a scene)."""
    sc = getattr(prepared, "scene", None)
    return None if sc is None else (int(prepared.generation), id(sc))


def robot_object(prepared: Any) -> RobotObject | None:
    """The :class:`RobotObject` of a studio ``PreparedScene`` (None if there is none)."""
    key = scene_key(prepared)
    if key is None:
        return None
    sc = prepared.scene
    pts = sc.to_mesh(sc.points)
    mesh = None
    m = sc.mesh
    if m is not None and len(m.faces):
        mesh = trimesh.Trimesh(sc.to_mesh(m.vertices), np.asarray(m.faces), process=False)
        bounds = np.asarray(mesh.bounds, float)
    else:
        bounds = np.stack([pts.min(0), pts.max(0)])
    return RobotObject(
        key=key,
        generation=int(prepared.generation),
        name=str(sc.name),
        units=str(sc.units),
        mesh=mesh,
        points=pts,
        bounds=bounds,
        extent=float(np.max(bounds[1] - bounds[0])),
        scene=sc,
    )


def run_Ts_mesh_waypoint(run: Any, obj: RobotObject) -> np.ndarray:
    """A studio run's best trajectory as ``Ts_mesh_waypoint`` (T, 7) ``wxyz_xyz`` in the mesh
    frame and units (what :func:`app.robot.replay_ik` takes), unit quaternions."""
    T = obj.scene.poses_to_mesh(np.asarray(run.best_poses, float))
    n = np.linalg.norm(T[:, :4], axis=1, keepdims=True)
    if np.any(n < 1e-9) or not np.all(np.isfinite(T)):
        raise TsvecInputError("the selected run has non-finite poses or zero quaternions")
    T[:, :4] /= n
    return T


def same_scene(run: Any, obj: RobotObject | None) -> bool:
    """Whether ``run`` was planned on ``obj``'s scene (runs without a generation always are)."""
    return obj is not None and getattr(run, "generation", obj.generation) == obj.generation


def corners(bounds: np.ndarray) -> np.ndarray:
    """(8, 3) corners of a (2, 3) bounding box."""
    b = np.asarray(bounds, float)
    return np.array([[b[i, 0], b[j, 1], b[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])


def placement_params(pl: Placement, bounds: np.ndarray, up_axis: str) -> tuple[float, ...]:
    """Inverse of :func:`app.robot.placement_at` for an upright placement: ``(x, y, z, yaw_deg)``
    = bounding-box centre (x, y), bottom z (m) and yaw about base z."""
    Rz = pl.rotation @ _UP_AXES[up_axis].T
    yaw = float(np.rad2deg(np.arctan2(Rz[1, 0], Rz[0, 0])))
    cb = pl.to_base(corners(bounds))
    c = 0.5 * (cb.min(0) + cb.max(0))
    return float(c[0]), float(c[1]), float(cb[:, 2].min()), yaw


def yaw_wxyz(yaw_deg: float) -> np.ndarray:
    """(4,) quaternion of a yaw about z."""
    h = 0.5 * np.deg2rad(yaw_deg)
    return np.array([np.cos(h), 0.0, 0.0, np.sin(h)])


def yaw_of_wxyz(wxyz: np.ndarray) -> float:
    """The yaw (deg) about z of a rotation (its x-axis projected on the xy-plane)."""
    R = so3_matrix_from_wxyz(np.asarray(wxyz, float))
    return float(np.rad2deg(np.arctan2(R[1, 0], R[0, 0])))


def normals_base(pl: Placement, Ts_mesh_waypoint: np.ndarray) -> np.ndarray:
    """(T, 3) outward surface normals (the poses' z-axes) in the base frame."""
    return so3_matrix_from_wxyz(Ts_mesh_waypoint[:, :4])[:, :, 2] @ pl.rotation.T


def lifted(pl: Placement, Ts_mesh_waypoint: np.ndarray, d: float) -> np.ndarray:
    """(T, 3) base-frame waypoint positions lifted ``d`` m along the outward normal: the drawn
    path and markers sit just off the surface."""
    return pl.to_base(Ts_mesh_waypoint[:, 4:]) + d * normals_base(pl, Ts_mesh_waypoint)
