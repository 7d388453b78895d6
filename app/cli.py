"""The ``tsvec`` command line: ``serve``, ``plan``, ``bench``, ``ik``, ``data fetch``.

Every subcommand reports bad arguments and bad files as one line on stderr with exit code 2
(never a traceback); ``TSVEC_DEBUG=1`` shows tracebacks for bug reports.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

USAGE = """usage: tsvec <command> [options]

commands:
  serve        start the planning studio (viser web app)          tsvec serve --help
  plan         plan a coverage trajectory from the command line   tsvec plan --help
  bench        run the paper's benchmark (Table I)                 tsvec bench --help
  ik           joint trajectory for a Franka Panda (MuJoCo+mink)  tsvec ik --help
  data fetch   download the benchmark scenes                      tsvec data fetch --help
"""


def _fail(msg: str, code: int = 2) -> int:
    print(f"tsvec: error: {msg}", file=sys.stderr)
    return code


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports a bad argument as one line (no usage dump) with exit code 2."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def plan_parser() -> argparse.ArgumentParser:
    from tsvec_core import METHODS

    p = OneLineParser(
        prog="tsvec plan",
        description="Plan an ergodic coverage trajectory over a surface's painted region.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "--scene",
        required=True,
        help="benchmark scene or built-in mesh NAME, or a "
        "PATH to a mesh (OBJ/PLY/STL/OFF/GLB) or a colored PLY (ROI = green channel)",
    )
    p.add_argument(
        "--mesh",
        help="mesh for the SDF of a colored-PLY scene (default: <scene>.obj "
        "beside <scene>_colored.ply, else the points and their normals)",
    )
    p.add_argument("--roi", help="colored PLY with the same points whose green channel is the ROI")
    p.add_argument(
        "--data-dir",
        help="benchmark scenes directory [env TSVEC_DATA_DIR; default "
        "../shared/benchmark_scenes next to a checkout]",
    )
    p.add_argument("--units", choices=("m", "mm", "unitless"), help="units of the file")
    p.add_argument("--method", default="tsvec", choices=METHODS)
    p.add_argument(
        "--preset",
        default="paper",
        choices=("paper", "fast"),
        help="settings preset of the method; the options below override it",
    )
    p.add_argument("--particles", type=int, help="particles (tsvec, se, batch-gn)")
    p.add_argument("--iters", type=int, help="iterations (cap for gn, batch-gn, lbfgs, ipopt)")
    p.add_argument("--steps", type=int, default=200, help="waypoints T")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--step-size", type=float, help="tsvec/se step size")
    p.add_argument("--kernel-length", type=float, help="Stein kernel length l")
    p.add_argument(
        "--kernel",
        choices=("timestep", "trajectory"),
        help="Stein kernel: the paper's "
        "per-waypoint sum, or the authors' code's whole-trajectory RBF (docs/benchmark.md)",
    )
    p.add_argument("--weights", help="w_s,w_a,w_f,w_e (default 5,3,3,0.1)")
    p.add_argument("--out", help="trajectory file to write (.json, .csv or .npz)")
    p.add_argument("--all-particles", action="store_true", help="store every particle (JSON/NPZ)")
    p.add_argument("--cache-dir", help="scene/SDF cache [env TSVEC_CACHE_DIR; ~/.cache/tsvec]")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def plan_main(argv: Sequence[str] | None = None) -> int:
    args = plan_parser().parse_args(argv)
    from tsvec_core import (
        PlanConfig,
        TsvecInputError,
        Weights,
        make_trajectory,
        plan,
        save_trajectory,
    )

    from .scenes import resolve_scene, scene_problem

    try:
        overrides = {
            k: v
            for k, v in dict(
                n_particles=args.particles,
                iters=args.iters,
                seed=args.seed,
                step=args.step_size,
                kernel_length=args.kernel_length,
            ).items()
            if v is not None
        }
        preset = PlanConfig.paper if args.preset == "paper" else PlanConfig.fast
        config = preset(args.method, **overrides)
        weights = None
        if args.weights:
            parts = args.weights.split(",")
            if len(parts) != 4:
                raise TsvecInputError("--weights needs four numbers: w_s,w_a,w_f,w_e")
            try:
                weights = Weights(*(float(x) for x in parts)).validate()
            except ValueError as exc:
                raise TsvecInputError(f"--weights: {exc}") from exc
        if args.out and os.path.splitext(args.out)[1].lower() not in (".json", ".csv", ".npz"):
            raise TsvecInputError(f"--out {args.out}: use a .json, .csv or .npz file name")
        scene = resolve_scene(
            args.scene,
            mesh=args.mesh,
            roi=args.roi,
            data_dir=args.data_dir,
            units=args.units,
            cache_dir=args.cache_dir,
        )
        if not args.quiet:
            print(
                f"scene {scene.name}: {scene.n_points} points, {scene.n_eig} modes, "
                f"units {scene.units}, scale {scene.scale:.4g}",
                file=sys.stderr,
            )
        problem, _, report = scene_problem(
            scene, steps=args.steps, weights=weights, cache_dir=args.cache_dir
        )
        if not args.quiet:
            how = "cached" if report.cached else f"{report.train_seconds:.1f} s"
            print(
                f"sdf: mean |f| {report.mean_abs_surface:.2e}, normal error "
                f"{report.mean_normal_angle_deg:.1f} deg ({how})",
                file=sys.stderr,
            )
        bar = None
        if not args.quiet:
            from tqdm import tqdm

            bar = tqdm(total=config.iters, desc=config.method, unit="it", file=sys.stderr)

        def on_progress(snap):
            if bar is not None:
                bar.n = snap.iteration
                bar.set_postfix(V=f"{float(snap.V[snap.best]):.4g}")
                bar.refresh()

        result = plan(problem, config, on_progress=on_progress, units=scene.units)
        if bar is not None:
            bar.close()
    except TsvecInputError as exc:
        return _fail(str(exc))
    print(result.message)
    for k, v in result.metrics.items():
        print(f"  {k:24s} {v:.6g}" if isinstance(v, float) else f"  {k:24s} {v}")
    if args.out:
        traj = make_trajectory(result, scene, include_particles=args.all_particles)
        save_trajectory(args.out, traj)
        print(f"wrote {args.out}")
    return 0 if result.status != "diverged" else 1


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(USAGE)
        return 0 if argv else 2
    cmd, rest = argv[0], argv[1:]
    try:
        if cmd == "plan":
            return plan_main(rest)
        if cmd == "serve":
            from .serve import serve_main

            return serve_main(rest)
        if cmd == "bench":
            from .bench import bench_main

            return bench_main(rest)
        if cmd == "ik":
            from .robot import ik_main

            return ik_main(rest)
        if cmd == "data":
            if not rest or rest[0] != "fetch":
                return _fail("usage: tsvec data fetch [options]  (see tsvec data fetch --help)")
            from .data_fetch import fetch_main

            return fetch_main(rest[1:])
    except KeyboardInterrupt:
        return 130
    except Exception as exc:  # last line of defence: one line, not a traceback
        if os.environ.get("TSVEC_DEBUG"):
            raise
        from tsvec_core import TsvecInputError

        if isinstance(exc, TsvecInputError | OSError):
            return _fail(str(exc))
        return _fail(f"{type(exc).__name__}: {exc} (set TSVEC_DEBUG=1 for a traceback)", 1)
    return _fail(f"unknown command {cmd!r}\n{USAGE}")


if __name__ == "__main__":
    sys.exit(main())
