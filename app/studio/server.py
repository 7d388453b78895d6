"""The tsvec planning studio: a viser server with scene loading, ROI painting and live planning.

Threads (see docs/app.md):

* viser's event loop and callback pool run the GUI callbacks. They only read widgets, edit the
  ROI (cheap numpy) and *submit* jobs; they never run JAX.
* one :class:`~app.studio.worker.Worker` thread owns JAX: scene preparation, SDF training, JIT
  warm-up and plans. It reports :class:`~app.studio.worker.JobEvent` objects to
  :meth:`Studio._on_event`, which only stores them.
* one "pump" thread draws the newest stored plan snapshot at most ``draw_hz`` times a second
  (all particle polylines, the best one highlighted, progress, V and its terms, the V plot), so
  a fast optimiser never floods the browser and a slow one never blocks the page.

The session is shared: every browser sees the same scene, ROI, runs and progress (the GUI lives
on the server). Every error reaches the user as a notification; the previous scene and results
stay.
"""

from __future__ import annotations

import dataclasses
import functools
import hmac
import json
import logging
import os
import re
import secrets
import tempfile
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import viser

from app import defaults
from tsvec_core import VARIANTS, TsvecInputError

from . import draw
from .access import AccessPolicy
from .catalog import (
    DEFAULT_UPLOAD_CAP_MB,
    MESH_EXTENSIONS,
    STATIC_MESH_DIR,
    UNITS,
    SceneSource,
    benchmark_sources,
    builtin_sources,
    safe_upload_name,
    store_upload,
)
from .fields import FieldError, Rule, check_value, plan_field_rule, scene_field_rule, weight_rule
from .fields import show as show_value
from .jobs import (
    PLAN_PARAM_LIMITS,
    LiveSnapshot,
    PlanRequest,
    PreparedScene,
    RunRecord,
    load_scene,
    min_scene_points,
    run_plan,
    train_scene_sdf,
    validate_request,
    warm_up,
)
from .painting import ROI_THRESHOLD, CameraView, RoiEditor, SurfacePicker
from .parse_child import PARSED_SUFFIX, load_parsed, parse_in_child, parsed_path
from .results import ResultStore, restore_run, run_files, write_atomic
from .tabs import ActiveTabs
from .viser_hooks import (
    gated_serve,
    gui_input_handle,
    gui_update_message,
    install_gui_gate,
    probe_websocket,
    send_to_client,
)
from .worker import JobEvent, Worker, describe_exception

log = logging.getLogger("tsvec.studio")

_TERMINAL = ("done", "cancelled", "error")
UP_AXES = ("+y", "+z", "+x", "-y", "-z", "-x")
TRAJECTORY_FORMATS = ("json", "csv", "npz")
MAX_UPLOADS_LISTED = 20  # uploaded meshes kept in the scene list (and in uploads/)
MIN_SIZE, MAX_SIZE = 1e-9, 1e6  # "Longest side" in the scene's units (1e6 m = 1000 km)
PRESET_LABELS = {"fast": "Fast (CPU)", "paper": "Paper settings"}  # app.defaults.PRESETS


_ABS_PATH = re.compile(r"(?<![\w.:/~])~?/(?:[^\s/'\"`()]+/)+([^\s/'\"`()]*)")


def scrub_paths(text: str) -> str:
    """``text`` with every absolute server path cut to its last component (``/srv/data/
    uploads/ab12-x.obj`` -> ``ab12-x.obj``): messages for browsers never reveal the server's
    file layout. URLs (``http://…``) are left alone."""
    return _ABS_PATH.sub(lambda m: m.group(1) or "…", text)


def _scene_serialized(fn: Callable) -> Callable:
    """Run a Studio drawing method under ``Studio._scene_lock``."""

    @functools.wraps(fn)
    def wrapped(self, *args, **kwargs):
        with self._scene_lock:
            return fn(self, *args, **kwargs)

    return wrapped


@dataclasses.dataclass
class StudioOptions:
    """How to run the studio.

    Attributes:
        data_dir: working folder: ``uploads/``, ``results/``, ``status.json``.
        cache_dir: scene + SDF caches; None = the folder ``tsvec plan`` and ``tsvec bench`` use
            too (:func:`app.defaults.cache_dir`), so a scene prepared by one is not prepared
            again by the other.
        host, port: where to listen (port 0 picks a free port).
        scene_config, sdf_config: core preparation settings (None: the core's defaults).
        upload_cap_mb: largest accepted upload.
        initial_scene: scene key or name to open on (None: the built-in pot, else the first
            entry; "" opens on no scene).
        warmup: compile the planner in the background once the first scene is ready.
        plan_defaults: overrides for the Plan tab's initial values (``n_particles``, ``iters``,
            ``steps``, ``chunk`` …), e.g. small values for tests.
        mesh_dir: folder of built-in meshes (``static_meshes/``).
        draw_hz: live redraw rate of the plan (>= 2 so updates arrive at least every 0.5 s).
        max_runs, max_runs_mb: runs kept in memory (the run list); older ones are dropped from
            memory (their result folders stay on disk). At start the newest ``max_runs`` stored
            results are listed.
        persist: write every finished run to ``data_dir/results/`` (see app/studio/results.py).
        heartbeat_s: period of ``data_dir/status.json`` (worker liveness for health checks;
            0 disables it).
        token: access token (app/studio/access.py); None: none on a loopback bind, a fresh
            random one on any other bind (``Studio.access_url`` carries it).
        allow_origins: browser origins allowed besides the studio's own (reverse proxies).
        worker_stall_s: ``/healthz`` fails when a job has not reported for this long.
        health_timeout_s: how long ``/healthz`` waits for its own websocket's full state.
        upload_inflight_mb: bytes of all unfinished uploads together (None: twice
            ``upload_cap_mb``); an upload that would go over is refused when it starts.
        upload_stall_s: an unfinished upload that sends nothing for this long is dropped.
        parse_inline_mb, parse_timeout_s, parse_memory_mb: uploads larger than
            ``parse_inline_mb`` are parsed in a child process limited to that time and memory.
        prepare_child_min_points: scenes of at least this many points are prepared in a
            child process that a newer Load / shutdown kills (0: always in the worker).
    """

    data_dir: Path
    host: str = "127.0.0.1"
    port: int = 8080
    scene_config: Any = None
    sdf_config: Any = None
    upload_cap_mb: float = DEFAULT_UPLOAD_CAP_MB
    initial_scene: str | None = None
    warmup: bool = True
    plan_defaults: dict[str, Any] = dataclasses.field(default_factory=dict)
    mesh_dir: Path = STATIC_MESH_DIR
    draw_hz: float = 4.0
    label: str = "tsvec studio"
    max_runs: int = 50
    max_runs_mb: float = 1024.0
    persist: bool = True
    heartbeat_s: float = 5.0
    token: str | None = None
    allow_origins: tuple[str, ...] = ()
    worker_stall_s: float = 900.0
    health_timeout_s: float = 4.0
    upload_inflight_mb: float | None = None
    upload_stall_s: float = 120.0
    parse_inline_mb: float = 1.0
    prepare_child_min_points: int = 5000
    parse_timeout_s: float = 120.0
    parse_memory_mb: float = 3072.0
    cache_dir: Path | None = None


