"""The studio's **Robot** tab: replay the selected run on a Franka Panda holding a pen.

``add_robot_tab(tab, host)`` is the hook :mod:`app.studio.server` calls inside the "Robot" tab
container; ``host`` is the studio as a :class:`app.studio.host.StudioHost`, the only part of
the studio the tab uses. It builds the GUI, draws the robot scene and returns the
:class:`RobotTab`, which wires the parts, each in its own module:

* :mod:`._tab_ui`: the widgets; :mod:`._tab_text`: the reports' markdown;
* :mod:`._tab_object`: the studio's scene and run in the mesh frame, placement numbers;
* :mod:`._tab_draw`: the nodes under ``/robot`` (base frame) and the drawn arm;
* :mod:`._tab_jobs`: Solve IK, Check reachability, Suggest placement as computations;
* :mod:`._tab_player`: the 30 Hz playback thread.

Frames. The studio draws the planning scene in its normalised object frame at the root of the
viser scene; the robot scene lives under ``/robot``, whose frame is the robot base frame
(metres, z up), beside the studio's unit cube (see :func:`._tab_draw.root_pose`). The object is
drawn at its physical size at the placement's ``T_base_mesh``; "Camera: robot" / "Camera:
object" move the viewer between the two.

Threads. GUI callbacks only read widgets and submit one robot job at a time to the tab's own
:class:`app.studio.worker.Worker` (mujoco/mink do not touch JAX, so the robot never waits
behind a running plan); the job's result is shown from that worker's event listener. The
job owns its own model; the drawing uses a second one, so animation never races the IK's
scratch data. Every exception of a callback or a job becomes a red notification.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from app.studio.guard import callback_guard
from tsvec_core import TsvecInputError

from . import _tab_jobs as jobs
from ._placement import Placement
from ._reach import PlacementSuggestion, ReachReport
from ._reachmap import reach_map
from ._tab_draw import RobotDrawing, robot_camera
from ._tab_object import (
    lifted,
    normals_base,
    run_Ts_mesh_waypoint,
    same_scene,
)
from ._tab_placement import PlacementControl
from ._tab_player import Player
from ._tab_runner import JobRunner
from ._tab_text import (
    auto_placement_head,
    errors_table,
    reach_markdown,
    suggestion_head,
)
from ._tab_ui import build_widgets

if TYPE_CHECKING:
    from app.studio.host import StudioHost

log = logging.getLogger("tsvec.studio.robot")


def _valid_up(axis: Any) -> str:
    ok = isinstance(axis, str) and len(axis) == 2 and axis[0] in "+-" and axis[1] in "xyz"
    return axis if ok else "+y"


class RobotTab:
    """The Robot tab of one studio: state, widgets (:attr:`ui`), scene (:attr:`drawing`),
    playback (:attr:`player`) and the job runner (:attr:`runner`, its own worker)."""

    def __init__(
        self, host: StudioHost, *, suggest_budget_s: float = 5.0, mesh_cell: float = 0.005
    ) -> None:
        self.host = host
        self.server = host.server
        self.suggest_budget_s = float(suggest_budget_s)
        self._lock = threading.RLock()
        self._closed = threading.Event()
        self._syncing = False
        self.report: ReachReport | None = None
        self._report_key: tuple | None = None  # JobInputs.report_key of ``report``
        self._models = jobs.JobModels()  # used on the worker thread only
        self._up_name = _valid_up(host.up_axis())
        self.ui = build_widgets(self.server.gui)
        self.drawing = RobotDrawing(self.server, mesh_cell)
        self.placing = PlacementControl(
            host,
            self.ui,
            self.drawing,
            self._guard,
            on_new_scene=self._clear_replay,
            on_placed=self._on_placed,
            on_edit=self.show_robot,
        )
        self.player = Player(
            self._closed,
            self.set_frame,
            self._poll,
            speed=lambda: float(self.ui.speed.value),
            loop=lambda: bool(self.ui.loop.value),
        )
        self.runner = JobRunner(self.ui, self.notify)
        self._wire()
        self.drawing.draw_static(self._up_name, bool(self.ui.show_robot.value))
        self.drawing.draw_arm(float(self.ui.pen_num.value))
        self.placing.refresh(force=True)
        host.on_run_selected(self._on_run_selected)
        host.on_up_axis_changed(self._on_up_axis)
        # Build (or load) the placement search's reachability map now, so that the first
        # "Suggest placement" does not pay for it.
        self.runner.background("Reachability map", self._warm_up)
        self.player.start()

    # ------------------------------------------------------------ lifecycle / helpers ----
    def _warm_up(self, ctx: Any) -> None:
        model = self.drawing.warm_model()
        if model is not None and not ctx.cancelled:
            reach_map(model)

    def close(self) -> None:
        """Stop the player and the worker (the running job is asked to stop)."""
        self._closed.set()
        self.runner.shutdown()

    def notify(self, title: str, body: str, *, error: bool = False, client: Any = None) -> None:
        try:
            self.host.notify(title, body, error=error, client=client)
        except Exception:
            log.exception("notify failed: %s: %s", title, body)

    def _guard(self, what: str) -> Callable[[Callable], Callable]:
        return callback_guard(self.notify, what)

    @contextlib.contextmanager
    def _sync(self):
        """Set widgets without their callbacks acting (viser calls them synchronously)."""
        prev, self._syncing = self._syncing, True
        try:
            yield
        finally:
            self._syncing = prev

    def _wire(self) -> None:
        g, ui = self._guard, self.ui
        ui.check_btn.on_click(g("Check reachability")(lambda e: self.check_reachability()))
        ui.suggest_btn.on_click(g("Suggest placement")(lambda e: self.suggest_placement()))
        ui.solve_btn.on_click(g("Solve IK")(lambda e: self.solve_ik()))
        ui.play_btn.on_click(g("Replay")(lambda e: self.play()))
        ui.pause_btn.on_click(g("Replay")(lambda e: self.pause()))
        ui.scrub.on_update(g("Replay")(lambda e: None if self._syncing else self._scrubbed()))
        ui.download_btn.on_click(g("Download joint trajectory")(self._on_download))
        ui.view.on_click(g("Camera")(self._on_view))
        ui.show_robot.on_update(g("View")(lambda e: self._draw_static()))

    def _draw_static(self) -> None:
        self.drawing.draw_static(self._up_name, bool(self.ui.show_robot.value))

    def _poll(self) -> None:
        """Player thread, twice a second: stop with the studio, follow its scene, show the
        running job's time."""
        if self.host.closed.is_set():
            self.close()  # the studio shut down: stop drawing into a stopped server
            return
        if not self.busy():
            self.placing.refresh()
        else:
            self.runner.show_elapsed()

    def show_robot(self) -> None:
        """Make the robot scene visible (every Robot-tab action does)."""
        if not self.ui.show_robot.value:
            self.ui.show_robot.value = True  # on_update redraws

    # ------------------------------------------------------------ placement ---------------
    def placement(self) -> Placement:
        """The placement the widgets describe (see :class:`._tab_placement.PlacementControl`)."""
        return self.placing.placement()

    def set_placement(self, x: float, y: float, z: float, yaw_deg: float) -> Placement:
        """Set the placement numbers (as the user would) and redraw; returns the placement."""
        return self.placing.set(x, y, z, yaw_deg)

    def reset_placement(self) -> Placement:
        """The default placement: upright, bbox centre 0.5 m in front, bottom at 0.45 m."""
        return self.placing.reset()

    def scale(self) -> float:
        """Mesh units → metres for the current scene (unitless: the Size input)."""
        return self.placing.scale()

    def _on_placed(self, pl: Placement) -> None:
        """The object moved: draw the path there, mark the replay and the report stale."""
        ui = self.ui
        self._draw_planned(pl)
        rep = self.replay
        if rep is not None and not np.allclose(
            rep.placement.T_base_mesh, pl.T_base_mesh, atol=1e-9
        ):
            ui.errors_md.content = (
                "**Placement changed** since this solve: press **Solve IK** again.\n\n"
                + errors_table(rep.result)
            )
            self.drawing.remove("trace")
        with self._lock:
            had, self.report, self._report_key = self.report is not None, None, None
        if had or ui.report_md.content:
            ui.report_md.content = (
                "_Placement changed: press **Check reachability** or **Solve IK**._"
            )
        self.drawing.remove("bad")

    # ------------------------------------------------------------ runs -------------------
    def _on_run_selected(self, run: Any) -> None:
        try:
            self._clear_replay()
            self._update_run_md()
            with contextlib.suppress(TsvecInputError):
                self._draw_planned(self.placement())
        except Exception:
            log.exception("robot tab: run selection")

    def _update_run_md(self) -> None:
        run = self.host.selected_run()
        if run is None:
            self.ui.run_md.content = "_No run selected: plan one first._"
            return
        T = len(np.asarray(run.best_poses))
        self.ui.run_md.content = f"Run **{getattr(run, 'label', '?')}** · {T} waypoints"

    def _draw_planned(self, pl: Placement) -> None:
        run, obj = self.host.selected_run(), self.placing.obj
        if run is None or not same_scene(run, obj):
            self.drawing.draw_path(None)
            return
        self.drawing.draw_path(lifted(pl, run_Ts_mesh_waypoint(run, obj), 0.001))
        self._update_run_md()

    def _inputs(self) -> jobs.JobInputs:
        """The job inputs from the GUI now; TsvecInputError (shown by the guard) if unusable."""
        obj = self.placing.require_object()
        run = self.host.selected_run()
        if run is None:
            raise TsvecInputError("no run selected: plan a trajectory first (Plan tab)")
        if not same_scene(run, obj):
            raise TsvecInputError(
                "the selected run belongs to another scene: reload that scene or select a run "
                "of this one"
            )
        Ts_mesh_waypoint = run_Ts_mesh_waypoint(run, obj)
        if len(Ts_mesh_waypoint) < 1:
            raise TsvecInputError("the selected run has no waypoints")
        pl = self.placement()
        pen, speed = float(self.ui.pen_num.value), float(self.ui.speed_num.value)
        if not (0.02 < pen <= 0.5):
            raise TsvecInputError(f"Pen length: must be in (0.02, 0.5] m, got {pen}")
        if not (np.isfinite(speed) and speed > 0):
            raise TsvecInputError(f"Tool speed: must be positive, got {speed}")
        return jobs.JobInputs(obj, run, Ts_mesh_waypoint, pl, pen, speed)

    # ------------------------------------------------------------ jobs -------------------
    def busy(self) -> bool:
        """Whether a Robot-tab job runs or waits."""
        return self.runner.busy()

    def _submit(self, name: str, compute: Callable[[], Any], show: Callable[[Any], None]) -> int:
        self.show_robot()
        return self.runner.submit(name, compute, show)

    def solve_ik(self) -> int:
        """Submit the IK replay of the selected run (returns the job id); the result becomes
        :attr:`replay`.

        With **Auto placement** on and waypoints unreachable at the current placement, the
        placement search runs first (``suggest_budget_s``); a better placement it finds is
        applied to the numbers and replayed, a worse one never."""
        inp = self._inputs()
        auto, budget = bool(self.ui.auto_place.value), self.suggest_budget_s

        def compute() -> jobs.SolveOutcome:
            return jobs.solve(self._models, inp, auto=auto, budget_s=budget)

        return self._submit("Solve IK", compute, lambda out: self._show_solve(inp, out, auto))

    def _show_solve(self, inp: jobs.JobInputs, out: jobs.SolveOutcome, auto: bool) -> None:
        T, head, sug = len(inp.Ts_mesh_waypoint), "", out.suggestion
        if sug is not None:
            if sug.improved:
                self.placing.apply(sug.placement)
            head = auto_placement_head(sug, T)
            self.notify("Solve IK", head.replace("**", ""), error=not sug.improved)
        rep = out.replay
        self._install_replay(rep)
        # The IK's own reachability report replaces whatever the IK folder showed before
        # (an older check or suggestion): one current result, never stale text.
        self._show_report(out.report, T, inp, rep.placement, "Solve IK", head)
        res = rep.result
        verdict = "reachable" if res.reachable else "NOT reachable"
        self.notify(
            "Solve IK",
            f"{len(res.t)} waypoints, {verdict}; max error "
            f"{res.position_error_mm.max():.3f} mm / {res.orientation_error_deg.max():.3f}°",
            error=not res.reachable,
        )
        if not res.reachable and not auto:
            self.notify(
                "Solve IK",
                "Some waypoints are not reachable here: Suggest placement (or Auto "
                "placement) searches a better placement, about 5 s, used only if better.",
            )

    def check_reachability(self) -> int:
        """Submit a reachability check at the current placement (the report becomes
        :attr:`report`); returns the job id."""
        inp = self._inputs()

        def show(rep: ReachReport) -> None:
            self._show_report(
                rep, len(inp.Ts_mesh_waypoint), inp, inp.placement, "Check reachability"
            )

        return self._submit("Check reachability", lambda: jobs.check(self._models, inp), show)

    def suggest_placement(self) -> int:
        """Submit a placement search from the current placement; returns the job id. The
        found placement is applied only when it is better than the current one by the real IK
        (fewer unreachable waypoints, or as many with lower errors); otherwise it stays."""
        inp = self._inputs()
        budget = self.suggest_budget_s
        # A check or solve at this very placement and settings is the search's start report.
        with self._lock:
            last, last_key = self.report, self._report_key
        start = last if last is not None and last_key == inp.report_key else None

        def compute() -> PlacementSuggestion:
            return jobs.suggest(self._models, inp, budget_s=budget, start_report=start)

        def show(sug: PlacementSuggestion) -> None:
            if sug.improved:
                self.placing.apply(sug.placement)
            T = len(inp.Ts_mesh_waypoint)
            head = suggestion_head(sug, T)
            shown, at = (
                (sug.report, sug.placement) if sug.improved else (sug.start_report, inp.placement)
            )
            self._show_report(shown, T, inp, at, "Suggest placement", head)
            self.notify("Suggest placement", head.replace("**", ""), error=not shown.reachable)

        return self._submit("Suggest placement", compute, show)

    def _show_report(
        self,
        rep: ReachReport,
        total: int,
        inp: jobs.JobInputs,
        pl: Placement,
        source: str,
        head: str = "",
    ) -> None:
        """Show ``rep`` (at placement ``pl``) as the IK folder's one current report: it
        replaces the previous report text, and its failing waypoints are drawn red."""
        at = jobs.JobInputs(inp.obj, inp.run, inp.Ts_mesh_waypoint, pl, inp.pen, inp.speed)
        with self._lock:
            self.report, self._report_key = rep, at.report_key
        stamp = time.strftime("%H:%M:%S")
        self.ui.report_md.content = (
            (head + "\n\n" if head else "") + f"_{source}, {stamp}:_ " + reach_markdown(rep, total)
        )
        bad = np.unique(np.concatenate([rep.failing_waypoints, rep.collision_waypoints]))
        self.drawing.draw_bad(lifted(pl, inp.Ts_mesh_waypoint[bad.astype(int)], 0.002))

    # ------------------------------------------------------------ replay -----------------
    @property
    def replay(self) -> jobs.Replay | None:
        """The last IK replay (None before the first or after a new run/scene)."""
        return self.player.replay

    @property
    def frame(self) -> int:
        return self.player.frame

    @property
    def playing(self) -> bool:
        return self.player.playing

    def _install_replay(self, rep: jobs.Replay) -> None:
        if rep.pen_length != self.drawing.pen:
            self.drawing.draw_arm(rep.pen_length, rep.result.q[0])
        self.player.load(rep)
        res, ui = rep.result, self.ui
        T = len(res.t)
        # The trace: pen-tip positions by forward kinematics, lifted 2 mm (the planned path 1 mm)
        # so that both show next to each other on the surface.
        n = normals_base(rep.placement, rep.Ts_mesh_waypoint)
        self.drawing.draw_trace(res.tip_positions + 0.002 * n)
        ui.errors_md.content = (
            f"Run **{rep.run_label}** · pen {rep.pen_length:g} m · {rep.tool_speed:g} m/s\n\n"
            + errors_table(res)
        )
        with self._sync():
            ui.scrub.max = max(1, T - 1)
            ui.scrub.value = 0
        ui.scrub.disabled = T < 2
        ui.play_btn.disabled = ui.pause_btn.disabled = False
        ui.download_btn.disabled = False
        self.set_frame(0)

    def _clear_replay(self) -> None:
        ui = self.ui
        self.player.load(None)
        self.report = None
        self.drawing.remove("trace", "bad", "tip")
        ui.play_btn.disabled = ui.pause_btn.disabled = True
        ui.scrub.disabled = True
        ui.download_btn.disabled = True
        ui.errors_md.content = "_Press **Solve IK**._"
        ui.report_md.content = ""
        ui.time_md.content = ""

    def set_frame(self, k: int) -> None:
        """Show waypoint ``k`` of the replay (robot pose, tip marker, time line)."""
        rep = self.replay
        if rep is None:
            return
        res = rep.result
        k = int(np.clip(k, 0, len(res.t) - 1))
        self.player.frame = k
        self.drawing.pose_arm(
            rep.body_names, rep.body_wxyz[k], rep.body_xyz[k], res.tip_positions[k]
        )
        if int(self.ui.scrub.value) != k:
            with self._sync():
                self.ui.scrub.value = k
        ok = "ok" if res.waypoint_ok[k] else "**not ok**"
        self.ui.time_md.content = (
            f"t = {res.t[k]:.2f} / {res.t[-1]:.2f} s · waypoint {k} / {len(res.t) - 1} · "
            f"{res.position_error_mm[k]:.3f} mm, {res.orientation_error_deg[k]:.3f}° ({ok})"
        )

    def _scrubbed(self) -> None:
        if self.replay is not None:
            self.set_frame(self.player.seek(int(self.ui.scrub.value)))

    def play(self) -> None:
        if not self.player.play():
            raise TsvecInputError("nothing to play: press Solve IK first")

    def pause(self) -> None:
        self.player.pause()

    # ------------------------------------------------------------ export / view ----------
    def joint_file(self, fmt: str = "json") -> tuple[str, bytes]:
        """``(file name, bytes)`` of the last replay's joint trajectory (``json`` | ``csv``)."""
        rep = self.replay
        if rep is None:
            raise TsvecInputError("no joint trajectory yet: press Solve IK first")
        return jobs.joint_file(rep, fmt)

    def _clients(self, event: Any) -> list[Any]:
        client = getattr(event, "client", None)
        return [client] if client is not None else list(self.server.get_clients().values())

    def _on_download(self, event: Any) -> None:
        name, data = self.joint_file(str(self.ui.fmt_dd.value))
        for c in self._clients(event):
            c.send_file_download(name, data, save_immediately=True)

    def _on_view(self, event: Any) -> None:
        to_object = "object" in str(self.ui.view.value)
        for c in self._clients(event):
            if to_object:
                self.host.place_camera(c)
            else:
                self.show_robot()
                self.robot_camera(c)

    def robot_camera(self, client: Any) -> None:
        """Point ``client``'s camera at the robot and the object."""
        robot_camera(client, self._up_name)

    def _on_up_axis(self, axis: str) -> None:
        try:
            self._up_name = _valid_up(axis)
            self._draw_static()
        except Exception:
            log.exception("robot tab: up axis")


def add_robot_tab(tab: Any, host: StudioHost) -> RobotTab:
    """The studio hook: build the Robot tab inside ``tab`` (already entered by the caller, or
    entered here) and return its :class:`RobotTab`."""
    entered = getattr(tab, "_container_id_restore", None) is not None
    with contextlib.nullcontext() if entered or tab is None else tab:
        return RobotTab(host)
