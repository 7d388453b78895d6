"""ROI painting on a point cloud: server-side ray casting, brush, rectangle select, undo/redo.

The browser only sends click rays (``ray_origin``, ``ray_direction`` in world coordinates) and
normalised rectangle corners; every geometric decision is made here. The studio shows the scene in
the planner's object frame (``p_obj = (p_mesh - offset) / scale``), so world == object frame and
all lengths below are object units unless a name says otherwise.

Conventions
-----------
* ROI weights: ``roi`` is a float32 array ``(P,)`` in ``[0, 1]`` (the benchmark files store the
  green channel, so weights need not be binary). Painting writes 1, erasing writes 0. A point
  counts as painted when ``roi > ROI_THRESHOLD`` (the benchmark's ``green > 0.1`` rule).
* Cameras follow viser/OpenCV: ``R_world_camera`` from ``wxyz``; the camera looks along +z, image
  x to the right, image y down; screen coordinates are normalised to ``[0, 1]`` with ``(0, 0)``
  the upper-left corner; ``fov`` is the vertical field of view in radians and ``aspect`` is
  width / height.
"""

from __future__ import annotations

import dataclasses
import threading

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from tsvec_core import so3_matrix_from_wxyz, so3_wxyz_from_matrix

ROI_THRESHOLD = 0.1
"""A point is in the ROI when its weight exceeds this (the benchmark's ``green > 0.1``)."""

BRUSH_SPACINGS = 5.0
"""Default brush radius in surface spacings (:attr:`SurfacePicker.surface_spacing`): a dab of
about ``pi * 5**2 ~ 80`` points, a patch that reads as one solid spot rather than a few dots."""

# Points whose normal turns away from the brush's hit normal by more than ~107 degrees are not
# painted: a round brush on a thin plate must not bleed onto the opposite face, while points
# across a 90-degree rim (the pot's edge) still are.
_BRUSH_NORMAL_COS = -0.3


