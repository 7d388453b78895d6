"""The tsvec planning studio: a viser server with scene loading, ROI painting and live planning.

Rooms (see docs/app.md):

* :mod:`.session` holds the shared state (scene, ROI, runs, selection; its own lock, no viser);
* :mod:`.ui` builds every widget once; :mod:`.render` and :mod:`.draw` turn arrays into scene
  nodes and panels; :mod:`.views` is what the drawing thread does with them;
* :class:`Studio` (here) wires them: it answers the GUI, submits jobs and is the
  :class:`~app.studio.host.StudioHost` a plug-in tab (the Robot tab) talks to.

Threads:

* viser's event loop and callback pool run the GUI callbacks. They read widgets, store in the
  session (the ROI is cheap numpy) and *submit* jobs; they never run JAX and never draw.
* one :class:`~app.studio.worker.Worker` thread owns JAX: scene preparation, SDF training, JIT
  warm-up and plans. Its events (:meth:`Studio._on_event`) only store and signal.
* one drawing thread (:class:`~app.studio.pump.Pump` running :class:`~app.studio.views.Views`)
  draws every scene node, writes the panels and saves finished runs; it draws the newest plan
  snapshot at most ``draw_hz`` times a second, so a fast optimiser never floods the browser and
  a slow one never blocks the page.

The session is shared: every browser sees the same scene, ROI, runs and progress (the GUI lives
on the server). Every error reaches the user as a notification; the previous scene and results
stay.
"""

from __future__ import annotations

import logging
import os
import re
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import viser

from app import defaults
from tsvec_core import METHODS

from . import render
from .access import AccessPolicy
from .brush import Brush
from .catalog import (
    initial_source,
    safe_upload_name,
)
from .fields import Rule, ValueGate, plan_field_rule, scene_field_rule, weight_rule
from .gate import HttpGate
from .guard import callback_guard
from .jobs import (
    PreparedScene,
    RunRecord,
)
from .options import StudioOptions
from .planner import Planner
from .pump import Pump
from .results import ResultStore
from .scenes import SceneDesk
from .session import Session
from .tabs import ActiveTabs
from .ui import PRESET_LABELS, Presets, build_ui, show_method_settings
from .uploads import UploadShelf
from .views import Views
from .viser_hooks import gated_serve, install_gui_gate, limit_uploads
from .worker import JobEvent, Worker, describe_exception

log = logging.getLogger("tsvec.studio")

_TERMINAL = ("done", "cancelled", "error")

_ABS_PATH = re.compile(r"(?<![\w.:/~])~?/(?:[^\s/'\"`()]+/)+([^\s/'\"`()]*)")


def scrub_paths(text: str) -> str:
    """``text`` with every absolute server path cut to its last component (``/srv/data/
    uploads/ab12-x.obj`` -> ``ab12-x.obj``): messages for browsers never reveal the server's
    file layout. URLs (``http://…``) are left alone."""
    return _ABS_PATH.sub(lambda m: m.group(1) or "…", text)


