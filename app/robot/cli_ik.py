"""``tsvec ik``: headless Panda IK replay of a planned trajectory, joint-trajectory export.

    tsvec ik TRAJ.json [--mesh MESH] [--placement JSON|"x,y,z,yaw_deg"] [--pen-length 0.1]
             [--speed 0.05] [--size-m S] [--suggest] --out JOINTS.json [--csv JOINTS.csv]

Exit codes: 0 reachable, 1 written but not reachable (errors, joint limits or collisions),
2 bad input (one-line message on stderr).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from tsvec_core._errors import TsvecInputError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line instead of usage + message, exit code 2
        raise TsvecInputError(message)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="tsvec ik", description="Panda IK replay of a tsvec trajectory.")
    p.add_argument("trajectory", help="tsvec-trajectory JSON (poses in the mesh frame)")
    p.add_argument("--out", required=True, help="joint trajectory JSON to write")
    p.add_argument("--csv", help="also write the joint trajectory as CSV")
    p.add_argument("--mesh", help="the object mesh (collision check, size, default placement)")
    p.add_argument(
        "--placement",
        help='object placement: JSON file/string {"T_base_object": wxyz_xyz|4x4} or '
        '"x,y,z,yaw_deg" (bbox centre x,y and bottom z in m, yaw about base z); '
        "default: centre 0.5 m in front of the base, bottom at 0.45 m",
    )
    p.add_argument("--up-axis", default="+y", help="mesh axis that points up (+y, -y, +z, +x)")
    p.add_argument("--pen-length", type=float, default=0.10, help="flange → tip, m (0.10)")
    p.add_argument("--speed", type=float, default=0.05, help="tool speed along the path, m/s")
    p.add_argument("--size-m", type=float, help="physical size (m) of a 'unitless' object")
    p.add_argument("--no-table", action="store_true", help="no table plane at z = 0")
    p.add_argument(
        "--suggest", action="store_true", help="if unreachable, search and print a placement"
    )
    return p


def _load_mesh(path: str):
    import trimesh

    if not Path(path).is_file():
        raise TsvecInputError(f"--mesh: file not found: {path}")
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
    from ._reach import replay_ik, suggest_placement
    from ._trajectory import read_trajectory

    traj = read_trajectory(args.trajectory)
    if not (np.isfinite(args.speed) and args.speed > 0):
        raise TsvecInputError(f"--speed: must be positive, got {args.speed}")
    mesh = _load_mesh(args.mesh) if args.mesh else None
    bounds = (
        mesh.bounds
        if mesh is not None
        else np.stack([traj.positions.min(0), traj.positions.max(0)])
    )
    extent = float(np.max(bounds[1] - bounds[0]))
    scale = unit_scale(traj.units, size_m=args.size_m, extent=extent)
    if args.placement:
        placement = parse_placement(args.placement, bounds, scale, up_axis=args.up_axis)
    else:
        placement = default_placement(bounds, scale, up_axis=args.up_axis)
    model = load_panda(
        args.pen_length,
        object_mesh=mesh,
        object_scale=scale,
        table_z=None if args.no_table else 0.0,
    )
    result = replay_ik(model, placement, traj.poses, tool_speed=args.speed)
    print(f"{args.trajectory}: units {traj.units} (x{scale:g} to m), pen {args.pen_length} m")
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
    if not result.reachable and args.suggest:
        sug = suggest_placement(model, traj.poses, placement)
        verdict = "reachable" if sug.found else "best found, still NOT reachable"
        print(
            f"suggested placement ({verdict}; {sug.tried} tried in {sug.seconds:.1f} s): "
            f"move {sug.offset_m.round(3).tolist()} m, yaw {sug.yaw_deg:g} deg ->"
        )
        import json

        print(json.dumps(sug.placement.to_dict()))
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
