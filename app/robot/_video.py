"""An MP4 of an IK replay: MuJoCo offscreen rendering (EGL or OSMesa) encoded with ffmpeg.

``render_replay(result, model, placement, "replay.mp4")`` draws the Panda, the pen, the object
(its exact mesh) and the table from a camera beside the robot, with the planned path (orange),
the pen-tip trace so far (magenta), the tip (green, red on a waypoint that is not ok) and a line
of text (time, waypoint, errors). Frames are taken at ``fps`` along the IK time stamps, sped up
by ``speed``; joints are interpolated linearly between waypoints.

**OpenGL.** MuJoCo needs an offscreen OpenGL context. ``MUJOCO_GL`` is honoured when it names
``egl``, ``osmesa`` or ``glfw``; otherwise EGL is tried (Mesa's software rasteriser works without
a GPU or display: Debian ``libegl1 libegl-mesa0 libgl1-mesa-dri``), then OSMesa
(``libosmesa6``). The context is created here, not through ``mujoco.Renderer``, because
``mujoco`` reads ``MUJOCO_GL`` once at import, before this module can choose.

**Encoder.** ``imageio-ffmpeg`` (the ``video`` extra; its wheel ships an ffmpeg binary) writes
H.264 in yuv420p, which browsers and phones play. Width and height must be even; multiples of
16 avoid ffmpeg's rescaling.
"""

from __future__ import annotations

import importlib
import os
import time
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from tsvec_core import TsvecInputError

from ._ik import IkResult
from ._model import PandaModel, load_panda
from ._placement import Placement

PATH_RGBA = (1.0, 0.45, 0.0, 1.0)
TRACE_RGBA = (0.8, 0.0, 0.8, 1.0)
TIP_OK_RGBA = (0.1, 0.8, 0.2, 1.0)
TIP_BAD_RGBA = (0.95, 0.1, 0.1, 1.0)
MAX_SEGMENTS = 600  # per polyline drawn (path, trace): longer ones are subsampled
MAX_FRAMES = 20_000


class VideoUnavailable(TsvecInputError):
    """No OpenGL backend or no encoder: the video cannot be made on this machine."""


@dataclass(frozen=True)
class VideoInfo:
    """What :func:`render_replay` wrote."""

    path: Path
    frames: int
    width: int
    height: int
    fps: float
    duration_s: float
    backend: str
    seconds: float


def _gl_context(width: int, height: int):
    """An offscreen OpenGL context (made current) and the backend's name."""
    want = os.environ.get("MUJOCO_GL", "").strip().lower()
    names = [want] if want in ("egl", "osmesa", "glfw") else ["egl", "osmesa"]
    errors = []
    for name in names:
        try:
            mod = importlib.import_module(f"mujoco.{name}")
            ctx = mod.GLContext(width, height)
            ctx.make_current()
            return ctx, name
        except Exception as e:  # missing libraries raise ImportError, OSError, GL errors...
            errors.append(f"{name}: {type(e).__name__}: {e}".splitlines()[0][:200])
    raise VideoUnavailable(
        "no OpenGL backend for offscreen rendering ("
        + "; ".join(errors)
        + "); install Debian's libegl1 libegl-mesa0 libgl1-mesa-dri (EGL) or libosmesa6"
    )


def _encoder():
    try:
        import imageio_ffmpeg
    except ImportError:
        raise VideoUnavailable(
            "the MP4 encoder is not installed: pip install 'tsvec[video]' (imageio-ffmpeg)"
        ) from None
    return imageio_ffmpeg


def check_video_backend(width: int = 64, height: int = 48) -> str:
    """Raise :class:`VideoUnavailable` (one line) unless a video can be made; returns the GL
    backend's name. Cheap enough to run before a long IK."""
    _encoder()
    ctx, name = _gl_context(width, height)
    ctx.free()
    return name


def _parse_size(size: str | tuple[int, int]) -> tuple[int, int]:
    if isinstance(size, str):
        try:
            w, h = (int(v) for v in size.lower().split("x"))
        except ValueError:
            raise TsvecInputError(f"video size: expected WIDTHxHEIGHT, got {size!r}") from None
    else:
        w, h = (int(v) for v in size)
    if not (16 <= w <= 3840 and 16 <= h <= 2160) or w % 2 or h % 2:
        raise TsvecInputError(f"video size: even numbers in 16..3840 x 16..2160, got {w}x{h}")
    return w, h


