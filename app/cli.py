"""The ``tsvec`` command line: ``serve``, ``plan``, ``bench``, ``ik``, ``data fetch``.

Every subcommand reports bad arguments and bad files as one line on stderr with exit code 2
(never a traceback); ``TSVEC_DEBUG=1`` shows tracebacks for bug reports.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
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
        if message.startswith("argument --") and message.endswith("expected one argument"):
            # argparse reads a value that starts with '-' (--weights -1,1,1,1) as an option.
            opt = message.split()[1].split("/")[0].rstrip(":")
            message += f" (a value that starts with '-' must be attached: {opt}=VALUE)"
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class DefaultsHelpFormatter(argparse.HelpFormatter):
    """Appends ``(default: X)`` to an option's help when it has a real default.

    Unlike argparse's ArgumentDefaultsHelpFormatter it never prints ``(default: None)`` (an
    option without a fixed default says in its help what happens) nor a second default after
    a help text that already names one, and it leaves flags (``store_true``) alone.
    """

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        d = action.default
        if d is None or d is argparse.SUPPRESS or isinstance(d, bool) or "default" in text:
            return text
        if not action.option_strings:
            return text
        return f"{text} (default: %(default)s)"


def _preset_table() -> str:
    """The fast / paper values of every method's settings, for ``tsvec plan --help``."""
    from tsvec_core import METHODS

    from . import defaults

    rows = [
        f"presets (--preset {'|'.join(defaults.PRESETS)}; default {defaults.PRESET}), "
        "each value as fast / paper:",
        f"  steps T: {defaults.steps('fast')} / {defaults.steps('paper')} (every method)",
    ]
    for m, spec in METHODS.items():
        f, p = defaults.plan_config(m, "fast"), defaults.plan_config(m, "paper")
        parts = [f"{f.iters} / {p.iters} iterations"]
        if f.n_particles > 1 or p.n_particles > 1:
            parts.insert(0, f"{f.n_particles} / {p.n_particles} particles")
        if spec.stein:
            parts.append(f"step {f.step:g} / {p.step:g}, kernel length {f.kernel_length:g}")
        if f.time_limit or p.time_limit:
            parts.append(f"time limit {f.time_limit:g} / {p.time_limit:g} s")
        rows.append(f"  {m}: {spec.label}, {spec.summary}\n      {', '.join(parts)}")
    return "\n".join(rows)


#: ``tsvec plan`` options that name a PlanConfig setting: option dest -> config field.
PLAN_SETTING_OPTIONS = {
    "particles": "n_particles",
    "iters": "iters",
    "seed": "seed",
    "step_size": "step",
    "kernel_length": "kernel_length",
    "kernel": "kernel",
    "variant": "variant",
    "step_control": "step_control",
    "polish": "polish",
    "polish_after": "polish_after",
    "repulsion_half_life": "repulsion_half_life",
    "stop_window": "stop_window",
    "stop_tol": "stop_tol",
    "time_limit": "time_limit",
}


def plan_overrides(args: argparse.Namespace) -> dict:
    """The PlanConfig settings named on the command line (unset options keep the preset's)."""
    out = {}
    for dest, field in PLAN_SETTING_OPTIONS.items():
        v = getattr(args, dest)
        if v is not None:
            out[field] = v
    return out


#: ``tsvec plan`` options that name a ``make_problem`` setting (not a PlanConfig one): option
#: dest -> keyword. They are recorded beside the PlanConfig in the trajectory file's "config".
PLAN_PROBLEM_OPTIONS = {"sdf_eval": "sdf_eval"}


def problem_overrides(args: argparse.Namespace) -> dict:
    """The ``make_problem`` settings of the command line (each option has the app's default)."""
    return {kw: getattr(args, dest) for dest, kw in PLAN_PROBLEM_OPTIONS.items()}


def plan_trajectory(result, scene, args: argparse.Namespace):
    """The trajectory file of a ``tsvec plan`` run: the core's, its "config" holding the
    PlanConfig and the problem settings of the command line (:data:`PLAN_PROBLEM_OPTIONS`)."""
    from tsvec_core import make_trajectory

    traj = make_trajectory(result, scene, include_particles=args.all_particles)
    return dataclasses.replace(traj, config={**traj.config, **problem_overrides(args)})


