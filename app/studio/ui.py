"""The studio's GUI: every widget built once, returned as one :class:`StudioUI` of handles.

:func:`build_ui` lays out the panel (status line, then the tabs Scene · Paint · Plan · Runs and
an optional extra tab, the Robot tab) and wires nothing: the studio attaches its callbacks
(app/studio/server.py). :class:`Presets` fills the Plan tab from ``app.defaults`` and keeps the
preset line under its buttons honest. :func:`read_plan` turns the Plan tab into the core's
config; :func:`show_method_settings` shows the settings the chosen method reads. The methods
the Method menu offers are listed here only (:data:`METHOD_CHOICES`).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import viser

from app import defaults
from tsvec_core import METHODS, PLAN_BOUNDS, SDF_EVALS, VARIANTS, PlanConfig, Weights

from . import draw
from .catalog import UNITS
from .jobs import PLAN_PARAM_LIMITS

METHOD_CHOICES = tuple(METHODS)  # the Method menu, in the core's order
METHOD_HINT = "; ".join(f"{m}: {spec.label}, {spec.summary}" for m, spec in METHODS.items())
UP_AXES = ("+y", "+z", "+x", "-y", "-z", "-x")
TRAJECTORY_FORMATS = ("json", "csv", "npz")
MIN_SIZE, MAX_SIZE = 1e-9, 1e6  # "Longest side" in the scene's units (1e6 m = 1000 km)
PRESET_LABELS = {"fast": "Fast (CPU)", "paper": "Paper settings"}  # app.defaults.PRESETS
WEIGHT_NAMES = tuple(f.name for f in dataclasses.fields(Weights))
COLOR_MODES = ("ROI", "Coverage", "Coverage − target")
TAB_LABELS = ("Scene", "Paint", "Plan", "Runs")
# Plan-tab numbers that a preset sets, by PlanConfig name ("steps" is the problem's T).
PLAN_NUMBERS = ("n_particles", "iters", "steps", "kernel_length", "step", "init_noise",
                "report_every", "seed")  # fmt: skip


@dataclasses.dataclass
class StudioUI:
    """The handles of every widget (names follow the labels; see :func:`build_ui`)."""

    status: Any
    job_progress: Any
    # Scene
    source_dd: Any
    load_btn: Any
    upload_btn: Any
    scene_md: Any
    units_dd: Any
    size_num: Any
    units_btn: Any
    up_dd: Any
    show_mesh: Any
    show_points: Any
    point_size: Any
    npts_num: Any
    neig_num: Any
    sdf_steps_num: Any
    # Paint
    paint_mode: Any
    click_paints: Any
    radius_units: Any
    radius: Any
    rect_visible: Any
    edit_group: Any
    roi_md: Any
    roi_upload: Any
    roi_export: Any
    # Plan
    method_dd: Any
    preset: Any
    preset_md: Any
    n_particles: Any
    iters: Any
    steps: Any
    kernel: Any
    step: Any
    seed: Any
    weights: dict[str, Any]
    variant_dd: Any
    sdf_eval_dd: Any
    init_noise: Any
    report_every: Any
    plan_btn: Any
    cancel_btn: Any
    plan_progress: Any
    live_md: Any
    vplot: Any
    show_particles: Any
    # Runs
    run_dd: Any
    color_dd: Any
    show_best: Any
    show_frames: Any
    overlay: Any
    format_dd: Any
    download_btn: Any
    metrics_md: Any
    compare_md: Any
    tab_labels: tuple[str, ...] = TAB_LABELS
    extra_tab: Any = None  # the plug-in's tab (build_ui's extra_tab), or None

    def plan_numbers(self) -> dict[str, Any]:
        """``PlanConfig`` name (and ``steps``) -> handle of the Plan tab's numbers."""
        return dict(zip(PLAN_NUMBERS, (self.n_particles, self.iters, self.steps, self.kernel,
                                       self.step, self.init_noise, self.report_every, self.seed),
                        strict=True))  # fmt: skip


