"""``tsvec bench``: the command line and the loop over (scene, method, seed) runs."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from app import defaults
from app.scenes import data_dir_help, scene_label
from tsvec_core import SDF_EVALS

from ._entries import METHOD_ORDER, SINGLE
from ._profiles import PROFILES, Profile, run_config
from ._progress import Progress
from ._report import write_outputs
from ._runs import execute_run, load_records, prepare_bench_scene, run_key, save_cloud, write_run


def run_bench(
    *,
    profile: Profile,
    scenes: Sequence[str],
    methods: Sequence[str],
    seeds: int,
    out: Path,
    data_dir: str | None = None,
    resume: bool = False,
    overrides: dict[str, Any] | None = None,
    steps: int | None = None,
    sdf_eval: str = defaults.SDF_EVAL,
    stream=None,
    ray: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """Run every missing (scene, method, seed), write all outputs, return the run records.

    ``sdf_eval``: how the energy evaluates the SDF (``tsvec_core.SDF_EVALS``), recorded in
    every run; ``resume`` keeps only the runs made with the same one.

    ``ray``: None runs in this process; a dict runs every run as a Ray task
    (:func:`app.bench_ray.run_on_ray` keyword arguments: address, workers, cpus_per_run, ...).
    """
    stream = stream if stream is not None else sys.stderr
    overrides = dict(overrides or {})
    T = int(steps or profile.steps)
    labels = [scene_label(s) for s in scenes]
    shared = sorted({x for x in labels if labels.count(x) > 1})
    if shared:
        from tsvec_core import TsvecInputError

        raise TsvecInputError(
            f"scenes {', '.join(s for s in scenes if scene_label(s) in shared)} share the name "
            f"{', '.join(shared)} in the outputs: run them into different --out folders"
        )
    for sub in ("runs", "histories", "trajectories", "plots", "scenes"):
        (out / sub).mkdir(parents=True, exist_ok=True)

    def seeds_of(m: str) -> list[int]:
        return [0] if m in SINGLE else list(range(seeds))

    todo = [(s, m, k) for s in scenes for m in methods for k in seeds_of(m)]
    if resume:
        # A run that failed on a Ray worker (status "failed") is run again, and so is one made
        # with the other SDF evaluation (its energies and times are not comparable).
        have = {
            run_key(r["scene"], r["method"], r["seed"])
            for r in load_records(out)
            if r.get("status") != "failed" and r.get("sdf_eval") == sdf_eval
        }
        skipped = [x for x in todo if run_key(*x) in have]
        todo = [x for x in todo if run_key(*x) not in have]
        if skipped:
            stream.write(f"resume: {len(skipped)} runs already in {out}/runs\n")
    # Every run's settings up front: bad options fail before anything runs.
    configs = {x: run_config(profile, x[1], x[0], x[2], overrides) for x in todo}
    # The same run description for both executors.
    job = dict(
        profile=profile, out=out, steps=T, data_dir=data_dir, stream=stream, sdf_eval=sdf_eval
    )
    if ray is not None:
        from app.bench_ray import run_on_ray

        run_on_ray(todo, configs, **job, **ray)
    else:
        _run_in_process(todo, configs, **job)
    records = load_records(out)
    write_outputs(out, records, profile=profile, scenes=scenes, data_dir=data_dir, stream=stream)
    return records


def _run_in_process(todo, configs, *, profile, out, steps, data_dir, stream, sdf_eval) -> None:
    """The default executor: scene by scene, one run after the other, in this process."""
    progress = Progress(todo, profile.estimate_s, stream)
    by_scene: dict[str, list[tuple[str, str, int]]] = {}
    for x in todo:
        by_scene.setdefault(x[0], []).append(x)
    compiled: set[tuple[str, str]] = set()
    for scene_name, runs in by_scene.items():
        prep = prepare_bench_scene(
            scene_name, profile=profile, steps=steps, data_dir=data_dir, sdf_eval=sdf_eval
        )
        stream.write(prep.summary_line())
        save_cloud(out / "scenes" / f"{scene_label(scene_name)}.npz", prep.scene)
        for key in runs:
            _, method, seed = key
            progress.start(key)
            run = execute_run(
                prep,
                method,
                seed,
                configs[key],
                compiled=compiled,
                on_progress=lambda snap: progress.update(snap) and None,
            )
            write_run(out, run)
            progress.finish(
                run.record["time_s"],
                run.record["V"],
                run.record["status"],
                compile_s=float(run.record.get("compile_s") or 0.0),
            )


# --------------------------------------------------------------------------- CLI


def split_list(values: Sequence[str] | None) -> list[str]:
    """``--methods gn,batch-gn`` and ``--methods gn batch-gn`` (and mixes): one flat list."""
    return [v.strip() for item in values or () for v in item.split(",") if v.strip()]


def build_parser() -> argparse.ArgumentParser:
    from app.cli import OneLineParser  # bad arguments: one line, exit code 2

    p = OneLineParser(
        prog="tsvec bench",
        description="Run the paper's benchmark (Table I): scenes x methods x seeds.",
    )
    p.add_argument(
        "--profile",
        choices=sorted(PROFILES),
        default="quick",
        help="settings profile, see docs/benchmark.md (default: quick)",
    )
    p.add_argument(
        "--scenes",
        nargs="+",
        help="scenes, space- or comma-separated: NAME, bench:NAME, builtin:NAME or a file "
        "(default: the profile's)",
    )
    p.add_argument(
        "--methods",
        nargs="+",
        help="subset of methods, space- or comma-separated: "
        f"{', '.join(METHOD_ORDER)} (default: all)",
    )
    p.add_argument("--seeds", type=int, help="seeds per particle method (default: the profile's)")
    p.add_argument(
        "--data-dir",
        help="benchmark scenes folder, or one with benchmark_scenes/ and meshes/ "
        f"(default: {data_dir_help()})",
    )
    p.add_argument("--out", help="output folder (default: bench_out/<profile>)")
    p.add_argument("--resume", action="store_true", help="keep finished runs found in --out")
    p.add_argument("--steps", type=int, help="override the horizon T")
    p.add_argument(
        "--sdf-eval",
        choices=SDF_EVALS,
        default=defaults.SDF_EVAL,
        help="how the energy evaluates the neural SDF: grid (its 128³ tricubic fit, 5-7x "
        "cheaper per waypoint) or network (the MLP itself); recorded in every run, and "
        f"--resume keeps only runs made with the same one (default: {defaults.SDF_EVAL})",
    )
    p.add_argument("--particles", type=int, help="override N of the particle methods")
    p.add_argument("--iters", type=int, help="override the iteration cap of every method")
    p.add_argument(
        "--kernel",
        choices=("timestep", "trajectory"),
        help="override the Stein kernel of TSVEC and SE (default: each variant's)",
    )
    p.add_argument(
        "--time-limit",
        type=float,
        help="wall-time budget of every run in seconds (default: none; IPOPT: the profile's)",
    )
    p.add_argument(
        "--report-only", action="store_true", help="only rebuild tables and plots from --out"
    )
    p.add_argument(
        "--jax-cache",
        help="persistent XLA cache, shared with tsvec plan and tsvec serve "
        f"[env TSVEC_JAX_CACHE] (default: {defaults.jax_cache_dir()})",
    )
    from app import bench_ray

    bench_ray.add_arguments(p)
    return p


def bench_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """PlanConfig overrides named on the command line (None = the profile's value)."""
    return {
        "n_particles": args.particles,
        "iters": args.iters,
        "kernel": args.kernel,
        "time_limit": args.time_limit,
    }


def configure_jax(cache: str | None) -> None:
    """Persistent XLA compilation cache (``--jax-cache``) for this process and Ray workers, and
    the native kernels' folder (each worker builds them for its own CPU once)."""
    defaults.enable_jax_cache(cache or defaults.jax_cache_dir())
    defaults.enable_native_cache()


def bench_main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``tsvec bench``; returns the exit status."""
    args = build_parser().parse_args(list(argv) if argv is not None else None)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    configure_jax(args.jax_cache)
    from tsvec_core import TsvecInputError

    profile = PROFILES[args.profile]
    methods = split_list(args.methods) or list(METHOD_ORDER)
    bad = [m for m in methods if m not in METHOD_ORDER]
    if bad:
        sys.stderr.write(f"tsvec bench: unknown method(s) {bad}; choose from {METHOD_ORDER}\n")
        return 2
    methods = [m for m in METHOD_ORDER if m in methods]
    seeds = args.seeds if args.seeds is not None else profile.seeds
    if seeds < 1:
        sys.stderr.write("tsvec bench: --seeds must be >= 1\n")
        return 2
    out = Path(args.out or Path("bench_out") / profile.name)
    if args.report_only:
        records = load_records(out)
        if not records:
            sys.stderr.write(f"tsvec bench: no run records in {out}/runs\n")
            return 2
        write_outputs(out, records, profile=profile, scenes=None, data_dir=None, stream=sys.stderr)
        return 0
    from app import bench_ray

    try:
        run_bench(
            profile=profile,
            scenes=split_list(args.scenes) or list(profile.scenes),
            methods=methods,
            seeds=seeds,
            out=out,
            data_dir=args.data_dir,
            resume=args.resume,
            overrides=bench_overrides(args),
            steps=args.steps,
            sdf_eval=args.sdf_eval,
            ray=bench_ray.options_from_args(args),
        )
    except TsvecInputError as e:
        sys.stderr.write(f"tsvec bench: {e}\n")
        return 2
    return 0