def plan_parser() -> argparse.ArgumentParser:
    p = OneLineParser(
        prog="tsvec plan",
        description="Plan an ergodic coverage trajectory over a surface's painted region.",
        epilog=_preset_table(),
        formatter_class=lambda prog: _RawEpilogFormatter(prog, max_help_position=32),
    )
    _add_scene_options(p)
    _add_method_options(p)
    _add_stein_options(p)
    _add_run_options(p)
    return p


def _add_scene_options(p: argparse.ArgumentParser) -> None:
    from .scenes import data_dir_help

    p.add_argument(
        "--scene",
        required=True,
        help="a scene: builtin:NAME (built-in mesh), bench:NAME (benchmark scene), a bare NAME "
        "(whichever exists; the benchmark scene when both do, and it says which), or a PATH to "
        "a mesh (OBJ/PLY/STL/OFF/GLB) or a colored PLY (ROI = green channel)",
    )
    p.add_argument(
        "--mesh",
        help="mesh for the SDF of a colored-PLY scene (default: <scene>.obj "
        "beside <scene>_colored.ply, else the points and their normals)",
    )
    p.add_argument("--roi", help="colored PLY with the same points whose green channel is the ROI")
    p.add_argument(
        "--data-dir",
        help="benchmark scenes folder, or one with benchmark_scenes/ and meshes/ "
        f"(default: {data_dir_help()})",
    )
    p.add_argument(
        "--units",
        choices=("m", "mm", "unitless"),
        help="units of the file (default: the file's or built-in mesh's, else unitless)",
    )


def _add_method_options(p: argparse.ArgumentParser) -> None:
    """The method, its preset and the settings every method has (from the registry)."""
    from tsvec_core import METHODS, SDF_EVALS, PlanConfig

    from . import defaults

    base = PlanConfig()
    p.add_argument(
        "--method", default=defaults.METHOD, choices=tuple(METHODS), help="planner (listed below)"
    )
    particle_methods = ", ".join(m for m, spec in METHODS.items() if spec.particles)
    capped_methods = ", ".join(m for m, spec in METHODS.items() if not spec.stein)
    p.add_argument(
        "--preset",
        default=defaults.PRESET,
        choices=defaults.PRESETS,
        help="settings preset of the method (values below); the options below override it",
    )
    p.add_argument(
        "--particles",
        type=int,
        help=f"particles of {particle_methods} (default: the preset's)",
    )
    p.add_argument(
        "--iters",
        type=int,
        help=f"iterations (a cap for {capped_methods}) (default: the preset's)",
    )
    p.add_argument("--steps", type=int, help="waypoints T (default: the preset's)")
    p.add_argument(
        "--sdf-eval",
        choices=SDF_EVALS,
        default=defaults.SDF_EVAL,
        help="how the energy evaluates the neural SDF: grid (its 128³ tricubic fit, 5-7x "
        "cheaper per waypoint) or network (the MLP itself); recorded in the file's config",
    )
    p.add_argument("--seed", type=int, default=base.seed, help="seed of the initial noise")


