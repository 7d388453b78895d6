"""The studio's **Robot** tab: replay the selected run on a Franka Panda holding a pen.

``add_robot_tab(tab, studio)`` is the hook :mod:`app.studio.server` calls inside the "Robot" tab
container. It builds the GUI, draws the robot scene and returns the :class:`RobotTab`.

What the tab uses of ``studio`` (so a minimal stand-in works in tests): ``server``
(``viser.ViserServer``), ``prepared`` (``.generation``, ``.scene`` with ``name``, ``units``,
``offset``, ``scale``, ``points`` and ``mesh`` in the object frame), ``selected_run``
(``.best_poses`` (T, 7) wxyz_xyz in the object frame, ``.generation``, ``.label``, ``.run_id``),
``notify(title, body, error=..., client=...)`` and ``on_run_selected(cb)``; optionally
``_up_dd`` (the studio's up-axis dropdown) and ``_place_camera(client)``.

Frames. The studio draws the planning scene in its normalised object frame (``[0, 1]^3``, the
studio's up axis, default +y) at the root of the viser scene. The robot scene lives under its
own node ``/robot``, whose frame **is the robot base frame** (metres, z up): ``/robot`` is
rotated so that base +z is the studio's up axis and offset 2 m to the side of the unit cube
(base at ``0.5·1 − 2.0·a`` on the floor, ``a`` the horizontal axis the robot faces), so the two
views never overlap. The object is drawn at its physical size at the placement's
``T_base_object``; "Camera: robot" / "Camera: object" move the viewer between the two.

Threads. GUI callbacks only read widgets and submit one robot job at a time (IK, reachability,
placement search) to a private single-thread pool: mujoco/mink do not touch JAX, so the robot
never waits behind a running plan. The job owns its own :class:`~app.robot.PandaModel`; the
drawing uses a second model (no object), so animation never races the IK's scratch data. A
player thread (30 Hz) animates the replay and notices scene/units changes. Every exception
becomes a red notification (viser only prints callback exceptions).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import tempfile
import threading
import time
import traceback
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
import viser

from tsvec_core import TsvecInputError

from ._export import export_joint_csv, export_joint_json
from ._ik import IkConfig, IkResult
from ._model import (
    JOINT_NAMES,
    PandaModel,
    _mat_to_quat,
    _quat_to_mat,
    body_poses,
    cluster_vertices,
    load_panda,
    robot_visuals,
)
from ._placement import _UP_AXES, UNIT_SCALE, Placement, placement_at, unit_scale
from ._reach import (
    NEAR_LIMIT_RAD,
    PlacementSuggestion,
    ReachReport,
    check_reachability,
    placement_measure,
    replay_ik,
    report_from_result,
    suggest_placement,
)
from ._reachmap import reach_map

log = logging.getLogger("tsvec.studio.robot")

ROOT = "/robot"
OBJECT_UP_AXES = ("+y", "+z", "-y", "+x")
JOINT_FORMATS = ("json", "csv")
ROBOT_OFFSET = 2.0  # how far (studio units) the robot base sits beside the unit cube
PATH_RGB = (255, 140, 0)  # planned path (the studio's "best" orange)
TRACE_RGB = (200, 0, 200)  # pen-tip trace (magenta)
BAD_RGB = (230, 20, 20)
DEFAULT_SIZE_M = 0.2  # physical size offered for a unitless scene


# ================================================================ pure helpers ==============
@dataclasses.dataclass(frozen=True)
class RobotObject:
    """The studio's current scene as the robot sees it (mesh frame and units).

    Attributes:
        key: (generation, id(scene)): changes on a new scene and on a units edit.
        mesh: the mesh in the mesh frame/units (None for a cloud without mesh).
        points: (P, 3) scene points in the mesh frame (drawn when there is no mesh).
        bounds: (2, 3) bounding box in mesh units; extent: its longest side.
        offset, scale: ``p_mesh = scale · p_object + offset``.
    """

    key: tuple
    generation: int
    name: str
    units: str
    mesh: trimesh.Trimesh | None
    points: np.ndarray
    bounds: np.ndarray
    extent: float
    offset: np.ndarray
    scale: float
    scene: Any = dataclasses.field(repr=False, default=None)  # pins id(scene) of the key


def robot_object(prepared: Any) -> RobotObject | None:
    """Build the :class:`RobotObject` of a studio ``PreparedScene`` (None if there is none)."""
    if prepared is None or getattr(prepared, "scene", None) is None:
        return None
    sc = prepared.scene
    offset = np.asarray(sc.offset, float).reshape(3)
    scale = float(sc.scale)
    pts = np.asarray(sc.points, float) * scale + offset
    mesh = None
    m = getattr(sc, "mesh", None)
    if m is not None and len(m.faces):
        mesh = trimesh.Trimesh(
            np.asarray(m.vertices, float) * scale + offset, np.asarray(m.faces), process=False
        )
        bounds = np.asarray(mesh.bounds, float)
    else:
        bounds = np.stack([pts.min(0), pts.max(0)])
    return RobotObject(
        key=(int(prepared.generation), id(sc)),
        generation=int(prepared.generation),
        name=str(getattr(sc, "name", "object")),
        units=str(getattr(sc, "units", "unitless")),
        mesh=mesh,
        points=pts,
        bounds=bounds,
        extent=float(np.max(bounds[1] - bounds[0])),
        offset=offset,
        scale=scale,
        scene=sc,
    )


def run_poses_mesh(run: Any, obj: RobotObject) -> np.ndarray:
    """A studio run's best trajectory as planner rows (T, 7) ``[x,y,z,qw,qx,qy,qz]`` in the
    mesh frame and units (what :func:`app.robot.replay_ik` takes)."""
    from tsvec_core import object_to_mesh

    rows = object_to_mesh(np.asarray(run.best_poses, float), obj.offset, obj.scale)
    n = np.linalg.norm(rows[:, 3:], axis=1, keepdims=True)
    if np.any(n < 1e-9) or not np.all(np.isfinite(rows)):
        raise TsvecInputError("the selected run has non-finite poses or zero quaternions")
    rows[:, 3:] /= n
    return rows


def _corners(bounds: np.ndarray) -> np.ndarray:
    b = np.asarray(bounds, float)
    return np.array([[b[i, 0], b[j, 1], b[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])


def placement_params(pl: Placement, bounds: np.ndarray, up_axis: str) -> tuple[float, ...]:
    """Inverse of :func:`app.robot.placement_at` for an upright placement: ``(x, y, z, yaw_deg)``
    = bounding-box centre (x, y), bottom z (m) and yaw about base z."""
    Rz = pl.rotation @ _UP_AXES[up_axis].T
    yaw = float(np.rad2deg(np.arctan2(Rz[1, 0], Rz[0, 0])))
    cb = pl.to_base(_corners(bounds))
    c = 0.5 * (cb.min(0) + cb.max(0))
    return float(c[0]), float(c[1]), float(cb[:, 2].min()), yaw


def _yaw_quat(yaw_deg: float) -> np.ndarray:
    h = 0.5 * np.deg2rad(yaw_deg)
    return np.array([np.cos(h), 0.0, 0.0, np.sin(h)])


def _yaw_of_quat(wxyz: np.ndarray) -> float:
    R = _quat_to_mat(np.asarray(wxyz, float))
    return float(np.rad2deg(np.arctan2(R[1, 0], R[0, 0])))


def display_mesh(mesh: trimesh.Trimesh, cell: float) -> trimesh.Trimesh:
    """A lighter copy of a face-coloured mesh for the browser: vertex clustering on a ``cell``
    (m) grid (each cluster at its vertices' mean), degenerate and duplicate faces dropped.

    The menagerie visual meshes have ~127k triangles; software WebGL (headless or GPU-less
    browsers) renders them slowly enough to make the whole page sluggish. ``cell <= 0``
    returns ``mesh`` unchanged.
    """
    if cell <= 0:
        return mesh
    nv, nf, kept = cluster_vertices(mesh.vertices, mesh.faces, cell, return_index=True)
    out = trimesh.Trimesh(nv, nf, process=False)
    colors = np.asarray(mesh.visual.face_colors)[kept]
    out.visual = trimesh.visual.ColorVisuals(out, face_colors=colors)
    return out


def _segments(p: np.ndarray) -> np.ndarray:
    p = np.asarray(p, np.float32)
    if len(p) < 2:
        p = np.concatenate([p, p + 1e-6])
    return np.stack([p[:-1], p[1:]], axis=1)


def index_ranges(idx: np.ndarray, limit: int = 12) -> str:
    """``[0,1,2,5,7,8]`` → ``"0–2, 5, 7–8"`` (at most ``limit`` ranges, then "…")."""
    idx = np.unique(np.asarray(idx, int))
    if len(idx) == 0:
        return "none"
    out, start, prev = [], idx[0], idx[0]
    for k in list(idx[1:]) + [None]:
        if k is not None and k == prev + 1:
            prev = k
            continue
        out.append(f"{start}" if start == prev else f"{start}–{prev}")
        if k is not None:
            start = prev = k
    more = " …" if len(out) > limit else ""
    return ", ".join(out[:limit]) + more


def _up_vector(name: str) -> np.ndarray:
    v = np.zeros(3)
    v["xyz".index(name[-1])] = -1.0 if name.startswith("-") else 1.0
    return v


def root_pose(up_name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(wxyz, position)`` of ``/robot`` (the base frame) in the studio's world.

    Base +z → the studio's up axis ``u``, base +x → a horizontal axis ``a`` (x, or y when up is
    ±x). The base stands on the floor of the unit cube (where the studio's object lies),
    ``ROBOT_OFFSET`` from the centre of its bottom face along −a.
    """
    u = _up_vector(up_name)
    a = np.array([1.0, 0, 0]) if abs(u[0]) < 0.5 else np.array([0, 1.0, 0])
    R = np.stack([a, np.cross(u, a), u], axis=1)
    c = np.full(3, 0.5)
    return _mat_to_quat(R), c - 0.5 * u - ROBOT_OFFSET * a


@dataclasses.dataclass(frozen=True)
class Replay:
    """A solved IK replay, ready to animate and export."""

    result: IkResult
    placement: Placement
    poses_mesh: np.ndarray  # (T, 7) planner rows
    pen_length: float
    tool_speed: float
    body_names: tuple[str, ...]
    body_wxyz: np.ndarray  # (T, B, 4)
    body_xyz: np.ndarray  # (T, B, 3)
    run_label: str
    run_id: int
    scene_name: str
    object_key: tuple


def errors_table(res: IkResult) -> str:
    """The error figures of an IK result as a markdown table."""
    pe, oe = res.position_error_mm, res.orientation_error_deg
    ncol = len(res.collision_waypoints)
    col = "none"
    if ncol:
        k, g, w, d = res.collisions[0]
        col = f"**{ncol} waypoints** (first: {k}, {g} in {w}, {1000 * d:.1f} mm)"
    bad = len(res.failing_waypoints)
    verdict = "yes" if res.reachable else f"**NO** ({bad} waypoints not ok)"
    rows = [
        ("reachable", verdict),
        ("waypoints · duration", f"{len(res.t)} · {res.t[-1]:.2f} s"),
        ("position error max / mean", f"{pe.max():.3f} / {pe.mean():.3f} mm"),
        ("orientation error max / mean", f"{oe.max():.3f} / {oe.mean():.3f} °"),
        ("joint-limit margin (worst)", f"{np.rad2deg(res.joint_limit_margin):.2f} °"),
        ("max joint speed / limit", f"{res.max_velocity_ratio:.2f}"),
        ("collisions", col),
        ("IK time", f"{res.solve_time_s:.2f} s"),
    ]
    return "| figure | value |\n|---|---|\n" + "\n".join(f"| {a} | {b} |" for a, b in rows)


def reach_markdown(rep: ReachReport, total: int) -> str:
    """A reachability report as markdown (names the unreachable waypoints)."""
    nf, nn, nc = (
        len(rep.failing_waypoints),
        len(rep.near_limit_waypoints),
        len(rep.collision_waypoints),
    )
    head = (
        f"**reachable**: all {total} waypoints"
        if rep.reachable
        else f"**not reachable**: {nf} of {total} waypoints unreachable"
        + (f", {nc} in collision" if nc else "")
    )
    rows = [
        ("unreachable / at limits", f"{nf}: {index_ranges(rep.failing_waypoints)}"),
        (
            f"near joint limits (< {np.rad2deg(NEAR_LIMIT_RAD):.1f}°)",
            f"{nn}: {index_ranges(rep.near_limit_waypoints)}",
        ),
        ("in collision", f"{nc}: {index_ranges(rep.collision_waypoints)}"),
        (
            "worst error",
            f"{rep.worst_position_error_mm:.3f} mm / {rep.worst_orientation_error_deg:.3f} °",
        ),
        ("joint-limit margin", f"{np.rad2deg(rep.joint_limit_margin):.2f} °"),
    ]
    return head + "\n\n| | |\n|---|---|\n" + "\n".join(f"| {a} | {b} |" for a, b in rows)


# ================================================================ the tab ===================
class RobotTab:
    """The Robot tab's state, GUI handles and scene nodes (one per studio)."""

    def __init__(
        self, studio: Any, *, suggest_budget_s: float = 5.0, mesh_cell: float = 0.005
    ) -> None:
        self.studio = studio
        self.mesh_cell = float(mesh_cell)  # display decimation of the arm meshes (m)
        self.server: viser.ViserServer = studio.server
        self.suggest_budget_s = float(suggest_budget_s)
        self._lock = threading.RLock()
        self._draw_lock = threading.Lock()
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="tsvec-robot")
        self._job: Future | None = None
        self._job_name = ""
        self._job_t0 = 0.0
        self._closed = threading.Event()
        self._syncing = False
        self._obj: RobotObject | None = None
        self._model: PandaModel | None = None  # the job thread's model
        self._model_key: tuple | None = None
        self._draw_model: PandaModel | None = None
        self._draw_pen: float | None = None
        self.arm: dict[str, Any] = {}  # body name -> viser mesh handle
        self.replay: Replay | None = None
        self.report: ReachReport | None = None
        self._report_key: tuple | None = None  # (scene, run, placement, pen, speed) of report
        self.frame = 0
        self._playing = False
        self._sim_t = 0.0
        self._up_name = self._studio_up()
        self._build_gui()
        self._wire()
        self._draw_static()
        self._draw_arm(float(self._pen_num.value))
        self._refresh_object(force=True)
        if hasattr(studio, "on_run_selected"):
            studio.on_run_selected(self._on_run_selected)
        up_dd = getattr(studio, "_up_dd", None)
        if up_dd is not None and hasattr(up_dd, "on_update"):
            up_dd.on_update(self._guard("Robot view")(lambda e: self._on_studio_up()))
        # Build (or load) the placement search's reachability map in the job thread now, so
        # that the first "Suggest placement" does not pay for it.
        self._pool.submit(self._warm_up)
        self._player = threading.Thread(target=self._player_loop, name="tsvec-robot-player")
        self._player.daemon = True
        self._player.start()

    # ------------------------------------------------------------ lifecycle / helpers ----
    def _warm_up(self) -> None:
        try:
            with self._draw_lock:
                model = self._draw_model
            if model is not None and not self._closed.is_set():
                reach_map(model)
        except Exception:
            log.exception("robot tab: reachability map warm-up (the search builds it later)")

    def close(self) -> None:
        self._closed.set()
        self._pool.shutdown(wait=False, cancel_futures=True)

    def notify(self, title: str, body: str, *, error: bool = False, client=None) -> None:
        try:
            self.studio.notify(title, body, error=error, client=client)
        except Exception:
            log.exception("notify failed: %s: %s", title, body)

    def _guard(self, what: str) -> Callable:
        """GUI callbacks: every exception becomes a notification (viser would only print it)."""

        def deco(fn: Callable) -> Callable:
            def wrapped(event=None, *a, **kw):
                client = getattr(event, "client", None)
                try:
                    return fn(event, *a, **kw)
                except TsvecInputError as e:
                    self.notify(what, str(e), error=True, client=client)
                except Exception as e:
                    log.error("%s failed:\n%s", what, traceback.format_exc())
                    self.notify(what, f"{type(e).__name__}: {e}", error=True, client=client)

            return wrapped

        return deco

    @contextlib.contextmanager
    def _sync(self):
        """Set widgets without their callbacks acting (viser calls them synchronously)."""
        prev, self._syncing = self._syncing, True
        try:
            yield
        finally:
            self._syncing = prev

    def _studio_up(self) -> str:
        v = getattr(getattr(self.studio, "_up_dd", None), "value", "+y")
        return v if isinstance(v, str) and len(v) == 2 and v[-1] in "xyz" else "+y"

    # ------------------------------------------------------------ GUI ---------------------
    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.add_markdown(
            "Replay the selected run on a **Franka Panda** with a pen (MuJoCo + mink IK). "
            "The robot scene is beside the object (**Camera: robot**)."
        )
        self._run_md = gui.add_markdown("_No run selected: plan one first._")
        self._view = gui.add_button_group("Camera", ("Camera: robot", "Camera: object"))
        with gui.add_folder("Object placement"):
            self._obj_md = gui.add_markdown("_No scene._")
            self._size_num = gui.add_number(
                "Size (m)",
                DEFAULT_SIZE_M,
                min=0.005,
                max=2.0,
                step=0.005,
                hint="Physical length of the longest side (the scene is unitless)",
                visible=False,
            )
            self._up_obj = gui.add_dropdown(
                "Object up axis",
                OBJECT_UP_AXES,
                initial_value="+y",
                hint="Mesh axis that points up",
            )
            self._x = gui.add_number("x (m)", 0.5, min=-2.0, max=2.0, step=0.005)
            self._y = gui.add_number("y (m)", 0.0, min=-2.0, max=2.0, step=0.005)
            self._z = gui.add_number("z bottom (m)", 0.45, min=-1.0, max=2.0, step=0.005)
            self._yaw = gui.add_number("yaw (deg)", 0.0, min=-360.0, max=360.0, step=1.0)
            self._reset_btn = gui.add_button("Default placement", icon=viser.Icon.HOME)
            self._show_gizmo = gui.add_checkbox("Show gizmo", True)
        with gui.add_folder("IK"):
            self._pen_num = gui.add_number(
                "Pen length (m)", 0.10, min=0.025, max=0.5, step=0.005, hint="Flange → tip"
            )
            self._speed_num = gui.add_number(
                "Tool speed (m/s)", 0.05, min=0.001, max=2.0, step=0.005
            )
            self._check_btn = gui.add_button("Check reachability", icon=viser.Icon.TARGET)
            self._suggest_btn = gui.add_button("Suggest placement", icon=viser.Icon.WAND)
            self._auto_place = gui.add_checkbox(
                "Auto placement",
                True,
                hint="Solve IK: when waypoints are unreachable here, search a placement (about "
                "5 s) and use it if it is better (never a worse one)",
            )
            self._solve_btn = gui.add_button("Solve IK", color="green", icon=viser.Icon.ROBOT)
            self._progress = gui.add_progress_bar(0.0, animated=True, visible=False)
            self._status_md = gui.add_markdown("_Idle._")
            self._report_md = gui.add_markdown("")
        with gui.add_folder("Replay"):
            self._play_btn = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY, disabled=True)
            self._pause_btn = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE, disabled=True)
            self._scrub = gui.add_slider(
                "Waypoint", min=0, max=1, step=1, initial_value=0, disabled=True
            )
            self._speed = gui.add_slider("Speed ×", min=0.1, max=10.0, step=0.1, initial_value=1.0)
            self._loop = gui.add_checkbox("Loop", True)
            self._time_md = gui.add_markdown("")
        with gui.add_folder("Results"):
            self._errors_md = gui.add_markdown("_Press **Solve IK**._")
            self._fmt_dd = gui.add_dropdown("Joint file", JOINT_FORMATS, initial_value="json")
            self._download_btn = gui.add_button(
                "Download joint trajectory", icon=viser.Icon.DOWNLOAD, disabled=True
            )
        # Hidden until the tab is used: the arm is heavy for software-WebGL browsers and would
        # slow down painting and planning (viser cannot tell which tab is open).
        self._show_robot = gui.add_checkbox(
            "Show robot scene", False, hint="Shown by any Robot-tab action"
        )

    def _wire(self) -> None:
        g = self._guard
        for h in (self._x, self._y, self._z, self._yaw, self._size_num, self._up_obj):
            h.on_update(g("Placement")(lambda e: None if self._syncing else self._edited()))
        self._reset_btn.on_click(g("Placement")(lambda e: self.reset_placement()))
        self._show_gizmo.on_update(g("Placement")(lambda e: self._draw_gizmo()))
        self._check_btn.on_click(g("Check reachability")(lambda e: self.check_reachability()))
        self._suggest_btn.on_click(g("Suggest placement")(lambda e: self.suggest_placement()))
        self._solve_btn.on_click(g("Solve IK")(lambda e: self.solve_ik()))
        self._play_btn.on_click(g("Replay")(lambda e: self.play()))
        self._pause_btn.on_click(g("Replay")(lambda e: self.pause()))
        self._scrub.on_update(g("Replay")(lambda e: None if self._syncing else self._scrubbed()))
        self._download_btn.on_click(g("Download joint trajectory")(self._on_download))
        self._view.on_click(g("Camera")(self._on_view))
        self._show_robot.on_update(g("View")(lambda e: self._draw_static()))

    # ------------------------------------------------------------ scene: static parts -----
    def _draw_static(self) -> None:
        wxyz, pos = root_pose(self._up_name)
        sc = self.server.scene
        root = getattr(self, "_root", None)
        if root is not None:  # re-adding the parent node could drop its children
            root.wxyz, root.position = wxyz, pos
            root.visible = bool(self._show_robot.value)
            return
        self._root = sc.add_frame(
            ROOT, show_axes=False, wxyz=wxyz, position=pos, visible=bool(self._show_robot.value)
        )
        sc.add_grid(
            f"{ROOT}/floor",
            width=1.6,
            height=1.6,
            plane="xy",
            cell_size=0.1,
            section_size=0.5,
            position=(0.3, 0.0, 0.0),
        )
        sc.add_frame(f"{ROOT}/base_axes", axes_length=0.12, axes_radius=0.004)

    def _draw_arm(self, pen: float) -> None:
        """(Re)draw the arm meshes for a pen of ``pen`` m (only the pen mesh when it changes)."""
        with self._draw_lock:
            if self._draw_pen is not None and abs(self._draw_pen - pen) < 1e-12:
                return
            first = self._draw_model is None
            self._draw_model = load_panda(pen, table_z=None)
            self._draw_pen = pen
            vis = robot_visuals(self._draw_model)
            q = self.replay.result.q[self.frame] if self.replay is not None else None
            poses = body_poses(self._draw_model, self._draw_model.q_home if q is None else q)
        for name, mesh in vis:
            if not first and name != "pen":
                continue
            wxyz, xyz = poses[name]
            self.arm[name] = self.server.scene.add_mesh_trimesh(
                f"{ROOT}/arm/{name}",
                display_mesh(mesh, self.mesh_cell),
                wxyz=wxyz,
                position=xyz,
                cast_shadow=False,  # shadows double the (software) rendering cost
                receive_shadow=False,
            )

    # ------------------------------------------------------------ scene: object -----------
    def _refresh_object(self, force: bool = False) -> None:
        """Follow the studio's scene: a new scene resets the placement, a units edit keeps it."""
        prepared = getattr(self.studio, "prepared", None)
        sc = getattr(prepared, "scene", None)
        key = None if sc is None else (int(prepared.generation), id(sc))
        old = self._obj
        if not force and (old.key if old is not None else None) == key:
            return
        obj = robot_object(prepared)
        new_scene = old is None or obj is None or old.generation != obj.generation
        self._obj = obj
        if obj is None:
            self._obj_md.content = "_No scene._"
            self.server.scene.remove_by_name(f"{ROOT}/object")
            return
        unitless = obj.units not in UNIT_SCALE
        self._size_num.visible = unitless
        if new_scene:
            self._clear_replay()
            self.reset_placement()
        else:
            self._placed("scene")
        self._update_obj_md()

    def _update_obj_md(self) -> None:
        obj = self._obj
        if obj is None:
            return
        try:
            s = self.scale()
            ext = (obj.bounds[1] - obj.bounds[0]) * s * 100
            size = " × ".join(f"{e:.1f}" for e in ext) + " cm"
            how = f"×{s:g} to metres"
        except TsvecInputError as e:
            size, how = "?", str(e)
        self._obj_md.content = f"**{obj.name}** · units {obj.units} ({how}) · {size}"

    def scale(self) -> float:
        """Mesh units → metres for the current scene (unitless: the Size input)."""
        obj = self._require_object()
        return unit_scale(obj.units, size_m=float(self._size_num.value), extent=obj.extent)

    def _require_object(self) -> RobotObject:
        self._refresh_object()
        if self._obj is None:
            raise TsvecInputError("no scene loaded: choose one in the Scene tab")
        return self._obj

    def placement(self) -> Placement:
        """The placement the widgets describe (bbox centre x, y; bottom z; yaw; units)."""
        obj = self._require_object()
        vals = [float(h.value) for h in (self._x, self._y, self._z, self._yaw)]
        if not all(np.isfinite(vals)):
            raise TsvecInputError(f"placement: x, y, z, yaw must be finite, got {vals}")
        x, y, z, yaw = vals
        return placement_at(obj.bounds, self.scale(), (x, y), z, yaw, str(self._up_obj.value))

    def set_placement(self, x: float, y: float, z: float, yaw_deg: float) -> Placement:
        """Set the placement numbers (as the user would) and redraw; returns the placement."""
        with self._sync():
            self._x.value, self._y.value, self._z.value = float(x), float(y), float(z)
            self._yaw.value = float((yaw_deg + 180.0) % 360.0 - 180.0)
        self._placed("gui")
        return self.placement()

    def reset_placement(self) -> Placement:
        """The default placement: upright, bbox centre 0.5 m in front, bottom at 0.45 m."""
        from ._placement import DEFAULT_BOTTOM_Z, DEFAULT_DISTANCE

        return self.set_placement(DEFAULT_DISTANCE, 0.0, DEFAULT_BOTTOM_Z, 0.0)

    def apply_placement(self, pl: Placement) -> Placement:
        """Show an (upright) placement in the widgets, e.g. a suggestion."""
        obj = self._require_object()
        x, y, z, yaw = placement_params(pl, obj.bounds, str(self._up_obj.value))
        return self.set_placement(x, y, z, yaw)

    def _placed(self, source: str) -> None:
        """The placement changed (widgets, gizmo, units): move the object, mark results stale."""
        obj = self._obj
        if obj is None:
            return
        self._update_obj_md()
        try:
            pl = self.placement()
        except TsvecInputError as e:
            self._obj_md.content += f"\n\n**{e}**"
            return
        sc = self.server.scene
        with self.server.atomic():
            sc.add_frame(
                f"{ROOT}/object", show_axes=False, wxyz=pl.T_base_object[:4],
                position=pl.T_base_object[4:],
            )  # fmt: skip
            v = obj.mesh.vertices if obj.mesh is not None else None
            if v is not None:
                sc.add_mesh_simple(
                    f"{ROOT}/object/mesh",
                    vertices=(np.asarray(v) * pl.scale).astype(np.float32),
                    faces=np.asarray(obj.mesh.faces, np.uint32),
                    color=(222, 222, 230),
                )
            else:
                sc.add_point_cloud(
                    f"{ROOT}/object/mesh",
                    points=(obj.points * pl.scale).astype(np.float32),
                    colors=(150, 150, 160),
                    point_size=0.003,
                )
            cb = pl.to_base(_corners(obj.bounds))
            lo, hi = cb.min(0), cb.max(0)
            if lo[2] > 0.01:  # a stand from the table up to the object's bottom
                sc.add_box(
                    f"{ROOT}/stand",
                    color=(190, 170, 140),
                    dimensions=(hi[0] - lo[0], hi[1] - lo[1], lo[2]),
                    position=(0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), 0.5 * lo[2]),
                    opacity=0.6,
                )
            else:
                sc.remove_by_name(f"{ROOT}/stand")
            if source != "gizmo":
                self._draw_gizmo()
            self._draw_planned(pl)
        with self._lock:
            rep = self.replay
        stale = rep is not None and not np.allclose(
            rep.placement.T_base_object, pl.T_base_object, atol=1e-9
        )
        if stale:
            self._errors_md.content = (
                "**Placement changed** since this solve: press **Solve IK** again.\n\n"
                + errors_table(rep.result)
            )
            self.server.scene.remove_by_name(f"{ROOT}/trace")
        with self._lock:
            had, self.report, self._report_key = self.report is not None, None, None
        if had or self._report_md.content:
            self._report_md.content = (
                "_Placement changed: press **Check reachability** or **Solve IK**._"
            )
        self.server.scene.remove_by_name(f"{ROOT}/bad")

    def _edited(self) -> None:
        self.show_robot()
        self._placed("gui")

    def show_robot(self) -> None:
        """Make the robot scene visible (every Robot-tab action does)."""
        if not self._show_robot.value:
            self._show_robot.value = True  # on_update redraws

    def _draw_gizmo(self) -> None:
        sc = self.server.scene
        if not self._show_gizmo.value or self._obj is None:
            sc.remove_by_name(f"{ROOT}/gizmo")
            self._gizmo = None
            return
        x, y, z, yaw = (float(h.value) for h in (self._x, self._y, self._z, self._yaw))
        g = getattr(self, "_gizmo", None)
        if g is not None:
            g.position, g.wxyz = (x, y, z), _yaw_quat(yaw)
            return
        g = sc.add_transform_controls(
            f"{ROOT}/gizmo", scale=0.2, position=(x, y, z), wxyz=_yaw_quat(yaw), depth_test=False
        )
        g.on_update(self._guard("Placement gizmo")(self._on_gizmo))
        self._gizmo = g

    def _on_gizmo(self, event) -> None:
        g = event.target
        x, y, z = (float(v) for v in g.position)
        yaw = _yaw_of_quat(np.asarray(g.wxyz))
        with self._sync():
            self._x.value, self._y.value, self._z.value = round(x, 4), round(y, 4), round(z, 4)
            self._yaw.value = round(yaw, 2)
        self._placed("gizmo")
        if getattr(event, "phase", "end") == "end":  # keep the object upright: yaw only
            g.wxyz = _yaw_quat(yaw)

    # ------------------------------------------------------------ runs -------------------
    def _on_run_selected(self, run: Any) -> None:
        try:
            self._clear_replay()
            self._update_run_md()
            try:
                self._draw_planned(self.placement())
            except TsvecInputError:
                pass
        except Exception:
            log.exception("robot tab: run selection")

    def _update_run_md(self) -> None:
        run = getattr(self.studio, "selected_run", None)
        if run is None:
            self._run_md.content = "_No run selected: plan one first._"
            return
        T = len(np.asarray(run.best_poses))
        self._run_md.content = f"Run **{getattr(run, 'label', '?')}** · {T} waypoints"

    def _require_run(self) -> tuple[RobotObject, Any, np.ndarray]:
        obj = self._require_object()
        run = getattr(self.studio, "selected_run", None)
        if run is None:
            raise TsvecInputError("no run selected: plan a trajectory first (Plan tab)")
        if getattr(run, "generation", obj.generation) != obj.generation:
            raise TsvecInputError(
                "the selected run belongs to another scene: reload that scene or select a run "
                "of this one"
            )
        poses = run_poses_mesh(run, obj)
        if len(poses) < 1:
            raise TsvecInputError("the selected run has no waypoints")
        return obj, run, poses

    def _draw_planned(self, pl: Placement) -> None:
        run = getattr(self.studio, "selected_run", None)
        obj = self._obj
        if (
            run is None
            or obj is None
            or getattr(run, "generation", obj.generation) != (obj.generation)
        ):
            self.server.scene.remove_by_name(f"{ROOT}/path")
            return
        poses = run_poses_mesh(run, obj)
        self.server.scene.add_line_segments(
            f"{ROOT}/path",
            _segments(self._lifted(pl, poses, 0.001)),
            colors=PATH_RGB,
            thickness=3.0,
            thickness_units="screen",
        )
        self._update_run_md()

    @staticmethod
    def _lifted(pl: Placement, poses: np.ndarray, d: float) -> np.ndarray:
        """Base-frame path points lifted ``d`` m along the outward normal (pose z; display)."""
        n = pl.rotation @ _quat_to_mat(poses[:, 3:])[:, :, 2].T
        return pl.to_base(poses[:, :3]) + d * n.T

    # ------------------------------------------------------------ jobs -------------------
    def busy(self) -> bool:
        with self._lock:
            return self._job is not None and not self._job.done()

    def _submit(self, name: str, fn: Callable[[], Any]) -> Future:
        self.show_robot()
        with self._lock:
            if self._job is not None and not self._job.done():
                raise TsvecInputError(f"{self._job_name} is still running: wait for it to finish")
            self._job_name, self._job_t0 = name, time.monotonic()
            for b in (self._check_btn, self._suggest_btn, self._solve_btn):
                b.disabled = True
            self._progress.visible = True
            self._status_md.content = f"**{name}** …"
            self._job = self._pool.submit(self._run_job, name, fn)
            return self._job

    def _run_job(self, name: str, fn: Callable[[], Any]) -> Any:
        t0 = time.monotonic()
        try:
            out = fn()
            self._status_md.content = f"**{name}** done in {time.monotonic() - t0:.1f} s."
            return out
        except TsvecInputError as e:
            self._status_md.content = f"**{name}** failed: {e}"
            self.notify(name, str(e), error=True)
            raise
        except Exception as e:
            log.error("%s failed:\n%s", name, traceback.format_exc())
            self._status_md.content = f"**{name}** failed: {type(e).__name__}: {e}"
            self.notify(name, f"{type(e).__name__}: {e}", error=True)
            raise
        finally:
            self._progress.visible = False
            for b in (self._check_btn, self._suggest_btn, self._solve_btn):
                b.disabled = False

    def _job_model(self, obj: RobotObject, scale: float, pen: float) -> PandaModel:
        """The job thread's model with the object (rebuilt when scene, scale or pen change)."""
        key = (obj.key, scale, pen)
        if self._model is None or self._model_key != key:
            self._model = load_panda(pen, object_mesh=obj.mesh, object_scale=scale)
            self._model_key = key
        return self._model

    def _inputs(self) -> tuple[RobotObject, Any, np.ndarray, Placement, float, float]:
        obj, run, poses = self._require_run()
        pl = self.placement()
        pen, speed = float(self._pen_num.value), float(self._speed_num.value)
        if not (0.02 < pen <= 0.5):
            raise TsvecInputError(f"Pen length: must be in (0.02, 0.5] m, got {pen}")
        if not (np.isfinite(speed) and speed > 0):
            raise TsvecInputError(f"Tool speed: must be positive, got {speed}")
        return obj, run, poses, pl, pen, speed

    def solve_ik(self) -> Future:
        """Submit the IK replay of the selected run; the Future returns the :class:`Replay`.

        With **Auto placement** on and waypoints unreachable at the current placement, the
        placement search runs first (``suggest_budget_s``); a better placement it finds is
        applied to the numbers and replayed, a worse one never."""
        obj, run, poses, pl0, pen, speed = self._inputs()
        auto, budget = bool(self._auto_place.value), self.suggest_budget_s

        def job() -> Replay:
            model = self._job_model(obj, pl0.scale, pen)
            pl, cfg = pl0, IkConfig(tool_speed=speed)
            res = replay_ik(model, pl, poses, cfg)
            head = ""
            if not res.reachable and auto:
                sug = suggest_placement(
                    model, poses, pl, cfg, time_budget_s=budget,
                    start_report=report_from_result(res, pl),
                )  # fmt: skip
                (n0, _), (n1, _) = (
                    placement_measure(sug.start_report),
                    placement_measure(sug.report),
                )
                if sug.improved:
                    self.apply_placement(sug.placement)
                    pl, res = sug.placement, sug.report.result
                    move = ", ".join(f"{v:+.2f}" for v in sug.offset_m)
                    head = (
                        f"**Auto placement applied**: unreachable waypoints {n0} → {n1} of "
                        f"{len(poses)} (moved ({move}) m, yaw {sug.yaw_deg:+.0f}°; "
                        f"{sug.seconds:.1f} s)"
                    )
                else:
                    head = (
                        f"**Auto placement**: no better placement found in {sug.seconds:.1f} s; "
                        f"the current one is kept ({n0} of {len(poses)} unreachable)"
                    )
                self.notify("Solve IK", head.replace("**", ""), error=not sug.improved)
            names = tuple(n for n, _ in robot_visuals(model))
            T, B = len(res.q), len(names)
            wxyz, xyz = np.zeros((T, B, 4)), np.zeros((T, B, 3))
            for k in range(T):
                bp = body_poses(model, res.q[k])
                for i, n in enumerate(names):
                    wxyz[k, i], xyz[k, i] = bp[n]
            rep = Replay(
                result=res, placement=pl, poses_mesh=poses, pen_length=pen, tool_speed=speed,
                body_names=names, body_wxyz=wxyz, body_xyz=xyz,
                run_label=str(getattr(run, "label", "")), run_id=int(getattr(run, "run_id", 0)),
                scene_name=obj.name, object_key=obj.key,
            )  # fmt: skip
            self._install_replay(rep)
            # The IK's own reachability report replaces whatever the IK folder showed before
            # (an older check or suggestion): one current result, never stale text.
            self._show_report(report_from_result(res, pl), len(poses), pl, poses, "Solve IK", head)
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
            return rep

        return self._submit("Solve IK", job)

    def check_reachability(self) -> Future:
        """Submit a reachability check at the current placement (Future → ReachReport)."""
        obj, _run, poses, pl, pen, speed = self._inputs()

        def job() -> ReachReport:
            model = self._job_model(obj, pl.scale, pen)
            rep = check_reachability(model, pl, poses, tool_speed=speed)
            self._show_report(rep, len(poses), pl, poses, "Check reachability")
            return rep

        return self._submit("Check reachability", job)

    def suggest_placement(self) -> Future:
        """Submit a placement search from the current placement (Future →
        :class:`app.robot.PlacementSuggestion`). The found placement is applied only when it
        is better than the current one by the real IK (fewer unreachable waypoints, or as many
        with lower errors); otherwise the current placement stays."""
        obj, run, poses, pl, pen, speed = self._inputs()
        budget = self.suggest_budget_s
        # A check or solve at this very placement and settings is the search's start report.
        with self._lock:
            last, last_key = self.report, self._report_key
        key = self._report_key_of(obj, run, pl, pen, speed)
        start_report = last if last is not None and last_key == key else None

        def job() -> PlacementSuggestion:
            model = self._job_model(obj, pl.scale, pen)
            sug = suggest_placement(
                model, poses, pl, IkConfig(tool_speed=speed), time_budget_s=budget,
                start_report=start_report,
            )  # fmt: skip
            if sug.improved:
                self.apply_placement(sug.placement)
            (n0, _), (n1, _) = placement_measure(sug.start_report), placement_measure(sug.report)
            T = len(poses)
            if sug.improved:
                move = ", ".join(f"{v:+.2f}" for v in sug.offset_m)
                head = (
                    f"**Suggestion applied**: unreachable waypoints {n0} → {n1} of {T} "
                    f"(moved ({move}) m, yaw {sug.yaw_deg:+.0f}°)"
                )
            elif sug.start_report.reachable:
                head = f"**Already reachable**: all {T} waypoints; the placement is kept"
            else:
                head = (
                    f"**No better placement found**: the current one is kept ({n0} of {T} "
                    "unreachable)"
                )
            head += (
                f"; {sug.tried} placements scored, {sug.verified} IK checks, {sug.seconds:.1f} s"
            )
            shown, at = (sug.report, sug.placement) if sug.improved else (sug.start_report, pl)
            self._show_report(shown, T, at, poses, "Suggest placement", head)
            self.notify("Suggest placement", head.replace("**", ""), error=not shown.reachable)
            return sug

        return self._submit("Suggest placement", job)

    def _report_key_of(self, obj, run, pl: Placement, pen: float, speed: float) -> tuple:
        return (obj.key, id(run), pl.scale, tuple(np.round(pl.T_base_object, 9)), pen, speed)

    def _show_report(
        self,
        rep: ReachReport,
        total: int,
        pl: Placement,
        poses: np.ndarray,
        source: str,
        head: str = "",
    ) -> None:
        """Show ``rep`` (the placement ``pl``) as the IK folder's one current report: it
        replaces the previous report text, and its failing waypoints are drawn red."""
        obj = self._obj
        run = getattr(self.studio, "selected_run", None)
        with self._lock:
            self.report = rep
            self._report_key = (
                None
                if obj is None
                else self._report_key_of(
                    obj, run, pl, float(self._pen_num.value), float(self._speed_num.value)
                )
            )
        stamp = time.strftime("%H:%M:%S")
        self._report_md.content = (
            (head + "\n\n" if head else "") + f"_{source}, {stamp}:_ " + reach_markdown(rep, total)
        )
        bad = np.unique(np.concatenate([rep.failing_waypoints, rep.collision_waypoints]))
        if len(bad):
            self.server.scene.add_point_cloud(
                f"{ROOT}/bad",
                points=self._lifted(pl, poses[bad.astype(int)], 0.002).astype(np.float32),
                colors=BAD_RGB,
                point_size=0.006,
                point_shape="circle",
            )
        else:
            self.server.scene.remove_by_name(f"{ROOT}/bad")

    # ------------------------------------------------------------ replay -----------------
    def _install_replay(self, rep: Replay) -> None:
        if rep.pen_length != self._draw_pen:
            self._draw_arm(rep.pen_length)
        with self._lock:
            self.replay = rep
            self._playing = False
            self._sim_t = 0.0
        res = rep.result
        T = len(res.t)
        # The trace: pen-tip positions by forward kinematics, lifted 2 mm (the planned path 1 mm)
        # so that both show next to each other on the surface.
        n = rep.placement.rotation @ _quat_to_mat(rep.poses_mesh[:, 3:])[:, :, 2].T
        trace = res.tip_positions + 0.002 * n.T
        self.server.scene.add_line_segments(
            f"{ROOT}/trace",
            _segments(trace),
            colors=TRACE_RGB,
            thickness=3.0,
            thickness_units="screen",
        )
        self._errors_md.content = (
            f"Run **{rep.run_label}** · pen {rep.pen_length:g} m · {rep.tool_speed:g} m/s\n\n"
            + errors_table(res)
        )
        with self._sync():
            self._scrub.max = max(1, T - 1)
            self._scrub.value = 0
        self._scrub.disabled = T < 2
        self._play_btn.disabled = self._pause_btn.disabled = False
        self._download_btn.disabled = False
        self.set_frame(0)

    def _clear_replay(self) -> None:
        with self._lock:
            self.replay = None
            self._playing = False
        self.report = None
        for n in ("trace", "bad", "tip"):
            self.server.scene.remove_by_name(f"{ROOT}/{n}")
        self._play_btn.disabled = self._pause_btn.disabled = True
        self._scrub.disabled = True
        self._download_btn.disabled = True
        self._errors_md.content = "_Press **Solve IK**._"
        self._report_md.content = ""
        self._time_md.content = ""

    def set_frame(self, k: int) -> None:
        """Show waypoint ``k`` of the replay (robot pose, tip marker, time line)."""
        with self._lock:
            rep = self.replay
        if rep is None:
            return
        res = rep.result
        k = int(np.clip(k, 0, len(res.t) - 1))
        self.frame = k
        with self.server.atomic():
            for i, name in enumerate(rep.body_names):
                h = self.arm.get(name)
                if h is not None:
                    h.wxyz, h.position = rep.body_wxyz[k, i], rep.body_xyz[k, i]
            self.server.scene.add_icosphere(
                f"{ROOT}/tip", radius=0.004, color=TRACE_RGB, position=res.tip_positions[k]
            )
        if int(self._scrub.value) != k:
            with self._sync():
                self._scrub.value = k
        ok = "ok" if res.waypoint_ok[k] else "**not ok**"
        self._time_md.content = (
            f"t = {res.t[k]:.2f} / {res.t[-1]:.2f} s · waypoint {k} / {len(res.t) - 1} · "
            f"{res.position_error_mm[k]:.3f} mm, {res.orientation_error_deg[k]:.3f}° ({ok})"
        )

    def _scrubbed(self) -> None:
        k = int(self._scrub.value)
        with self._lock:
            rep = self.replay
        if rep is None:
            return
        self._sim_t = float(rep.result.t[int(np.clip(k, 0, len(rep.result.t) - 1))])
        self.set_frame(k)

    def play(self) -> None:
        with self._lock:
            rep = self.replay
            if rep is None:
                raise TsvecInputError("nothing to play: press Solve IK first")
            if self.frame >= len(rep.result.t) - 1:
                self._sim_t = 0.0
            else:
                self._sim_t = float(rep.result.t[self.frame])
            self._playing = True

    def pause(self) -> None:
        with self._lock:
            self._playing = False

    @property
    def playing(self) -> bool:
        return self._playing

    def _player_loop(self) -> None:
        last = time.monotonic()
        last_poll = 0.0
        studio_closed = getattr(self.studio, "_closed", None)
        while not self._closed.wait(1.0 / 30.0):
            if isinstance(studio_closed, threading.Event) and studio_closed.is_set():
                self.close()  # the studio shut down: stop drawing into a stopped server
                break
            now = time.monotonic()
            dt, last = now - last, now
            try:
                if now - last_poll > 0.5:
                    last_poll = now
                    if not self.busy():
                        self._refresh_object()
                    elif self._job_name:
                        self._status_md.content = (
                            f"**{self._job_name}** … {now - self._job_t0:.0f} s"
                        )
                with self._lock:
                    rep, playing = self.replay, self._playing
                if rep is None or not playing:
                    continue
                t = rep.result.t
                self._sim_t += dt * float(self._speed.value)
                if self._sim_t > t[-1]:
                    if self._loop.value and t[-1] > 0:
                        self._sim_t = 0.0
                    else:
                        self._sim_t = float(t[-1])
                        self._playing = False
                k = int(np.searchsorted(t, self._sim_t, side="right") - 1)
                if k != self.frame:
                    self.set_frame(k)
            except Exception:
                log.exception("robot player (continuing)")

    # ------------------------------------------------------------ export / view ----------
    def joint_file(self, fmt: str = "json") -> tuple[str, bytes]:
        """``(file name, bytes)`` of the last replay's joint trajectory (``json`` | ``csv``)."""
        if fmt not in JOINT_FORMATS:
            raise TsvecInputError(f"joint file format '{fmt}' is not one of json, csv")
        with self._lock:
            rep = self.replay
        if rep is None:
            raise TsvecInputError("no joint trajectory yet: press Solve IK first")
        name = f"{rep.scene_name}_run{rep.run_id}_joints.{fmt}"
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / name
            if fmt == "json":
                export_joint_json(
                    path, rep.result, JOINT_NAMES, placement=rep.placement,
                    pen_length=rep.pen_length, source=f"studio {rep.scene_name} {rep.run_label}",
                )  # fmt: skip
            else:
                export_joint_csv(path, rep.result, JOINT_NAMES)
            return name, path.read_bytes()

    def _on_download(self, event) -> None:
        name, data = self.joint_file(str(self._fmt_dd.value))
        clients = (
            [event.client]
            if getattr(event, "client", None) is not None
            else list(self.server.get_clients().values())
        )
        for c in clients:
            c.send_file_download(name, data, save_immediately=True)

    def _on_view(self, event) -> None:
        client = getattr(event, "client", None)
        clients = [client] if client is not None else list(self.server.get_clients().values())
        which = str(self._view.value)
        for c in clients:
            if "object" in which:
                place = getattr(self.studio, "_place_camera", None)
                if place is not None:
                    place(c)
            else:
                self.show_robot()
                self.robot_camera(c)

    def robot_camera(self, client) -> None:
        """Point ``client``'s camera at the robot and the object."""
        wxyz, pos = root_pose(self._up_name)
        R = _quat_to_mat(wxyz)
        # From the robot's right, a little behind it: the arm and the object's side that faces
        # the robot (where the default placement expects the path) are both in view.
        look = R @ np.array([0.3, 0.0, 0.45]) + pos
        eye = R @ np.array([-0.15, -1.15, 0.95]) + pos
        client.camera.up_direction = tuple(R[:, 2])
        client.camera.position = tuple(eye)
        client.camera.look_at = tuple(look)

    def _on_studio_up(self) -> None:
        self._up_name = self._studio_up()
        self._draw_static()


def add_robot_tab(tab: Any, studio: Any) -> RobotTab:
    """The studio hook: build the Robot tab inside ``tab`` (already entered by the caller, or
    entered here) and return its :class:`RobotTab`."""
    entered = getattr(tab, "_container_id_restore", None) is not None
    with contextlib.nullcontext() if entered or tab is None else tab:
        return RobotTab(studio)