class Studio:
    """The running studio (one viser server, one worker, one shared session)."""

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

        self._lock = threading.RLock()
        self._generation = 0
        self.prepared: PreparedScene | None = None
        self.picker: SurfacePicker | None = None
        self._roi_patch: draw.RoiPatch | None = None  # the ROI drawn as a solid patch
        self.editor: RoiEditor | None = None
        self.runs: list[RunRecord] = []
        self.selected_run: RunRecord | None = None
        self._live: LiveSnapshot | None = None
        self._live_seq = 0
        self._drawn_seq = 0
        # The snapshot on screen: the status line and the live panel show the same one.
        self._drawn_snap: LiveSnapshot | None = None
        self.draw_count = 0  # live particle redraws sent to the browsers (tests read it)
        self._job_status: dict[str, JobEvent] = {}
        self._job_seen: dict[str, float] = {}  # when the last event of each slot arrived
        self._warm_key: tuple | None = None
        self._warm_seconds: float | None = None
        self.shown_generation = 0  # generation of the scene whose geometry is on screen
        self._closed = threading.Event()
        self._scene_ready = threading.Event()
        self.sources: list[SceneSource] = []
        self._run_selected_cbs: list[Callable[[RunRecord | None], None]] = []
        self._next_run_id = 1
        self._run_meta: dict[int, dict[str, Any]] = {}  # run_id -> result_id, basis_key, units
        self.results: ResultStore | None = (
            ResultStore(self.data_dir / "results") if options.persist else None
        )

        # Access control sits in front of viser's HTTP/websocket handshake (see viser_hooks).
        self.access = AccessPolicy.create(
            options.host, options.port, options.token, options.allow_origins
        )
        self._probe_secret = secrets.token_urlsafe(24)  # /healthz's own websocket
        self._rules: dict[int, Rule] = {}  # id(handle) -> the core's check
        # Scene nodes are drawn from viser's callback threads (two browsers painting at once),
        # the worker and the pump: one lock, so that no thread replaces a node another is still
        # configuring ("Cannot assign to 'visible' on a removed IcosphereHandle").
        self._scene_lock = threading.RLock()
        # Paint callbacks run concurrently in viser's pool: reading the ROI count and showing it
        # happen under one lock, so a slower callback never shows an older count last.
        self._roi_md_lock = threading.Lock()
        self._drop_stalled_uploads: Callable[[], None] = lambda: None
        self._uploads: list[SceneSource] = []  # uploaded meshes in the scene menu
        with gated_serve(self._http_gate) as installed:
            self.server = viser.ViserServer(
                host=options.host, port=options.port, label=options.label, verbose=False
            )
        if not installed:
            self.server.stop()
            raise RuntimeError(
                "the installed viser does not start its server through websockets' serve(): "
                "the studio's access control could not be installed"
            )
        self.access = self.access.with_port(self.port)
        self.server.gui.configure_theme(control_width="large", dark_mode=False)
        self.worker = Worker(self._on_event)
        self._build_gui()
        self._register_rules()
        install_gui_gate(self.server, self._accept_gui_update)
        self._register_pointer()
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(lambda c: self._tabs.forget(c.client_id))
        self._limit_uploads()
        self._restore_uploads()
        self._restore_results()
        self._pump = threading.Thread(target=self._pump_loop, name="tsvec-pump", daemon=True)
        self._pump.start()
        self.refresh_sources()
        first = self._initial_source()
        if first is not None:
            self.load_source(first)
        elif not self._all_sources():
            self._set_status("No built-in meshes found: upload a mesh in the Scene tab.")
        else:
            self._set_status("Choose a scene in the **Scene** tab and press **Load scene**.")

    # ================================================================ lifecycle / helpers ====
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
    def access_url(self) -> str:
        """The address to open in a browser (with ``?token=`` when the studio needs one)."""
        token = self.access.token
        return self.url + (f"/?token={token}" if token else "")

    def close(self) -> None:
        self._closed.set()
        self.worker.shutdown(timeout=10)
        try:
            self.server.stop()
        except Exception:
            log.exception("stopping the viser server")

    def wait_scene_ready(self, timeout: float = 300.0) -> bool:
        """Block until the current scene has its SDF (tests and scripts)."""
        return self._scene_ready.wait(timeout)

    def notify(self, title: str, body: str, *, error: bool = False, client=None) -> None:
        """Show a notification in one browser (``client``) or in all of them."""
        (log.warning if error else log.info)(
            "%s: %s", title, body, extra={"event": "notify", "error": bool(error)}
        )
        title, body = scrub_paths(str(title)), scrub_paths(str(body))  # never a server path
        clients = [client] if client is not None else list(self.server.get_clients().values())
        for c in clients:
            try:
                c.add_notification(
                    title,
                    body,
                    color="red" if error else "blue",
                    auto_close_seconds=None if error else 6.0,
                    with_close_button=True,
                )
            except Exception:
                log.exception("could not notify client")

    def _guard(self, what: str) -> Callable:
        """Decorator for GUI callbacks: any exception becomes a notification to that client."""

        def deco(fn: Callable) -> Callable:
            @functools.wraps(fn)
            def wrapped(event=None, *a, **kw):
                try:
                    return fn(event, *a, **kw)
                except TsvecInputError as e:
                    self.notify(what, str(e), error=True, client=getattr(event, "client", None))
                except Exception as e:
                    log.error("%s failed:\n%s", what, traceback.format_exc())
                    self.notify(
                        what,
                        describe_exception(e),
                        error=True,
                        client=getattr(event, "client", None),
                    )

            return wrapped

        return deco

    def _set_status(self, text: str) -> None:
        self._status_md.content = text

    # ===================================================================== GUI layout =========
    def _build_gui(self) -> None:
        gui = self.server.gui
        from tsvec_core import METHODS, Weights

        self._methods = tuple(METHODS)
        self._status_md = gui.add_markdown("**tsvec studio** — starting…")
        self._job_progress = gui.add_progress_bar(0.0, animated=False, visible=False)
        tabs = gui.add_tab_group()

        # ---- Scene ------------------------------------------------------------------------
        with tabs.add_tab("Scene", viser.Icon.BOX):
            self._source_dd = gui.add_dropdown("Scene", ("(none)",))
            self._load_btn = gui.add_button("Load scene", icon=viser.Icon.FOLDER_OPEN)
            cap = self.options.upload_cap_mb
            self._upload_btn = gui.add_upload_button(
                "Upload mesh",
                icon=viser.Icon.UPLOAD,
                mime_type="*/*",
                hint=f"OBJ, PLY (mesh or colored cloud), STL, OFF or GLB; at most {cap:g} MB",
            )
            self._scene_md = gui.add_markdown("")
            with gui.add_folder("Units and size"):
                self._units_dd = gui.add_dropdown("Units", UNITS, initial_value="unitless")
                self._size_num = gui.add_number(
                    "Longest side",
                    1.0,
                    min=MIN_SIZE,
                    max=MAX_SIZE,
                    step=0.001,
                    hint="In the units above",
                )
                self._units_btn = gui.add_button("Apply units and size")
            with gui.add_folder("View", expand_by_default=False):
                self._up_dd = gui.add_dropdown("Up axis", UP_AXES, initial_value="+y")
                self._show_mesh = gui.add_checkbox("Show mesh", True)
                self._show_points = gui.add_checkbox("Show points", True)
                self._point_size = gui.add_slider(
                    "Point size", min=0.001, max=0.03, step=0.001, initial_value=0.008
                )
            with gui.add_folder("Preparation", expand_by_default=False):
                self._npts_num = gui.add_number(
                    "Points", int(self.scene_config.n_points), min=200, max=200_000, step=100
                )
                self._neig_num = gui.add_number(
                    "Eigenfunctions", int(self.scene_config.n_eig), min=5, max=2000, step=5
                )
                self._sdf_steps_num = gui.add_number(
                    "SDF steps", int(self.sdf_config.steps), min=10, max=100_000, step=100
                )
                gui.add_markdown("_Applied when a scene is (re)loaded; results are cached._")

        # ---- Paint ------------------------------------------------------------------------
        with tabs.add_tab("Paint", viser.Icon.BRUSH):
            gui.add_markdown(
                "**Click** the object to paint · **Ctrl+click** erases · **Shift+drag** a "
                "rectangle (visible points) · drag to orbit."
            )
            self._paint_mode = gui.add_dropdown("Mode", ("Paint", "Erase"), initial_value="Paint")
            self._click_paints = gui.add_checkbox("Clicks paint", True)
            self._radius_units = gui.add_dropdown(
                "Radius in", ("mm", "object units"), initial_value="object units"
            )
            self._radius = gui.add_slider(
                "Brush radius", min=0.005, max=0.3, step=0.005, initial_value=0.05
            )
            self._rect_visible = gui.add_checkbox("Rectangle: visible points only", True)
            self._edit_group = gui.add_button_group("Edit", ("Undo", "Redo", "Clear", "Invert"))
            self._roi_md = gui.add_markdown("")
            with gui.add_folder("ROI files"):
                self._roi_upload = gui.add_upload_button(
                    "Import ROI (colored PLY)",
                    icon=viser.Icon.UPLOAD,
                    hint="Benchmark format: green channel = ROI weight, matched to the "
                    "nearest scene point",
                )
                self._roi_export = gui.add_button(
                    "Export ROI (colored PLY)", icon=viser.Icon.DOWNLOAD
                )

        # ---- Plan -------------------------------------------------------------------------
        w0 = Weights()
        with tabs.add_tab("Plan", viser.Icon.ROUTE):
            self._method_dd = gui.add_dropdown("Method", self._methods, initial_value="tsvec")
            self._preset = gui.add_button_group("Preset", tuple(PRESET_LABELS.values()))
            self._preset_md = gui.add_markdown("")

            def lim(name: str) -> dict[str, float]:  # the core's bounds in the studio's caps
                lo, hi = PLAN_PARAM_LIMITS[name]
                return {"min": lo, "max": hi}

            self._n_particles = gui.add_number("Particles", 8, **lim("n_particles"), step=1)
            self._iters = gui.add_number("Iterations", 100, **lim("iters"), step=10)
            self._steps = gui.add_number("Steps T", defaults.steps(), **lim("steps"), step=10)
            self._kernel = gui.add_number("Kernel length", 0.05, **lim("kernel_length"), step=0.005)
            self._step = gui.add_number("Step size", 0.1, **lim("step"), step=0.01)
            self._seed = gui.add_number("Seed", 0, min=0, max=2**31 - 1, step=1)
            with gui.add_folder("Weights", expand_by_default=False):
                self._w = {
                    k: gui.add_number(k, float(getattr(w0, k)), min=0.0, max=1e6, step=0.1)
                    for k in ("smooth", "align", "attach", "ergodic")
                }
            with gui.add_folder("Advanced", expand_by_default=False):
                self._variant_dd = gui.add_dropdown(
                    "TSVEC update",
                    tuple(VARIANTS),
                    initial_value="robust",
                    hint="robust: step control, Gauss-Newton polish and a stopping rule "
                    "(converges); paper: the paper's literal update, run to the iteration cap",
                )
                self._init_noise = gui.add_number("Init noise", 0.005, min=0.0, max=1.0, step=0.001)
                self._report_every = gui.add_number(
                    "Update every (s)", 0.3, min=0.05, max=60.0, step=0.05
                )
            self._plan_btn = gui.add_button("Plan", color="green", icon=viser.Icon.PLAYER_PLAY)
            self._cancel_btn = gui.add_button(
                "Cancel", color="red", icon=viser.Icon.PLAYER_STOP, disabled=True
            )
            self._plan_progress = gui.add_progress_bar(0.0)
            self._live_md = gui.add_markdown("_Not running._")
            self._vplot = gui.add_uplot(
                data=(np.array([0.0, 1.0]), np.array([np.nan, np.nan])),
                series=(
                    {"label": "iteration"},
                    {"label": "best V", "stroke": "#ff8c00", "width": 2},
                ),
                title="V against iteration",
                scales={"x": {"time": False}, "y": {"distr": 3}},
                aspect=1.6,
                # viser's default top padding is 0, which cuts the top tick label in half.
                padding=(14, 24, 0, 0),
            )
            self._show_particles = gui.add_checkbox("Show particles", True)

        # ---- Runs (results) ----------------------------------------------------------------
        # Short tab labels: Scene · Paint · Plan · Runs · Robot fit one row of the "large"
        # panel (384 px; "Results" pushed Robot onto a second row, tests/test_browser.py).
        with tabs.add_tab("Runs", viser.Icon.CHART_BAR):
            self._run_dd = gui.add_dropdown("Run", ("(no runs yet)",))
            self._color_dd = gui.add_dropdown(
                "Point colors", ("ROI", "Coverage", "Coverage − target"), initial_value="ROI"
            )
            self._show_best = gui.add_checkbox("Show best trajectory", True)
            self._show_frames = gui.add_checkbox("Show pose z-axes", True)
            self._overlay = gui.add_checkbox("Overlay all runs", False)
            self._format_dd = gui.add_dropdown("Format", TRAJECTORY_FORMATS, initial_value="json")
            self._download_btn = gui.add_button(
                "Download trajectory", icon=viser.Icon.DOWNLOAD, disabled=True
            )
            self._metrics_md = gui.add_markdown("_No run selected._")
            with gui.add_folder("Compare runs"):
                self._compare_md = gui.add_markdown(draw.compare_table([], lambda r: ""))

        # ---- Robot (only when the robot package provides its tab) -------------------------
        self._robot_tab = None
        add_robot_tab = _robot_tab_factory()
        if add_robot_tab is not None:
            with tabs.add_tab("Robot", viser.Icon.ROBOT) as tab:
                try:
                    self._robot_tab = add_robot_tab(tab, self)
                except Exception as e:
                    log.error("robot tab failed:\n%s", traceback.format_exc())
                    why = scrub_paths(describe_exception(e))
                    gui.add_markdown(f"Robot tab unavailable: {why}")
        # Each browser reports its selected tab: the brush belongs to the Paint tab.
        labels = ("Scene", "Paint", "Plan", "Runs") + (("Robot",) if add_robot_tab else ())
        self._tabs = ActiveTabs(self.server, labels, self._on_tab_change)
        self._cursor: tuple[np.ndarray, float] | None = None  # last brush position, radius

        self._apply_plan_defaults(self.options.plan_defaults)
        self._wire_callbacks()

    def _apply_plan_defaults(self, d: dict[str, Any]) -> None:
        """Fill the Plan tab from the default preset, then from explicit overrides."""
        self._apply_preset(defaults.PRESET)
        fields = {
            "method": self._method_dd,
            "n_particles": self._n_particles,
            "iters": self._iters,
            "steps": self._steps,
            "kernel_length": self._kernel,
            "step": self._step,
            "seed": self._seed,
            "init_noise": self._init_noise,
            "report_every": self._report_every,
        }
        for k, v in d.items():
            if k in fields:
                fields[k].value = v
            elif k in self._w:
                self._w[k].value = v
        self._update_preset_md()

    def _preset_fields(self) -> tuple[tuple[str, Any], ...]:
        """The Plan tab's fields that a preset sets: ``(PlanConfig name, handle)``."""
        return (
            ("n_particles", self._n_particles),
            ("iters", self._iters),
            ("steps", self._steps),
            ("kernel_length", self._kernel),
            ("step", self._step),
            ("init_noise", self._init_noise),
            ("report_every", self._report_every),
            ("seed", self._seed),
        )

    def _apply_preset(self, which: str) -> bool:
        """Fill the preset's fields for the current method; returns whether any value changed.

        The preset line under the buttons then names the preset until a value is edited."""
        method = self._method_dd.value
        cfg = defaults.plan_config(method, which)
        want = {name: getattr(cfg, name) for name, _ in self._preset_fields() if hasattr(cfg, name)}
        want["steps"] = defaults.steps(which)  # the same T as `tsvec plan --preset`
        changed = False
        self._preset_state = (which, str(method), want)
        self._applying_preset = True  # one preset line at the end, not one per field
        try:
            for name, handle in self._preset_fields():
                if name in want and not _same_value(handle.value, want[name]):
                    handle.value = want[name]
                    changed = True
        finally:
            self._applying_preset = False
        self._update_preset_md()
        return changed

    def _update_preset_md(self) -> None:
        """The preset line: the preset's name while the fields hold its values, else "custom"."""
        if getattr(self, "_applying_preset", False) or not hasattr(self, "_preset_state"):
            return
        which, method, want = self._preset_state
        label = PRESET_LABELS[which]
        edited = [
            str(handle.label)
            for name, handle in self._preset_fields()
            if name in want and not _same_value(handle.value, want[name])
        ]
        if method != str(self._method_dd.value):
            edited.insert(0, "Method")
        if not edited:
            n = want.get("n_particles", "–")
            text = (
                f"Preset: **{label}** for {method} — {n} particle{'' if n == 1 else 's'} · "
                f"{want.get('iters', '–')} iterations · T = {want['steps']}"
            )
        else:
            more = f" and {len(edited) - 3} more" if len(edited) > 3 else ""
            text = f"Preset: **custom** ({label} with {', '.join(edited[:3])}{more} edited)"
        if self._preset_md.content != text:
            self._preset_md.content = text

    def _on_preset(self, event) -> None:
        which = next(k for k, v in PRESET_LABELS.items() if v == self._preset.value)
        if not self._apply_preset(which):
            self.notify(
                "Preset",
                f"The {PRESET_LABELS[which]} values for {self._method_dd.value} are already set.",
                client=getattr(event, "client", None),
            )

    # ================================================================== callbacks =============
    def _wire_callbacks(self) -> None:
        g = self._guard

        self._load_btn.on_click(g("Load scene")(lambda e: self._load_selected()))
        self._upload_btn.on_upload(g("Upload")(self._on_upload))
        self._units_btn.on_click(g("Units")(lambda e: self._apply_units()))
        self._up_dd.on_update(g("View")(lambda e: self._apply_up()))
        self._show_mesh.on_update(g("View")(lambda e: self._draw_scene_geometry()))
        self._show_points.on_update(g("View")(lambda e: self._draw_scene_geometry()))
        self._point_size.on_update(g("View")(lambda e: self._draw_scene_geometry()))
        self._radius_units.on_update(g("Brush")(lambda e: self._update_radius_slider()))
        self._edit_group.on_click(g("Edit ROI")(self._on_edit))
        self._roi_upload.on_upload(g("Import ROI")(self._on_roi_import))
        self._roi_export.on_click(g("Export ROI")(self._on_roi_export))
        # A new method gets the values of the preset chosen last (the default one at start).
        self._method_dd.on_update(
            g("Method")(lambda e: self._apply_preset(getattr(self, "_preset_state", ("fast",))[0]))
        )
        self._preset.on_click(g("Preset")(self._on_preset))
        for _, h in self._preset_fields():
            h.on_update(g("Plan")(lambda e: self._update_preset_md()))
        self._plan_btn.on_click(g("Plan")(self._on_plan))
        self._cancel_btn.on_click(g("Cancel")(self._on_cancel))
        self._show_particles.on_update(g("View")(lambda e: self._redraw_live(force=True)))
        self._run_dd.on_update(g("Run")(lambda e: self._select_run_by_label(self._run_dd.value)))
        for h in (self._color_dd, self._show_best, self._show_frames, self._overlay):
            h.on_update(g("Results")(lambda e: self._draw_results()))
        self._download_btn.on_click(g("Download trajectory")(self._on_download))

    def _register_pointer(self) -> None:
        scene = self.server.scene
        scene.on_click()(self._guard("Paint")(lambda e: self._on_click(e, erase=None)))
        scene.on_click(modifier="cmd/ctrl")(
            self._guard("Erase")(lambda e: self._on_click(e, erase=True))
        )
        scene.on_click(modifier="shift")(
            self._guard("Paint")(lambda e: self._on_click(e, erase=None))
        )
        scene.on_rect_select(modifier="shift")(self._guard("Rectangle select")(self._on_rect))

    def _on_connect(self, client: viser.ClientHandle) -> None:
        try:
            self._place_camera(client)
        except Exception:
            log.exception("placing the camera of a new client")
        try:
            self._tabs.attach(client)
        except Exception:  # without it the brush shows on every tab, as it used to
            log.exception("tab reporting of a new client")

    # ================================================================== scenes ================
    def refresh_sources(self) -> None:
        self.sources = builtin_sources(self.options.mesh_dir) + benchmark_sources(self.data_dir)
        extra = [s for s in getattr(self, "_uploads", [])]
        labels = [s.label for s in self.sources + extra] or ["(none)"]
        self._source_dd.options = labels

    def _all_sources(self) -> list[SceneSource]:
        return self.sources + list(getattr(self, "_uploads", []))

    def _initial_source(self) -> SceneSource | None:
        srcs = self._all_sources()
        want = self.options.initial_scene
        if want == "":
            return None
        if want:
            # The CLI's scene names (app.scenes): builtin:NAME, bench:NAME (= benchmark:NAME), or
            # a bare NAME, which means the benchmark scene when both exist.
            head, sep, rest = want.partition(":")
            key = f"{'benchmark' if head == 'bench' else head}:{rest}" if sep else want
            match = [s for s in srcs if s.key == key] or [s for s in srcs if s.name == want]
            if match:
                pick = next((s for s in match if s.kind == "benchmark"), match[0])
                others = ", ".join(s.key for s in match if s is not pick)
                log.info("scene %r: %s%s", want, pick.key, f" (also {others})" if others else "")
                return pick
            log.warning(
                "scene %r is not in the scene list (%s); opening the default",
                want,
                ", ".join(s.key for s in srcs),
            )
        for s in srcs:
            if s.kind == "builtin" and "pot" in s.name:
                return s
        return srcs[0] if srcs else None

    def source_by_label(self, label: str) -> SceneSource | None:
        for s in self._all_sources():
            if s.label == label or s.key == label or s.name == label:
                return s
        return None

    def _load_selected(self) -> None:
        src = self.source_by_label(self._source_dd.value)
        if src is None:
            raise TsvecInputError("choose a scene in the list first (or upload a mesh)")
        self.load_source(src)

    def _on_upload(self, event) -> None:
        f = self._upload_btn.value
        self.upload_mesh(f.name, f.content)

    def upload_mesh(self, filename: str, content: bytes) -> int:
        """What the upload button does: check, store, list and load a mesh file.

        Raises TsvecInputError at once for a bad name, type, size or a file that does not parse
        (it is deleted; the current scene stays); scene-preparation errors arrive later as a
        notification from the worker. Returns the job id.
        """
        f = viser.UploadedFile(filename, content)
        path = store_upload(self.upload_dir, f.name, f.content, self.options.upload_cap_mb)
        # Parse it now (trimesh / our PLY reader, no JAX) so that a bad file is refused at once
        # with its own name, is not kept, and never reaches the worker or the current scene.
        shown = safe_upload_name(f.name)
        if len(f.content) > float(self.options.parse_inline_mb) * 1e6:
            # A large file is parsed in a child process (bounded time and memory; the GIL stays
            # free for the event loop); the scene job reuses what it parsed.
            mesh, cloud = _check_parses(path, shown, child=self.options)
        else:
            mesh, cloud = _check_parses(path, shown)
        if cloud is not None:
            need = min_scene_points(self._current_scene_config())
            if len(cloud.points) < need:
                _delete_upload(path)
                raise TsvecInputError(
                    f"upload '{shown}': a cloud of {len(cloud.points)} points is too small: "
                    f"these settings need at least {need} (Preparation → Eigenfunctions + 2, "
                    "and the footprint's neighbours); upload a denser cloud or lower them"
                )
        del mesh, cloud
        src = _upload_source(path)
        self._uploads.append(src)
        self._trim_uploads()
        self.refresh_sources()
        self._source_dd.value = src.label
        self.notify("Upload", f"{shown}: {len(f.content) / 1e6:.2f} MB received, preparing…")
        return self.load_source(src)

    def _trim_uploads(self) -> None:
        """At most MAX_UPLOADS_LISTED uploads, listed and on disk (oldest go first; never the
        scene that is loaded)."""
        with self._lock:
            current = self.prepared.source.key if self.prepared is not None else None
        while len(self._uploads) > MAX_UPLOADS_LISTED:
            old = next((u for u in self._uploads if u.key != current), None)
            if old is None:
                break
            self._uploads.remove(old)
            if old.path is not None:
                _delete_upload(old.path)

    def _restore_uploads(self) -> None:
        """List the uploads kept from earlier runs (newest MAX_UPLOADS_LISTED) and enforce the
        cap on disk: older uploads, unfinished writes (``.part``) and parse results without
        their upload are deleted, so ``uploads/`` never grows across restarts."""
        files, removed = [], 0
        for p in self.upload_dir.iterdir():
            if not p.is_file() or p.is_symlink():
                continue
            if p.name.endswith(PARSED_SUFFIX):
                if not p.with_name(p.name[: -len(PARSED_SUFFIX)]).is_file():
                    p.unlink(missing_ok=True)
                    removed += 1
            elif _UPLOAD_NAME.match(p.name) and p.suffix.lower() in MESH_EXTENSIONS:
                files.append(p)
            else:  # .part, .tmp, anything the studio did not write
                p.unlink(missing_ok=True)
                removed += 1
        files.sort(key=lambda p: p.stat().st_mtime)
        for p in files[:-MAX_UPLOADS_LISTED]:
            _delete_upload(p)
            removed += 1
        self._uploads = [_upload_source(p) for p in files[-MAX_UPLOADS_LISTED:]]
        if removed or self._uploads:
            log.info(
                "uploads: %d kept, %d removed",
                len(self._uploads),
                removed,
                extra={"event": "uploads_restored", "count": len(self._uploads),
                       "removed": removed},
            )  # fmt: skip

    def _current_scene_config(self) -> Any:
        return dataclasses.replace(
            self.scene_config,
            n_points=int(self._npts_num.value),
            n_eig=int(self._neig_num.value),
        )

    def _current_sdf_config(self) -> Any:
        return dataclasses.replace(self.sdf_config, steps=int(self._sdf_steps_num.value))

    def load_source(self, src: SceneSource) -> int:
        """Prepare a scene in the background (latest request wins; the old scene stays usable
        until the new one is ready). Returns the worker job id."""
        with self._lock:
            self._generation += 1
            gen = self._generation
        scene_cfg = self._current_scene_config()
        sdf_cfg = self._current_sdf_config()
        cache = self.cache_dir

        min_child = int(self.options.prepare_child_min_points)
        in_child = 0 < min_child <= int(scene_cfg.n_points)

        def job(ctx):
            prepared = load_scene(ctx, src, generation=gen, scene_config=scene_cfg,
                                  cache_dir=cache, in_child=in_child)  # fmt: skip
            ctx.check_cancelled()
            ctx.progress("Scene ready to paint; training the SDF…", payload=prepared)
            return train_scene_sdf(ctx, prepared, sdf_config=sdf_cfg, cache_dir=cache)

        self._set_status(f"Preparing **{src.label}**…")
        return self.worker.submit(
            "scene", f"Preparing '{src.label}'", job, preempts=("plan", "warmup")
        )

    def _install_scene(self, prepared: PreparedScene) -> None:
        """Make a freshly prepared scene current (paintable); called on the worker thread."""
        with self._lock:
            if prepared.generation != self._generation:
                return  # a newer load was requested meanwhile
            sc = prepared.scene
            if self.prepared is not None and self.prepared.generation == prepared.generation:
                # Second report of the same load (now with the SDF): keep any units edit made
                # while the SDF trained.
                self.prepared = dataclasses.replace(prepared, scene=self.prepared.scene)
                return
            self.prepared = prepared
            self._scene_ready.clear()
            self.picker = SurfacePicker(
                np.asarray(sc.points), _opt(sc.normals), getattr(sc, "mesh", None)
            )
            self._roi_patch = None
            if self.picker.mesh is not None:
                try:
                    self._roi_patch = draw.RoiPatch(
                        self.picker.mesh, self.picker.points, self.picker.surface_spacing
                    )
                except Exception:  # drawing aid only: the painted points still show the ROI
                    log.exception("ROI patch of %s", sc.name)
            # A mesh starts unpainted (the core's default ROI is "everything"); a benchmark
            # scene or colored cloud starts from the ROI stored in its file.
            roi0 = np.asarray(sc.roi, dtype=np.float32) if prepared.roi_from_file else None
            self.editor = RoiEditor(len(sc.points), roi0)
            self._live = None
        units = str(getattr(sc, "units", "unitless"))
        self._units_dd.value = units if units in UNITS else "unitless"
        self._size_num.value = float(sc.scale)
        self._update_radius_slider()
        if self.picker is not None:  # dots about as wide as the point spacing (viser's
            # point_size is about a dot's radius)
            self._point_size.value = float(
                np.clip(round(0.45 * self.picker.spacing, 3), 0.001, 0.03)
            )
        self._source_dd.value = prepared.source.label
        self._rebind_runs(prepared)
        self._clear_plan_nodes()
        self._draw_scene_geometry()
        self._update_scene_md()
        self._update_roi_md()
        self._draw_results()
        for c in self.server.get_clients().values():
            self._place_camera(c)
        self.shown_generation = prepared.generation

    def _place_camera(self, client) -> None:
        with self._lock:
            prepared = self.prepared
        up = _up_vector(self._up_dd.value)
        center = np.array([0.5, 0.5, 0.5])
        if prepared is not None:
            pts = np.asarray(prepared.scene.points)
            center = 0.5 * (pts.min(0) + pts.max(0))
        # A three-quarter view from above, far enough that the bounding sphere fills ~85% of
        # the (default 75 degree) vertical field of view.
        side = np.cross(up, [1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0, 0, 1.0])
        side /= np.linalg.norm(side)
        fwd = np.cross(side, up)
        radius = 0.87
        if prepared is not None:
            radius = 0.5 * float(np.linalg.norm(pts.max(0) - pts.min(0)))
        view = 1.6 * side + 0.8 * fwd + 0.9 * up
        pos = center + view / np.linalg.norm(view) * radius / np.sin(np.deg2rad(37.5)) * 1.15
        client.camera.up_direction = tuple(up)
        client.camera.position = tuple(pos)
        client.camera.look_at = tuple(center)

    def _apply_up(self) -> None:
        up = self._up_dd.value
        self.server.scene.set_up_direction(up)
        for c in self.server.get_clients().values():
            self._place_camera(c)

    def _apply_units(self) -> None:
        with self._lock:
            prepared = self.prepared
        if prepared is None:
            raise TsvecInputError("no scene loaded")
        units = self._units_dd.value
        size = float(self._size_num.value)
        if not (np.isfinite(size) and MIN_SIZE <= size <= MAX_SIZE):
            raise TsvecInputError(
                f"Longest side must be a number in [{MIN_SIZE:g}, {MAX_SIZE:g}], got {size:g}"
            )
        if units not in UNITS:
            raise TsvecInputError(f"Units must be one of {', '.join(UNITS)}, got {units!r}")
        sc = prepared.scene
        k = size / float(sc.scale)
        # Rescaling the mesh frame leaves the object frame (and so the basis, SDF and any
        # planned poses) unchanged: only offset, scale and the unit label change.
        new_scene = dataclasses.replace(
            sc, units=units, scale=float(size), offset=np.asarray(sc.offset) * k
        )
        with self._lock:
            if self.prepared is not prepared:
                raise TsvecInputError("the scene changed meanwhile; apply again")
            self.prepared = dataclasses.replace(prepared, scene=new_scene)
        self._update_radius_slider()
        self._update_scene_md()
        self._draw_results()
        self.notify("Units", f"Scene is now {size:g} {units} along its longest side.")

    def _update_scene_md(self) -> None:
        with self._lock:
            p = self.prepared
        if p is None:
            self._scene_md.content = ""
            return
        sc = p.scene
        pts = np.asarray(sc.points)
        ext = (pts.max(0) - pts.min(0)) * float(sc.scale)
        units = str(sc.units)
        size = " × ".join(draw._length(float(e), units) for e in ext)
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
            fit = draw._length(rep.mean_abs_surface * float(sc.scale), units)
            lines.append(
                f"- SDF: |f| on surface {fit}"
                f", normal error {rep.mean_normal_angle_deg:.1f}° — {p.sdf_seconds:.1f} s{cached}"
            )
        else:
            lines.append("- SDF: training…")
        if p.source.description:
            lines.append(f"- {p.source.description}")
        self._scene_md.content = "\n".join(lines)

    # ================================================================== painting ==============
    def _radius_object(self) -> float:
        r = float(self._radius.value)
        if self._radius_units.value == "mm":
            with self._lock:
                p = self.prepared
            mm = _mm_per_unit(str(p.scene.units)) if p is not None else None
            if mm is None or p is None:
                raise TsvecInputError("set the scene's units (Scene tab) to paint with mm radii")
            return r / (mm * float(p.scene.scale))
        return r

    def _default_radius(self) -> float:
        """A brush that paints a solid spot of ~80 points (painting.BRUSH_SPACINGS surface
        spacings), within the object-units slider's range."""
        with self._lock:
            picker = self.picker
        r = picker.default_brush_radius() if picker is not None else 0.05
        # A coarse cloud gets fewer points per dab rather than a brush wider than the object.
        return float(np.clip(round(r, 3), 0.01, 0.15))

    def _update_radius_slider(self) -> None:
        with self._lock:
            p = self.prepared
        mm = _mm_per_unit(str(p.scene.units)) if p is not None else None
        if self._radius_units.value == "mm" and mm is not None and p is not None:
            size_mm = mm * float(p.scene.scale)
            self._radius.min = max(0.1, round(size_mm * 0.002, 1))
            self._radius.max = max(1.0, round(size_mm * 0.3))
            self._radius.step = 0.5 if size_mm < 500 else 1.0
            r_mm = self._default_radius() * size_mm
            self._radius.value = float(np.clip(round(r_mm, 1), self._radius.min, self._radius.max))
        else:
            if self._radius_units.value == "mm":
                self._radius_units.value = "object units"
            self._radius.min, self._radius.max, self._radius.step = 0.005, 0.3, 0.005
            self._radius.value = self._default_radius()

    def paint_ray(self, origin, direction, *, erase: bool = False) -> int:
        """Paint (or erase) with the brush where a ray hits; returns the number of points hit.

        Raises TsvecInputError when the ray misses or no scene is loaded.
        """
        with self._lock:
            picker, editor = self.picker, self.editor
        if picker is None or editor is None:
            raise TsvecInputError("no scene to paint yet: wait for the scene to load")
        o = np.asarray(origin, dtype=np.float64).reshape(-1)
        d = np.asarray(direction, dtype=np.float64).reshape(-1)
        if (o.shape != (3,) or d.shape != (3,) or not np.all(np.isfinite(o))
                or not np.all(np.isfinite(d)) or np.abs(o).max() > 1e6
                or float(np.linalg.norm(d)) < 1e-12):  # fmt: skip
            return 0  # not a camera ray (a browser never sends these): nothing is hit
        hit = picker.pick(o, d)
        if hit is None:
            return 0
        radius = self._radius_object()
        mask = picker.brush(hit, radius)
        editor.apply(mask, erase=erase)
        self._draw_cursor(hit.point, radius)
        self._roi_changed()
        return int(mask.sum())

    def _paints_here(self, event) -> bool:
        """Clicks and rectangles paint only in a browser that shows the Paint tab (or has not
        said which tab it shows); elsewhere a click is just a click."""
        client = getattr(event, "client", None)
        return self._tabs.shows(getattr(client, "client_id", None), "Paint")

    def _on_click(self, event, erase: bool | None) -> None:
        if not self._click_paints.value or not self._paints_here(event):
            return
        if erase is None:
            erase = self._paint_mode.value == "Erase"
        self.paint_ray(event.ray_origin, event.ray_direction, erase=erase)

    def _on_rect(self, event) -> None:
        if not self._paints_here(event):
            return
        with self._lock:
            picker, editor = self.picker, self.editor
        if picker is None or editor is None:
            raise TsvecInputError("no scene to paint yet: wait for the scene to load")
        cam = CameraView.from_viser(event.client.camera)
        mask = picker.rect(
            cam, event.screen_min, event.screen_max, visible_only=self._rect_visible.value
        )
        editor.apply(mask, erase=self._paint_mode.value == "Erase")
        self._roi_changed()

    def _on_edit(self, event) -> None:
        with self._lock:
            editor = self.editor
        if editor is None:
            return
        op = self._edit_group.value
        changed = {
            "Undo": editor.undo,
            "Redo": editor.redo,
            "Clear": editor.clear,
            "Invert": editor.invert,
        }[op]()
        if changed:
            self._roi_changed()
        elif op in ("Undo", "Redo"):
            self.notify("ROI", f"Nothing to {op.lower()}.", client=event.client)

    def _roi_changed(self) -> None:
        self._update_roi_md()
        if self._color_dd.value != "ROI":
            self._color_dd.value = "ROI"  # on_update redraws
        self._draw_points()

    def _update_roi_md(self) -> None:
        with self._lock:
            editor = self.editor
        if editor is None:
            self._roi_md.content = ""
            return
        with self._roi_md_lock:
            n, P = editor.n_painted, len(editor.roi)
            hint = "" if n else " — **paint the surface before planning**"
            text = f"ROI: **{n}** of {P} points ({100 * n / P:.1f} %){hint}"
            if self._roi_md.content != text:
                self._roi_md.content = text

    def _on_roi_import(self, event) -> None:
        f = self._roi_upload.value
        self.import_roi(f.name, f.content)

    def import_roi(self, filename: str, content: bytes) -> int:
        """What "Import ROI" does: read a colored PLY and carry its ROI onto the scene's points
        (undoable). Returns the number of ROI points."""
        from tsvec_core import load_colored_ply

        with self._lock:
            p, editor = self.prepared, self.editor
        if p is None or editor is None:
            raise TsvecInputError("load a scene before importing an ROI")
        f = viser.UploadedFile(filename, content)
        if not f.name.lower().endswith(".ply"):
            raise TsvecInputError(f"ROI import '{f.name}': expected a colored .ply file")
        path = store_upload(self.upload_dir, f.name, f.content, self.options.upload_cap_mb)
        try:
            cloud = _user_errors(load_colored_ply, path, f"ROI import '{safe_upload_name(f.name)}'")
        finally:
            path.unlink(missing_ok=True)
        roi = transfer_roi(
            np.asarray(p.scene.points),
            np.asarray(cloud.points),
            np.asarray(cloud.roi),
            offset=np.asarray(p.scene.offset),
            scale=float(p.scene.scale),
            spacing=self.picker.spacing if self.picker else 0.01,
        )
        if not np.any(roi > ROI_THRESHOLD):
            raise TsvecInputError(
                f"ROI import '{f.name}': no painted point lies on this scene's surface "
                "(is it the same object, in the same frame and units?)"
            )
        editor.set(roi)
        self._roi_changed()
        n = int(np.sum(roi > ROI_THRESHOLD))
        self.notify("ROI", f"Imported {n} ROI points from {f.name}.")
        return n

    def _on_roi_export(self, event) -> None:
        name, data = self.roi_file()
        event.client.send_file_download(safe_upload_name(name), data, save_immediately=True)

    def roi_file(self) -> tuple[str, bytes]:
        """``(file name, bytes)`` of the current ROI as a benchmark-format colored PLY (mesh
        frame and units)."""
        from tsvec_core import save_colored_ply

        with self._lock:
            p, editor = self.prepared, self.editor
        if p is None or editor is None:
            raise TsvecInputError("nothing to export: no scene loaded")
        sc = p.scene
        pts_mesh = np.asarray(sc.points) * float(sc.scale) + np.asarray(sc.offset)
        with tempfile.TemporaryDirectory() as d:
            out = Path(d) / f"{sc.name}_roi.ply"
            save_colored_ply(out, pts_mesh, _opt(sc.normals), np.asarray(editor.roi))
            data = out.read_bytes()
        return f"{sc.name}_roi.ply", data

    # ================================================================== planning ==============
    def plan_request(self) -> PlanRequest:
        """The Plan tab's values and the current ROI as an immutable request."""
        with self._lock:
            editor = self.editor
            gen = self._generation
        if editor is None:
            raise TsvecInputError("no scene loaded yet")
        return PlanRequest(
            generation=gen,
            roi=editor.roi,
            method=str(self._method_dd.value),
            n_particles=int(self._n_particles.value),
            iters=int(self._iters.value),
            steps=int(self._steps.value),
            kernel_length=float(self._kernel.value),
            step=float(self._step.value),
            seed=int(self._seed.value),
            init_noise=float(self._init_noise.value),
            report_every=float(self._report_every.value),
            weights={k: float(h.value) for k, h in self._w.items()},
            variant=str(self._variant_dd.value),
        )

    def _on_plan(self, event) -> None:
        self.submit_plan(self.plan_request())

    def submit_plan(self, req: PlanRequest) -> int:
        """Queue a plan (latest wins: a running plan is cancelled at its next chunk)."""
        with self._lock:
            p = self.prepared
        if p is None or p.generation != req.generation:
            raise TsvecInputError("the scene is still loading: wait until its points appear")
        validate_request(req, len(p.scene.points))
        with self._lock:
            run_id = self._next_run_id  # provisional; _add_run numbers runs in finishing order

        def job(ctx):
            with self._lock:
                prepared = self.prepared
            if prepared is None or prepared.generation != req.generation:
                raise TsvecInputError("the scene changed after Plan was pressed: press Plan again")
            return run_plan(ctx, prepared, req, run_id=run_id, publish=self._publish_live)

        self._cancel_btn.disabled = False
        if self.worker.busy("plan"):
            # The session is shared: a Plan from any browser replaces the one running.
            self.notify(
                "Plan",
                "A newer Plan request replaces the running plan (latest wins); what it reached "
                "is kept as a (cancelled) run.",
            )
        queued = self.worker.busy("scene")
        jid = self.worker.submit("plan", f"Plan ({req.method})", job, preempts=("warmup",))
        if queued:
            self._live_md.content = "_Queued: starts when the scene's SDF is ready._"
        return jid

    def _on_cancel(self, event) -> None:
        if not self.worker.cancel("plan"):
            self.notify("Cancel", "No plan is running.", client=event.client)

    def _publish_live(self, snap: LiveSnapshot) -> None:
        with self._lock:
            self._live = snap
            self._live_seq += 1

    def _maybe_warm_up(self) -> None:
        with self._lock:
            p = self.prepared
        if p is None or p.sdf is None or not self.options.warmup:
            return
        try:
            req = dataclasses.replace(self.plan_request(), generation=p.generation)
        except Exception:
            return
        key = (
            len(p.scene.points),
            np.asarray(p.scene.evecs).shape[1],
            req.method,
            req.n_particles,
            req.steps,
        )
        if self._warm_key == key:
            return

        def job(ctx):
            with self._lock:
                prepared = self.prepared
            if prepared is None or prepared.generation != req.generation:
                return None
            secs = warm_up(ctx, prepared, req)
            return key, secs

        self.worker.submit(
            "warmup",
            f"Warming up the JIT ({req.method}, {req.n_particles} particles, T={req.steps})",
            job,
        )

    # ================================================================== events ================
    def _on_event(self, ev: JobEvent) -> None:
        """Worker thread: store results, update the status; heavy drawing is left to the pump."""
        with self._lock:
            self._job_status[ev.slot] = ev
            self._job_seen[ev.slot] = time.monotonic()
        if ev.kind == "progress":
            log.debug("%s: %s", ev.title, ev.message)
        else:
            (log.warning if ev.kind == "error" else log.info)(
                "job %d %s: %s%s (%.1f s)",
                ev.job_id,
                ev.title,
                ev.kind,
                f" — {ev.message}" if ev.message else "",
                ev.elapsed,
                extra={
                    "event": f"job_{ev.kind}",
                    "job": ev.job_id,
                    "slot": ev.slot,
                    "elapsed_s": round(ev.elapsed, 3),
                },
            )
        if ev.slot == "scene":
            if ev.kind == "progress" and isinstance(ev.payload, PreparedScene):
                self._install_scene(ev.payload)
            elif ev.kind == "done" and isinstance(ev.payload, PreparedScene):
                self._install_scene(ev.payload)
                with self._lock:
                    current = self.prepared is not None and (
                        self.prepared.generation == ev.payload.generation
                    )
                if current:
                    self._scene_ready.set()
                    self._update_scene_md()
                    self._maybe_warm_up()
            elif ev.kind == "error":
                self.notify("Scene", ev.message, error=True)
        elif ev.slot == "plan":
            if ev.kind in ("done", "cancelled") and isinstance(ev.payload, RunRecord):
                self._add_run(ev.payload)
                if ev.payload.status == "diverged":
                    self.notify("Plan diverged", ev.payload.message, error=True)
            elif ev.kind == "error":
                self.notify("Plan failed", ev.message, error=True)
            if ev.kind in ("done", "cancelled", "error"):
                if not self.worker.busy("plan", exclude=ev.job_id):
                    self._cancel_btn.disabled = True
                if ev.kind == "cancelled" and ev.payload is None:
                    self._live_md.content = "_Cancelled._"
                if ev.payload is None:  # nothing to show: no live drawing stays behind
                    with self._lock:
                        if self._live is not None and self._live.job_id == ev.job_id:
                            self._live = None
                    with self._scene_lock:
                        self.server.scene.remove_by_name("/plan")
        elif ev.slot == "warmup":
            if ev.kind == "done" and ev.payload:
                self._warm_key, self._warm_seconds = ev.payload
            elif ev.kind == "error":
                self.notify("JIT warm-up", ev.message, error=True)
        self._update_status(finished=ev.job_id if ev.kind in _TERMINAL else None)

    def _update_status(self, finished: int | None = None) -> None:
        with self._lock:
            p = self.prepared
            jobs = dict(self._job_status)
            seen = dict(self._job_seen)
        cur = self.worker.current()
        if cur is not None and cur[0] == finished:
            cur = None  # the event that triggered this update ended that job
        parts = []
        if p is not None:
            parts.append(f"**{p.scene.name}**")
            parts.append("SDF ✓" if p.sdf is not None else "SDF …")
        if self._warm_seconds is not None:
            parts.append(f"JIT warm ✓ ({self._warm_seconds:.0f} s)")
        line = " · ".join(parts) or "**tsvec studio**"
        busy = None
        if cur is not None:
            ev = jobs.get(cur[1])
            msg = ev.message if ev is not None and ev.job_id == cur[0] and ev.message else cur[2]
            with self._lock:
                snap = self._drawn_snap
            if cur[1] == "plan" and snap is not None and snap.job_id == cur[0]:
                # The snapshot the live panel shows (the worker's newest message may be one
                # chunk ahead of it): both lines give the same iteration and best V.
                msg = (
                    f"{cur[2]}: iteration {snap.iteration}/{snap.total}, "
                    f"best V = {self._best_v(snap):.5g}"
                    + (" (polishing)" if snap.phase == "polish" else "")
                )
            el = 0.0
            if ev is not None and ev.job_id == cur[0]:
                el = ev.elapsed + time.monotonic() - seen.get(cur[1], time.monotonic())
            busy = f"**Working:** {msg} ({el:.0f} s)"
            frac = ev.fraction if ev is not None and ev.job_id == cur[0] else None
            self._job_progress.visible = True
            self._job_progress.animated = frac is None
            self._job_progress.value = 100.0 if frac is None else float(np.clip(100 * frac, 0, 100))
        else:
            self._job_progress.visible = False
        self._set_status(line + ("\n\n" + busy if busy else "\n\nReady."))

    # ================================================================== drawing ===============
    def _pump_loop(self) -> None:
        period = 1.0 / max(2.0, float(self.options.draw_hz))
        last_status = 0.0
        last_beat = 0.0
        while not self._closed.wait(period):
            try:
                self._redraw_live()
                now = time.monotonic()
                hb = float(self.options.heartbeat_s)
                if hb > 0 and now - last_beat >= hb:
                    last_beat = now
                    self._write_heartbeat()
                self._drop_stalled_uploads()
                if self.worker.current() is not None and now - last_status > 1.0:
                    self._update_status()
                    last_status = now
            except Exception:
                log.exception("live redraw failed (continuing)")

    @_scene_serialized
    def _redraw_live(self, force: bool = False) -> None:
        with self._lock:
            snap, seq = self._live, self._live_seq
            if snap is None or (seq == self._drawn_seq and not force):
                return
            self._drawn_seq = seq
            new_job = self._drawn_snap is None or self._drawn_snap.job_id != snap.job_id
            self._drawn_snap = snap
        scene = self.server.scene
        poses = self._lifted(np.asarray(snap.poses))
        with self.server.atomic():
            if new_job:
                # A new plan is drawing: the previous run's path (e.g. a cancelled one, drawn
                # in the same orange) must not stay over it; it comes back when selected.
                scene.remove_by_name("/result")
            if self._show_particles.value:
                scene.add_line_segments(
                    "/plan/particles",
                    draw.polyline_segments(poses[..., 4:]),
                    colors=draw.PARTICLE_RGB,
                    thickness=2.0,
                    thickness_units="screen",
                )
            else:
                scene.remove_by_name("/plan/particles")
            # The best iterate so far (what the run returns), not the best particle's current one.
            best_path = (
                poses[snap.best]
                if snap.best_poses is None
                else self._lifted(np.asarray(snap.best_poses))
            )
            scene.add_line_segments(
                "/plan/best",
                draw.polyline_segments(best_path[:, 4:]),
                colors=draw.BEST_RGB,
                thickness=4.0,
                thickness_units="screen",
            )
        self.draw_count += 1
        terms = " · ".join(
            f"{k} {float(np.asarray(v)[snap.best]):.4g}" for k, v in sorted(snap.terms.items())
        )
        self._plan_progress.value = float(
            np.clip(100 * snap.iteration / max(1, snap.total), 0, 100)
        )
        self._live_md.content = (
            f"Iteration **{snap.iteration}** / {snap.total} · {snap.elapsed:.1f} s · "
            f"update #{self.draw_count}\n\n"
            f"best V = **{self._best_v(snap):.5g}** (particle {snap.best} of {len(snap.V)})"
            + (" · polishing" if snap.phase == "polish" else "")
            + f"\n\n{terms}"
        )
        h = np.asarray(snap.V_history)
        if len(h) >= 1:
            x = h[:, 0] if len(h) > 1 else np.array([h[0, 0], h[0, 0] + 1])
            y = h[:, 1] if len(h) > 1 else np.array([h[0, 1], h[0, 1]])
            self._vplot.data = (x.astype(np.float64), np.maximum(y, 1e-12).astype(np.float64))
        self._update_status()  # the status line's V from this same snapshot

    @staticmethod
    def _best_v(snap) -> float:
        """The lowest V seen so far (the status line and the panel show the same number)."""
        V = snap.V if snap.best_V is None else snap.best_V
        return float(np.asarray(V)[snap.best])

    def _lifted(self, poses: np.ndarray) -> np.ndarray:
        """Poses (..., 7) with positions lifted 1.5 point spacings off the surface (display)."""
        with self._lock:
            picker = self.picker
        if picker is None:
            return poses
        out = np.array(poses, dtype=np.float64)
        out[..., 4:] = picker.lift(out[..., 4:], 1.5 * picker.spacing)
        return out

    @_scene_serialized
    def _clear_plan_nodes(self) -> None:
        for name in ("/plan/particles", "/plan/best", "/result"):
            self.server.scene.remove_by_name(name)
        self._cursor = None
        for c in list(self.server.get_clients().values()):
            c.scene.remove_by_name("/paint/cursor")

    @_scene_serialized
    def _draw_scene_geometry(self) -> None:
        with self._lock:
            p = self.prepared
        if p is None:
            return
        scene = self.server.scene
        mesh = getattr(p.scene, "mesh", None)
        if mesh is not None and self._show_mesh.value:
            scene.add_mesh_simple(
                "/scene/mesh",
                vertices=np.asarray(mesh.vertices, dtype=np.float32),
                faces=np.asarray(mesh.faces, dtype=np.uint32),
                color=(222, 222, 230),
                flat_shading=False,
            )
        else:
            scene.remove_by_name("/scene/mesh")
        self._draw_points()

    def _point_colors(self) -> np.ndarray:
        with self._lock:
            editor, run = self.editor, self.selected_run
            p = self.prepared
        mode = self._color_dd.value
        if run is not None and p is not None and run.generation == p.generation and mode != "ROI":
            return draw.coverage_colors(
                run.coverage,
                run.target_density,
                "difference" if "target" in mode else "coverage",
            )
        return draw.roi_colors(editor.roi if editor is not None else np.zeros(0))

    @_scene_serialized
    def _draw_points(self) -> None:
        with self._lock:
            p = self.prepared
        if p is None:
            return
        scene = self.server.scene
        self._draw_roi_patch(p)
        if not self._show_points.value:
            scene.remove_by_name("/scene/points")
            return
        pts = np.asarray(p.scene.points, dtype=np.float32)
        n = _opt(p.scene.normals)
        size = float(self._point_size.value)
        if n is not None:  # viser's point_size is about a dot's radius: lift dots by that much,
            # so that none is half hidden in the mesh, and above the ROI patch
            with self._lock:
                sp = self.picker.surface_spacing if self.picker is not None else 0.0
            lift = max(0.002, size, 2 * draw.RoiPatch.LIFT_SPACINGS * sp)
            pts = pts + lift * np.asarray(n, dtype=np.float32)
        scene.add_point_cloud(
            "/scene/points",
            points=pts,
            colors=self._point_colors(),
            point_size=size,
            point_shape="circle",
        )

    def _draw_roi_patch(self, p: PreparedScene) -> None:
        """The painted region as a solid green patch (ROI colors only): the mesh faces under
        it, or without a mesh (or with it hidden) painted dots large enough to overlap."""
        with self._lock:
            editor, patch, picker = self.editor, self._roi_patch, self.picker
            run = self.selected_run
        scene = self.server.scene
        heat = run is not None and run.generation == p.generation and self._color_dd.value != "ROI"
        painted = None if editor is None else np.asarray(editor.roi) > ROI_THRESHOLD
        if heat or painted is None or picker is None or not painted.any():
            scene.remove_by_name("/scene/roi")
            return
        if patch is not None and self._show_mesh.value:
            v, f = patch.geometry(editor.roi, ROI_THRESHOLD)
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
            colors=draw.roi_colors(np.asarray(editor.roi)[painted]),
            point_size=size,
            point_shape="circle",
        )

    @_scene_serialized
    def _draw_cursor(self, point: np.ndarray, radius: float, clients=None) -> None:
        """The brush sphere at the last painted spot, in the browsers that show the Paint tab
        (per-browser nodes: another browser on another tab does not see it)."""
        self._cursor = (np.asarray(point, dtype=np.float64).copy(), float(radius))
        for c in clients if clients is not None else list(self.server.get_clients().values()):
            if not self._tabs.shows(c.client_id, "Paint"):
                continue
            c.scene.add_icosphere(
                "/paint/cursor",
                radius=float(radius),
                color=(255, 220, 0),
                opacity=0.25,
                position=tuple(self._cursor[0]),
            )

    def _on_tab_change(self, client, label: str) -> None:
        """A browser selected another tab: the brush shows on the Paint tab only."""
        with self._scene_lock:
            cursor = self._cursor
            if label == "Paint" and cursor is not None:
                self._draw_cursor(cursor[0], cursor[1], clients=[client])
            else:
                client.scene.remove_by_name("/paint/cursor")

    # ================================================================== results ===============
    def _add_run(self, run: RunRecord, *, select: bool | None = None) -> None:
        with self._lock:
            run = dataclasses.replace(run, run_id=self._next_run_id)
            self._next_run_id += 1
            self.runs.append(run)
            self._live = None
            keep_previous = run.status == "diverged" and self.selected_run is not None
            p = self.prepared
        if run.result is not None:
            self._persist_run(run, p)
        self._cap_runs()
        if select is None:
            # A diverged run is listed (its last finite state) but the previous result stays
            # selected: the user asked for a plan, not for a broken one to replace a good one.
            select = not keep_previous
        with self._scene_lock:
            self.server.scene.remove_by_name("/plan/particles")
            self.server.scene.remove_by_name("/plan/best")
        self._plan_progress.value = 100.0 if not run.cancelled else self._plan_progress.value
        self._live_md.content = (
            f"{'Cancelled' if run.cancelled else 'Finished'}: {run.iterations} iterations in "
            f"{run.seconds:.1f} s, V = {run.metrics.get('V', float('nan')):.5g}"
        )
        self._run_dd.options = [r.label for r in self.runs]
        if select:
            self._run_dd.value = run.label  # fires on_update -> select
            self.select_run(run)
        elif self.selected_run is not None:
            self._run_dd.value = self.selected_run.label
        self._compare_md.content = draw.compare_table(self.runs[-8:], self._units_of)

    def _units_of(self, run: RunRecord) -> str:
        with self._lock:
            p = self.prepared
            meta = self._run_meta.get(run.run_id, {})
        if p is not None and p.generation == run.generation:
            return str(p.scene.units)
        return str(meta.get("units", "unitless"))

    def _select_run_by_label(self, label: str) -> None:
        for r in self.runs:
            if r.label == label:
                self.select_run(r)
                return

    def select_run(self, run: RunRecord | None) -> None:
        with self._lock:
            if run is self.selected_run:
                changed = False
            else:
                changed = True
            self.selected_run = run
        self._download_btn.disabled = run is None
        self._draw_results()
        if changed:
            for cb in list(self._run_selected_cbs):
                try:
                    cb(run)
                except Exception:
                    log.exception("run-selected callback failed")

    def on_run_selected(self, cb: Callable[[RunRecord | None], None]) -> None:
        """Call ``cb(run)`` whenever the selected run changes (for the robot tab)."""
        self._run_selected_cbs.append(cb)

    @_scene_serialized
    def _draw_results(self) -> None:
        with self._lock:
            run, p = self.selected_run, self.prepared
            runs = list(self.runs)
        scene = self.server.scene
        scene.remove_by_name("/result")
        self._draw_points()
        if run is None or p is None:
            self._metrics_md.content = "_No run selected._"
            return
        units = self._units_of(run)
        same_scene = run.generation == p.generation
        extra = {
            "method": run.request.method,
            "particles × iterations": f"{run.request.n_particles} × {run.iterations}",
            "steps T": str(run.request.steps),
            "time": f"{run.seconds:.1f} s",
        }
        self._metrics_md.content = f"**{run.label}** on {run.scene_name}\n\n" + draw.metrics_table(
            run.metrics, units, extra
        )
        meta = self._run_meta.get(run.run_id, {})
        if meta.get("result_id"):
            self._metrics_md.content += f"\n\nStored as result `{meta['result_id']}`"
        if not same_scene:
            self._metrics_md.content += (
                f"\n\n_Planned on **{run.scene_name}**: load that scene to see the trajectory "
                "on its surface._"
            )
            return
        if self._overlay.value:
            for r in runs:
                if r.generation != p.generation:
                    continue
                color = draw.RUN_COLORS[(r.run_id - 1) % len(draw.RUN_COLORS)]
                scene.add_line_segments(
                    f"/result/overlay/run{r.run_id}",
                    draw.polyline_segments(self._lifted(np.asarray(r.best_poses))[:, 4:]),
                    colors=color,
                    thickness=3.0,
                    thickness_units="screen",
                )
        if self._show_best.value:
            scene.add_line_segments(
                "/result/best",
                draw.polyline_segments(self._lifted(np.asarray(run.best_poses))[:, 4:]),
                colors=draw.BEST_RGB,
                thickness=4.0,
                thickness_units="screen",
            )
        if self._show_frames.value:
            poses = self._lifted(np.asarray(run.best_poses))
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

    def trajectory_file(self, run: RunRecord, fmt: str) -> tuple[str, bytes]:
        """``(file name, bytes)`` of a run's trajectory in ``json`` | ``csv`` | ``npz``."""
        from tsvec_core import make_trajectory, trajectory_bytes

        if fmt not in TRAJECTORY_FORMATS:
            raise TsvecInputError(f"format '{fmt}' is not one of {', '.join(TRAJECTORY_FORMATS)}")
        with self._lock:
            p = self.prepared
            meta = dict(self._run_meta.get(run.run_id, {}))
        if run.result is None:  # restored from the results folder
            from tsvec_core import load_trajectory

            if self.results is None or not meta.get("result_id"):
                raise TsvecInputError("this run has no stored trajectory")
            rid = meta["result_id"]
            traj = load_trajectory(self.results.file_path(rid, "trajectory.json"))
            if fmt == "csv":
                traj = dataclasses.replace(traj, particles=None)
            data = trajectory_bytes(traj, fmt)
            return f"{run.scene_name}_{rid}_{run.request.method}.{fmt}".replace("/", "_"), data
        if p is None or p.generation != run.generation:
            raise TsvecInputError(
                "this run belongs to another scene: reload that scene to download it"
            )
        scene = p.scene.with_roi(run.request.roi)
        traj = make_trajectory(run.result, scene, include_particles=fmt != "csv")
        data = trajectory_bytes(traj, fmt)
        return f"{scene.name}_run{run.run_id}_{run.request.method}.{fmt}", data

    def _on_download(self, event) -> None:
        with self._lock:
            run = self.selected_run
        if run is None:
            raise TsvecInputError("no run to download: press Plan first")
        name, data = self.trajectory_file(run, self._format_dd.value)
        event.client.send_file_download(safe_upload_name(name), data, save_immediately=True)

    # ======================================================== persistence and limits ==========
    def _persist_run(self, run: RunRecord, prepared: PreparedScene | None) -> None:
        """Write a finished run to ``results/`` (worker thread; a failure is logged and shown,
        the run stays in the session)."""
        if prepared is None or prepared.generation != run.generation:
            return
        meta = {"basis_key": str(prepared.scene.basis_key), "units": str(prepared.scene.units)}
        if self.results is not None:
            try:
                files, manifest = run_files(run, prepared.scene, prepared.source)
                rid = self.results.new_id(run.scene_name, run.request.method)
                self.results.save_run(rid, files, manifest)
                meta["result_id"] = rid
                log.info(
                    "result saved",
                    extra={"event": "result_saved", "result_id": rid, "run": run.run_id},
                )
            except Exception as e:
                log.error("saving run %d failed:\n%s", run.run_id, traceback.format_exc())
                why = e.strerror if isinstance(e, OSError) and e.strerror else describe_exception(e)
                self.notify(
                    "Results",
                    f"could not save run #{run.run_id}: {why} (the results folder; the server "
                    "log has the details). The run stays in this session.",
                    error=True,
                )
        with self._lock:
            self._run_meta[run.run_id] = meta

    def save_joint_result(self, run: RunRecord | int, data: bytes, name: str = "") -> Path:
        """Store a joint trajectory (robot tab) beside a run's saved result; returns its path.

        Args:
            run: the RunRecord (or its ``run_id``) the joint trajectory was computed from.
            data: the file's bytes.
            name: file name (default ``joint_trajectory.json``); one plain component.
        Raises TsvecInputError when the run has no saved result or the name is not plain.
        """
        run_id = run if isinstance(run, int) else run.run_id
        with self._lock:
            rid = self._run_meta.get(run_id, {}).get("result_id")
        if self.results is None or not rid:
            raise TsvecInputError(f"run #{run_id} has no saved result to attach a joint file to")
        return self.results.add_file(rid, name or "joint_trajectory.json", bytes(data))

    def result_id_of(self, run: RunRecord) -> str | None:
        """The ``results/`` folder name of a run, if it was saved."""
        with self._lock:
            return self._run_meta.get(run.run_id, {}).get("result_id")

    def _restore_results(self) -> None:
        """List the newest stored results as runs (their scene binds when it is loaded)."""
        if self.results is None:
            return
        manifests = self.results.list()[-max(1, int(self.options.max_runs)) :]
        restored = 0
        for m in manifests:
            try:
                rec = restore_run(self.results, m, self._next_run_id)
            except Exception as e:  # a damaged folder must not stop the studio
                log.warning("results: cannot restore %s: %s", m.get("id"), describe_exception(e))
                continue
            scene = m.get("scene", {})
            with self._lock:
                self._run_meta[rec.run_id] = {
                    "result_id": m["id"],
                    "basis_key": scene.get("basis_key"),
                    "units": scene.get("units", "unitless"),
                }
                self._next_run_id += 1
                self.runs.append(rec)
            restored += 1
        if restored:
            self._run_dd.options = [r.label for r in self.runs]
            self._run_dd.value = self.runs[-1].label
            self.select_run(self.runs[-1])
            self._compare_md.content = draw.compare_table(self.runs[-8:], self._units_of)
        log.info(
            "results restored",
            extra={
                "event": "results_restored",
                "count": restored,
                "removed_partial": len(self.results.removed_at_start),
                "quarantined": len(self.results.quarantined_at_start),
                "dir": str(self.results.root),
            },
        )

    def _rebind_runs(self, prepared: PreparedScene) -> None:
        """Runs (stored or earlier in the session) of the same points join a newly loaded scene."""
        key = str(prepared.scene.basis_key)
        n = len(prepared.scene.points)
        with self._lock:
            for i, r in enumerate(self.runs):
                meta = self._run_meta.get(r.run_id, {})
                if (
                    r.generation != prepared.generation
                    and meta.get("basis_key") == key
                    and r.request.roi.shape == (n,)
                ):
                    new = dataclasses.replace(
                        r,
                        generation=prepared.generation,
                        request=dataclasses.replace(r.request, generation=prepared.generation),
                    )
                    self.runs[i] = new
                    if self.selected_run is r:
                        self.selected_run = new

    def _cap_runs(self) -> None:
        """Keep at most ``max_runs`` runs and ``max_runs_mb`` of their arrays in memory."""
        cap_n = max(1, int(self.options.max_runs))
        cap_b = float(self.options.max_runs_mb) * 1e6
        with self._lock:
            while len(self.runs) > 1 and (
                len(self.runs) > cap_n or sum(_run_nbytes(r) for r in self.runs) > cap_b
            ):
                old = self.runs.pop(0)
                self._run_meta.pop(old.run_id, None)
                if self.selected_run is old:
                    self.selected_run = None

    def _limit_uploads(self) -> None:
        """Refuse oversized uploads while they arrive (viser buffers a whole upload in memory
        before the button callback sees it). Uses viser's message hooks; without them the size
        check after the upload still applies."""
        try:
            from viser import _messages

            ws = self.server._websock_server
            states = self.server.gui._current_file_upload_states
        except Exception:
            log.warning("upload size cap only applies after an upload completes")
            return
        cap = int(self.options.upload_cap_mb * 1e6)
        inflight_mb = self.options.upload_inflight_mb or 2 * self.options.upload_cap_mb
        inflight_cap = int(inflight_mb * 1e6)
        last_seen: dict[str, float] = {}  # transfer uuid -> when it last sent a part

        def drop(client_id, transfer_uuid: str, name: str, why: str) -> None:
            last_seen.pop(transfer_uuid, None)
            if states.pop(transfer_uuid, None) is None:
                return
            client = self.server.get_clients().get(client_id)
            if client is not None:
                self.notify("Upload", f"upload '{safe_upload_name(name)}' {why}", error=True,
                            client=client)  # fmt: skip

        def too_big(size: float) -> str:
            return (
                f"is {size / 1e6:.1f} MB, over the {self.options.upload_cap_mb:g} MB limit: "
                "decimate the mesh or start the server with a larger --max-upload-mb"
            )

        def on_start(client_id, msg) -> None:
            if int(msg.size_bytes) > cap:
                drop(client_id, msg.transfer_uuid, msg.filename, too_big(msg.size_bytes))
                return
            others = sum(
                int(st.get("total_bytes", 0) or 0)
                for k, st in list(states.items())
                if k != msg.transfer_uuid
            )
            if others + int(msg.size_bytes) > inflight_cap:
                busy = (
                    f"was refused: {others / 1e6:.1f} MB of other uploads are still arriving "
                    f"(at most {inflight_mb:g} MB at a time); try again when they finish"
                )
                drop(client_id, msg.transfer_uuid, msg.filename, busy)
                return
            last_seen[msg.transfer_uuid] = time.monotonic()

        def on_part(client_id, msg) -> None:
            st = states.get(msg.transfer_uuid)
            if st is None:
                last_seen.pop(msg.transfer_uuid, None)
                return
            last_seen[msg.transfer_uuid] = time.monotonic()
            if st.get("transferred_bytes", 0) > cap:
                drop(client_id, msg.transfer_uuid, st.get("filename", ""),
                     too_big(st["transferred_bytes"]))  # fmt: skip

        def drop_stalled() -> None:
            now = time.monotonic()
            for k, t in list(last_seen.items()):
                st = states.get(k)
                if st is None:
                    last_seen.pop(k, None)
                elif now - t > float(self.options.upload_stall_s):
                    drop(st.get("client_id"), k, str(st.get("filename", "")),
                         f"sent nothing for {now - t:.0f} s and was dropped")  # fmt: skip

        ws.register_handler(_messages.FileTransferStartUpload, on_start)
        ws.register_handler(_messages.FileTransferPart, on_part)
        self._drop_stalled_uploads = drop_stalled

    # ======================================================== access, GUI values, health ======
    def _http_gate(self, connection, request):
        """Every HTTP request and websocket handshake, before viser sees it (event loop thread).

        Returns None to let viser serve it, an HTTP response to refuse / redirect it, or a
        coroutine (``/healthz``)."""
        import http as _http

        from websockets.datastructures import Headers
        from websockets.http11 import Response

        headers = request.headers
        websocket = str(headers.get("Upgrade", "")).lower() == "websocket"
        route = request.path.partition("?")[0]
        probe = [v.encode("utf-8", "surrogateescape") for v in headers.get_all("X-Tsvec-Probe")]
        if websocket and probe and hmac.compare_digest(probe[0], self._probe_secret.encode()):
            return None  # /healthz's own probe (the secret never leaves this process)
        if not websocket and route in ("/healthz", "/healthz/"):
            hosts = list(headers.get_all("Host"))
            if len(hosts) != 1 or not self.access.host_ok(hosts[0]):
                return connection.respond(_http.HTTPStatus.FORBIDDEN, "Host not allowed\n")
            return self._healthz()
        d = self.access.check(request.path, headers, websocket=websocket)
        if d.allowed:
            return None
        log.log(
            logging.DEBUG if d.location else logging.WARNING,
            "refused %s %s: %s",
            "websocket" if websocket else "GET",
            route[:80],
            d.message,
            extra={"event": "access_refused" if not d.location else "token_accepted",
                   "status": int(d.status), "websocket": websocket},
        )  # fmt: skip
        body = (d.message + "\n").encode()
        h = Headers(
            [
                ("Content-Type", "text/plain; charset=utf-8"),
                ("Content-Length", str(len(body))),
                ("Cache-Control", "no-store"),
                ("Connection", "close"),
            ]
        )
        if d.set_cookie:
            h["Set-Cookie"] = d.set_cookie
        if d.location:
            h["Location"] = d.location
        return Response(int(d.status), d.status.phrase, h, body)

    def health_problems(self) -> list[str]:
        """Why the studio cannot serve right now (empty: healthy), apart from the websocket."""
        problems = []
        if not self.worker.alive:
            problems.append("worker: the planner thread is not running")
        else:
            age = self.worker.heartbeat_age()
            if age > float(self.options.worker_stall_s):
                problems.append(f"worker: no progress report for {age:.0f} s (wedged)")
        if not self._pump.is_alive():
            problems.append("pump: the live-drawing thread is not running")
        return problems

    async def _healthz(self):
        """``GET /healthz``: 200 when the worker reports and a websocket receives the whole
        state (what a browser needs), else 503; JSON either way."""
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        problems = self.health_problems()
        ws_error = await probe_websocket(
            self.port, {"X-Tsvec-Probe": self._probe_secret}, self.options.health_timeout_s
        )
        if ws_error:
            problems.append(ws_error)
        cur = self.worker.current()
        doc = {
            "ok": not problems,
            "problems": problems,
            "worker_alive": bool(self.worker.alive),
            "worker_heartbeat_age_s": round(self.worker.heartbeat_age(), 1),
            "job": None if cur is None else cur[1],
            "websocket": "ok" if not ws_error else "failed",
        }
        if problems:
            log.warning("health check failed: %s", "; ".join(problems),
                        extra={"event": "health_failed"})  # fmt: skip
        body = (json.dumps(doc) + "\n").encode()
        h = Headers(
            [
                ("Content-Type", "application/json"),
                ("Content-Length", str(len(body))),
                ("Cache-Control", "no-store"),
                ("Connection", "close"),
            ]
        )
        status = 200 if not problems else 503
        return Response(status, "OK" if status == 200 else "Service Unavailable", h, body)

    def _register_rules(self) -> None:
        """The core's checks for the fields that have a meaning in the core (fields.py)."""
        method = lambda: str(self._method_dd.value)  # noqa: E731 - read when a value arrives
        for name, h in (
            ("n_particles", self._n_particles),
            ("iters", self._iters),
            ("steps", self._steps),
            ("kernel_length", self._kernel),
            ("step", self._step),
            ("seed", self._seed),
            ("init_noise", self._init_noise),
            ("report_every", self._report_every),
        ):
            self._rules[id(h)] = plan_field_rule(name, method)
        for k, h in self._w.items():
            self._rules[id(h)] = weight_rule(k)
        self._rules[id(self._npts_num)] = scene_field_rule("n_points")
        self._rules[id(self._neig_num)] = scene_field_rule("n_eig")
        self._rules[id(self._sdf_steps_num)] = scene_field_rule("sdf_steps")

    def _accept_gui_update(self, client_id: int, message) -> bool:
        """A GUI value from a browser, before viser stores or echoes it (event loop thread).

        Refused values are not stored: the sender's widget gets the current value back and a
        one-line notification; every other browser never sees them."""
        updates = message.updates
        handle = gui_input_handle(self.server, message.uuid)
        if handle is None:
            return True  # viser ignores unknown widgets
        label = str(getattr(handle, "label", "") or "value")
        if not isinstance(updates, dict) or set(updates) != {"value"}:
            # The web client only ever sends {"value": …}; anything else is not a browser.
            log.warning("refused GUI update of %r with fields %s", label,
                        sorted(map(str, updates))[:5] if isinstance(updates, dict) else "?",
                        extra={"event": "gui_refused", "client": client_id})  # fmt: skip
            return False
        value = updates["value"]
        try:
            updates["value"] = check_value(handle, value, self._rules.get(id(handle)))
            return True
        except FieldError as e:
            reason = str(e)
        except Exception as e:  # a check must never break the event loop
            log.error("checking %r failed:\n%s", label, traceback.format_exc())
            reason = describe_exception(e)
        old = handle.value
        # Buttons (and button groups, upload buttons) hold no value the browser shows.
        buttonlike = (
            viser.GuiButtonHandle,
            viser.GuiButtonGroupHandle,
            viser.GuiUploadButtonHandle,
        )
        if not isinstance(handle, buttonlike):
            try:
                send_to_client(
                    self.server, client_id, gui_update_message(message.uuid, {"value": old})
                )
            except Exception:
                log.exception("restoring %r in client %s", label, client_id)
        kept = "" if isinstance(handle, buttonlike) else f"; kept {show_value(old)}"
        client = self.server.get_clients().get(client_id)
        if client is not None:  # (None would notify every browser)
            self.notify("Value refused", f"{label}: {reason}{kept}", error=True, client=client)
        else:
            log.warning("refused %r from client %s: %s", label, client_id, reason)
        return False

    def health(self) -> dict[str, Any]:
        """What ``data_dir/status.json`` holds: worker liveness, current job, clients, runs."""
        cur = self.worker.current()
        with self._lock:
            p = self.prepared
            n_runs = len(self.runs)
        return {
            "time": time.time(),
            "pid": os.getpid(),
            "url": self.url,
            "worker_alive": bool(self.worker.alive),
            "worker_heartbeat_age_s": round(self.worker.heartbeat_age(), 1),
            "job": None if cur is None else {"id": cur[0], "slot": cur[1], "title": cur[2]},
            "clients": len(self.server.get_clients()),
            "scene": None if p is None else str(p.scene.name),
            "scene_ready": self._scene_ready.is_set(),
            "runs": n_runs,
        }

    def _write_heartbeat(self) -> None:
        write_atomic(self.data_dir / "status.json", json.dumps(self.health()).encode())


