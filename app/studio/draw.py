"""Pure helpers that turn planner arrays into what viser draws (colors, segments, tables).

All inputs are in the object frame; nothing here talks to viser, so it is unit-testable. The
markdown panels (scene, live plan, run metrics, status line) are built here too, from the
session's values.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tsvec_core import so3_matrix_from_wxyz

ROI_RGB = np.array([40, 200, 90], dtype=np.float64)
DIM_RGB = np.array([150, 153, 165], dtype=np.float64)
# The ROI patch is a lit mesh (the dots are not): the scene's lights brighten it, so it starts
# darker than the dots' green to end up about as saturated.
ROI_PATCH_RGB = (30, 165, 70)
PARTICLE_RGB = (30, 110, 230)
BEST_RGB = (255, 120, 0)
ZAXIS_RGB = (200, 30, 160)
# Distinct colours for runs drawn side by side (Tableau 10).
RUN_COLORS = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
]


def roi_colors(roi: np.ndarray) -> np.ndarray:
    """(P, 3) uint8: painted weight w blends dim grey (w = 0) into the ROI green (w = 1)."""
    w = np.clip(np.asarray(roi, dtype=np.float64), 0.0, 1.0)[:, None]
    return np.round(DIM_RGB * (1.0 - w) + ROI_RGB * w).astype(np.uint8)


def _colormap(x: np.ndarray, name: str) -> np.ndarray:
    import matplotlib

    cmap = matplotlib.colormaps[name]
    return (np.asarray(cmap(np.clip(x, 0.0, 1.0)))[:, :3] * 255).astype(np.uint8)


def coverage_colors(coverage: np.ndarray, target: np.ndarray, mode: str) -> np.ndarray:
    """(P, 3) uint8 heat map of a path's time density ``coverage`` (P,) against ``target`` (P,).

    ``mode="coverage"``: the time density, normalised by its 99th percentile (inferno).
    ``mode="difference"``: ``coverage - target`` on a diverging map (blue: less time than the
    target asks for, red: more), symmetric around zero.
    """
    c = np.asarray(coverage, dtype=np.float64)
    if mode == "difference":
        d = c - np.asarray(target, dtype=np.float64)
        s = np.quantile(np.abs(d), 0.99) or 1.0
        return _colormap(0.5 + 0.5 * d / s, "coolwarm")
    s = np.quantile(c, 0.99) or (c.max() or 1.0)
    return _colormap(c / s, "inferno")


class RoiPatch:
    """The ROI drawn as a solid surface patch: the mesh faces whose nearest cloud point is
    painted, slightly above the mesh (dots alone leave the surface showing between them).

    Faces with an edge longer than 1.5 surface spacings are subdivided once, at construction:
    a coarse mesh (a 12-triangle box) still gets a patch the size of the brush, and the long
    thin triangles of the pot's wall do not show as a sawtooth along the patch's edge (at 3
    spacings they do; the price: half the 20000-point pot painted is 2.3 MB of patch per
    stroke instead of 0.75 MB).

    Args:
        mesh: the scene's surface (object frame), a ``trimesh.Trimesh``.
        points: ``(P, 3)`` cloud the ROI weights belong to (object frame).
        spacing: surface spacing of the cloud (``SurfacePicker.surface_spacing``).
    """

    MAX_FACES = 300_000  # subdivision stops short of this many faces
    LIFT_SPACINGS = 0.15  # height above the mesh, in surface spacings

    def __init__(self, mesh, points: np.ndarray, spacing: float) -> None:
        import trimesh
        from scipy.spatial import cKDTree

        v = np.asarray(mesh.vertices, dtype=np.float64)
        f = np.asarray(mesh.faces, dtype=np.int64)
        area = float(mesh.area)
        max_edge = max(1.5 * float(spacing), float(np.sqrt(4.0 * area / self.MAX_FACES)))
        longest = float(np.linalg.norm(v[f] - v[np.roll(f, 1, axis=1)], axis=2).max())
        if longest > max_edge:
            try:
                v, f = trimesh.remesh.subdivide_to_size(v, f, max_edge=max_edge, max_iter=12)
            except ValueError:  # needs more rounds than that: keep the mesh as it is
                pass
        normals = trimesh.Trimesh(v, f, process=False).vertex_normals
        # Above the mesh (no z-fighting) and below the dots (the studio lifts those by at least
        # LIFT_SPACINGS spacings more).
        self.vertices = (v + self.LIFT_SPACINGS * float(spacing) * normals).astype(np.float32)
        self.faces = f.astype(np.uint32)
        _, self.face_point = cKDTree(np.asarray(points, dtype=np.float64)).query(
            v[f].mean(axis=1), k=1
        )

    def geometry(self, roi: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
        """``(vertices (V, 3) float32, faces (F, 3) uint32)`` of the painted faces (F may be 0)."""
        faces = self.faces[np.asarray(roi)[self.face_point] > threshold]
        used, inverse = np.unique(faces, return_inverse=True)
        return self.vertices[used], inverse.reshape(-1, 3).astype(np.uint32)


def polyline_segments(paths: np.ndarray) -> np.ndarray:
    """Waypoint positions (N, T, 3) -> line segments (N (T-1), 2, 3) float32."""
    p = np.asarray(paths, dtype=np.float32)
    if p.ndim == 2:
        p = p[None]
    seg = np.stack([p[:, :-1], p[:, 1:]], axis=2)  # (N, T-1, 2, 3)
    return seg.reshape(-1, 2, 3)


def z_axis_segments(poses: np.ndarray, length: float) -> np.ndarray:
    """(T, 7) wxyz_xyz poses -> (T, 2, 3) segments from each waypoint along its z-axis."""
    poses = np.asarray(poses, dtype=np.float64)
    start = poses[:, 4:]
    z_axes = so3_matrix_from_wxyz(poses[:, :4])[..., :, 2]  # the tool z-axis in the world
    return np.stack([start, start + length * z_axes], axis=1).astype(np.float32)


# ---- tables --------------------------------------------------------------------------------


def _length(v: float, units: str) -> str:
    """A length given in mesh units, shown in a readable physical unit."""
    if not np.isfinite(v):
        return "–"
    if units == "m":
        return f"{v * 1000:.2f} mm" if abs(v) < 1 else f"{v:.3f} m"
    if units == "cm":
        return f"{v * 10:.2f} mm"
    if units == "mm":
        return f"{v:.2f} mm"
    return f"{v:.4g} (unitless)"


METRIC_ROWS = [
    # key, label, kind
    ("V", "V (total energy)", "num"),
    ("V_s", "V_s smoothness", "num"),
    ("V_a", "V_a alignment", "num"),
    ("V_f", "V_f attachment", "num"),
    ("V_e", "V_e ergodic", "num"),
    ("roi_covered_fraction", "ROI covered", "pct"),
    ("time_over_roi_fraction", "time over ROI", "pct"),
    ("sdf_abs_mean", "surface distance mean", "len"),
    ("sdf_abs_max", "surface distance max", "len"),
    ("align_deg_mean", "normal misalignment mean", "deg"),
    ("align_deg_max", "normal misalignment max", "deg"),
    ("path_length", "path length", "len"),
    ("footprint_radius", "footprint radius", "len"),
]


def format_metric(value: float | None, kind: str, units: str) -> str:
    if value is None:
        return "–"
    value = float(value)
    if kind == "pct":
        return f"{100 * value:.1f} %"
    if kind == "deg":
        return f"{value:.2f}°"
    if kind == "len":
        return _length(value, units)
    return f"{value:.5g}"


def metrics_table(metrics: dict, units: str, extra: dict[str, str] | None = None) -> str:
    """Markdown table of one run's metrics (lengths in physical units)."""
    rows = ["| metric | value |", "|---|---|"]
    for key, label, kind in METRIC_ROWS:
        if key in metrics:
            rows.append(f"| {label} | {format_metric(metrics[key], kind, units)} |")
    for k, v in (extra or {}).items():
        rows.append(f"| {k} | {v} |")
    return "\n".join(rows)