def validate_video_args(
    size: str | tuple[int, int], fps: float, speed: float, duration_s: float, max_frames: int
) -> tuple[int, int, int]:
    """Check the video settings for a replay of ``duration_s`` seconds; returns
    ``(width, height, frames)`` or raises :class:`TsvecInputError` (one line)."""
    w, h = _parse_size(size)
    if not (np.isfinite(fps) and 1 <= fps <= 120):
        raise TsvecInputError(f"video fps: must be in [1, 120], got {fps}")
    if not (np.isfinite(speed) and 0.01 <= speed <= 1000):
        raise TsvecInputError(f"video speed: must be in [0.01, 1000], got {speed}")
    n = max(1, int(np.floor(duration_s / speed * fps)) + 1)
    if n > max_frames:
        raise TsvecInputError(
            f"video: {n} frames ({duration_s / speed:.0f} s at {fps:g} fps) is more than "
            f"{max_frames}; raise the speed: --video-speed {duration_s * fps / max_frames:.2g}"
        )
    return w, h, n


def _add_line(scn, a, b, width_px, rgba) -> None:
    if scn.ngeom >= scn.maxgeom:
        return
    g = scn.geoms[scn.ngeom]
    mujoco.mjv_initGeom(
        g, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3), np.eye(3).ravel(),
        np.asarray(rgba, np.float32),
    )  # fmt: skip
    mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, width_px, np.asarray(a), np.asarray(b))
    scn.ngeom += 1


def _add_sphere(scn, p, radius, rgba) -> None:
    if scn.ngeom >= scn.maxgeom:
        return
    mujoco.mjv_initGeom(
        scn.geoms[scn.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE, np.array([radius, 0, 0]),
        np.asarray(p, float), np.eye(3).ravel(), np.asarray(rgba, np.float32),
    )  # fmt: skip
    scn.ngeom += 1


def _add_box(scn, centre, half, rgba) -> None:
    if scn.ngeom >= scn.maxgeom:
        return
    mujoco.mjv_initGeom(
        scn.geoms[scn.ngeom], mujoco.mjtGeom.mjGEOM_BOX, np.asarray(half, float),
        np.asarray(centre, float), np.eye(3).ravel(), np.asarray(rgba, np.float32),
    )  # fmt: skip
    scn.ngeom += 1


def _stand_box(rm: PandaModel, placement: Placement | None):
    """(centre, half sizes, rgba) of a stand from the table up to the object's bottom, as the
    studio draws it (the placement's height needs something to stand on), or None."""
    if placement is None or rm.object_mesh is None:
        return None
    v = np.asarray(rm.object_mesh.convex_hull.vertices) @ placement.rotation.T
    v = v + placement.translation
    lo, hi = v.min(0), v.max(0)
    z0 = rm.table_z if rm.table_z is not None else 0.0
    if lo[2] - z0 < 0.01:
        return None
    c = np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), 0.5 * (lo[2] + z0)])
    half = np.array([0.5 * (hi[0] - lo[0]) * 0.9, 0.5 * (hi[1] - lo[1]) * 0.9, 0.5 * (lo[2] - z0)])
    return c, half, (0.72, 0.63, 0.52, 1.0)


def _polyline(scn, pts: np.ndarray, width_px: float, rgba) -> None:
    """Line segments through ``pts`` (lines, not capsules: 400 capsules double the software
    rendering time of a frame)."""
    step = max(1, int(np.ceil((len(pts) - 1) / MAX_SEGMENTS)))
    p = pts[::step]
    if len(pts) and not np.array_equal(p[-1], pts[-1]):
        p = np.vstack([p, pts[-1]])
    for a, b in zip(p[:-1], p[1:], strict=True):
        if np.linalg.norm(b - a) > 1e-9:
            _add_line(scn, a, b, width_px, rgba)


