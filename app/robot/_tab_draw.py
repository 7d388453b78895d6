"""The Robot tab's 3D scene: the base frame node, the arm, the placed object, path and markers.

Everything lives under the viser node ``/robot``, whose frame **is the robot base frame**
(metres, z up). ``/robot`` is rotated so that base +z is the studio's up axis and offset
``ROBOT_OFFSET`` to the side of the studio's unit cube, so the robot scene never overlaps the
planning scene. :class:`RobotDrawing` owns those nodes and the drawing's own
:class:`~app.robot.PandaModel` (no object), so drawing never races the IK's model.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import numpy as np
import trimesh
import viser

from tsvec_core import so3_matrix_from_wxyz, so3_wxyz_from_matrix

from ._model import PandaModel, body_poses, cluster_vertices, load_panda, robot_visuals
from ._placement import Placement
from ._tab_object import RobotObject, corners, yaw_wxyz

ROOT = "/robot"
ROBOT_OFFSET = 2.0  # how far (studio units) the robot base sits beside the unit cube
PATH_RGB = (255, 140, 0)  # planned path (the studio's "best" orange)
TRACE_RGB = (200, 0, 200)  # pen-tip trace (magenta)
BAD_RGB = (230, 20, 20)


def _up_vector(name: str) -> np.ndarray:
    v = np.zeros(3)
    v["xyz".index(name[-1])] = -1.0 if name.startswith("-") else 1.0
    return v


def root_pose(up_name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(wxyz, position)`` of ``/robot`` (the base frame) in the studio's world.

    Base +z → the studio's up axis ``u``, base +x → a horizontal axis ``a`` (x, or y when up is
    ±x). The base stands on the floor of the unit cube (where the studio's object lies),
    ``ROBOT_OFFSET`` from the centre of its bottom face along −a.
    """
    u = _up_vector(up_name)
    a = np.array([1.0, 0, 0]) if abs(u[0]) < 0.5 else np.array([0, 1.0, 0])
    R = np.stack([a, np.cross(u, a), u], axis=1)
    c = np.full(3, 0.5)
    return so3_wxyz_from_matrix(R), c - 0.5 * u - ROBOT_OFFSET * a


def display_mesh(mesh: trimesh.Trimesh, cell: float) -> trimesh.Trimesh:
    """A lighter copy of a face-coloured mesh for the browser: vertex clustering on a ``cell``
    (m) grid (each cluster at its vertices' mean), degenerate and duplicate faces dropped.

    The menagerie visual meshes have ~127k triangles; software WebGL (headless or GPU-less
    browsers) renders them slowly enough to make the whole page sluggish. ``cell <= 0``
    returns ``mesh`` unchanged.
    """
    if cell <= 0:
        return mesh
    nv, nf, kept = cluster_vertices(mesh.vertices, mesh.faces, cell, return_index=True)
    out = trimesh.Trimesh(nv, nf, process=False)
    colors = np.asarray(mesh.visual.face_colors)[kept]
    out.visual = trimesh.visual.ColorVisuals(out, face_colors=colors)
    return out


def segments(p: np.ndarray) -> np.ndarray:
    """(N, 3) polyline → (N−1, 2, 3) float32 segments (a single point becomes a tiny one)."""
    p = np.asarray(p, np.float32)
    if len(p) < 2:
        p = np.concatenate([p, p + 1e-6])
    return np.stack([p[:-1], p[1:]], axis=1)


