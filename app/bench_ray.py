"""``tsvec bench --ray [ADDRESS]``: every (scene, method, seed) run as one Ray task.

Needs the optional extra ``tsvec[cluster]`` (Ray core; no dashboard). Without an address a local
Ray is started on this machine (``--ray-workers K`` CPUs, default all); with one
(``auto`` or ``HOST:6379`` on a cluster node; ``ray://HOST:10001`` with ``ray[client]``) the runs
go to that cluster. Layout of the work (docs/benchmark_cluster.md has the how-to and the
measured speed-up):

* **one preparation task per scene** (:func:`_prepare_task`): scene, basis and SDF
  (:func:`app.bench.prepare_bench_scene`, which uses the worker's disk cache,
  ``$TSVEC_CACHE_DIR`` or ``~/.cache/tsvec``), then one one-iteration plan per method, which fills
  the persistent XLA cache (``--jax-cache``, default ``jax/`` in each worker's cache folder)
  so that the runs load compiled programs instead of compiling them side by side. The prepared
  scene goes to the runs through Ray's **object store**: that needs no shared filesystem (a
  worker node fetches it once, the workers on a node share it in memory). A shared cache
  folder (``TSVEC_CACHE_DIR`` / ``--jax-cache`` on a network filesystem) additionally carries the
  preparation and the compiled programs across nodes and across invocations;
* **one task per run** (:func:`_run_task`) with its resource request (``--ray-cpus-per-run``,
  default 1; ``--ray-gpus-per-run``, default 1 when the cluster has GPUs): it plans with the
  settings the driver built with :func:`app.bench.run_config` and returns the run's record,
  history and trajectory — workers write nothing, so a cluster without a shared filesystem works;
* **the driver** writes each run's files (:func:`app.bench.write_run`, the same ``--out`` layout
  as the in-process path) as soon as its result arrives, so a finished run is on disk even if the
  driver is killed later, and prints done / running / queued with an ETA. A failed task or a lost
  worker is retried once by Ray (``max_retries=1``, ``retry_exceptions=True``); after that the run
  gets a record with status ``failed`` (the table's dash, like a diverged run), and ``--resume``
  runs it again.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import signal
import socket
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from app import bench, defaults
from app.scenes import scene_label

INSTALL_HINT = "--ray needs Ray, the optional extra tsvec[cluster]: pip install 'tsvec[cluster]'"

#: Environment of every Ray worker process (a cluster's workers do not inherit the driver's).
WORKER_ENV = {
    "OPENBLAS_NUM_THREADS": "1",
    # Several runs may share a GPU (fractional --ray-gpus-per-run): no 75 % preallocation.
    "XLA_PYTHON_CLIENT_PREALLOCATE": "false",
}

Key = tuple[str, str, int]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``--ray`` options of ``tsvec bench``."""
    g = p.add_argument_group("Ray (optional extra tsvec[cluster], docs/benchmark_cluster.md)")
    g.add_argument(
        "--ray",
        nargs="?",
        const="local",
        metavar="ADDRESS",
        help="run every (scene, method, seed) as a Ray task: without ADDRESS on a local Ray, "
        "else on the cluster at ADDRESS (auto or HOST:6379; ray://HOST:10001 needs ray[client])",
    )
    g.add_argument(
        "--ray-workers",
        type=int,
        metavar="K",
        help="local Ray only: CPUs it may use, i.e. K runs at once at 1 CPU per run "
        "(default: all CPUs of this machine)",
    )
    g.add_argument(
        "--ray-cpus-per-run", type=float, default=1.0, metavar="C", help="CPUs per run (1)"
    )
    g.add_argument(
        "--ray-gpus-per-run",
        type=float,
        metavar="G",
        help="GPUs per run (default: 1 when the cluster has GPUs, else 0)",
    )


def options_from_args(args: argparse.Namespace) -> dict[str, Any] | None:
    """``run_on_ray`` keyword arguments from parsed options; None without ``--ray``."""
    from tsvec_core import TsvecInputError

    if args.ray is None:
        for opt in ("ray_workers", "ray_gpus_per_run"):
            if getattr(args, opt) is not None:
                raise TsvecInputError(f"--{opt.replace('_', '-')} needs --ray")
        return None
    require_ray()
    if args.ray != "local":
        check_address(args.ray)
    if args.ray_workers is not None:
        if args.ray_workers < 1:
            raise TsvecInputError("--ray-workers must be >= 1")
        if args.ray != "local":
            raise TsvecInputError("--ray-workers is for a local Ray; a cluster has its workers")
    if not args.ray_cpus_per_run > 0:
        raise TsvecInputError("--ray-cpus-per-run must be > 0")
    if args.ray_gpus_per_run is not None and not args.ray_gpus_per_run >= 0:
        raise TsvecInputError("--ray-gpus-per-run must be >= 0")
    return dict(
        address=None if args.ray == "local" else args.ray,
        workers=args.ray_workers,
        cpus_per_run=float(args.ray_cpus_per_run),
        gpus_per_run=args.ray_gpus_per_run,
        jax_cache=args.jax_cache,
    )