def _add_stein_options(p: argparse.ArgumentParser) -> None:
    """Settings of the Stein methods (tsvec, se) and of TSVEC's update rule."""
    from tsvec_core import VARIANTS, PlanConfig

    base = PlanConfig()
    p.add_argument("--step-size", type=float, help="tsvec/se step size (default: the preset's)")
    p.add_argument(
        "--kernel-length", type=float, help="Stein kernel length l (default: the preset's)"
    )
    p.add_argument(
        "--kernel",
        choices=("timestep", "trajectory"),
        help="Stein kernel: the paper's per-waypoint sum, or the authors' code's "
        "whole-trajectory RBF (docs/benchmark.md) (default: the preset's)",
    )
    p.add_argument(
        "--variant",
        choices=tuple(VARIANTS),
        help="TSVEC/SE update: robust (convergent: step control, polish, stopping rule) or "
        "paper (the paper's literal update, run to the cap); docs/formulation.md "
        f"(default: {base.variant})",
    )
    p.add_argument(
        "--step-control",
        action=argparse.BooleanOptionalAction,
        help="tsvec: per-particle accept/reject with Levenberg-Marquardt damping "
        "(default: the variant's)",
    )
    p.add_argument(
        "--polish",
        action=argparse.BooleanOptionalAction,
        help="tsvec: finish with independent damped Gauss-Newton steps once the particles "
        "stop interacting or stagnate (default: the variant's)",
    )
    p.add_argument(
        "--polish-after",
        type=float,
        help="tsvec: start the polish at this fraction of --iters at the latest "
        "(default: the variant's)",
    )
    p.add_argument(
        "--repulsion-half-life",
        type=float,
        help="tsvec/se: halve the kernel repulsion every this many iterations, 0 = constant "
        "(default: the variant's)",
    )
    p.add_argument(
        "--stop-window",
        type=int,
        help="tsvec/se: stop when the best V improved by less than --stop-tol over this many "
        "iterations, 0 = run to the cap (default: the variant's)",
    )
    p.add_argument(
        "--stop-tol",
        type=float,
        help="relative tolerance of --stop-window (default: the variant's)",
    )


