"""What a plug-in tab (the Robot tab) may use of the studio: one small, explicit interface.

The studio implements :class:`StudioHost`; a tab receives it and touches nothing else of the
studio (no private attributes, no ``getattr`` probing). Everything here is safe to call from any
thread: the studio takes its own locks.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

if TYPE_CHECKING:
    import viser

    from .jobs import PreparedScene, RunRecord


@runtime_checkable  # so that a test can check its stand-in: isinstance(fake, StudioHost)
class StudioHost(Protocol):
    """The studio as seen by a tab.

    Attributes:
        server: the viser server the tab adds its GUI and scene nodes to.
        closed: set once the studio shuts down; a tab stops its threads then.
    """

    server: viser.ViserServer
    closed: threading.Event

    def notify(self, title: str, body: str, *, error: bool = False, client: Any = None) -> None:
        """Show a notification to ``client`` (None: every connected browser)."""

    def prepared_scene(self) -> PreparedScene | None:
        """The scene currently loaded (with its ``generation``), or None before the first load."""

    def selected_run(self) -> RunRecord | None:
        """The run selected in the Runs tab, or None."""

    def on_run_selected(self, callback: Callable[[RunRecord | None], None]) -> None:
        """Call ``callback(run)`` whenever the selected run changes (from the drawing thread)."""

    def up_axis(self) -> str:
        """The scene's up axis as shown in the Scene tab: one of ``+x -x +y -y +z -z``."""

    def on_up_axis_changed(self, callback: Callable[[str], None]) -> None:
        """Call ``callback(axis)`` whenever the user changes the up axis."""

    def place_camera(self, client: Any) -> None:
        """Point ``client``'s camera at the object (the studio's default view)."""