def check_address(address: str) -> None:
    """Fail in seconds, with one line, where no Ray head listens at ``HOST:PORT``.

    ``ray.init`` itself keeps retrying an unreachable address for minutes. ``auto`` and
    ``ray://`` addresses are left to Ray (it answers those quickly).
    """
    from tsvec_core import TsvecInputError

    if address == "auto" or "://" in address:
        return
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise TsvecInputError(f"--ray {address}: give auto, HOST:PORT or ray://HOST:PORT")
    try:
        with socket.create_connection((host, int(port)), timeout=5.0):
            pass
    except OSError as e:
        raise TsvecInputError(
            f"--ray {address}: no Ray head answers there ({e.strerror or e}); "
            "start one with `ray start --head`, or give no address for a local Ray"
        ) from None


def require_ray():
    """The ``ray`` module, or a one-line :class:`TsvecInputError` saying how to install it."""
    from tsvec_core import TsvecInputError

    try:
        import ray
    except ImportError:
        raise TsvecInputError(INSTALL_HINT) from None
    return ray


# --------------------------------------------------------------------------- worker side

#: (scene, method) pairs this worker process has run (compile-time column of the records).
_COMPILED: set[tuple[str, str]] = set()


def _worker_setup(jax_cache: str | None) -> str:
    """Configure jax in a worker process; returns where the task runs (host:pid, backend)."""
    import jax

    bench.configure_jax(jax_cache)
    return f"{socket.gethostname()}:{os.getpid()}:{jax.default_backend()}"


def _prepare_task(
    scene_name: str,
    profile: bench.Profile,
    steps: int,
    data_dir: str | None,
    warm_configs: list,
    jax_cache: str | None,
    sdf_eval: str,
):
    """Scene + SDF of one scene, and the XLA cache filled for its methods.

    Returns (prepared scene or None, small info dict for the driver). An input error (unknown
    scene, missing file) comes back as ``info["input_error"]`` instead of an exception, so that
    Ray does not retry it and the driver stops with the one-line message.
    """
    from tsvec_core import TsvecInputError, plan

    where = _worker_setup(jax_cache)
    try:
        prep = bench.prepare_bench_scene(
            scene_name, profile=profile, steps=steps, data_dir=data_dir, sdf_eval=sdf_eval
        )
    except TsvecInputError as e:
        return None, {"input_error": str(e)}
    t0 = time.perf_counter()
    for cfg in warm_configs:
        # One iteration compiles every program of the method (init, chunk, snapshot, metrics);
        # the chunk length is a traced argument, so the real runs reuse them.
        plan(prep.problem, dataclasses.replace(cfg, iters=1, time_limit=None), units="unitless")
    info = {
        "line": prep.summary_line().rstrip("\n")
        + f", compiled in {time.perf_counter() - t0:.1f} s",
        "cloud": bench.cloud_arrays(prep.scene),
        "info": prep.info(),
        "units": prep.scene.units,
        "where": where,
    }
    return prep, info


def _run_task(prep: bench.PreparedScene, key: Key, cfg, tracker, jax_cache: str | None):
    """One run on a worker: plan and return its :class:`app.bench.RunOutput` (writes nothing)."""
    where = _worker_setup(jax_cache)
    # Wait for the tracker to have recorded the attempt: a fire-and-forget call from a task that
    # then fails at once may not have arrived when the driver reads the attempts (a flaky
    # "attempts 0" under load).
    import ray

    ray.get(tracker.started.remote(key, where), timeout=60.0)

    def on_progress(snap) -> None:
        tracker.update.remote(key, int(snap.iteration), int(snap.total), float(np.min(snap.V)))

    run = bench.execute_run(prep, key[1], key[2], cfg, compiled=_COMPILED, on_progress=on_progress)
    run.record["worker"] = where
    return run


class _Tracker:
    """Ray actor the run tasks report to: which runs started where, and their iteration."""

    def __init__(self) -> None:
        self.state: dict[Key, dict[str, Any]] = {}

    def started(self, key: Key, where: str) -> None:
        key = tuple(key)
        attempts = self.state.get(key, {}).get("attempts", 0) + 1  # Ray's retry starts it again
        self.state[key] = {
            "t0": time.time(),
            "where": where,
            "it": 0,
            "total": 0,
            "attempts": attempts,
        }

    def update(self, key: Key, it: int, total: int, V: float) -> None:
        s = self.state.get(tuple(key))
        if s is not None:
            s.update(it=it, total=total, V=V)

    def snapshot(self) -> dict[Key, dict[str, Any]]:
        now = time.time()
        return {k: {**v, "elapsed": now - v["t0"]} for k, v in self.state.items()}