@dataclasses.dataclass(frozen=True)
class CameraView:
    """A pinhole view as a viser client reports it.

    Attributes:
        position: ``(3,)`` camera centre in world coordinates.
        wxyz: ``(4,)`` orientation ``R_world_camera`` (OpenCV axes: +z forward, +y down).
        fov: vertical field of view, radians.
        aspect: image width / height.
    """

    position: np.ndarray
    wxyz: np.ndarray
    fov: float
    aspect: float

    @staticmethod
    def from_viser(camera) -> CameraView:
        """Copy the fields of a ``viser.CameraHandle`` (read once, so the view is consistent)."""
        return CameraView(
            position=np.asarray(camera.position, dtype=np.float64).copy(),
            wxyz=np.asarray(camera.wxyz, dtype=np.float64).copy(),
            fov=float(camera.fov),
            aspect=float(camera.aspect),
        )

    @staticmethod
    def look_at(
        position: np.ndarray, target: np.ndarray, up: np.ndarray, fov: float, aspect: float
    ) -> CameraView:
        """Camera at ``position`` looking at ``target`` with image-up close to ``up``."""
        position = np.asarray(position, dtype=np.float64)
        forward = np.asarray(target, dtype=np.float64) - position
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, np.asarray(up, dtype=np.float64))
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        R = np.stack([right, down, forward], axis=1)  # columns: camera x, y, z in world
        q = so3_wxyz_from_matrix(R)
        return CameraView(position=position, wxyz=q, fov=float(fov), aspect=float(aspect))

    @property
    def R_world_camera(self) -> np.ndarray:
        return so3_matrix_from_wxyz(self.wxyz)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points ``(P, 3)`` to screen coords ``(P, 2)`` in [0, 1] and depth ``(P,)``.

        ``u = 1/2 + x / (2 z tan(fov/2) aspect)``, ``v = 1/2 + y / (2 z tan(fov/2))`` with
        ``(x, y, z) = R^T (p - c)``. Points behind the camera get depth <= 0 (their uv is garbage).
        """
        p_cam = (np.asarray(points, dtype=np.float64) - self.position) @ self.R_world_camera
        z = p_cam[:, 2]
        safe_z = np.where(np.abs(z) < 1e-12, 1e-12, z)
        t = np.tan(self.fov / 2.0)
        u = 0.5 + p_cam[:, 0] / (2.0 * safe_z * t * self.aspect)
        v = 0.5 + p_cam[:, 1] / (2.0 * safe_z * t)
        return np.stack([u, v], axis=1), z

    def ray(self, uv: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
        """World ray ``(origin (3,), unit direction (3,))`` through the screen point ``uv``."""
        t = np.tan(self.fov / 2.0)
        d_cam = np.array([(uv[0] - 0.5) * 2.0 * t * self.aspect, (uv[1] - 0.5) * 2.0 * t, 1.0])
        d = self.R_world_camera @ d_cam
        return self.position.copy(), d / np.linalg.norm(d)


@dataclasses.dataclass(frozen=True)
class Hit:
    """Where a ray met the surface: ``point (3,)``, unit ``normal (3,)`` and ray ``distance``."""

    point: np.ndarray
    normal: np.ndarray
    distance: float


class SurfacePicker:
    """Ray casting and point selection on one scene (object frame).

    Uses the triangle mesh (embree, via trimesh) when the scene has one, else picks the cloud
    point nearest to the ray (within ``pick_tolerance``) that is closest to the camera, so that
    point-cloud-only benchmark scenes can be painted too.

    Args:
        points: ``(P, 3)`` cloud in object coordinates.
        normals: ``(P, 3)`` unit normals or None.
        mesh: the surface in object coordinates, or None.
    """

    def __init__(
        self, points: np.ndarray, normals: np.ndarray | None, mesh: trimesh.Trimesh | None
    ) -> None:
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        if self.points.ndim != 2 or self.points.shape[1] != 3 or len(self.points) == 0:
            raise ValueError(f"points must be (P, 3) with P > 0, got {self.points.shape}")
        self.normals = None if normals is None else np.asarray(normals, dtype=np.float64)
        self.mesh = mesh if mesh is not None and len(mesh.faces) > 0 else None
        self._tree = cKDTree(self.points)
        # Mean nearest-neighbour spacing sets the point-picking tolerance and the occlusion slack.
        sample = self.points[:: max(1, len(self.points) // 2000)]
        d, _ = self._tree.query(sample, k=9)  # missing neighbours (P < 9) come back as inf
        self.spacing = float(np.mean(d[:, 1])) if len(self.points) > 1 else 1e-3
        # The nearest neighbour of an evenly sampled surface is ~half the distance between
        # rows of points; what a brush covers is set by the area per point instead.
        if self.mesh is not None and float(self.mesh.area) > 0:
            area_per_point = float(self.mesh.area) / len(self.points)
        elif len(self.points) > 8:  # the disc through the 8th neighbour holds ~8 points
            area_per_point = float(np.mean(np.pi * d[:, 8] ** 2 / 8.0))
        else:
            area_per_point = self.spacing**2
        self.surface_spacing = float(np.sqrt(area_per_point))
        """Side of the square of surface each point stands for (object units)."""
        self._intersector = None
        if self.mesh is not None:
            try:
                from trimesh.ray.ray_pyembree import RayMeshIntersector

                self._intersector = RayMeshIntersector(self.mesh)
            except Exception:  # embree missing: trimesh's pure-python caster is slower but works
                self._intersector = trimesh.ray.ray_triangle.RayMeshIntersector(self.mesh)

    # ---- picking -------------------------------------------------------------------------
    def pick(self, origin: np.ndarray, direction: np.ndarray) -> Hit | None:
        """First surface hit along a ray, or None when it misses the object."""
        o = np.asarray(origin, dtype=np.float64).reshape(1, 3)
        d = np.asarray(direction, dtype=np.float64).reshape(1, 3)
        n = np.linalg.norm(d)
        if not np.isfinite(n) or n == 0 or not np.all(np.isfinite(o)):
            return None
        d = d / n
        if self._intersector is not None:
            loc, _, tri = self._intersector.intersects_location(o, d, multiple_hits=False)
            if len(loc) == 0:
                return None
            normal = np.asarray(self.mesh.face_normals[tri[0]], dtype=np.float64)
            if normal @ d[0] > 0:  # seen from behind (open mesh / inner wall): face the viewer
                normal = -normal
            return Hit(
                point=loc[0].copy(), normal=normal, distance=float(np.linalg.norm(loc[0] - o[0]))
            )
        return self._pick_points(o[0], d[0])

    def _pick_points(self, o: np.ndarray, d: np.ndarray) -> Hit | None:
        rel = self.points - o
        t = rel @ d
        perp2 = np.einsum("ij,ij->i", rel, rel) - t * t
        tol = 1.5 * self.spacing
        ok = (t > 0) & (perp2 < tol * tol)
        if self.normals is not None:
            ok &= self.normals @ d < 0.2  # only front-facing points
        if not np.any(ok):
            return None
        i = np.flatnonzero(ok)[np.argmin(t[ok])]
        normal = self.normals[i] if self.normals is not None else -d
        return Hit(
            point=self.points[i].copy(), normal=np.asarray(normal, float), distance=float(t[i])
        )

    def lift(self, positions: np.ndarray, amount: float) -> np.ndarray:
        """Move points ``(..., 3)`` by ``amount`` along the normal of their nearest cloud point,
        so that lines drawn on the surface are not hidden inside the rendered mesh."""
        if self.normals is None or amount == 0:
            return np.asarray(positions)
        p = np.asarray(positions, dtype=np.float64)
        _, i = self._tree.query(p.reshape(-1, 3), k=1)
        return p + amount * self.normals[i].reshape(p.shape)

    def default_brush_radius(self) -> float:
        """Brush radius of :data:`BRUSH_SPACINGS` surface spacings (object units)."""
        return BRUSH_SPACINGS * self.surface_spacing

    # ---- selections ----------------------------------------------------------------------
    def brush(self, hit: Hit, radius: float) -> np.ndarray:
        """Points within Euclidean ``radius`` of the hit that face the same side: bool ``(P,)``."""
        mask = np.zeros(len(self.points), dtype=bool)
        if not (radius > 0 and np.isfinite(radius)):
            return mask
        idx = np.asarray(self._tree.query_ball_point(hit.point, r=float(radius)), dtype=np.int64)
        if idx.size and self.normals is not None:
            idx = idx[self.normals[idx] @ hit.normal > _BRUSH_NORMAL_COS]
        mask[idx] = True
        return mask

    def rect(
        self,
        camera: CameraView,
        screen_min: tuple[float, float],
        screen_max: tuple[float, float],
        *,
        visible_only: bool = True,
    ) -> np.ndarray:
        """Points whose projection lies in the screen rectangle: bool ``(P,)``.

        With ``visible_only`` a point must also be seen from the camera: with a mesh, the first
        hit of the ray from the camera to the point must not lie in front of it (slack: a quarter
        point spacing); with normals, the normal must also face the camera.
        """
        uv, depth = camera.project(self.points)
        lo = np.minimum(screen_min, screen_max)
        hi = np.maximum(screen_min, screen_max)
        mask = (depth > 0) & np.all(uv >= lo, axis=1) & np.all(uv <= hi, axis=1)
        if not visible_only or not np.any(mask):
            return mask
        idx = np.flatnonzero(mask)
        to_pt = self.points[idx] - camera.position
        dist = np.linalg.norm(to_pt, axis=1)
        dirs = to_pt / dist[:, None]
        if self._intersector is not None:
            origins = np.repeat(camera.position[None], len(idx), axis=0)
            first = np.full(len(idx), np.inf)
            loc, ray_i, _ = self._intersector.intersects_location(
                origins, dirs, multiple_hits=False
            )
            if len(ray_i):
                first[ray_i] = np.linalg.norm(loc - origins[ray_i], axis=1)
            visible = first >= dist - 0.25 * self.spacing
        else:
            visible = np.ones(len(idx), dtype=bool)
        if self.normals is not None:  # back-facing points are hidden even where grazing
            visible &= np.einsum("ij,ij->i", self.normals[idx], dirs) < 0
        mask[idx[~visible]] = False
        return mask


class RoiEditor:
    """The ROI weights of one scene with an undo/redo history (thread-safe).

    Every edit replaces ``roi`` by a new array (arrays handed out are never mutated later), so the
    GUI and the planner can keep references without copying.
    """

    def __init__(self, n_points: int, roi: np.ndarray | None = None, max_history: int = 100):
        self._lock = threading.Lock()
        self._n = int(n_points)
        self._roi = self._check(roi) if roi is not None else np.zeros(self._n, np.float32)
        self._roi.setflags(write=False)
        self._undo: list[np.ndarray] = []
        self._redo: list[np.ndarray] = []
        self._max_history = int(max_history)

    def _check(self, roi: np.ndarray) -> np.ndarray:
        roi = np.asarray(roi, dtype=np.float32).reshape(-1)
        if roi.shape != (self._n,):
            raise ValueError(f"ROI has {roi.size} weights but the scene has {self._n} points")
        if not np.all(np.isfinite(roi)):
            raise ValueError("ROI weights must be finite")
        return np.clip(roi, 0.0, 1.0).astype(np.float32)

    @property
    def roi(self) -> np.ndarray:
        """Current weights ``(P,)`` float32 in [0, 1] (read-only array)."""
        return self._roi

    @property
    def n_painted(self) -> int:
        return int(np.count_nonzero(self._roi > ROI_THRESHOLD))

    @property
    def can_undo(self) -> bool:
        return bool(self._undo)

    @property
    def can_redo(self) -> bool:
        return bool(self._redo)

    def _commit(self, new: np.ndarray) -> bool:
        """Install ``new`` as the current ROI; returns False (no history entry) if unchanged."""
        if np.array_equal(new, self._roi):
            return False
        self._undo.append(self._roi)
        del self._undo[: -self._max_history]
        self._redo.clear()
        new = new.astype(np.float32, copy=True)
        new.setflags(write=False)
        self._roi = new
        return True

    def apply(self, mask: np.ndarray, erase: bool = False) -> bool:
        """Paint (weight 1) or erase (weight 0) the points in bool ``mask (P,)``."""
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (self._n,):
            raise ValueError(f"mask must have shape ({self._n},), got {mask.shape}")
        with self._lock:
            new = self._roi.copy()
            new[mask] = 0.0 if erase else 1.0
            return self._commit(new)

    def set(self, roi: np.ndarray) -> bool:
        """Replace all weights (e.g. an imported ROI); undoable."""
        roi = self._check(roi)
        with self._lock:
            return self._commit(roi)

    def clear(self) -> bool:
        with self._lock:
            return self._commit(np.zeros(self._n, np.float32))

    def invert(self) -> bool:
        """Painted points become unpainted and vice versa (weights w -> 1 - w)."""
        with self._lock:
            return self._commit(1.0 - self._roi)

    def undo(self) -> bool:
        with self._lock:
            if not self._undo:
                return False
            self._redo.append(self._roi)
            self._roi = self._undo.pop()
            return True

    def redo(self) -> bool:
        with self._lock:
            if not self._redo:
                return False
            self._undo.append(self._roi)
            self._roi = self._redo.pop()
            return True


# ---- ROI files -----------------------------------------------------------------------------
def transfer_roi(
    scene_points: np.ndarray,
    file_points_mesh: np.ndarray,
    file_roi: np.ndarray,
    *,
    offset: np.ndarray,
    scale: float,
    spacing: float,
) -> np.ndarray:
    """ROI weights of a colored cloud (mesh frame) carried to the scene's points (object frame).

    Args:
        scene_points: ``(P, 3)`` the scene's cloud, object frame.
        file_points_mesh: ``(Q, 3)`` the file's points, mesh frame (``p_obj * scale + offset``).
        file_roi: ``(Q,)`` their weights.
        offset, scale: the scene's mesh frame.
        spacing: the scene's point spacing (object units).

    Returns: ``(P,)`` float32 in [0, 1]: each scene point takes the weight of its nearest file
    point when that point lies within ``max(3 * spacing, 0.01)`` object units, else 0.
    """
    fp = (np.asarray(file_points_mesh, dtype=np.float64) - offset) / scale
    d, i = cKDTree(fp).query(np.asarray(scene_points, dtype=np.float64), k=1)
    roi = np.where(d <= max(3.0 * spacing, 0.01), np.asarray(file_roi, dtype=np.float32)[i], 0.0)
    return np.clip(roi, 0.0, 1.0).astype(np.float32)


def roi_ply_bytes(scene, roi: np.ndarray) -> bytes:
    """A scene's ROI ``(P,)`` as a benchmark-format colored PLY, in the mesh frame and units
    (the file "Import ROI" and the benchmark read)."""
    import tempfile
    from pathlib import Path

    from tsvec_core import save_colored_ply

    pts_mesh = np.asarray(scene.points) * float(scene.scale) + np.asarray(scene.offset)
    normals = None if scene.normals is None else np.asarray(scene.normals)
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "roi.ply"
        save_colored_ply(out, pts_mesh, normals, np.asarray(roi))
        return out.read_bytes()
