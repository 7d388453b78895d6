"""``tsvec ik``: headless Panda IK replay of a planned trajectory, joint-trajectory export.

    tsvec ik TRAJ.json [--mesh MESH] [--placement auto|default|JSON|"x,y,z,yaw_deg"]
             [--pen-length 0.1] [--speed 0.05] [--size-m S] [--suggest] [--search-time 5]
             --out JOINTS.json [--csv JOINTS.csv] [--video REPLAY.mp4 [--video-size 640x480]
             [--video-fps 30] [--video-speed 1]]

Exit codes: 0 reachable, 1 written but not reachable (errors, joint limits or collisions),
2 bad input or a video that cannot be made (one-line message on stderr, nothing written).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from tsvec_core import TsvecInputError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line instead of usage + message, exit code 2
        raise TsvecInputError(message)


EPILOG = """placement:
  auto      (default) the default placement; if some waypoints are not reachable there, a
            search (<= --search-time s) for an upright move and yaw of the object that makes
            fewer of them unreachable (or the same number with lower errors); the best is used,
            never a worse one. The placement used is printed and stored in JOINTS.json.
  default   bounding-box centre 0.5 m in front of the base, bottom at 0.45 m, mesh --up-axis up
  JSON      a file or string {"T_base_object": wxyz_xyz or 4x4, "scale": ...}
  x,y,z,yaw bounding-box centre x, y and bottom z (m), yaw about base z (deg); a value that
            starts with '-' needs '=': --placement=-0.1,0.4,0.3,90

exit codes:
  0  every waypoint reachable (errors <= 1 mm / 1 deg, joint limits, no collision)
  1  files written, but the trajectory is not reachable at the placement used
  2  bad input, or the video cannot be made (no OpenGL backend / encoder): one line on
     stderr, nothing written (both are checked before the IK; should encoding fail later,
     the joint files stay and the partial video is removed)