# --------------------------------------------------------------------------- driver side


def failed_record(key: Key, cfg, error: str, scene_info: dict[str, Any] | None) -> dict[str, Any]:
    """Run record of a run that failed twice (or whose scene failed): NaN energies, the error."""
    scene, method, seed = key
    rec: dict[str, Any] = {
        "scene": scene,
        "method": method,
        "seed": int(seed),
        "deterministic": method in bench.SINGLE,
        "status": "failed",
        "failed": True,
        "iterations": 0,
        "time_s": 0.0,
        "n_particles": int(cfg.n_particles),
        "V_mean_particles": float("nan"),
        "error": error,
        "config": cfg.to_dict(),
        "kernel_length": cfg.kernel_length,
        "step": cfg.step,
        "compile_s": 0.0,
    }
    for c in bench.TERMS + bench.COVERAGE + ("sdf_abs_max", "align_deg_max", "footprint_radius"):
        rec[c] = float("nan")
    if scene_info:
        rec.update(scene_info["info"])
        rec["units"] = scene_info["units"]
    return rec


def _init_ray(ray, address: str | None, workers: int | None) -> None:
    # A benchmark run reports nothing to Ray's usage-statistics server (and CI has no network).
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    kw: dict[str, Any] = dict(
        runtime_env={"env_vars": WORKER_ENV},
        log_to_driver=False,  # worker logs stay in Ray's session folder; the status line is ours
        logging_level=logging.WARNING,
        configure_logging=True,
    )
    if address is None:
        ray.init(num_cpus=workers or os.cpu_count() or 1, include_dashboard=False, **kw)
    else:
        ray.init(address=address, **kw)