def build_ui(
    server: viser.ViserServer,
    *,
    n_points: int,
    n_eig: int,
    sdf_steps: int,
    upload_cap_mb: float,
    extra_tab: tuple[str, Any] | None = None,
) -> StudioUI:
    """Build the panel once; ``extra_tab`` = ``(label, icon)`` adds a last, empty tab
    (``StudioUI.extra_tab``) for a plug-in to fill."""
    gui = server.gui
    h: dict[str, Any] = {}
    h["status"] = gui.add_markdown("**tsvec studio** — starting…")
    h["job_progress"] = gui.add_progress_bar(0.0, animated=False, visible=False)
    tabs = gui.add_tab_group()

    with tabs.add_tab("Scene", viser.Icon.BOX):
        h["source_dd"] = gui.add_dropdown("Scene", ("(none)",))
        h["load_btn"] = gui.add_button("Load scene", icon=viser.Icon.FOLDER_OPEN)
        h["upload_btn"] = gui.add_upload_button(
            "Upload mesh",
            icon=viser.Icon.UPLOAD,
            mime_type="*/*",
            hint=f"OBJ, PLY (mesh or colored cloud), STL, OFF or GLB; at most {upload_cap_mb:g} MB",
        )
        h["scene_md"] = gui.add_markdown("")
        with gui.add_folder("Units and size"):
            h["units_dd"] = gui.add_dropdown("Units", UNITS, initial_value="unitless")
            h["size_num"] = gui.add_number(
                "Longest side", 1.0, min=MIN_SIZE, max=MAX_SIZE, step=0.001,
                hint="In the units above",
            )  # fmt: skip
            h["units_btn"] = gui.add_button("Apply units and size")
        with gui.add_folder("View", expand_by_default=False):
            h["up_dd"] = gui.add_dropdown("Up axis", UP_AXES, initial_value="+y")
            h["show_mesh"] = gui.add_checkbox("Show mesh", True)
            h["show_points"] = gui.add_checkbox("Show points", True)
            h["point_size"] = gui.add_slider(
                "Point size", min=0.001, max=0.03, step=0.001, initial_value=0.008
            )
        with gui.add_folder("Preparation", expand_by_default=False):
            h["npts_num"] = gui.add_number("Points", n_points, min=200, max=200_000, step=100)
            h["neig_num"] = gui.add_number("Eigenfunctions", n_eig, min=5, max=2000, step=5)
            h["sdf_steps_num"] = gui.add_number(
                "SDF steps", sdf_steps, min=10, max=100_000, step=100
            )
            gui.add_markdown("_Applied when a scene is (re)loaded; results are cached._")

    with tabs.add_tab("Paint", viser.Icon.BRUSH):
        gui.add_markdown(
            "**Click** the object to paint · **Ctrl+click** erases · **Shift+drag** a "
            "rectangle (visible points) · drag to orbit."
        )
        h["paint_mode"] = gui.add_dropdown("Mode", ("Paint", "Erase"), initial_value="Paint")
        h["click_paints"] = gui.add_checkbox("Clicks paint", True)
        h["radius_units"] = gui.add_dropdown(
            "Radius in", ("mm", "object units"), initial_value="object units"
        )
        h["radius"] = gui.add_slider(
            "Brush radius", min=0.005, max=0.3, step=0.005, initial_value=0.05
        )
        h["rect_visible"] = gui.add_checkbox("Rectangle: visible points only", True)
        h["edit_group"] = gui.add_button_group("Edit", ("Undo", "Redo", "Clear", "Invert"))
        h["roi_md"] = gui.add_markdown("")
        with gui.add_folder("ROI files"):
            h["roi_upload"] = gui.add_upload_button(
                "Import ROI (colored PLY)",
                icon=viser.Icon.UPLOAD,
                hint="Benchmark format: green channel = ROI weight, matched to the "
                "nearest scene point",
            )
            h["roi_export"] = gui.add_button("Export ROI (colored PLY)", icon=viser.Icon.DOWNLOAD)

    w0 = Weights()
    with tabs.add_tab("Plan", viser.Icon.ROUTE):
        h["method_dd"] = gui.add_dropdown(
            "Method", METHOD_CHOICES, initial_value=defaults.METHOD, hint=METHOD_HINT
        )
        h["preset"] = gui.add_button_group("Preset", tuple(PRESET_LABELS.values()))
        h["preset_md"] = gui.add_markdown("")

        def lim(name: str) -> dict[str, float]:  # the core's bounds in the studio's caps
            lo, hi = PLAN_PARAM_LIMITS[name] if name in PLAN_PARAM_LIMITS else PLAN_BOUNDS[name][:2]
            return {"min": lo, "max": hi}

        h["n_particles"] = gui.add_number("Particles", 8, **lim("n_particles"), step=1)
        h["iters"] = gui.add_number("Iterations", 100, **lim("iters"), step=10)
        h["steps"] = gui.add_number("Steps T", defaults.steps(), **lim("steps"), step=10)
        h["kernel"] = gui.add_number("Kernel length", 0.05, **lim("kernel_length"), step=0.005)
        h["step"] = gui.add_number("Step size", 0.1, **lim("step"), step=0.01)
        h["seed"] = gui.add_number("Seed", 0, **lim("seed"), step=1)
        with gui.add_folder("Weights", expand_by_default=False):
            h["weights"] = {
                k: gui.add_number(k, float(getattr(w0, k)), min=0.0, max=1e6, step=0.1)
                for k in WEIGHT_NAMES
            }
        with gui.add_folder("Advanced", expand_by_default=False):
            h["variant_dd"] = gui.add_dropdown(
                "TSVEC update",
                tuple(VARIANTS),
                initial_value="robust",
                hint="robust: step control, Gauss-Newton polish and a stopping rule "
                "(converges); paper: the paper's literal update, run to the iteration cap",
            )
            h["sdf_eval_dd"] = gui.add_dropdown(
                "SDF evaluation",
                SDF_EVALS,
                initial_value=defaults.SDF_EVAL,
                hint="grid: the neural SDF's 128³ tricubic fit (5-7x cheaper per waypoint); "
                "network: the network itself",
            )
            h["init_noise"] = gui.add_number("Init noise", 0.005, **lim("init_noise"), step=0.001)
            h["report_every"] = gui.add_number(
                "Update every (s)", 0.3, **lim("report_every"), step=0.05
            )
        h["plan_btn"] = gui.add_button("Plan", color="green", icon=viser.Icon.PLAYER_PLAY)
        h["cancel_btn"] = gui.add_button(
            "Cancel", color="red", icon=viser.Icon.PLAYER_STOP, disabled=True
        )
        h["plan_progress"] = gui.add_progress_bar(0.0)
        h["live_md"] = gui.add_markdown("_Not running._")
        h["vplot"] = gui.add_uplot(
            data=(np.array([0.0, 1.0]), np.array([np.nan, np.nan])),
            series=({"label": "iteration"}, {"label": "best V", "stroke": "#ff8c00", "width": 2}),
            title="V against iteration",
            scales={"x": {"time": False}, "y": {"distr": 3}},
            aspect=1.6,
            # viser's default top padding is 0, which cuts the top tick label in half.
            padding=(14, 24, 0, 0),
        )
        h["show_particles"] = gui.add_checkbox("Show particles", True)

    # Short tab labels: Scene · Paint · Plan · Runs · Robot fit one row of the "large" panel
    # (384 px; "Results" pushed Robot onto a second row, tests/test_browser.py).
    with tabs.add_tab("Runs", viser.Icon.CHART_BAR):
        h["run_dd"] = gui.add_dropdown("Run", ("(no runs yet)",))
        h["color_dd"] = gui.add_dropdown("Point colors", COLOR_MODES, initial_value="ROI")
        h["show_best"] = gui.add_checkbox("Show best trajectory", True)
        h["show_frames"] = gui.add_checkbox("Show pose z-axes", True)
        h["overlay"] = gui.add_checkbox("Overlay all runs", False)
        h["format_dd"] = gui.add_dropdown("Format", TRAJECTORY_FORMATS, initial_value="json")
        h["download_btn"] = gui.add_button(
            "Download trajectory", icon=viser.Icon.DOWNLOAD, disabled=True
        )
        h["metrics_md"] = gui.add_markdown("_No run selected._")
        with gui.add_folder("Compare runs"):
            h["compare_md"] = gui.add_markdown(draw.compare_table([], lambda r: ""))

    labels, extra = TAB_LABELS, None
    if extra_tab is not None:
        extra = tabs.add_tab(*extra_tab)
        labels = labels + (extra_tab[0],)
    return StudioUI(**h, tab_labels=labels, extra_tab=extra)


