"""Scene nodes from arrays: each function draws (or removes) one group of viser nodes.

Inputs are numpy arrays in the object frame (the studio's world frame) and display settings;
the functions keep no state and read nothing else. Only the studio's drawing thread calls them
(app/studio/server.py), so no two of them ever configure the same node at once. Node names:
``/scene/*`` the object, ``/plan/*`` the running plan, ``/result/*`` the selected run(s),
``/paint/cursor`` the brush (per browser).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from . import draw
from .painting import ROI_THRESHOLD

PLAN_NODES = ("/plan/particles", "/plan/best")
CURSOR = "/paint/cursor"


def mesh(scene: Any, vertices: np.ndarray | None, faces: np.ndarray | None) -> None:
    """The object's mesh ``(V, 3)``, ``(F, 3)`` in light grey (None: removed)."""
    if vertices is None or faces is None:
        scene.remove_by_name("/scene/mesh")
        return
    scene.add_mesh_simple(
        "/scene/mesh",
        vertices=np.asarray(vertices, dtype=np.float32),
        faces=np.asarray(faces, dtype=np.uint32),
        color=(222, 222, 230),
        flat_shading=False,
    )


def cloud(
    scene: Any,
    pts: np.ndarray | None,
    normals: np.ndarray | None,
    colors: np.ndarray,
    size: float,
    surface_spacing: float,
) -> None:
    """The cloud ``(P, 3)`` as dots of radius ~``size`` colored ``(P, 3)`` uint8 (None:
    removed). With ``normals`` the dots are lifted by their radius, so that none is half hidden
    in the mesh, and above the ROI patch (which sits ``RoiPatch.LIFT_SPACINGS`` spacings up)."""
    if pts is None:
        scene.remove_by_name("/scene/points")
        return
    pts = np.asarray(pts, dtype=np.float32)
    if normals is not None:
        lift = max(0.002, size, 2 * draw.RoiPatch.LIFT_SPACINGS * surface_spacing)
        pts = pts + lift * np.asarray(normals, dtype=np.float32)
    scene.add_point_cloud(
        "/scene/points", points=pts, colors=colors, point_size=float(size), point_shape="circle"
    )


def roi_region(
    scene: Any, roi: np.ndarray | None, picker: Any, patch: draw.RoiPatch | None
) -> None:
    """The painted region ``roi (P,) > ROI_THRESHOLD`` as a solid green patch: the mesh faces
    under it (``patch``), or without one painted dots of the ``picker``'s cloud large enough to
    overlap. ``roi`` None or nothing painted: removed."""
    painted = None if roi is None else np.asarray(roi) > ROI_THRESHOLD
    if painted is None or picker is None or not painted.any():
        scene.remove_by_name("/scene/roi")
        return
    if patch is not None:
        v, f = patch.geometry(roi, ROI_THRESHOLD)
        if len(f):
            scene.add_mesh_simple(
                "/scene/roi",
                vertices=v,
                faces=f,
                color=draw.ROI_PATCH_RGB,
                side="double",
                cast_shadow=False,
                receive_shadow=False,
            )
            return
    size = 0.8 * picker.surface_spacing  # dots ~1.6 spacings wide: neighbours overlap
    pts = picker.points[painted]
    if picker.normals is not None:
        pts = pts + size * picker.normals[painted]
    scene.add_point_cloud(
        "/scene/roi",
        points=pts.astype(np.float32),
        colors=draw.roi_colors(np.asarray(roi)[painted]),
        point_size=float(size),
        point_shape="circle",
    )


def _path(scene: Any, name: str, positions: np.ndarray, color, thickness: float) -> None:
    scene.add_line_segments(
        name,
        draw.polyline_segments(positions),
        colors=color,
        thickness=thickness,
        thickness_units="screen",
    )


def live_plan(scene: Any, particles: np.ndarray | None, best: np.ndarray) -> None:
    """A running plan: every particle's path ``(N, T, 3)`` (None: hidden) and the best
    iterate so far ``(T, 3)``, highlighted."""
    if particles is not None:
        _path(scene, "/plan/particles", particles, draw.PARTICLE_RGB, 2.0)
    else:
        scene.remove_by_name("/plan/particles")
    _path(scene, "/plan/best", best, draw.BEST_RGB, 4.0)


def clear_plan(scene: Any) -> None:
    for name in PLAN_NODES:
        scene.remove_by_name(name)


def clear_result(scene: Any) -> None:
    scene.remove_by_name("/result")


def run_result(
    scene: Any,
    poses: np.ndarray,
    *,
    overlay: Iterable[tuple[int, np.ndarray]] = (),
    show_best: bool = True,
    show_frames: bool = True,
) -> None:
    """The selected run: its best path from poses ``(T, 7)`` wxyz_xyz, the tool z-axes and a
    sparse set of frames; ``overlay`` ``(run_id, (T_i, 3) positions)`` draws other runs of the
    same scene in their own colours."""
    for run_id, positions in overlay:
        color = draw.RUN_COLORS[(run_id - 1) % len(draw.RUN_COLORS)]
        _path(scene, f"/result/overlay/run{run_id}", positions, color, 3.0)
    if show_best:
        _path(scene, "/result/best", poses[:, 4:], draw.BEST_RGB, 4.0)
    if show_frames:
        scene.add_line_segments(
            "/result/zaxes",
            draw.z_axis_segments(poses, length=0.04),
            colors=draw.ZAXIS_RGB,
            thickness=2.0,
            thickness_units="screen",
        )
        every = max(1, len(poses) // 25)
        scene.add_batched_axes(
            "/result/frames",
            batched_wxyzs=poses[::every, :4].astype(np.float32),
            batched_positions=poses[::every, 4:].astype(np.float32),
            axes_length=0.025,
            axes_radius=0.0015,
        )


def cursor(client_scene: Any, point: np.ndarray | None, radius: float = 0.0) -> None:
    """The brush sphere at ``point`` in one browser's scene (None: removed)."""
    if point is None:
        client_scene.remove_by_name(CURSOR)
        return
    client_scene.add_icosphere(
        CURSOR,
        radius=float(radius),
        color=(255, 220, 0),
        opacity=0.25,
        position=tuple(np.asarray(point, dtype=np.float64)),
    )


def camera_pose(
    up: np.ndarray, pts: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(up, position, look_at)`` of the studio's default view of a cloud ``(P, 3)``: a
    three-quarter view from above, far enough that the bounding sphere fills ~85% of the
    (default 75 degree) vertical field of view. Without points: the unit cube."""
    center = np.array([0.5, 0.5, 0.5])
    radius = 0.87
    if pts is not None:
        center = 0.5 * (pts.min(0) + pts.max(0))
        radius = 0.5 * float(np.linalg.norm(pts.max(0) - pts.min(0)))
    side = np.cross(up, [1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0, 0, 1.0])
    side /= np.linalg.norm(side)
    fwd = np.cross(side, up)
    view = 1.6 * side + 0.8 * fwd + 0.9 * up
    pos = center + view / np.linalg.norm(view) * radius / np.sin(np.deg2rad(37.5)) * 1.15
    return up, pos, center


def up_vector(name: str) -> np.ndarray:
    """``"+y"`` -> ``(0, 1, 0)``, ``"-z"`` -> ``(0, 0, -1)`` …"""
    v = np.zeros(3)
    v["xyz".index(name[-1])] = -1.0 if name.startswith("-") else 1.0
    return v
