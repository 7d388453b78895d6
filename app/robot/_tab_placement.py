"""The Robot tab's object and its placement: follows the studio's scene, reads and sets the
placement numbers and the gizmo, draws the placed object.

The placement is upright (the mesh's chosen up axis on base +z): bounding-box centre (x, y),
bottom z and a yaw about base z, as :func:`app.robot.placement_at` takes them. What else
depends on it (the planned path, stale results) is the tab's, told through ``on_placed``.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from tsvec_core import TsvecInputError

from ._placement import (
    DEFAULT_BOTTOM_Z,
    DEFAULT_DISTANCE,
    UNIT_SCALE,
    Placement,
    placement_at,
    unit_scale,
)
from ._tab_draw import RobotDrawing
from ._tab_object import (
    RobotObject,
    placement_params,
    robot_object,
    scene_key,
    yaw_of_wxyz,
    yaw_wxyz,
)
from ._tab_ui import RobotWidgets

if TYPE_CHECKING:
    from app.studio.host import StudioHost


class PlacementControl:
    """The scene as the robot sees it and where it stands.

    Args:
        host: the studio (its current scene).
        ui: the tab's widgets; drawing: the robot scene.
        guard: ``guard(what)`` wraps a GUI callback (exceptions become notifications).
        on_new_scene: called when the studio loads another scene (before the reset).
        on_placed: ``on_placed(pl)`` after every placement change (in one viser message with
            the object's redraw).
        on_edit: called when the user edits a placement number.
    """

    def __init__(
        self,
        host: StudioHost,
        ui: RobotWidgets,
        drawing: RobotDrawing,
        guard: Callable[[str], Callable],
        *,
        on_new_scene: Callable[[], None],
        on_placed: Callable[[Placement], None],
        on_edit: Callable[[], None],
    ) -> None:
        self.host, self.ui, self.drawing, self._guard = host, ui, drawing, guard
        self._on_new_scene, self._on_placed, self._on_edit = on_new_scene, on_placed, on_edit
        self.obj: RobotObject | None = None
        self._syncing = False
        g = guard("Placement")
        for h in (*ui.placement_numbers, ui.size_num, ui.up_obj):
            h.on_update(g(lambda e: None if self._syncing else self._edited()))
        ui.reset_btn.on_click(g(lambda e: self.reset()))
        ui.show_gizmo.on_update(g(lambda e: self._draw_gizmo()))

    @contextlib.contextmanager
    def _sync(self):
        """Set the numbers without their callbacks acting (viser calls them synchronously)."""
        prev, self._syncing = self._syncing, True
        try:
            yield
        finally:
            self._syncing = prev

    # ---- the scene -----------------------------------------------------------------------
    def refresh(self, force: bool = False) -> None:
        """Follow the studio's scene: a new scene resets the placement, a units edit keeps it."""
        prepared = self.host.prepared_scene()
        old = self.obj
        if not force and (old.key if old is not None else None) == scene_key(prepared):
            return
        obj = robot_object(prepared)
        new_scene = old is None or obj is None or old.generation != obj.generation
        self.obj = obj
        if obj is None:
            self.ui.obj_md.content = "_No scene._"
            self.drawing.remove("object")
            return
        self.ui.size_num.visible = obj.units not in UNIT_SCALE
        if new_scene:
            self._on_new_scene()
            self.reset()
        else:
            self.placed("scene")
        self._update_md()

    def require_object(self) -> RobotObject:
        """The current scene; TsvecInputError when none is loaded."""
        self.refresh()
        if self.obj is None:
            raise TsvecInputError("no scene loaded: choose one in the Scene tab")
        return self.obj

    def scale(self) -> float:
        """Mesh units → metres for the current scene (unitless: the Size input)."""
        obj = self.require_object()
        return unit_scale(obj.units, size_m=float(self.ui.size_num.value), extent=obj.extent)

    def _update_md(self) -> None:
        obj = self.obj
        if obj is None:
            return
        try:
            s = self.scale()
            ext = (obj.bounds[1] - obj.bounds[0]) * s * 100
            size = " × ".join(f"{e:.1f}" for e in ext) + " cm"
            how = f"×{s:g} to metres"
        except TsvecInputError as e:
            size, how = "?", str(e)
        self.ui.obj_md.content = f"**{obj.name}** · units {obj.units} ({how}) · {size}"

    # ---- the placement -------------------------------------------------------------------
    def placement(self) -> Placement:
        """The placement the widgets describe (bbox centre x, y; bottom z; yaw; units)."""
        obj = self.require_object()
        vals = [float(h.value) for h in self.ui.placement_numbers]
        if not all(np.isfinite(vals)):
            raise TsvecInputError(f"placement: x, y, z, yaw must be finite, got {vals}")
        x, y, z, yaw = vals
        return placement_at(obj.bounds, self.scale(), (x, y), z, yaw, str(self.ui.up_obj.value))

    def set(self, x: float, y: float, z: float, yaw_deg: float) -> Placement:
        """Set the placement numbers (as the user would) and redraw; returns the placement."""
        ui = self.ui
        with self._sync():
            ui.x.value, ui.y.value, ui.z.value = float(x), float(y), float(z)
            ui.yaw.value = float((yaw_deg + 180.0) % 360.0 - 180.0)
        self.placed("gui")
        return self.placement()

    def reset(self) -> Placement:
        """The default placement: upright, bbox centre 0.5 m in front, bottom at 0.45 m."""
        return self.set(DEFAULT_DISTANCE, 0.0, DEFAULT_BOTTOM_Z, 0.0)

    def apply(self, pl: Placement) -> Placement:
        """Show an (upright) placement in the widgets, e.g. a suggestion."""
        obj = self.require_object()
        return self.set(*placement_params(pl, obj.bounds, str(self.ui.up_obj.value)))

    def placed(self, source: str) -> None:
        """The placement changed (``source``: gui, gizmo, scene): redraw the object and tell
        the tab."""
        obj = self.obj
        if obj is None:
            return
        self._update_md()
        try:
            pl = self.placement()
        except TsvecInputError as e:
            self.ui.obj_md.content += f"\n\n**{e}**"
            return
        with self.drawing.server.atomic():
            self.drawing.draw_object(obj, pl)
            if source != "gizmo":
                self._draw_gizmo()
            self._on_placed(pl)

    def _edited(self) -> None:
        self._on_edit()
        self.placed("gui")

    # ---- the gizmo -----------------------------------------------------------------------
    def _draw_gizmo(self) -> None:
        if not self.ui.show_gizmo.value or self.obj is None:
            self.drawing.draw_gizmo(None, 0.0, self._on_gizmo)
            return
        x, y, z, yaw = (float(h.value) for h in self.ui.placement_numbers)
        self.drawing.draw_gizmo((x, y, z), yaw, self._guard("Placement gizmo")(self._on_gizmo))

    def _on_gizmo(self, event: Any) -> None:
        g, ui = event.target, self.ui
        x, y, z = (float(v) for v in g.position)
        yaw = yaw_of_wxyz(np.asarray(g.wxyz))
        with self._sync():
            ui.x.value, ui.y.value, ui.z.value = round(x, 4), round(y, 4), round(z, 4)
            ui.yaw.value = round(yaw, 2)
        self.placed("gizmo")
        if getattr(event, "phase", "end") == "end":  # keep the object upright: yaw only
            g.wxyz = yaw_wxyz(yaw)