def compare_table(runs: list, units_of) -> str:
    """Markdown table with one column per run (runs: RunRecord list; units_of(run) -> units)."""
    if not runs:
        return "_No runs yet: paint an ROI and press **Plan**._"
    head = "| | " + " | ".join(f"#{r.run_id} {r.request.method}" for r in runs) + " |"
    rows = [head, "|---|" + "---|" * len(runs)]
    keys = [
        ("V", "V", "num"),
        ("V_e", "V_e", "num"),
        ("roi_covered_fraction", "ROI covered", "pct"),
        ("time_over_roi_fraction", "time over ROI", "pct"),
        ("sdf_abs_mean", "surface dist.", "len"),
        ("align_deg_mean", "misalign.", "deg"),
        ("path_length", "length", "len"),
    ]
    for key, label, kind in keys:
        cells = [format_metric(r.metrics.get(key), kind, units_of(r)) for r in runs]
        rows.append(f"| {label} | " + " | ".join(cells) + " |")
    rows.append("| iterations | " + " | ".join(str(r.iterations) for r in runs) + " |")
    rows.append("| time | " + " | ".join(f"{r.seconds:.1f} s" for r in runs) + " |")
    return "\n".join(rows)


# ---- panels --------------------------------------------------------------------------------


def scene_markdown(p: Any) -> str:
    """The Scene tab's summary of a PreparedScene (None: empty)."""
    if p is None:
        return ""
    sc = p.scene
    pts = np.asarray(sc.points)
    ext = (pts.max(0) - pts.min(0)) * float(sc.scale)
    units = str(sc.units)
    size = " × ".join(_length(float(e), units) for e in ext)
    mesh = getattr(sc, "mesh", None)
    lines = [
        f"**{sc.name}** ({p.source.kind})",
        f"- {len(pts)} points, {np.asarray(sc.evecs).shape[1]} eigenfunctions"
        f" — {p.scene_seconds:.1f} s",
        f"- size {size}",
    ]
    if mesh is not None:
        lines.append(f"- mesh: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces")
    else:
        lines.append("- no mesh: painting picks cloud points")
    rep = p.sdf_report
    if rep is not None:
        cached = " (cached)" if getattr(rep, "cached", False) else ""
        fit = _length(rep.mean_abs_surface * float(sc.scale), units)
        lines.append(
            f"- SDF: |f| on surface {fit}"
            f", normal error {rep.mean_normal_angle_deg:.1f}° — {p.sdf_seconds:.1f} s{cached}"
        )
    else:
        lines.append("- SDF: training…")
    if p.source.description:
        lines.append(f"- {p.source.description}")
    return "\n".join(lines)