def read_plan(ui: StudioUI) -> tuple[PlanConfig, Weights, int]:
    """The Plan tab as the core's ``(PlanConfig, Weights, steps T)`` (checked by the core:
    raises TsvecInputError naming a value out of its bounds)."""
    n = ui.plan_numbers()
    ints = ("n_particles", "iters", "seed")
    fields = {k: (int if k in ints else float)(h.value) for k, h in n.items() if k != "steps"}
    config = PlanConfig.fast(str(ui.method_dd.value), variant=str(ui.variant_dd.value), **fields)
    weights = Weights(**{k: float(h.value) for k, h in ui.weights.items()})
    return config, weights, int(n["steps"].value)


def show_method_settings(ui: StudioUI, method: str) -> None:
    """Show only the Plan-tab settings the method reads: the kernel, step and update rule of
    the Stein methods, the particles and their initial noise of the particle methods."""
    spec = METHODS[method]
    for h in (ui.kernel, ui.step, ui.variant_dd):
        h.visible = spec.stein
    for h in (ui.n_particles, ui.init_noise):
        h.visible = spec.particles


def same_value(a: Any, b: Any) -> bool:
    """A widget value equals a preset value (floats up to rounding in the browser)."""
    try:
        return bool(np.isclose(float(a), float(b), rtol=1e-9, atol=0.0))
    except (TypeError, ValueError):
        return a == b