def _add_run_options(p: argparse.ArgumentParser) -> None:
    from tsvec_core import Weights

    from . import defaults

    w = Weights()
    p.add_argument(
        "--time-limit",
        type=float,
        help="wall-time budget in seconds: stop there and return the best so far "
        "(default: none; ipopt: the preset's)",
    )
    p.add_argument(
        "--weights",
        help=f"w_s,w_a,w_f,w_e (default: {w.smooth:g},{w.align:g},{w.attach:g},{w.ergodic:g})",
    )
    p.add_argument("--out", help="trajectory file to write (.json, .csv or .npz)")
    p.add_argument("--all-particles", action="store_true", help="store every particle (JSON/NPZ)")
    p.add_argument(
        "--cache-dir",
        help="scene/SDF caches, shared with tsvec serve and tsvec bench; the JAX compilation "
        f"cache is its jax/ folder [env TSVEC_CACHE_DIR] (default: {defaults.cache_dir()})",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")


class _RawEpilogFormatter(DefaultsHelpFormatter):
    """Keeps the epilog's line breaks (the preset table)."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        return "\n".join(indent + line for line in text.splitlines())


class _PlanProgress:
    """``tsvec plan``'s progress bar: "compiling…" until the first chunk returns, then a tqdm
    bar whose rate and ETA count only the iterations after compilation (the first chunk's wall
    time is mostly JIT compilation; counting it made the first ETA hours long)."""

    def __init__(self, method: str, total: int, stream=None) -> None:
        self.method, self.total = method, int(total)
        self.stream = stream if stream is not None else sys.stderr
        self.bar = None
        self.t0 = time.perf_counter()
        self.stream.write(f"{method}: compiling… (the first run only; cached afterwards)\n")
        self.stream.flush()

    def __call__(self, snap) -> None:
        V = f"{float(snap.best_V[snap.best]):.4g}"
        if self.bar is None:
            from tqdm import tqdm

            self.stream.write(
                f"{self.method}: compiled and ran the first chunk in "
                f"{time.perf_counter() - self.t0:.1f} s\n"
            )
            # ``initial``: tqdm's rate is (n - initial) / elapsed since here.
            self.bar = tqdm(
                total=self.total,
                initial=int(snap.iteration),
                desc=self.method,
                unit="it",
                file=self.stream,
                postfix={"V": V},
            )
            return
        self.bar.set_postfix(V=V, refresh=False)
        self.bar.update(max(int(snap.iteration) - self.bar.n, 0))

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _check_out(out: str) -> None:
    """Fail at once if ``--out`` cannot be written: its folder must exist (one inside the
    working directory is created when needed, never one elsewhere) and take a new file."""
    import tempfile

    from tsvec_core import TsvecInputError

    path = os.path.abspath(out)
    folder = os.path.dirname(path)
    if os.path.isdir(path):
        raise TsvecInputError(f"--out {out}: is a folder; give a file name")
    if not os.path.isdir(folder):
        inside = os.path.commonpath([folder, os.getcwd()]) == os.getcwd()
        if not inside or os.path.exists(folder):
            raise TsvecInputError(
                f"--out {out}: the folder {folder} does not exist (create it first)"
            )
        os.makedirs(folder)  # a sub-folder of the working directory, as asked
    try:  # the folder must accept a new file (/proc, read-only mounts, permissions)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".tsvec-out-check-"):
            pass
    except OSError as exc:
        raise TsvecInputError(
            f"--out {out}: cannot create a file in {folder} ({exc.strerror or exc})"
        ) from None
    if os.path.exists(path) and not os.access(path, os.W_OK):
        raise TsvecInputError(f"--out {out}: the file exists and is not writable")


def plan_main(argv: Sequence[str] | None = None) -> int:
    args = plan_parser().parse_args(argv)
    from tsvec_core import (
        TsvecInputError,
        Weights,
        plan,
        save_trajectory,
    )

    from . import defaults
    from .scenes import resolve_scene, scene_problem

    # The optimiser's compiled chunks are cached on disk, shared with the studio and the bench;
    # its executables too, so that a warm start skips tracing them.
    defaults.enable_jax_cache(defaults.jax_cache_dir(args.cache_dir))
    defaults.enable_executable_cache(args.cache_dir)
    defaults.enable_native_cache(args.cache_dir)
    try:
        config = defaults.plan_config(args.method, args.preset, **plan_overrides(args))
        steps = args.steps if args.steps is not None else defaults.steps(args.preset)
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
        if args.out:
            _check_out(args.out)  # before planning: a bad --out must not cost a whole plan
        scene = resolve_scene(
            args.scene,
            mesh=args.mesh,
            roi=args.roi,
            data_dir=args.data_dir,
            units=args.units,
            cache_dir=args.cache_dir,
            say=(lambda line: None) if args.quiet else (lambda line: print(line, file=sys.stderr)),
        )
        if not args.quiet:
            print(
                f"scene {scene.name}: {scene.n_points} points, {scene.n_eig} modes, "
                f"units {scene.units}, scale {scene.scale:.4g}",
                file=sys.stderr,
            )
        problem, _, report = scene_problem(
            scene, steps=steps, weights=weights, cache_dir=args.cache_dir, **problem_overrides(args)
        )
        if not args.quiet:
            how = "cached" if report.cached else f"{report.train_seconds:.1f} s"
            print(
                f"sdf: mean |f| {report.mean_abs_surface:.2e}, normal error "
                f"{report.mean_normal_angle_deg:.1f} deg ({how})",
                file=sys.stderr,
            )
        progress = None if args.quiet else _PlanProgress(config.method, config.iters)
        result = plan(problem, config, on_progress=progress, units=scene.units)
        if progress is not None:
            progress.close()
    except TsvecInputError as exc:
        return _fail(str(exc))
    print(result.message)
    for k, v in result.metrics.items():
        print(f"  {k:24s} {v:.6g}" if isinstance(v, float) else f"  {k:24s} {v}")
    if args.out:
        save_trajectory(args.out, plan_trajectory(result, scene, args))
        print(f"wrote {args.out}")
    return 0 if result.status != "diverged" else 1


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(USAGE)
        return 0 if argv else 2
    cmd, rest = argv[0], argv[1:]
    try:
        if cmd in ("plan", "serve", "bench"):
            # Before JAX starts: the CPU as one device per core, so that the per-particle
            # loops run on all of them (tsvec_core._devices; $TSVEC_CPU_DEVICES, 1 = off).
            # The studio leaves one core to the browser and its drawing: on 2 cores with a
            # local browser (software WebGL) a default plan took 13.6 s on two devices
            # against 11.3 s on one (first particles 1.3 s against 0.5 s; docs/app.md).
            from tsvec_core import use_cpu_devices

            use_cpu_devices(spare=1 if cmd == "serve" else 0)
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