def roi_markdown(n_painted: int, n_points: int) -> str:
    hint = "" if n_painted else " — **paint the surface before planning**"
    return f"ROI: **{n_painted}** of {n_points} points ({100 * n_painted / n_points:.1f} %){hint}"


def live_markdown(live: Any, update: int) -> str:
    """The Plan tab's panel for a LiveSnapshot, the ``update``-th redraw."""
    snap = live.snapshot
    terms = " · ".join(f"{k} {float(v):.4g}" for k, v in sorted(snap.terms.items()))
    return (
        f"Iteration **{snap.iteration}** / {snap.total} · {snap.elapsed:.1f} s · "
        f"update #{update}\n\n"
        f"best V = **{live.best_v:.5g}** (particle {snap.best} of {len(snap.V)})"
        + (" · polishing" if snap.phase == "polish" else "")
        + f"\n\n{terms}"
    )


def v_curve(history: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The V plot's ``(x, y)`` from ``(K, 2)`` iteration, best V rows (None: no rows)."""
    h = np.asarray(history)
    if len(h) < 1:
        return None
    x = h[:, 0] if len(h) > 1 else np.array([h[0, 0], h[0, 0] + 1])
    y = h[:, 1] if len(h) > 1 else np.array([h[0, 1], h[0, 1]])
    return x.astype(np.float64), np.maximum(y, 1e-12).astype(np.float64)


def finished_markdown(run: Any) -> str:
    """The Plan tab's panel once a run ended."""
    return (
        f"{'Cancelled' if run.cancelled else 'Finished'}: {run.iterations} iterations in "
        f"{run.seconds:.1f} s, V = {run.metrics.get('V', float('nan')):.5g}"
    )


def run_markdown(run: Any, units: str, result_id: str | None, same_scene: bool) -> str:
    """The Runs tab's metrics of the selected run (None: none selected)."""
    if run is None:
        return "_No run selected._"
    cfg = run.request.config
    extra = {
        "method": run.request.method,
        "particles × iterations": f"{cfg.n_particles} × {run.iterations}",
        "steps T": str(run.request.steps),
        "SDF evaluation": str(run.request.sdf_eval),
        "time": f"{run.seconds:.1f} s",
    }
    text = f"**{run.label}** on {run.scene_name}\n\n" + metrics_table(run.metrics, units, extra)
    if result_id:
        text += f"\n\nStored as result `{result_id}`"
    if not same_scene:
        text += (
            f"\n\n_Planned on **{run.scene_name}**: load that scene to see the trajectory "
            "on its surface._"
        )
    return text


def busy_line(
    job: tuple[int, str, str], event: Any, elapsed: float, live: Any
) -> tuple[str, float | None]:
    """The status line's "Working" part and the progress fraction (None: unknown) of the
    running ``job`` ``(id, slot, title)``, from its last JobEvent (None: none yet) and, for a
    plan, the LiveSnapshot on screen: then both lines give the same iteration and best V (the
    worker's newest message may be one chunk ahead of what is drawn)."""
    job_id, slot, title = job
    msg = event.message if event is not None and event.message else title
    if slot == "plan" and live is not None and live.job_id == job_id:
        snap = live.snapshot
        polish = " (polishing)" if snap.phase == "polish" else ""
        best = f"best V = {live.best_v:.5g}"
        msg = f"{title}: iteration {snap.iteration}/{snap.total}, {best}{polish}"
    fraction = event.fraction if event is not None else None
    return f"**Working:** {msg} ({elapsed:.0f} s)", fraction


def status_markdown(
    scene_name: str | None,
    sdf_ready: bool,
    warm_seconds: float | None,
    busy: str | None,
) -> str:
    """The status line above the tabs: scene, SDF and JIT state, then the running job."""
    parts = []
    if scene_name is not None:
        parts.append(f"**{scene_name}**")
        parts.append("SDF ✓" if sdf_ready else "SDF …")
    if warm_seconds is not None:
        parts.append(f"JIT warm ✓ ({warm_seconds:.0f} s)")
    line = " · ".join(parts) or "**tsvec studio**"
    return line + ("\n\n" + busy if busy else "\n\nReady.")