# ===================================================================== module helpers =======
def _run_nbytes(run: RunRecord) -> int:
    """Approximate memory of a run's arrays (record + the core's PlanResult)."""
    total = 0
    for obj in (run, run.result):
        if obj is None:
            continue
        for v in vars(obj).values() if hasattr(obj, "__dict__") else ():
            if isinstance(v, np.ndarray):
                total += v.nbytes
            elif hasattr(v, "nbytes") and isinstance(getattr(v, "nbytes", None), int):
                total += int(v.nbytes)
    return total


def _user_errors(fn: Callable, path: Path, what: str):
    """``fn(path)`` with every failure as a TsvecInputError naming ``what`` (never the server's
    path; never a traceback to the user — it goes to the log)."""
    try:
        return fn(path)
    except TsvecInputError as e:
        msg = str(e).replace(str(path), what).replace(path.name, what)
        raise TsvecInputError(msg if what in msg else f"{what}: {msg}") from None
    except MemoryError:
        raise TsvecInputError(f"{what}: too large to read") from None
    except Exception as e:  # a parser bug must not reach the user as a traceback
        log.error("reading %s failed:\n%s", what, traceback.format_exc())
        raise TsvecInputError(f"{what}: cannot read the file ({describe_exception(e)})") from None


def _check_parses(path: Path, shown: str, child: StudioOptions | None = None):
    """Parse an uploaded mesh / colored cloud (``(mesh, None)`` or ``(None, cloud)``); on
    failure delete it and raise a clean error. With ``child`` (the options giving its limits)
    the file is parsed in a child process (app/studio/parse_child.py)."""
    from tsvec_core import check_declared_counts, load_any, precheck_upload

    what = f"upload '{shown}'"
    try:
        if child is None:
            loaded = _user_errors(load_any, path, what)
        else:
            _user_errors(precheck_upload, path, what)  # header checks: no child for those
            out = parse_in_child(path, shown=what, timeout_s=child.parse_timeout_s,
                                 memory_mb=child.parse_memory_mb)  # fmt: skip
            loaded = load_parsed(out)
        check_declared_counts(path, what)
    except BaseException:
        _delete_upload(path)
        raise
    return loaded