def run_on_ray(
    todo: list[Key],
    configs: dict[Key, Any],
    *,
    profile: bench.Profile,
    out: Path,
    steps: int,
    data_dir: str | None,
    stream,
    sdf_eval: str = defaults.SDF_EVAL,
    address: str | None = None,
    workers: int | None = None,
    cpus_per_run: float = 1.0,
    gpus_per_run: float | None = None,
    jax_cache: str | None = None,
    max_retries: int = 1,
) -> None:
    """Run ``todo`` as Ray tasks and write every result into ``out`` as it arrives.

    Raises :class:`tsvec_core.TsvecInputError` (after cancelling the rest) when a scene cannot be
    prepared because of its input (unknown name, missing file), like the in-process path.
    """
    from tsvec_core import TsvecInputError

    ray = require_ray()
    if not todo:
        return
    started_here = not ray.is_initialized()
    # `kill DRIVER` (SIGTERM) must still shut down the local Ray it started (Python's default
    # action skips `finally`, leaving Ray's agent processes behind); finished runs are on disk.
    if started_here:
        _init_ray(ray, address, workers)
    previous = None
    if threading.current_thread() is threading.main_thread():  # after ray.init: ours wins
        previous = signal.signal(signal.SIGTERM, _exit_on_sigterm)
    try:
        res = ray.cluster_resources()
        gpus_per_run, slots = _slots(res, cpus_per_run, gpus_per_run)
        where = address or f"local Ray, {res.get('CPU', 0):g} CPUs"
        stream.write(
            f"[ray] {len(todo)} runs on {where} ({cpus_per_run:g} CPU, {gpus_per_run:g} GPU per "
            f"run: {slots} at once)\n"
        )
        opts = dict(num_cpus=cpus_per_run, num_gpus=gpus_per_run, max_retries=max_retries)
        prep_remote = ray.remote(_prepare_task).options(num_returns=2, **opts)
        run_remote = ray.remote(_run_task).options(retry_exceptions=True, **opts)
        tracker = ray.remote(_Tracker).options(num_cpus=0).remote()

        by_scene: dict[str, list[Key]] = {}
        for k in todo:
            by_scene.setdefault(k[0], []).append(k)
        info_refs: dict[Any, str] = {}
        prep_refs: dict[str, Any] = {}
        for scene, keys in by_scene.items():
            warm = list({k[1]: configs[k] for k in keys}.values())  # one config per method
            prep_ref, info_ref = prep_remote.remote(
                scene, profile, steps, data_dir, warm, jax_cache, sdf_eval
            )
            prep_refs[scene] = prep_ref
            info_refs[info_ref] = scene
        pending: dict[Any, Key] = {}
        # Longest runs first (the profile's per-method estimate; stable, so scene order within a
        # method): Ray starts ready tasks roughly in submission order, and a long run started
        # last would leave the other workers idle at the end (list scheduling, LPT order).
        for k in sorted(todo, key=lambda k: -float(profile.estimate_s.get(k[1], 30.0))):
            pending[run_remote.remote(prep_refs[k[0]], k, configs[k], tracker, jax_cache)] = k

        progress = bench.RayProgress(todo, profile.estimate_s, slots, stream)
        scene_info: dict[str, dict[str, Any]] = {}
        while pending or info_refs:
            refs = list(info_refs) + list(pending)
            progress.preparing = len(info_refs)
            ready, _ = ray.wait(refs, num_returns=len(refs), timeout=1.0)
            for ref in ready:
                if ref in info_refs:
                    scene = info_refs.pop(ref)
                    info = _scene_ready(ray, ref, scene, out, progress)
                    if info is not None and "input_error" in info:
                        for r in list(pending) + list(info_refs):
                            ray.cancel(r, force=True)
                        raise TsvecInputError(info["input_error"])
                    if info is not None:
                        scene_info[scene] = info
                    continue
                key = pending.pop(ref)
                _run_ready(ray, ref, key, configs[key], scene_info, tracker, out, progress)
            try:
                progress.set_running(ray.get(tracker.snapshot.remote(), timeout=10.0))
            except ray.exceptions.RayError:
                pass  # the status line only; the results do not depend on the tracker
            progress.print(force=False)
    finally:
        if started_here:
            ray.shutdown()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _slots(res: dict[str, float], cpus_per_run: float, gpus_per_run: float | None):
    """(GPUs per run, runs at once) on a cluster with resources ``res``; GPUs per run default
    to 1 when the cluster has GPUs."""
    from tsvec_core import TsvecInputError

    if gpus_per_run is None:
        gpus_per_run = 1.0 if res.get("GPU", 0) > 0 else 0.0
    slots = int(res.get("CPU", 1) // cpus_per_run)
    if gpus_per_run > 0:
        slots = min(slots, int(res.get("GPU", 0) // gpus_per_run))
    if slots < 1:
        raise TsvecInputError(
            f"the Ray cluster has {res.get('CPU', 0):g} CPUs and {res.get('GPU', 0):g} GPUs: "
            f"not enough for one run ({cpus_per_run:g} CPUs, {gpus_per_run:g} GPUs)"
        )
    return gpus_per_run, slots


def _scene_ready(ray, ref, scene: str, out: Path, progress) -> dict[str, Any] | None:
    """A scene's preparation finished: its info (the cloud written to ``scenes/``), or None
    when the task failed (its runs then fail with the same error and are recorded)."""
    try:
        info = ray.get(ref)
    except ray.exceptions.RayError as e:
        progress.print(f"scene {scene}: preparation failed: {_short(e)}")
        return None
    if "input_error" in info:
        return info
    np.savez_compressed(out / "scenes" / f"{scene_label(scene)}.npz", **info["cloud"])
    progress.print(f"{info['line']} on {info['where']}")
    return info


def _run_ready(ray, ref, key: Key, cfg, scene_info, tracker, out: Path, progress) -> None:
    """A run's task finished: write its files, or a ``failed`` record after Ray's retries."""
    try:
        run = ray.get(ref)
    except ray.exceptions.RayError as e:
        rec = failed_record(key, cfg, _short(e), scene_info.get(key[0]))
        try:
            state = ray.get(tracker.snapshot.remote(), timeout=60.0).get(key, {})
        except ray.exceptions.RayError:
            state = {}
        # 0: it never started (its scene's preparation failed).
        rec["attempts"] = int(state.get("attempts", 0))
        rec["worker"] = state.get("where", "")
        bench.write_run(out, bench.RunOutput(key, rec, {}, None))
        progress.finish(key, 0.0, float("nan"), "failed")
        progress.print(f"{key[0]} {key[1]} s{key[2]} failed: {rec['error']}")
        return
    bench.write_run(out, run)
    progress.finish(key, run.record["time_s"], run.record["V"], run.record["status"])


def _exit_on_sigterm(signum, frame) -> None:
    raise SystemExit(128 + signum)


def _short(e: BaseException) -> str:
    """One line for a Ray error: the innermost exception's type and message."""
    cause = getattr(e, "cause", None)
    base = cause if isinstance(cause, BaseException) else e
    text = str(base).strip().splitlines()
    msg = text[-1] if text else ""
    return f"{type(base).__name__}: {msg}"[:300]