class RobotDrawing:
    """The nodes under ``/robot`` and the drawing's arm model.

    Args:
        server: the studio's viser server.
        mesh_cell: display decimation of the arm meshes (m), see :func:`display_mesh`.
    """

    def __init__(self, server: viser.ViserServer, mesh_cell: float) -> None:
        self.server = server
        self.mesh_cell = float(mesh_cell)
        self._lock = threading.Lock()
        self.root: Any = None
        self.arm: dict[str, Any] = {}  # body name -> viser mesh handle
        self.model: PandaModel | None = None
        self.pen: float | None = None
        self.gizmo: Any = None

    # ---- static parts and the arm --------------------------------------------------------
    def draw_static(self, up_name: str, visible: bool) -> None:
        """The base frame node (moved, never re-added: that could drop its children), the floor
        grid and the base axes."""
        wxyz, pos = root_pose(up_name)
        if self.root is not None:
            self.root.wxyz, self.root.position, self.root.visible = wxyz, pos, visible
            return
        sc = self.server.scene
        self.root = sc.add_frame(ROOT, show_axes=False, wxyz=wxyz, position=pos, visible=visible)
        sc.add_grid(
            f"{ROOT}/floor",
            width=1.6,
            height=1.6,
            plane="xy",
            cell_size=0.1,
            section_size=0.5,
            position=(0.3, 0.0, 0.0),
        )
        sc.add_frame(f"{ROOT}/base_axes", axes_length=0.12, axes_radius=0.004)

    def draw_arm(self, pen: float, q: np.ndarray | None = None) -> None:
        """(Re)draw the arm for a pen of ``pen`` m at joints ``q`` (default home); after the
        first time only the pen mesh is replaced, and only when the length changes."""
        with self._lock:
            if self.pen is not None and abs(self.pen - pen) < 1e-12:
                return
            first = self.model is None
            self.model = load_panda(pen, table_z=None)
            self.pen = pen
            vis = robot_visuals(self.model)
            poses = body_poses(self.model, self.model.q_home if q is None else q)
        for name, mesh in vis:
            if not first and name != "pen":
                continue
            wxyz, xyz = poses[name]
            self.arm[name] = self.server.scene.add_mesh_trimesh(
                f"{ROOT}/arm/{name}",
                display_mesh(mesh, self.mesh_cell),
                wxyz=wxyz,
                position=xyz,
                cast_shadow=False,  # shadows double the (software) rendering cost
                receive_shadow=False,
            )

    def warm_model(self) -> PandaModel | None:
        """The drawing's model (for building the reachability map early), or None."""
        with self._lock:
            return self.model

    def pose_arm(self, names, wxyz: np.ndarray, xyz: np.ndarray, tip: np.ndarray) -> None:
        """Put the bodies ``names`` at ``wxyz`` (B, 4), ``xyz`` (B, 3) and the tip marker at
        ``tip`` (3,), in one message."""
        with self.server.atomic():
            for i, name in enumerate(names):
                h = self.arm.get(name)
                if h is not None:
                    h.wxyz, h.position = wxyz[i], xyz[i]
            self.server.scene.add_icosphere(
                f"{ROOT}/tip", radius=0.004, color=TRACE_RGB, position=tip
            )

    # ---- the object and what lies on it --------------------------------------------------
    def draw_object(self, obj: RobotObject, pl: Placement) -> None:
        """The object at its physical size at ``pl``, and a stand from the table up to its
        bottom when it floats."""
        sc = self.server.scene
        sc.add_frame(
            f"{ROOT}/object", show_axes=False, wxyz=pl.T_base_mesh[:4], position=pl.T_base_mesh[4:]
        )
        if obj.mesh is not None:
            sc.add_mesh_simple(
                f"{ROOT}/object/mesh",
                vertices=(np.asarray(obj.mesh.vertices) * pl.scale).astype(np.float32),
                faces=np.asarray(obj.mesh.faces, np.uint32),
                color=(222, 222, 230),
            )
        else:
            sc.add_point_cloud(
                f"{ROOT}/object/mesh",
                points=(obj.points * pl.scale).astype(np.float32),
                colors=(150, 150, 160),
                point_size=0.003,
            )
        cb = pl.to_base(corners(obj.bounds))
        lo, hi = cb.min(0), cb.max(0)
        if lo[2] > 0.01:
            sc.add_box(
                f"{ROOT}/stand",
                color=(190, 170, 140),
                dimensions=(hi[0] - lo[0], hi[1] - lo[1], lo[2]),
                position=(0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), 0.5 * lo[2]),
                opacity=0.6,
            )
        else:
            sc.remove_by_name(f"{ROOT}/stand")

    def draw_path(self, points: np.ndarray | None) -> None:
        """The planned path (base frame, (T, 3)); None removes it."""
        self._line("path", points, PATH_RGB)

    def draw_trace(self, points: np.ndarray | None) -> None:
        """The pen-tip trace of a replay (base frame, (T, 3)); None removes it."""
        self._line("trace", points, TRACE_RGB)

    def _line(self, name: str, points: np.ndarray | None, rgb: tuple[int, int, int]) -> None:
        if points is None:
            self.server.scene.remove_by_name(f"{ROOT}/{name}")
            return
        self.server.scene.add_line_segments(
            f"{ROOT}/{name}", segments(points), colors=rgb, thickness=3.0, thickness_units="screen"
        )

    def draw_bad(self, points: np.ndarray | None) -> None:
        """Red markers on the failing waypoints (base frame, (n, 3)); None or empty removes."""
        if points is None or len(points) == 0:
            self.server.scene.remove_by_name(f"{ROOT}/bad")
            return
        self.server.scene.add_point_cloud(
            f"{ROOT}/bad",
            points=np.asarray(points, np.float32),
            colors=BAD_RGB,
            point_size=0.006,
            point_shape="circle",
        )

    def remove(self, *names: str) -> None:
        """Remove the nodes ``/robot/<name>``."""
        for n in names:
            self.server.scene.remove_by_name(f"{ROOT}/{n}")

    # ---- the placement gizmo -------------------------------------------------------------
    def draw_gizmo(
        self, xyz: tuple[float, float, float] | None, yaw_deg: float, on_update: Callable
    ) -> None:
        """The placement gizmo at ``xyz`` with ``yaw_deg`` (created once, then moved); ``xyz``
        None removes it. ``on_update(event)`` is called when the user drags it."""
        if xyz is None:
            self.server.scene.remove_by_name(f"{ROOT}/gizmo")
            self.gizmo = None
            return
        if self.gizmo is not None:
            self.gizmo.position, self.gizmo.wxyz = xyz, yaw_wxyz(yaw_deg)
            return
        g = self.server.scene.add_transform_controls(
            f"{ROOT}/gizmo", scale=0.2, position=xyz, wxyz=yaw_wxyz(yaw_deg), depth_test=False
        )
        g.on_update(on_update)
        self.gizmo = g


def robot_camera(client: Any, up_name: str) -> None:
    """Point ``client``'s camera at the robot and the object."""
    wxyz, pos = root_pose(up_name)
    R = so3_matrix_from_wxyz(wxyz)
    # From the robot's right, a little behind it: the arm and the object's side that faces
    # the robot (where the default placement expects the path) are both in view.
    look = R @ np.array([0.3, 0.0, 0.45]) + pos
    eye = R @ np.array([-0.15, -1.15, 0.95]) + pos
    client.camera.up_direction = tuple(R[:, 2])
    client.camera.position = tuple(eye)
    client.camera.look_at = tuple(look)