def render_replay(
    result: IkResult,
    model: PandaModel,
    placement: Placement | None,
    path: str | Path,
    *,
    size: str | tuple[int, int] = (640, 480),
    fps: float = 30.0,
    speed: float = 1.0,
    max_frames: int = MAX_FRAMES,
) -> VideoInfo:
    """Write an MP4 of ``result`` (the joints of :func:`app.robot.replay_ik`) to ``path``.

    Args:
        model: the model the IK ran with (pen length, object mesh and scale, table).
        placement: the object's placement (None: no object drawn).
        size: ``(width, height)`` or ``"WxH"`` in pixels (even numbers).
        fps: frames per second; speed: playback speed against the IK time stamps.
        max_frames: refuse longer videos (raise ``speed`` or lower ``fps``).
    """
    t_start = time.perf_counter()
    t = np.asarray(result.t, float)
    w, h, n_frames = validate_video_args(size, fps, speed, float(t[-1]), max_frames)
    duration = float(t[-1]) / speed
    path = Path(path)
    if path.suffix.lower() != ".mp4":
        raise TsvecInputError(f"video: the file name must end in .mp4, got {path.name}")
    if not path.parent.exists():
        raise TsvecInputError(f"video: folder not found: {path.parent}")
    ffmpeg = _encoder()

    rm = load_panda(
        model.pen_length,
        object_mesh=None if model.object_mesh is None or placement is None else model.object_mesh,
        object_scale=1.0,  # object_mesh is already in metres
        table_z=model.table_z,
        for_rendering=True,
    )
    m, d = rm.model, rm.data
    m.vis.global_.offwidth, m.vis.global_.offheight = w, h
    if placement is not None:
        rm.set_object_pose(placement.T_base_mesh)
    ctx, backend = _gl_context(w, h)
    writer = None
    try:
        con = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, con)
        scn = mujoco.MjvScene(m, maxgeom=2 * MAX_SEGMENTS + 1000)
        opt, pert = mujoco.MjvOption(), mujoco.MjvPerturb()
        cam = _camera(result, placement)
        rect = mujoco.MjrRect(0, 0, w, h)
        rgb = np.empty((h, w, 3), np.uint8)
        stand = _stand_box(rm, placement)
        tips = np.asarray(result.tip_positions, float)
        planned = np.asarray(result.targets, float)[:, 4:]
        writer = ffmpeg.write_frames(
            str(path), (w, h), fps=fps, codec="libx264", pix_fmt_in="rgb24",
            pix_fmt_out="yuv420p", quality=7, macro_block_size=2, ffmpeg_log_level="error",
        )  # fmt: skip
        writer.send(None)
        for i in range(n_frames):
            tau = min(i / fps * speed, float(t[-1]))
            k = int(np.clip(np.searchsorted(t, tau, side="right") - 1, 0, len(t) - 1))
            if k + 1 < len(t) and t[k + 1] > t[k]:
                u = (tau - t[k]) / (t[k + 1] - t[k])
                q = (1 - u) * result.q[k] + u * result.q[k + 1]
            else:
                q = result.q[k]
            d.qpos[: len(q)] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mjv_updateScene(m, d, opt, pert, cam, mujoco.mjtCatBit.mjCAT_ALL, scn)
            if stand is not None:
                _add_box(scn, *stand)
            _polyline(scn, planned, 2.0, PATH_RGBA)
            _polyline(scn, np.vstack([tips[: k + 1], d.site_xpos[rm.tool_site_id]]), 3.0,
                      TRACE_RGBA)  # fmt: skip
            ok = bool(result.waypoint_ok[k])
            _add_sphere(scn, d.site_xpos[rm.tool_site_id], 0.004,
                        TIP_OK_RGBA if ok else TIP_BAD_RGBA)  # fmt: skip
            mujoco.mjr_render(rect, scn, con)
            labels = "time\nwaypoint\nerror" + ("\nspeed" if speed != 1 else "")
            values = (
                f"{tau:.2f} / {t[-1]:.2f} s\n{k} / {len(t) - 1}\n"
                f"{result.position_error_mm[k]:.2f} mm, {result.orientation_error_deg[k]:.2f} deg"
                + ("" if ok else "  NOT OK")
                + (f"\nx{speed:g}" if speed != 1 else "")
            )
            mujoco.mjr_overlay(
                mujoco.mjtFont.mjFONT_NORMAL, mujoco.mjtGridPos.mjGRID_TOPLEFT, rect, labels,
                values, con,
            )  # fmt: skip
            mujoco.mjr_readPixels(rgb, None, rect, con)
            writer.send(np.ascontiguousarray(rgb[::-1]).tobytes())
        writer.close()
        writer = None
        con.free()
    finally:
        if writer is not None:
            writer.close()
        ctx.free()
    return VideoInfo(path, n_frames, w, h, fps, duration, backend, time.perf_counter() - t_start)


def _camera(result: IkResult, placement: Placement | None) -> mujoco.MjvCamera:
    """A free camera from the robot's right, a little behind it, framing arm and path."""
    pts = np.asarray(result.targets, float)[:, 4:]
    centre = 0.5 * (pts.min(0) + pts.max(0))
    base = np.array([0.0, 0.0, 0.45])
    look = 0.5 * (centre + base)
    span = max(0.9, float(np.linalg.norm(centre[:2])) + 0.6)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = look
    cam.distance = 1.5 * span
    cam.azimuth = float(np.rad2deg(np.arctan2(centre[1], centre[0]))) - 115.0
    cam.elevation = -22.0
    return cam