_UPLOAD_NAME = re.compile(r"^[0-9a-f]{8}-[A-Za-z0-9._-]{1,100}$")  # what store_upload writes


def _upload_source(path: Path) -> SceneSource:
    """The scene-menu entry of a stored upload ``<8 hex>-<safe name>``."""
    shown = path.name.split("-", 1)[-1]
    return SceneSource(
        key=f"upload:{path.name}",
        label=f"upload: {shown}"[:60],
        kind="upload",
        name=shown.rsplit(".", 1)[0],
        path=path,
        units="unitless",
        description=f"uploaded file {shown}",
    )


def _delete_upload(path: Path) -> None:
    """Remove an upload and what its parse left beside it."""
    path.unlink(missing_ok=True)
    parsed_path(path).unlink(missing_ok=True)


def _opt(a):
    return None if a is None else np.asarray(a)


def _same_value(a: Any, b: Any) -> bool:
    """A widget value equals a preset value (floats up to rounding in the browser)."""
    try:
        return bool(np.isclose(float(a), float(b), rtol=1e-9, atol=0.0))
    except (TypeError, ValueError):
        return a == b


def _up_vector(name: str) -> np.ndarray:
    v = np.zeros(3)
    v["xyz".index(name[-1])] = -1.0 if name.startswith("-") else 1.0
    return v


def _mm_per_unit(units: str) -> float | None:
    return {"m": 1000.0, "cm": 10.0, "mm": 1.0}.get(units)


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

    Each scene point takes the weight of its nearest file point when that point lies within
    ``max(3 * spacing, 0.01)`` object units, else 0.
    """
    from scipy.spatial import cKDTree

    fp = (np.asarray(file_points_mesh, dtype=np.float64) - offset) / scale
    d, i = cKDTree(fp).query(np.asarray(scene_points, dtype=np.float64), k=1)
    roi = np.where(d <= max(3.0 * spacing, 0.01), np.asarray(file_roi, dtype=np.float32)[i], 0.0)
    return np.clip(roi, 0.0, 1.0).astype(np.float32)


def _robot_tab_factory():
    """``app.robot``'s studio hook ``add_robot_tab(tab, studio)`` if that package provides one."""
    try:
        import importlib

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
