"""The Robot tab's GUI: every widget built once, in order, and returned as one object.

Nothing here acts: :mod:`app.robot.studio_tab` wires the callbacks.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import viser

from ._tab_jobs import JOINT_FORMATS

OBJECT_UP_AXES = ("+y", "+z", "-y", "+x")
DEFAULT_SIZE_M = 0.2  # physical size offered for a unitless scene


@dataclasses.dataclass(frozen=True)
class RobotWidgets:
    """The handles of the Robot tab (viser GUI handles; their ``.value`` is the state)."""

    run_md: Any
    view: Any  # "Camera: robot" | "Camera: object"
    # Object placement
    obj_md: Any
    size_num: Any  # physical size (m) of a unitless scene
    up_obj: Any  # the mesh axis that points up
    x: Any
    y: Any
    z: Any
    yaw: Any
    reset_btn: Any
    show_gizmo: Any
    # IK
    pen_num: Any
    speed_num: Any  # tool speed (m/s)
    check_btn: Any
    suggest_btn: Any
    auto_place: Any
    solve_btn: Any
    progress: Any
    status_md: Any
    report_md: Any
    # Replay
    play_btn: Any
    pause_btn: Any
    scrub: Any
    speed: Any  # playback speed factor
    loop: Any
    time_md: Any
    # Results
    errors_md: Any
    fmt_dd: Any
    download_btn: Any
    show_robot: Any

    @property
    def job_buttons(self) -> tuple[Any, ...]:
        """The buttons that start a robot job (disabled while one runs)."""
        return (self.check_btn, self.suggest_btn, self.solve_btn)

    @property
    def placement_numbers(self) -> tuple[Any, Any, Any, Any]:
        """x, y, z bottom (m) and yaw (deg) of the placement."""
        return (self.x, self.y, self.z, self.yaw)


def build_widgets(gui: Any) -> RobotWidgets:
    """Add the Robot tab's widgets to ``gui`` (inside the tab container) and return them."""
    w: dict[str, Any] = {}
    gui.add_markdown(
        "Replay the selected run on a **Franka Panda** with a pen (MuJoCo + mink IK). "
        "The robot scene is beside the object (**Camera: robot**)."
    )
    w["run_md"] = gui.add_markdown("_No run selected: plan one first._")
    w["view"] = gui.add_button_group("Camera", ("Camera: robot", "Camera: object"))
    with gui.add_folder("Object placement"):
        w["obj_md"] = gui.add_markdown("_No scene._")
        w["size_num"] = gui.add_number(
            "Size (m)",
            DEFAULT_SIZE_M,
            min=0.005,
            max=2.0,
            step=0.005,
            hint="Physical length of the longest side (the scene is unitless)",
            visible=False,
        )
        w["up_obj"] = gui.add_dropdown(
            "Object up axis", OBJECT_UP_AXES, initial_value="+y", hint="Mesh axis that points up"
        )
        w["x"] = gui.add_number("x (m)", 0.5, min=-2.0, max=2.0, step=0.005)
        w["y"] = gui.add_number("y (m)", 0.0, min=-2.0, max=2.0, step=0.005)
        w["z"] = gui.add_number("z bottom (m)", 0.45, min=-1.0, max=2.0, step=0.005)
        w["yaw"] = gui.add_number("yaw (deg)", 0.0, min=-360.0, max=360.0, step=1.0)
        w["reset_btn"] = gui.add_button("Default placement", icon=viser.Icon.HOME)
        w["show_gizmo"] = gui.add_checkbox("Show gizmo", True)
    with gui.add_folder("IK"):
        w["pen_num"] = gui.add_number(
            "Pen length (m)", 0.10, min=0.025, max=0.5, step=0.005, hint="Flange → tip"
        )
        w["speed_num"] = gui.add_number("Tool speed (m/s)", 0.05, min=0.001, max=2.0, step=0.005)
        w["check_btn"] = gui.add_button("Check reachability", icon=viser.Icon.TARGET)
        w["suggest_btn"] = gui.add_button("Suggest placement", icon=viser.Icon.WAND)
        w["auto_place"] = gui.add_checkbox(
            "Auto placement",
            True,
            hint="Solve IK: when waypoints are unreachable here, search a placement (about "
            "5 s) and use it if it is better (never a worse one)",
        )
        w["solve_btn"] = gui.add_button("Solve IK", color="green", icon=viser.Icon.ROBOT)
        w["progress"] = gui.add_progress_bar(0.0, animated=True, visible=False)
        w["status_md"] = gui.add_markdown("_Idle._")
        w["report_md"] = gui.add_markdown("")
    with gui.add_folder("Replay"):
        w["play_btn"] = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY, disabled=True)
        w["pause_btn"] = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE, disabled=True)
        w["scrub"] = gui.add_slider(
            "Waypoint", min=0, max=1, step=1, initial_value=0, disabled=True
        )
        w["speed"] = gui.add_slider("Speed ×", min=0.1, max=10.0, step=0.1, initial_value=1.0)
        w["loop"] = gui.add_checkbox("Loop", True)
        w["time_md"] = gui.add_markdown("")
    with gui.add_folder("Results"):
        w["errors_md"] = gui.add_markdown("_Press **Solve IK**._")
        w["fmt_dd"] = gui.add_dropdown("Joint file", JOINT_FORMATS, initial_value="json")
        w["download_btn"] = gui.add_button(
            "Download joint trajectory", icon=viser.Icon.DOWNLOAD, disabled=True
        )
    # Hidden until the tab is used: the arm is heavy for software-WebGL browsers and would
    # slow down painting and planning (viser cannot tell which tab is open).
    w["show_robot"] = gui.add_checkbox(
        "Show robot scene", False, hint="Shown by any Robot-tab action"
    )
    return RobotWidgets(**w)