class Studio:
    """The running studio (one viser server, one worker, one drawing thread, one shared
    session); it is the :class:`~app.studio.host.StudioHost` of the Robot tab.

    Attributes:
        server: the viser server.
        closed: set once :meth:`close` runs.
        session: the shared state (app/studio/session.py).
        ui: the widgets (app/studio/ui.py).
        worker: the thread that owns JAX.
    """

    def __init__(self, options: StudioOptions) -> None:
        self.options = options
        self.data_dir = Path(options.data_dir).expanduser().resolve()
        self.cache_dir = Path(options.cache_dir or defaults.cache_dir()).expanduser().resolve()
        self.upload_dir = self.data_dir / "uploads"
        for d in (self.cache_dir, self.upload_dir):
            d.mkdir(parents=True, exist_ok=True)
        from tsvec_core import SceneConfig, SdfConfig

        self.scene_config = options.scene_config or SceneConfig()
        self.sdf_config = options.sdf_config or SdfConfig()
        self.session = Session()
        self.closed = threading.Event()
        self.uploads = UploadShelf(self.upload_dir)
        self.results = ResultStore(self.data_dir / "results") if options.persist else None
        self.run_selected_callbacks: list[Callable[[RunRecord | None], None]] = []
        self.up_axis_callbacks: list[Callable[[str], None]] = []
        self.worker = Worker(self._on_event)
        self._start_server()
        self._gate.access = self._gate.access.with_port(self.port)
        self.server.gui.configure_theme(control_width="large", dark_mode=False)
        add_robot_tab = _robot_tab_factory()
        self.ui = build_ui(
            self.server,
            n_points=int(self.scene_config.n_points),
            n_eig=int(self.scene_config.n_eig),
            sdf_steps=int(self.sdf_config.steps),
            upload_cap_mb=options.upload_cap_mb,
            extra_tab=("Robot", viser.Icon.ROBOT) if add_robot_tab is not None else None,
        )
        self.presets = Presets(self.ui)
        self.presets.apply_defaults(options.plan_defaults)
        # Each browser reports its selected tab: the brush belongs to the Paint tab.
        self.tabs = ActiveTabs(self.server, self.ui.tab_labels, self._on_tab_change)
        self.views = Views(self)
        self.pump = Pump(self.views.handle, self.views.tick, 1.0 / max(2.0, float(options.draw_hz)))
        self.planner = Planner(self.ui, self.session, self.pump, self.worker, self.results,
                               self.notify, options)  # fmt: skip
        self.brush = Brush(self.ui, self.session, self.pump, self.tabs, self.notify,
                           self.upload_dir, options.upload_cap_mb)  # fmt: skip
        self.scenes = SceneDesk(self)
        install_gui_gate(self.server, ValueGate(self.server, self._rules(), self._refused))
        self._wire()
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(lambda c: self.tabs.forget(c.client_id))
        self.drop_stalled_uploads: Callable[[], None] = (
            limit_uploads(
                self.server,
                cap_mb=options.upload_cap_mb,
                inflight_mb=options.upload_inflight_mb or 2 * options.upload_cap_mb,
                stall_s=lambda: options.upload_stall_s,
                refuse=self._upload_refused,
            )
            or _warn_upload_cap()
        )
        self.uploads.restore()
        self.planner.restore_results()
        self.pump.start()
        # The first scene first: the worker prepares it while this thread fills the Robot
        # tab (which follows the studio's scene by polling, so it misses nothing).
        self._open_first_scene()
        self._robot_tab = self._add_plugin_tab(add_robot_tab)

    def _start_server(self) -> None:
        """The viser server, with the access gate in front of its handshake (viser_hooks)."""
        o = self.options
        self._gate = HttpGate(
            AccessPolicy.create(o.host, o.port, o.token, o.allow_origins),
            port=lambda: self.port,
            problems=self.health_problems,
            worker=self.worker,
            health_timeout_s=o.health_timeout_s,
        )
        with gated_serve(self._gate) as installed:
            self.server = viser.ViserServer(host=o.host, port=o.port, label=o.label, verbose=False)
        if not installed:
            self.server.stop()
            self.worker.shutdown()
            raise RuntimeError(
                "the installed viser does not start its server through websockets' serve(): "
                "the studio's access control could not be installed"
            )

    def _add_plugin_tab(self, add_tab: Callable | None) -> Any:
        """Fill the extra tab once the panel is built (the tab may ask the studio anything);
        a failure shows in the tab, the studio runs on."""
        if add_tab is None:
            return None
        with self.ui.extra_tab as tab:
            try:
                return add_tab(tab, self)
            except Exception as e:
                log.error("robot tab failed:\n%s", traceback.format_exc())
                why = scrub_paths(describe_exception(e))
                self.server.gui.add_markdown(f"Robot tab unavailable: {why}")
                return None

    def _open_first_scene(self) -> None:
        self.scenes.refresh_sources()
        first = initial_source(self.scenes.all_sources(), self.options.initial_scene)
        if first is not None:
            self.scenes.load_source(first)
        elif not self.scenes.all_sources():
            self.scenes.say("No built-in meshes found: upload a mesh in the Scene tab.")
        else:
            self.scenes.say("Choose a scene in the **Scene** tab and press **Load scene**.")

    # ================================================================ lifecycle ================
    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        host = self.options.host
        shown = "127.0.0.1" if host in ("0.0.0.0", "::", "") else host
        if ":" in shown and not shown.startswith("["):
            shown = f"[{shown}]"
        return f"http://{shown}:{self.port}"

    @property
    def access(self) -> AccessPolicy:
        return self._gate.access

    @property
    def access_url(self) -> str:
        """The address to open in a browser (with ``?token=`` when the studio needs one)."""
        token = self.access.token
        return self.url + (f"/?token={token}" if token else "")

    @property
    def draw_count(self) -> int:
        """Live particle redraws sent to the browsers so far."""
        return self.views.draw_count

    @property
    def shown_generation(self) -> int:
        """Generation of the scene whose geometry is on screen."""
        return self.views.shown_generation

    def close(self) -> None:
        self.closed.set()
        self.worker.shutdown(timeout=10)
        self.pump.stop()
        try:
            self.server.stop()
        except Exception:
            log.exception("stopping the viser server")

    def wait_scene_ready(self, timeout: float = 300.0) -> bool:
        """Block until the current scene has its SDF and is drawn (tests and scripts)."""
        return self.session.scene_ready.wait(timeout)

    def wait_idle(self, timeout: float = 300.0) -> bool:
        """Block until no job runs or waits and the drawing thread has shown (and saved) what
        they produced; False on timeout."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if not self.worker.wait_idle(max(0.0, left)) or not self.pump.sync(max(0.0, left)):
                return False
            if not self.worker.busy():
                return True

    def sync(self, timeout: float = 30.0) -> bool:
        """Block until the drawing thread has handled everything signalled so far."""
        return self.pump.sync(timeout)

    # ====================================================== the StudioHost interface ==========
    def notify(self, title: str, body: str, *, error: bool = False, client: Any = None) -> None:
        """Show a notification in one browser (``client``) or in all of them."""
        (log.warning if error else log.info)(
            "%s: %s", title, body, extra={"event": "notify", "error": bool(error)}
        )
        title, body = scrub_paths(str(title)), scrub_paths(str(body))  # never a server path
        clients = [client] if client is not None else list(self.server.get_clients().values())
        for c in clients:
            try:
                c.add_notification(title, body, color="red" if error else "blue",
                                   auto_close_seconds=None if error else 6.0,
                                   with_close_button=True)  # fmt: skip
            except Exception:
                log.exception("could not notify client")

    def prepared_scene(self) -> PreparedScene | None:
        return self.session.prepared

    def selected_run(self) -> RunRecord | None:
        return self.session.selected

    def on_run_selected(self, callback: Callable[[RunRecord | None], None]) -> None:
        """Call ``callback(run)`` whenever the selected run changes (from the drawing thread)."""
        self.run_selected_callbacks.append(callback)

    def up_axis(self) -> str:
        return str(self.ui.up_dd.value)

    def on_up_axis_changed(self, callback: Callable[[str], None]) -> None:
        """Call ``callback(axis)`` whenever the user changes the up axis (drawing thread)."""
        self.up_axis_callbacks.append(callback)

    def place_camera(self, client: Any) -> None:
        """Point ``client``'s camera at the object from the default three-quarter view."""
        p = self.session.prepared
        pts = None if p is None else np.asarray(p.scene.points)
        up, pos, look_at = render.camera_pose(render.up_vector(self.up_axis()), pts)
        client.camera.up_direction = tuple(up)
        client.camera.position = tuple(pos)
        client.camera.look_at = tuple(look_at)

    # ================================================================== GUI wiring ============
    def _guard(self, what: str) -> Callable:
        """Decorator for GUI callbacks: any exception becomes a notification to that client."""
        # notify looked up at call time (tests and plug-ins may wrap it after wiring)
        return callback_guard(lambda *a, **kw: self.notify(*a, **kw), what)

    def _wire(self) -> None:
        g, ui, mark = self._guard, self.ui, self.pump.mark
        self.scenes.wire(g)
        ui.up_dd.on_update(g("View")(lambda e: mark("up")))
        for h in (ui.show_mesh, ui.show_points, ui.point_size):
            h.on_update(g("View")(lambda e: mark("geometry")))
        ui.method_dd.on_update(g("Method")(self._on_method))
        show_method_settings(ui, str(ui.method_dd.value))  # the start-up method's settings
        ui.preset.on_click(g("Preset")(self._on_preset))
        for h in ui.plan_numbers().values():
            h.on_update(g("Plan")(lambda e: self.presets.update_line()))
        ui.show_particles.on_update(g("View")(lambda e: mark("live")))
        for h in (ui.color_dd, ui.show_best, ui.show_frames, ui.overlay):
            h.on_update(g("Results")(lambda e: mark("results")))
        self.planner.wire(g)
        self.brush.wire(g, self.server.scene)

    def _rules(self) -> dict[int, Rule]:
        """The core's checks for the fields that have a meaning in the core (fields.py)."""
        method = lambda: str(self.ui.method_dd.value)  # noqa: E731 - read when a value arrives
        rules = {id(h): plan_field_rule(name, method) for name, h in self.ui.plan_numbers().items()}
        rules.update({id(h): weight_rule(k) for k, h in self.ui.weights.items()})
        rules[id(self.ui.npts_num)] = scene_field_rule("n_points")
        rules[id(self.ui.neig_num)] = scene_field_rule("n_eig")
        rules[id(self.ui.sdf_steps_num)] = scene_field_rule("sdf_steps")
        return rules

    def _refused(self, client_id: int, text: str) -> None:
        client = self.server.get_clients().get(client_id)
        if client is not None:  # (None would notify every browser)
            self.notify("Value refused", text, error=True, client=client)
        else:
            log.warning("refused a value from client %s: %s", client_id, text)

    def _upload_refused(self, client: Any, name: str, why: str) -> None:
        if client is not None:
            self.notify("Upload", f"upload '{safe_upload_name(name)}' {why}", error=True,
                        client=client)  # fmt: skip

    def _on_connect(self, client: viser.ClientHandle) -> None:
        self.pump.post(("connect", client))
        try:
            self.tabs.attach(client)
        except Exception:  # without it the brush shows on every tab, as it used to
            log.exception("tab reporting of a new client")

    def _on_tab_change(self, client: Any, label: str) -> None:
        self.pump.post(("tab", client, label))

    def _on_method(self, event) -> None:
        # A new method gets the values of the preset chosen last (the default one at start).
        self.presets.apply(self.presets.chosen)
        show_method_settings(self.ui, str(self.ui.method_dd.value))

    def _on_preset(self, event) -> None:
        which = self.presets.by_label(self.ui.preset.value)
        if not self.presets.apply(which):
            self.notify("Preset", f"The {PRESET_LABELS[which]} values for "
                        f"{METHODS[self.ui.method_dd.value].label} are already set.",
                        client=getattr(event, "client", None))  # fmt: skip

    # ================================================================== worker events =========
    def _on_event(self, ev: JobEvent) -> None:
        """Worker thread: store what the job reports and signal the drawing thread (which
        also shows its notifications)."""
        s = self.session
        s.note_job(ev)
        _log_event(ev)
        payload = ev.payload
        if ev.slot == "scene":
            if ev.kind in ("progress", "done") and isinstance(payload, PreparedScene):
                if s.install_scene(payload) == "new":
                    self.pump.post(("scene", payload.generation))
                if ev.kind == "done":
                    self.pump.post(("scene_ready", payload.generation))
            elif ev.kind == "error":
                self._warn("Scene", ev.message)
        elif ev.slot == "plan":
            if ev.kind in ("done", "cancelled") and isinstance(payload, RunRecord):
                run, select = s.add_run(payload)
                self.pump.post(("run", run, select))
                if run.status == "diverged":
                    self._warn("Plan diverged", run.message)
            elif ev.kind == "error":
                self._warn("Plan failed", ev.message)
            if ev.kind in _TERMINAL:
                with s.lock:
                    s.plan_ended = ev.job_id
                self.pump.mark("plan_state")
                if ev.kind == "cancelled" and payload is None:
                    self.pump.post(("text", self.ui.live_md, "_Cancelled._"))
                if payload is None:  # nothing to show: no live drawing stays behind
                    s.drop_live(ev.job_id)
                    self.pump.mark("clear_plan")
        elif ev.slot == "warmup":
            if ev.kind == "done" and payload:
                with s.lock:
                    s.warm_key, s.warm_seconds = payload
            elif ev.kind == "error":
                self._warn("JIT warm-up", ev.message)
        self.pump.post(("status", ev.job_id if ev.kind in _TERMINAL else None))

    def _warn(self, title: str, body: str) -> None:
        """An error notification for every browser, sent by the drawing thread."""
        self.pump.post(("notify", title, body))

    # ================================================================== health ================
    def health_problems(self) -> list[str]:
        """Why the studio cannot serve right now (empty: healthy), apart from the websocket."""
        problems = []
        if not self.worker.alive:
            problems.append("worker: the planner thread is not running")
        else:
            age = self.worker.heartbeat_age()
            if age > float(self.options.worker_stall_s):
                problems.append(f"worker: no progress report for {age:.0f} s (wedged)")
        if not self.pump.alive:
            problems.append("pump: the live-drawing thread is not running")
        return problems

    def health(self) -> dict[str, Any]:
        """What ``data_dir/status.json`` holds: worker liveness, current job, clients, runs."""
        cur = self.worker.current()
        p = self.session.prepared
        return {
            "time": time.time(),
            "pid": os.getpid(),
            "url": self.url,
            "worker_alive": bool(self.worker.alive),
            "worker_heartbeat_age_s": round(self.worker.heartbeat_age(), 1),
            "job": None if cur is None else {"id": cur[0], "slot": cur[1], "title": cur[2]},
            "clients": len(self.server.get_clients()),
            "scene": None if p is None else str(p.scene.name),
            "scene_ready": self.session.scene_ready.is_set(),
            "runs": len(self.session.run_list()),
        }


# ===================================================================== module helpers =======
def _log_event(ev: JobEvent) -> None:
    if ev.kind == "progress":
        log.debug("%s: %s", ev.title, ev.message)
        return
    (log.warning if ev.kind == "error" else log.info)(
        "job %d %s: %s%s (%.1f s)",
        ev.job_id,
        ev.title,
        ev.kind,
        f" — {ev.message}" if ev.message else "",
        ev.elapsed,
        extra={"event": f"job_{ev.kind}", "job": ev.job_id, "slot": ev.slot,
               "elapsed_s": round(ev.elapsed, 3)},
    )  # fmt: skip


def _warn_upload_cap() -> Callable[[], None]:
    log.warning("upload size cap only applies after an upload completes")
    return lambda: None


def _robot_tab_factory():
    """``app.robot``'s studio hook ``add_robot_tab(tab, studio)`` if that package provides one."""
    import importlib

    try:
        mod = importlib.import_module("app.robot")
    except Exception:
        return None
    fn = getattr(mod, "add_robot_tab", None)
    if fn is None:
        try:
            fn = getattr(importlib.import_module("app.robot.studio_tab"), "add_robot_tab", None)
        except Exception:
            fn = None
    return fn if callable(fn) else None
