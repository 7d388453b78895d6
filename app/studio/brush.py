"""The Paint tab's tools: brush, rectangle, undo/redo and ROI files, on the session's ROI.

GUI callbacks land here (viser's pool). They edit the session's :class:`RoiEditor` (cheap
numpy, its own lock), keep the brush slider consistent with the scene's units, and signal the
drawing thread (``roi``, ``cursor``); they never draw. The geometry is in app/studio/painting.py.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import viser

from tsvec_core import TsvecInputError

from .catalog import safe_upload_name, store_upload
from .painting import ROI_THRESHOLD, CameraView, roi_ply_bytes, transfer_roi
from .pump import Pump
from .session import Session
from .tabs import ActiveTabs
from .ui import StudioUI
from .uploads import user_errors


class Brush:
    """The Paint tab's callbacks and the studio's painting API.

    Args:
        ui, session, pump, tabs: the studio's widgets, state, drawing thread and tab reports.
        notify: the studio's ``notify(title, body, *, error, client)``.
        upload_dir, upload_cap_mb: where an imported ROI file is stored while it is read.
    """

    def __init__(
        self,
        ui: StudioUI,
        session: Session,
        pump: Pump,
        tabs: ActiveTabs,
        notify: Callable[..., None],
        upload_dir: Path,
        upload_cap_mb: float,
    ) -> None:
        self._ui, self._session, self._pump, self._tabs = ui, session, pump, tabs
        self._notify = notify
        self._upload_dir, self._upload_cap_mb = upload_dir, float(upload_cap_mb)

    def wire(self, guard: Callable[[str], Callable], scene: Any) -> None:
        """Attach the Paint tab's callbacks and the scene's pointer events."""
        g, ui = guard, self._ui
        ui.radius_units.on_update(g("Brush")(lambda e: self.fit_radius_slider()))
        ui.edit_group.on_click(g("Edit ROI")(self._on_edit))
        ui.roi_upload.on_upload(g("Import ROI")(self._on_roi_import))
        ui.roi_export.on_click(g("Export ROI")(self._on_roi_export))
        scene.on_click()(g("Paint")(lambda e: self._on_click(e, erase=None)))
        scene.on_click(modifier="cmd/ctrl")(g("Erase")(lambda e: self._on_click(e, erase=True)))
        scene.on_click(modifier="shift")(g("Paint")(lambda e: self._on_click(e, erase=None)))
        scene.on_rect_select(modifier="shift")(g("Rectangle select")(self.on_rect))

    def radius_object(self) -> float:
        """The brush radius in object units (the slider may be in mm)."""
        r = float(self._ui.radius.value)
        if self._ui.radius_units.value == "mm":
            p = self._session.prepared
            mm = _mm_per_unit(str(p.scene.units)) if p is not None else None
            if mm is None or p is None:
                raise TsvecInputError("set the scene's units (Scene tab) to paint with mm radii")
            return r / (mm * float(p.scene.scale))
        return r

    def default_radius(self) -> float:
        """A brush that paints a solid spot of ~80 points (painting.BRUSH_SPACINGS surface
        spacings), within the object-units slider's range."""
        picker = self._session.picker
        r = picker.default_brush_radius() if picker is not None else 0.05
        # A coarse cloud gets fewer points per dab rather than a brush wider than the object.
        return float(np.clip(round(r, 3), 0.01, 0.15))

    def fit_radius_slider(self) -> None:
        """The brush slider's range and default value for its units and the scene's size."""
        p, radius = self._session.prepared, self._ui.radius
        mm = _mm_per_unit(str(p.scene.units)) if p is not None else None
        if self._ui.radius_units.value == "mm" and mm is not None and p is not None:
            size_mm = mm * float(p.scene.scale)
            radius.min = max(0.1, round(size_mm * 0.002, 1))
            radius.max = max(1.0, round(size_mm * 0.3))
            radius.step = 0.5 if size_mm < 500 else 1.0
            r_mm = self.default_radius() * size_mm
            radius.value = float(np.clip(round(r_mm, 1), radius.min, radius.max))
        else:
            if self._ui.radius_units.value == "mm":
                self._ui.radius_units.value = "object units"
            radius.min, radius.max, radius.step = 0.005, 0.3, 0.005
            radius.value = self.default_radius()

    def _paint_tools(self) -> tuple[Any, Any]:
        s = self._session
        with s.lock:
            picker, editor = s.picker, s.editor
        if picker is None or editor is None:
            raise TsvecInputError("no scene to paint yet: wait for the scene to load")
        return picker, editor

    def paint_ray(self, origin, direction, *, erase: bool = False) -> int:
        """Paint (or erase) with the brush where a ray hits; returns the number of points hit.

        Raises TsvecInputError when no scene is loaded (a miss paints nothing and returns 0).
        """
        picker, editor = self._paint_tools()
        o = np.asarray(origin, dtype=np.float64).reshape(-1)
        d = np.asarray(direction, dtype=np.float64).reshape(-1)
        if (o.shape != (3,) or d.shape != (3,) or not np.all(np.isfinite(o))
                or not np.all(np.isfinite(d)) or np.abs(o).max() > 1e6
                or float(np.linalg.norm(d)) < 1e-12):  # fmt: skip
            return 0  # not a camera ray (a browser never sends these): nothing is hit
        hit = picker.pick(o, d)
        if hit is None:
            return 0
        radius = self.radius_object()
        mask = picker.brush(hit, radius)
        editor.apply(mask, erase=erase)
        with self._session.lock:
            self._session.cursor = (np.asarray(hit.point, dtype=np.float64).copy(), radius)
        self._pump.mark("cursor")
        self._roi_changed()
        return int(mask.sum())

    def _paints_here(self, event) -> bool:
        """Clicks and rectangles paint only in a browser that shows the Paint tab (or has not
        said which tab it shows); elsewhere a click is just a click."""
        client = getattr(event, "client", None)
        return self._tabs.shows(getattr(client, "client_id", None), "Paint")

    def _on_click(self, event, erase: bool | None) -> None:
        if not self._ui.click_paints.value or not self._paints_here(event):
            return
        if erase is None:
            erase = self._ui.paint_mode.value == "Erase"
        self.paint_ray(event.ray_origin, event.ray_direction, erase=erase)

    def on_rect(self, event) -> None:
        if not self._paints_here(event):
            return
        picker, editor = self._paint_tools()
        cam = CameraView.from_viser(event.client.camera)
        mask = picker.rect(
            cam, event.screen_min, event.screen_max, visible_only=self._ui.rect_visible.value
        )
        editor.apply(mask, erase=self._ui.paint_mode.value == "Erase")
        self._roi_changed()

    def _on_edit(self, event) -> None:
        editor = self._session.editor
        if editor is None:
            return
        op = self._ui.edit_group.value
        ops = {"Undo": editor.undo, "Redo": editor.redo, "Clear": editor.clear,
               "Invert": editor.invert}  # fmt: skip
        if ops[op]():
            self._roi_changed()
        elif op in ("Undo", "Redo"):
            self._notify("ROI", f"Nothing to {op.lower()}.", client=event.client)

    def _roi_changed(self) -> None:
        if self._ui.color_dd.value != "ROI":
            self._ui.color_dd.value = "ROI"  # on_update marks the results
        self._pump.mark("roi")

    def _on_roi_import(self, event) -> None:
        f = self._ui.roi_upload.value
        self.import_roi(f.name, f.content)

    def import_roi(self, filename: str, content: bytes) -> int:
        """What "Import ROI" does: read a colored PLY and carry its ROI onto the scene's points
        (undoable). Returns the number of ROI points."""
        from tsvec_core import load_colored_ply

        s = self._session
        with s.lock:
            p, editor, picker = s.prepared, s.editor, s.picker
        if p is None or editor is None:
            raise TsvecInputError("load a scene before importing an ROI")
        f = viser.UploadedFile(filename, content)
        if not f.name.lower().endswith(".ply"):
            raise TsvecInputError(f"ROI import '{f.name}': expected a colored .ply file")
        path = store_upload(self._upload_dir, f.name, f.content, self._upload_cap_mb)
        try:
            cloud = user_errors(load_colored_ply, path, f"ROI import '{safe_upload_name(f.name)}'")
        finally:
            path.unlink(missing_ok=True)
        roi = transfer_roi(
            np.asarray(p.scene.points),
            np.asarray(cloud.points),
            np.asarray(cloud.roi),
            offset=np.asarray(p.scene.offset),
            scale=float(p.scene.scale),
            spacing=picker.spacing if picker is not None else 0.01,
        )
        if not np.any(roi > ROI_THRESHOLD):
            raise TsvecInputError(
                f"ROI import '{f.name}': no painted point lies on this scene's surface "
                "(is it the same object, in the same frame and units?)"
            )
        editor.set(roi)
        self._roi_changed()
        n = int(np.sum(roi > ROI_THRESHOLD))
        self._notify("ROI", f"Imported {n} ROI points from {f.name}.")
        return n

    def _on_roi_export(self, event) -> None:
        name, data = self.roi_file()
        event.client.send_file_download(safe_upload_name(name), data, save_immediately=True)

    def roi_file(self) -> tuple[str, bytes]:
        """``(file name, bytes)`` of the current ROI as a benchmark-format colored PLY (mesh
        frame and units)."""
        with self._session.lock:
            p, editor = self._session.prepared, self._session.editor
        if p is None or editor is None:
            raise TsvecInputError("nothing to export: no scene loaded")
        return f"{p.scene.name}_roi.ply", roi_ply_bytes(p.scene, editor.roi)


def _mm_per_unit(units: str) -> float | None:
    return {"m": 1000.0, "cm": 10.0, "mm": 1.0}.get(units)
