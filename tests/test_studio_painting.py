"""Server-side ROI painting: ray casting, brush radius, erase, rectangle select, undo/redo."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from app.studio.painting import CameraView, RoiEditor, SurfacePicker


@pytest.fixture(scope="module")
def sphere():
    """Unit-radius icosphere centred at the origin with 2562 vertices used as the cloud."""
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    pts = np.asarray(mesh.vertices)
    return mesh, pts, pts / np.linalg.norm(pts, axis=1, keepdims=True)


@pytest.mark.parametrize("use_mesh", [True, False])
def test_pick_hits_front_surface(sphere, use_mesh):
    mesh, pts, nrm = sphere
    picker = SurfacePicker(pts, nrm, mesh if use_mesh else None)
    hit = picker.pick(np.array([0.0, 0.0, 5.0]), np.array([0.0, 0.0, -1.0]))
    assert hit is not None
    # The mesh is a polyhedron inscribed in the sphere: the hit lies within 1% of z = 1.
    np.testing.assert_allclose(hit.point, [0, 0, 1], atol=1e-2)
    assert hit.distance == pytest.approx(4.0, abs=1e-2)
    assert hit.normal @ np.array([0, 0, 1.0]) > 0.95
    # A ray that passes beside the sphere misses.
    assert picker.pick(np.array([3.0, 0.0, 5.0]), np.array([0.0, 0.0, -1.0])) is None
    # Degenerate rays are rejected instead of raising.
    assert picker.pick(np.array([0.0, 0, 5]), np.zeros(3)) is None
    assert picker.pick(np.array([np.nan, 0, 5]), np.array([0, 0, -1.0])) is None


def test_brush_radius_and_erase(sphere):
    mesh, pts, nrm = sphere
    picker = SurfacePicker(pts, nrm, mesh)
    hit = picker.pick(np.array([0.0, 0.0, 5.0]), np.array([0.0, 0.0, -1.0]))
    for r in (0.1, 0.3):
        mask = picker.brush(hit, r)
        d = np.linalg.norm(pts - hit.point, axis=1)
        # Exactly the points within r of the hit point (the sphere is convex: no back faces near).
        np.testing.assert_array_equal(mask, d <= r)
        assert mask.sum() > 5
    ed = RoiEditor(len(pts))
    assert ed.apply(picker.brush(hit, 0.3))
    n_big = ed.n_painted
    assert ed.apply(picker.brush(hit, 0.1), erase=True)
    d = np.linalg.norm(pts - hit.point, axis=1)
    assert ed.n_painted == n_big - np.count_nonzero(d <= 0.1)
    assert np.all(ed.roi[d <= 0.1] == 0) and np.all(ed.roi[(d > 0.1) & (d <= 0.3)] == 1)


def test_brush_does_not_bleed_through_thin_plate():
    plate = trimesh.creation.box(extents=(1.0, 1.0, 0.01))
    pts, fi = trimesh.sample.sample_surface_even(plate, 4000, seed=0)
    nrm = plate.face_normals[fi]
    picker = SurfacePicker(pts, nrm, plate)
    hit = picker.pick(np.array([0.0, 0.0, 2.0]), np.array([0.0, 0.0, -1.0]))
    mask = picker.brush(hit, 0.2)
    assert mask.sum() > 10
    assert np.all(pts[mask, 2] > 0), "the brush reached the plate's bottom face"


def test_rect_select_with_camera_visible_only(sphere):
    mesh, pts, nrm = sphere
    picker = SurfacePicker(pts, nrm, mesh)
    cam = CameraView.look_at([0, 0, 4.0], [0, 0, 0], up=[0, 1, 0], fov=np.deg2rad(50), aspect=1.5)
    # The centre of the image sees the sphere's +z pole.
    uv, depth = cam.project(np.array([[0, 0, 1.0]]))
    np.testing.assert_allclose(uv[0], [0.5, 0.5], atol=1e-9)
    assert depth[0] == pytest.approx(3.0)
    # +x in the world is to the right of the image, +y (up) is towards smaller v.
    uv2, _ = cam.project(np.array([[0.5, 0.5, 1.0]]))
    assert uv2[0, 0] > 0.5 and uv2[0, 1] < 0.5
    # ray() inverts project().
    o, d = cam.ray(tuple(uv2[0]))
    p = o + d * np.linalg.norm(np.array([0.5, 0.5, 1.0]) - o)
    np.testing.assert_allclose(p, [0.5, 0.5, 1.0], atol=1e-9)

    full = picker.rect(cam, (0.0, 0.0), (1.0, 1.0), visible_only=True)
    through = picker.rect(cam, (0.0, 0.0), (1.0, 1.0), visible_only=False)
    assert through.all(), "the whole sphere fits in the image"
    # Visible points are the front cap z > 1/4 (tangent cone from distance 4), with slack.
    assert np.all(pts[full, 2] > 0.2) and np.all(full[pts[:, 2] > 0.3])
    # A sub-rectangle in the right half picks only points with x > 0, and erasing it works.
    right = picker.rect(cam, (0.5, 0.0), (1.0, 1.0))
    assert right.any() and np.all(pts[right, 0] > -1e-6)
    ed = RoiEditor(len(pts))
    ed.apply(full)
    ed.apply(right, erase=True)
    assert ed.n_painted == np.count_nonzero(full & ~right)


def test_point_cloud_only_rect_uses_normals(sphere):
    _, pts, nrm = sphere
    picker = SurfacePicker(pts, nrm, None)
    cam = CameraView.look_at([0, 0, 4.0], [0, 0, 0], up=[0, 1, 0], fov=np.deg2rad(50), aspect=1.0)
    vis = picker.rect(cam, (0.0, 0.0), (1.0, 1.0))
    assert np.all(pts[vis, 2] > 0.2) and vis.sum() > 100


def test_roi_editor_undo_redo_clear_invert():
    ed = RoiEditor(10)
    m = np.zeros(10, bool)
    m[:3] = True
    assert ed.apply(m) and ed.n_painted == 3
    assert not ed.apply(m), "a no-op edit must not add an undo step"
    assert ed.invert() and ed.n_painted == 7
    assert ed.clear() and ed.n_painted == 0
    assert ed.undo() and ed.n_painted == 7
    assert ed.undo() and ed.n_painted == 3
    assert ed.redo() and ed.n_painted == 7
    assert ed.apply(m) and not ed.can_redo, "a new edit clears the redo stack"
    with pytest.raises(ValueError, match="10 points"):
        ed.set(np.ones(4))
    with pytest.raises(ValueError):
        ed.roi[0] = 1.0  # published arrays are read-only
    ed.set(np.full(10, 0.5))
    assert np.allclose(ed.roi, 0.5) and ed.n_painted == 10
    while ed.undo():
        pass
    assert ed.n_painted == 0


def _patch_area(vertices: np.ndarray, faces: np.ndarray) -> float:
    tri = np.asarray(vertices, dtype=np.float64)[faces]
    return float(
        0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    )


def test_default_brush_paints_a_patch_of_dozens_of_points(sphere):
    from app.studio.painting import BRUSH_SPACINGS

    mesh, pts, nrm = sphere
    with_mesh = SurfacePicker(pts, nrm, mesh)
    cloud_only = SurfacePicker(pts, nrm, None)
    # Area per point: the mesh's area / P, or estimated from the 8th neighbour without a mesh.
    assert with_mesh.surface_spacing == pytest.approx(np.sqrt(mesh.area / len(pts)), rel=1e-9)
    assert cloud_only.surface_spacing == pytest.approx(with_mesh.surface_spacing, rel=0.25)
    r = with_mesh.default_brush_radius()
    assert r == pytest.approx(BRUSH_SPACINGS * with_mesh.surface_spacing)
    hit = with_mesh.pick(np.array([0.0, 0.0, 5.0]), np.array([0.0, 0.0, -1.0]))
    n = int(with_mesh.brush(hit, r).sum())
    assert 55 <= n <= 110, n  # ~pi * 5^2 = 78 points


def test_roi_patch_is_solid_and_follows_the_brush(sphere):
    from app.studio.draw import RoiPatch
    from app.studio.painting import ROI_THRESHOLD

    mesh, pts, nrm = sphere
    picker = SurfacePicker(pts, nrm, mesh)
    patch = RoiPatch(mesh, pts, picker.surface_spacing)
    hit = picker.pick(np.array([0.0, 0.0, 5.0]), np.array([0.0, 0.0, -1.0]))
    r = picker.default_brush_radius()
    ed = RoiEditor(len(pts))
    ed.apply(picker.brush(hit, r))
    v, f = patch.geometry(ed.roi, ROI_THRESHOLD)
    assert f.dtype == np.uint32 and f.max() < len(v)
    # Solid: the patch covers the brush's disc (area ~ pi r^2), with no hole in the middle:
    # every face around the hit (within r minus two spacings) is in the patch.
    assert _patch_area(v, f) == pytest.approx(np.pi * r**2, rel=0.3)
    s = picker.surface_spacing
    inner = mesh.triangles_center[
        np.linalg.norm(mesh.triangles_center - hit.point, axis=1) < r - 2 * s
    ]
    assert len(inner) > 10
    d, _ = cKDTree(v[f].mean(axis=1)).query(inner)
    assert d.max() < 0.5 * s, "a hole in the painted patch"
    # ... and nothing far from it.
    assert np.linalg.norm(v - hit.point, axis=1).max() < r + 2 * picker.surface_spacing
    # Lifted off the surface (no z-fighting with the mesh), but only slightly.
    lift = np.linalg.norm(v, axis=1) - 1.0
    assert np.all(lift > -0.01) and np.all(lift < RoiPatch.LIFT_SPACINGS * s + 0.01)
    # An empty ROI gives an empty patch.
    v0, f0 = patch.geometry(np.zeros(len(pts), np.float32), ROI_THRESHOLD)
    assert len(f0) == 0


def test_roi_patch_subdivides_a_coarse_mesh():
    from app.studio.draw import RoiPatch

    box = trimesh.creation.box(extents=(1.0, 1.0, 0.2))  # 12 triangles
    pts, fi = trimesh.sample.sample_surface_even(box, 3000, seed=1)
    picker = SurfacePicker(pts, box.face_normals[fi], box)
    patch = RoiPatch(box, pts, picker.surface_spacing)
    assert len(patch.faces) > 100
    hit = picker.pick(np.array([0.0, 0.0, 2.0]), np.array([0.0, 0.0, -1.0]))
    r = 0.15
    roi = picker.brush(hit, r).astype(np.float32)
    v, f = patch.geometry(roi, 0.1)
    # A disc-sized patch, not the whole 1 x 1 top face.
    assert _patch_area(v, f) == pytest.approx(np.pi * r**2, rel=0.35)