class Presets:
    """The Plan tab's preset buttons: fill the fields for the method, name the preset while
    the fields hold its values ("custom" once one is edited)."""

    def __init__(self, ui: StudioUI) -> None:
        self._ui = ui
        self._state: tuple[str, str, dict[str, Any]] = (defaults.PRESET, "", {})
        self._applying = False

    @property
    def chosen(self) -> str:
        """The preset chosen last (the default one at start)."""
        return self._state[0]

    def apply(self, which: str) -> bool:
        """Fill the preset's fields for the current method; returns whether any value changed."""
        method = self._ui.method_dd.value
        cfg = defaults.plan_config(method, which)
        fields = self._ui.plan_numbers()
        want = {name: getattr(cfg, name) for name in fields if hasattr(cfg, name)}
        want["steps"] = defaults.steps(which)  # the same T as `tsvec plan --preset`
        changed = False
        self._state = (which, str(method), want)
        self._applying = True  # one preset line at the end, not one per field
        try:
            for name, handle in fields.items():
                if name in want and not same_value(handle.value, want[name]):
                    handle.value = want[name]
                    changed = True
        finally:
            self._applying = False
        self.update_line()
        return changed

    def apply_defaults(self, overrides: dict[str, Any]) -> None:
        """The default preset, then explicit overrides (``method``, PlanConfig names, weights)."""
        self.apply(defaults.PRESET)
        fields = {"method": self._ui.method_dd, **self._ui.plan_numbers()}
        for k, v in overrides.items():
            if k in fields:
                fields[k].value = v
            elif k in self._ui.weights:
                self._ui.weights[k].value = v
        self.update_line()

    def by_label(self, label: str) -> str:
        return next(k for k, v in PRESET_LABELS.items() if v == label)

    def update_line(self) -> None:
        """The preset line: the preset's name while the fields hold its values, else "custom"."""
        if self._applying or not self._state[2]:
            return
        which, method, want = self._state
        label = PRESET_LABELS[which]
        edited = [
            str(handle.label)
            for name, handle in self._ui.plan_numbers().items()
            if name in want and not same_value(handle.value, want[name])
        ]
        if method != str(self._ui.method_dd.value):
            edited.insert(0, "Method")
        if not edited:
            n = want.get("n_particles", "–")
            text = (
                f"Preset: **{label}** for {METHODS[method].label} — "
                f"{n} particle{'' if n == 1 else 's'} · "
                f"{want.get('iters', '–')} iterations · T = {want['steps']}"
            )
        else:
            more = f" and {len(edited) - 3} more" if len(edited) > 3 else ""
            text = f"Preset: **custom** ({label} with {', '.join(edited[:3])}{more} edited)"
        if self._ui.preset_md.content != text:
            self._ui.preset_md.content = text