"""


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="tsvec ik",
        description="Panda IK replay of a tsvec trajectory.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("trajectory", help="tsvec-trajectory JSON (poses in the mesh frame)")
    p.add_argument("--out", required=True, help="joint trajectory JSON to write")
    p.add_argument("--csv", help="also write the joint trajectory as CSV")
    p.add_argument(
        "--mesh",
        help="the object mesh (collision check, size, default placement): a file, or a "
        "built-in mesh's name (pot, builtin:pot)",
    )
    p.add_argument(
        "--placement",
        default="auto",
        help="auto (default), default, JSON or x,y,z,yaw_deg: see 'placement' below",
    )
    p.add_argument("--up-axis", default="+y", help="mesh axis that points up (+y, -y, +z, +x)")
    p.add_argument("--pen-length", type=float, default=0.10, help="flange → tip, m (0.10)")
    p.add_argument("--speed", type=float, default=0.05, help="tool speed along the path, m/s")
    p.add_argument("--size-m", type=float, help="physical size (m) of a 'unitless' object")
    p.add_argument("--no-table", action="store_true", help="no table plane at z = 0")
    p.add_argument(
        "--suggest",
        action="store_true",
        help="with an explicit --placement that is not reachable: search and print a better "
        "one (not used)",
    )
    p.add_argument(
        "--search-time",
        type=float,
        default=5.0,
        help="time budget (s) of the placement search (default: 5)",
    )
    p.add_argument("--video", help="also write an MP4 of the replay (MuJoCo offscreen)")
    p.add_argument("--video-size", default="640x480", help="WIDTHxHEIGHT (default: 640x480)")
    p.add_argument("--video-fps", type=float, default=30.0, help="frames/s (default: 30)")
    p.add_argument(
        "--video-speed",
        type=float,
        default=1.0,
        help="playback speed against the IK time stamps (default: 1, real time)",
    )
    return p


def _resolve_mesh(spec: str) -> str:
    """``--mesh``: a file, or a built-in mesh by name (``pot`` or ``builtin:pot``) when no such
    file exists; the error lists the built-ins."""
    is_builtin = spec.lower().startswith("builtin:")
    if not is_builtin and Path(spec).is_file():
        return spec
    from app.scenes import builtin_meshes
    from static_meshes import MESH_DIR

    name = spec.split(":", 1)[1].strip() if is_builtin else spec
    meshes = builtin_meshes()
    if name in meshes and (MESH_DIR / meshes[name]["file"]).is_file():
        path = MESH_DIR / meshes[name]["file"]
        print(f"--mesh {spec}: built-in mesh {path}")
        return str(path)
    known = ", ".join(sorted(meshes)) or "none"
    raise TsvecInputError(f"--mesh: no file {spec} and no built-in mesh of that name ({known})")


def _load_mesh(spec: str):
    import trimesh

    path = _resolve_mesh(spec)
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as e:  # trimesh raises many types on bad files
        raise TsvecInputError(f"--mesh {path}: cannot read mesh ({e})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise TsvecInputError(f"--mesh {path}: no triangles")
    return mesh


def run_ik(args: argparse.Namespace) -> int:
    from ._export import export_joint_csv, export_joint_json
    from ._model import load_panda
    from ._placement import default_placement, parse_placement, unit_scale
    from ._reach import IkConfig, check_reachability, suggest_placement
    from ._trajectory import read_trajectory

    traj = read_trajectory(args.trajectory)
    if not (np.isfinite(args.speed) and args.speed > 0):
        raise TsvecInputError(f"--speed: must be positive, got {args.speed}")
    if not (np.isfinite(args.search_time) and args.search_time >= 0):
        raise TsvecInputError(f"--search-time: must be >= 0 s, got {args.search_time}")
    mesh = _load_mesh(args.mesh) if args.mesh else None
    bounds = (
        mesh.bounds
        if mesh is not None
        else np.stack([traj.positions.min(0), traj.positions.max(0)])
    )
    extent = float(np.max(bounds[1] - bounds[0]))
    scale = unit_scale(traj.units, size_m=args.size_m, extent=extent)
    if args.video:
        from ._ik import time_stamps
        from ._placement import poses_to_tool_targets
        from ._video import MAX_FRAMES, check_video_backend, validate_video_args

        # Time stamps do not depend on a rigid placement: check the frame count now.
        t_end = time_stamps(
            poses_to_tool_targets(default_placement(bounds, scale), traj.Ts_mesh_waypoint),
            IkConfig(tool_speed=args.speed),
        )[-1]
        validate_video_args(args.video_size, args.video_fps, args.video_speed, t_end, MAX_FRAMES)
        if not str(args.video).lower().endswith(".mp4"):
            raise TsvecInputError(f"--video: the file name must end in .mp4, got {args.video}")
        if not Path(args.video).resolve().parent.is_dir():
            raise TsvecInputError(f"--video: folder not found: {Path(args.video).parent}")
        check_video_backend()  # before the IK: nothing is written when it cannot be made
    mode = args.placement.strip().lower()
    if mode in ("auto", "default"):
        placement = default_placement(bounds, scale, up_axis=args.up_axis)
    else:
        placement = parse_placement(args.placement, bounds, scale, up_axis=args.up_axis)
    model = load_panda(
        args.pen_length,
        object_mesh=mesh,
        object_scale=scale,
        table_z=None if args.no_table else 0.0,
    )
    cfg = IkConfig(tool_speed=args.speed)
    report = check_reachability(model, placement, traj.Ts_mesh_waypoint, cfg)
    print(f"{args.trajectory}: units {traj.units} (x{scale:g} to m), pen {args.pen_length} m")
    search = mode == "auto" or args.suggest
    if not report.reachable and search:
        sug = suggest_placement(
            model, traj.Ts_mesh_waypoint, placement, cfg, time_budget_s=args.search_time,
            start_report=report,
        )  # fmt: skip
        print(f"placement search: {sug.summary()}")
        if mode == "auto":
            placement, report = sug.placement, sug.report
            print("placement: " + ("the search's (auto)" if sug.improved else "default (auto)"))
        elif sug.improved:
            print("suggested placement (not used; pass it with --placement):")
            print(json.dumps(sug.placement.to_dict()))
    else:
        print(f"placement: {mode if mode in ('auto', 'default') else 'given'}")
    result = report.result
    print(result.summary())
    if mesh is None:
        print("note: no --mesh given, so no robot-object collision check")
    export_joint_json(
        args.out,
        result,
        placement=placement,
        pen_length=args.pen_length,
        source=str(args.trajectory),
    )
    print(f"wrote {args.out}")
    if args.csv:
        export_joint_csv(args.csv, result)
        print(f"wrote {args.csv}")
    if args.video:
        from ._video import render_replay

        n = int(result.t[-1] / args.video_speed * args.video_fps) + 1
        print(f"rendering {args.video}: {n} frames (software OpenGL: about 0.1-0.3 s each)...")
        try:
            info = render_replay(
                result, model, placement, args.video, size=args.video_size,
                fps=args.video_fps, speed=args.video_speed,
            )  # fmt: skip
        except (OSError, RuntimeError, ValueError) as e:  # encoder or GL failure mid-way
            Path(args.video).unlink(missing_ok=True)
            msg = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise TsvecInputError(f"--video {args.video}: not written ({msg})") from None
        print(
            f"wrote {args.video} ({info.frames} frames, {info.width}x{info.height}, "
            f"{info.duration_s:.1f} s at {info.fps:g} fps, {info.backend}, {info.seconds:.0f} s)"
        )
    return 0 if result.reachable else 1


def ik_main(argv: list[str] | None = None) -> int:
    """Entry point of ``tsvec ik``; returns the exit code (2 on bad input)."""
    try:
        args = _parser().parse_args(argv)
        return run_ik(args)
    except TsvecInputError as e:
        print(f"tsvec ik: error: {e}", file=sys.stderr)
        return 2
    except SystemExit as e:  # --help
        return int(e.code or 0)


if __name__ == "__main__":
    sys.exit(ik_main())
