"""``tsvec bench``: the paper's benchmark (Table I) on this machine, with tables, plots and files.

Usage::

    tsvec bench [--profile quick|paper|smoke] [--scenes S ...] [--methods M ...] [--seeds N]
                [--data-dir DIR] [--out DIR] [--resume] [--steps T] [--particles N]

Every (scene, method, seed) run plans with :func:`tsvec_core.plan` from the straight-line
initialisation between the two farthest ROI points; all methods share the seeds. Seeds only enter
through the initial noise of the particle methods: ``gn``, ``lbfgs`` and ``ipopt`` start from the
noise-free line (as in the paper) and are deterministic, so they run once per scene and their one
row stands for every seed (CSV column ``deterministic``).

Profiles (every choice is documented in docs/benchmark.md):

* ``paper``: the paper's settings — T = 200, weights 5/3/3/0.1, 300 eigenpairs, K = 60,
  100 particles, TSVEC 1000 iterations step 0.1, SE 9999 iterations step 0.02, kernel length 0.05
  (torus 0.1), 10 seeds, GN/Batch GN stopping at a relative decrease of 1e-4, IPOPT 1000
  iterations / 600 s.
* ``quick``: what fits ≤ 20 minutes for six scenes × six methods on a 2-core CPU (see
  :data:`PROFILES`): same problem (T = 200, all weights, 300 modes, K = 60), fewer particles,
  iterations and seeds, IPOPT with a time cap.
* ``smoke``: tiny problems for the test suite (schema only, numbers meaningless).

Outputs in ``--out`` (default ``bench_out/<profile>``):

* ``runs/<scene>__<method>__s<seed>.json``: one record per run (settings, energies, metrics,
  timings, status) and ``histories/…npz`` (V per iteration and wall time, best and all particles);
* ``trajectories/<scene>__<method>__s<seed>.json``: the best trajectory (tsvec trajectory file);
* ``results.csv``: one row per run; ``table.md``: Table I layout (mean over seeds ± std) with the
  coverage figures and the paper's values; ``summary.json``: machine, load, profile;
* ``plots/bench_<scene>_convergence.png`` (V vs iteration and vs wall time) and
  ``plots/bench_<scene>_trajectories.png`` (best trajectory of each method on the cloud).

``--resume`` keeps finished runs found in ``--out`` and only runs the missing ones, so a profile
can be run in pieces (e.g. one scene at a time); the tables are always rebuilt from all records.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import datetime as _dt
import json
import os
import platform
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from app import defaults
from app.scenes import data_dir_help, scene_label

BENCH_SCENES = ("mustardbottle", "pig", "spot", "bunny", "hand", "torus")
#: Table I order: single-trajectory group, then the particle group. ``tsvec-paper`` is TSVEC
#: with the paper's literal update (``PlanConfig(variant="paper")``), run beside the default.
METHOD_ORDER = ("lbfgs", "ipopt", "gn", "se", "batch-gn", "tsvec-paper", "tsvec")
SINGLE = ("lbfgs", "ipopt", "gn")
#: Benchmark entries that are a core method with settings of their own.
BENCH_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "tsvec-paper": ("tsvec", {"variant": "paper"}),
}


def core_method(method: str) -> str:
    """The tsvec_core method behind a benchmark entry (``tsvec-paper`` -> ``tsvec``)."""
    return BENCH_VARIANTS[method][0] if method in BENCH_VARIANTS else method


TERMS = ("V_s", "V_a", "V_f", "V_e", "V")
COVERAGE = (
    "roi_covered_fraction",
    "time_over_roi_fraction",
    "sdf_abs_mean",
    "align_deg_mean",
    "path_length",
)
METHOD_LABEL = {
    "lbfgs": "LBFGS",
    "ipopt": "IPOPT",
    "gn": "GN",
    "se": "SE",
    "batch-gn": "Batch GN",
    "tsvec-paper": "TSVEC (paper update)",
    "tsvec": "TSVEC",
}
SCENE_LABEL = {
    "mustardbottle": "Must",
    "pig": "Pig",
    "spot": "Spot",
    "bunny": "Bunny",
    "hand": "Hand",
    "torus": "Torus",
    "cylinder": "Pot",
}

#: The paper's Table I (tsvec_paper.tex, tab:method_comparison): (V_s, V_a, V_f, V_e, V, iter, s).
#: ``None`` = the paper's dash (method failure).
PAPER_TABLE: dict[str, dict[str, tuple | None]] = {
    "mustardbottle": {
        "lbfgs": (2.26e-2, 7.02e-4, 2.31e-4, 1.87e-1, 2.10e-1, 153, 3.16),
        "ipopt": (1.67e-2, 9.48e-3, 1.06e-3, 1.07e-1, 1.34e-1, 1000, 600),
        "gn": (7.84e-3, 1.67e-3, 9.82e-4, 1.41e-1, 1.51e-1, 58, 0.392),
        "se": (1.37e-1, 2.23e0, 2.98e-2, 3.86e-1, 2.79e0, 9999, 220),
        "batch-gn": (6.32e-3, 1.81e-3, 8.84e-4, 1.24e-1, 1.33e-1, 116, 12.1),
        "tsvec": (1.78e-3, 1.98e-4, 2.12e-4, 8.88e-2, 9.10e-2, 1000, 138),
    },
    "pig": {
        "lbfgs": None,
        "ipopt": (3.37e-3, 4.87e-3, 1.62e-4, 3.95e-1, 4.03e-1, 499, 128),
        "gn": (3.29e-3, 6.28e-4, 4.57e-5, 2.97e-2, 3.37e-2, 52, 0.441),
        "se": (1.47e-2, 1.63e-1, 6.35e-3, 6.18e-1, 8.02e-1, 9999, 249),
        "batch-gn": (2.69e-3, 3.97e-4, 4.51e-5, 2.68e-2, 2.99e-2, 123, 14.0),
        "tsvec": (1.16e-3, 1.33e-4, 7.68e-6, 9.42e-3, 1.07e-2, 1000, 145),
    },
    "spot": {
        "lbfgs": (1.97e-2, 3.32e-2, 5.44e-3, 5.11e-1, 5.69e-1, 137, 9.58),
        "ipopt": (5.20e-3, 6.94e-3, 4.28e-4, 3.16e-1, 3.28e-1, 1000, 290),
        "gn": (2.04e-3, 7.91e-4, 4.02e-5, 1.87e-1, 1.90e-1, 40, 0.359),
        "se": (1.22e-1, 8.45e-1, 9.57e-3, 1.28e0, 2.26e0, 9999, 244),
        "batch-gn": (1.58e-3, 3.84e-4, 2.29e-5, 1.79e-2, 1.99e-2, 119, 13.6),
        "tsvec": (1.17e-3, 2.54e-4, 9.04e-6, 6.86e-3, 8.29e-3, 1000, 144),
    },
    "bunny": {
        "lbfgs": (7.21e-3, 6.24e-3, 7.15e-4, 1.34e-1, 1.48e-1, 262, 3.88),
        "ipopt": (5.42e-3, 4.50e-3, 5.15e-4, 1.16e-1, 1.26e-1, 199, 38.8),
        "gn": (5.56e-3, 2.69e-3, 3.73e-4, 7.74e-2, 8.60e-2, 36, 0.317),
        "se": (2.06e-2, 8.98e-2, 4.44e-3, 2.44e-1, 3.59e-1, 9999, 224),
        "batch-gn": (4.44e-3, 2.00e-3, 2.61e-4, 3.65e-2, 4.32e-2, 107, 11.5),
        "tsvec": (3.81e-3, 1.59e-3, 2.19e-4, 1.78e-2, 2.34e-2, 1000, 138),
    },
    "hand": {
        "lbfgs": (7.34e-3, 5.10e-3, 1.38e-3, 5.22e-1, 5.36e-1, 70, 3.04),
        "ipopt": (3.61e-3, 2.16e-3, 2.88e-4, 3.07e-1, 3.13e-1, 256, 61.3),
        "gn": (1.01e-2, 2.29e-3, 3.12e-3, 1.50e-1, 1.66e-1, 49, 0.412),
        "se": (2.39e-2, 1.86e-2, 2.04e-3, 6.79e-1, 7.24e-1, 9999, 230),
        "batch-gn": (6.76e-3, 1.51e-3, 5.08e-4, 9.97e-2, 1.08e-1, 150, 16.3),
        "tsvec": (4.49e-3, 6.81e-4, 2.83e-4, 6.83e-2, 7.38e-2, 1000, 139),
    },
    "torus": {
        "lbfgs": (3.71e-2, 1.95e-2, 1.98e-3, 7.41e-1, 8.00e-1, 114, 9.47),
        "ipopt": (9.31e-3, 1.26e-2, 1.03e-3, 6.39e-1, 6.62e-1, 1000, 274),
        "gn": (3.66e-3, 5.56e-4, 9.50e-5, 1.78e-1, 1.83e-1, 60, 0.525),
        "se": (5.87e-2, 4.44e-1, 1.72e-2, 9.16e-1, 1.44e0, 9999, 254),
        "batch-gn": (3.09e-3, 4.58e-4, 5.51e-5, 8.74e-2, 9.10e-2, 294, 32.6),
        "tsvec": (2.99e-3, 6.88e-4, 2.63e-4, 5.68e-2, 6.08e-2, 1000, 140),
    },
}


@dataclasses.dataclass(frozen=True)
class Profile:
    """Benchmark settings shared by all scenes.

    Attributes:
        steps: horizon T. seeds: default number of seeds.
        methods: per-method overrides of :meth:`tsvec_core.PlanConfig.paper`.
        kernel_length / torus_kernel_length: the paper's l (torus needs more exploration).
        scene_config / sdf_config: keyword arguments of SceneConfig / SdfConfig ({} = defaults).
        builtin_scenes: default scene list.
        estimate_s: rough seconds per run and method (ETA before anything was measured).
    """

    name: str
    steps: int
    seeds: int
    methods: dict[str, dict[str, Any]]
    kernel_length: float = 0.05
    torus_kernel_length: float = 0.1
    scene_config: dict[str, Any] = dataclasses.field(default_factory=dict)
    sdf_config: dict[str, Any] = dataclasses.field(default_factory=dict)
    scenes: tuple[str, ...] = BENCH_SCENES
    estimate_s: dict[str, float] = dataclasses.field(default_factory=dict)


PROFILES: dict[str, Profile] = {
    "paper": Profile(
        name="paper",
        steps=defaults.steps("paper"),  # T = 200, the horizon of `tsvec plan --preset paper`
        seeds=10,
        methods={m: {} for m in METHOD_ORDER},
        estimate_s={
            "lbfgs": 60,
            "ipopt": 600,
            "gn": 20,
            "se": 3000,
            "batch-gn": 900,
            "tsvec-paper": 3000,
            "tsvec": 3000,
        },
    ),
    # The quick profile keeps the paper's weights, modes, K, kernel, step sizes and footprint and
    # cuts what multiplies the cost (measured on the shared 2-core CPU, docs/benchmark.md):
    # T = 100 instead of 200, N = 8 particles, every iterative method capped at 200 iterations
    # (TSVEC and SE stop earlier by the stopping rule, GN / Batch GN by the paper's 1e-4 rule;
    # the paper-update TSVEC has no stopping rule and runs to the cap), SE 600 (3x), IPOPT with
    # the limited-memory Hessian and a 20 s cap, one seed.
    "quick": Profile(
        name="quick",
        steps=defaults.steps("fast"),  # T = 100, the horizon of `tsvec plan` and the studio
        seeds=1,
        methods={
            "lbfgs": dict(iters=300),
            "ipopt": dict(iters=200, time_limit=20.0, ipopt_hessian="limited-memory"),
            "gn": dict(iters=200),
            "se": dict(n_particles=8, iters=600),
            "batch-gn": dict(n_particles=8, iters=200),
            "tsvec-paper": dict(n_particles=8, iters=200),
            "tsvec": dict(n_particles=8, iters=200),
        },
        estimate_s={
            "lbfgs": 20,
            "ipopt": 25,
            "gn": 15,
            "se": 60,
            "batch-gn": 30,
            "tsvec-paper": 60,
            "tsvec": 30,
        },
    ),
    # Test-suite profile: tiny scenes (built-in meshes), short horizon, few iterations.
    "smoke": Profile(
        name="smoke",
        steps=24,
        seeds=1,
        methods={
            "lbfgs": dict(iters=20),
            "ipopt": dict(iters=10, time_limit=10.0),
            "gn": dict(iters=5),
            "se": dict(n_particles=3, iters=5),
            "batch-gn": dict(n_particles=3, iters=5),
            "tsvec-paper": dict(n_particles=3, iters=5),
            "tsvec": dict(n_particles=3, iters=5),
        },
        scene_config=dict(n_points=1500, n_eig=30, knn_k=16),
        sdf_config=dict(width=32, depth=2, steps=100, batch=256, n_train_points=4000, chunk=50),
        scenes=("builtin:torus", "builtin:pot"),
        estimate_s={m: 2.0 for m in METHOD_ORDER},
    ),
}


# --------------------------------------------------------------------------- run records


def run_key(scene: str, method: str, seed: int) -> str:
    """File stem of a run; ``scene`` may be a spec (``builtin:torus``): its label is used."""
    return f"{scene_label(scene)}__{method}__s{seed}"


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _record(scene_name, method, seed, res, problem_info, deterministic) -> dict[str, Any]:
    b = int(res.best_index)
    rec: dict[str, Any] = {
        "scene": scene_label(scene_name),
        "method": method,
        "seed": int(seed),
        "deterministic": bool(deterministic),
        "status": res.status,
        "iterations": int(res.iterations),
        "time_s": float(res.wall_time),
        "n_particles": int(res.config.n_particles),
        "best_index": b,
        "V_mean_particles": float(np.mean(res.V)),
    }
    for t in TERMS:
        rec[t] = float(res.terms[t][b])
    for c in COVERAGE + ("sdf_abs_max", "align_deg_max", "footprint_radius"):
        rec[c] = float(res.metrics[c])
    rec["units"] = res.metrics.get("units", "unitless")
    rec["failed"] = bool(res.status == "diverged" or not np.isfinite(rec["V"]))
    rec["config"] = res.config.to_dict()
    rec.update(problem_info)
    return rec


CSV_FIELDS = (
    "scene",
    "method",
    "seed",
    "deterministic",
    "status",
    "failed",
    *TERMS,
    "iterations",
    "time_s",
    "n_particles",
    "V_mean_particles",
    *COVERAGE,
    "sdf_abs_max",
    "align_deg_max",
    "footprint_radius",
    "units",
    "n_points",
    "n_eig",
    "steps",
    "kernel_length",
    "step",
    "compile_s",
)


# --------------------------------------------------------------------------- progress


class Progress:
    """One status line per chunk on stderr: which run, its iteration and V, and the ETA.

    The ETA sums, over the runs still to do, the mean measured wall time of finished runs of the
    same method (the profile's estimate until one has finished), minus the elapsed part of the
    current run.
    """

    def __init__(self, plan_list: list[tuple[str, str, int]], estimate: dict[str, float], stream):
        self.todo = list(plan_list)
        self.estimate = dict(estimate)
        self.measured: dict[str, list[float]] = {}
        self.stream = stream
        self.t0 = time.perf_counter()
        self.done = 0
        self.current: tuple[str, str, int] | None = None
        self.run_t0 = 0.0
        self._last = 0.0

    def _cost(self, method: str) -> float:
        m = self.measured.get(method)
        return float(np.mean(m)) if m else float(self.estimate.get(method, 30.0))

    def eta(self) -> float:
        rest = sum(self._cost(m) for (_, m, _) in self.todo)
        if self.current is not None:
            rest += max(self._cost(self.current[1]) - (time.perf_counter() - self.run_t0), 0.0)
        return rest

    def start(self, key: tuple[str, str, int]) -> None:
        self.current = key
        if key in self.todo:
            self.todo.remove(key)
        self.run_t0 = time.perf_counter()
        self._print(f"start {key[0]} {key[1]} seed {key[2]}", force=True)

    def update(self, snap) -> None:
        V = float(np.min(snap.V))
        self._print(f"{snap.iteration}/{snap.total} it, V={V:.4g}")

    def finish(self, seconds: float, V: float, status: str, compile_s: float = 0.0) -> None:
        """A run ended; ``compile_s`` (its JIT compilation, first run of a method only) is left
        out of the method's measured cost, so the ETA of the later runs does not count it."""
        assert self.current is not None
        self.measured.setdefault(self.current[1], []).append(max(seconds - compile_s, 0.0))
        self.done += 1
        key = self.current
        self.current = None
        how = f" ({compile_s:.1f} s of it compiling)" if compile_s > 0 else ""
        self._print(
            f"done {key[0]} {key[1]} s{key[2]} in {seconds:.1f} s{how}, V={V:.4g} ({status})",
            force=True,
        )

    def skip(self, key: tuple[str, str, int]) -> None:
        if key in self.todo:
            self.todo.remove(key)

    def _print(self, msg: str, force: bool = False) -> None:
        now = time.perf_counter()
        if not force and now - self._last < 2.0:
            return
        self._last = now
        total = self.done + len(self.todo) + (self.current is not None)
        cur = self.current
        head = f"[{self.done + (cur is not None)}/{total}]"
        if cur is not None:
            head += f" {cur[0]} {cur[1]} s{cur[2]}"
        el = now - self.t0
        self.stream.write(f"{head}: {msg} | elapsed {_fmt_s(el)}, ETA {_fmt_s(self.eta())}\n")
        self.stream.flush()


def _fmt_s(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}h{(s % 3600) // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


# --------------------------------------------------------------------------- main loop


def _plan_config(profile: Profile, method: str, scene: str, seed: int, overrides: dict):
    from tsvec_core import PlanConfig

    base = core_method(method)
    kw = dict(BENCH_VARIANTS.get(method, (base, {}))[1])
    kw.update(profile.methods.get(method, profile.methods.get(base, {})))
    kl = profile.torus_kernel_length if scene_label(scene) == "torus" else profile.kernel_length
    kw.update(kernel_length=kl, seed=seed, report_every=1.0)
    kw.update({k: v for k, v in overrides.items() if v is not None})
    if base not in ("tsvec", "se", "batch-gn"):
        kw.pop("n_particles", None)
    if base not in ("tsvec", "se"):
        for k in ("kernel", "variant"):
            kw.pop(k, None)
    return PlanConfig.paper(base, **kw)


@dataclasses.dataclass
class PreparedScene:
    """A benchmark scene ready to plan on: the scene, its SDF and the problem for horizon T.

    Prepared once per scene and shared by all its runs (in this process, or through Ray's
    object store for ``--ray``). Pickling keeps numpy arrays only: the SDF parameters are
    converted and the problem is dropped and rebuilt on first use (``make_problem`` takes tens
    of milliseconds), so a worker puts the arrays on its own device (CPU or GPU).
    """

    name: str
    scene: Any
    sdf: Any
    steps: int
    prep_s: float
    sdf_mean_abs: float
    _problem: Any = dataclasses.field(default=None, repr=False, compare=False)

    def __getstate__(self) -> dict[str, Any]:
        import jax

        state = dict(self.__dict__)
        state["sdf"] = jax.tree.map(np.asarray, self.sdf)
        state["_problem"] = None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    @property
    def problem(self):
        if self._problem is None:
            from tsvec_core import Weights, make_problem

            self._problem = make_problem(self.scene, self.sdf, steps=self.steps, weights=Weights())
        return self._problem

    def info(self) -> dict[str, Any]:
        """Scene columns of every run record."""
        s = self.scene
        return {
            "n_points": s.n_points,
            "n_eig": s.n_eig,
            "steps": self.steps,
            "prep_s": self.prep_s,
        }

    def summary_line(self) -> str:
        s = self.scene
        return (
            f"scene {self.name}: {s.n_points} points, {s.n_eig} modes, T={self.steps}, "
            f"prepared in {self.prep_s:.1f} s (SDF |f| {self.sdf_mean_abs:.2e})\n"
        )


def prepare_bench_scene(
    scene_name: str, *, profile: Profile, steps: int, data_dir: str | None = None
) -> PreparedScene:
    """Scene (points, ROI, basis), SDF and problem of one benchmark scene (disk-cached)."""
    from app.scenes import resolve_scene, scene_problem
    from tsvec_core import SceneConfig, SdfConfig, Weights

    t_prep = time.perf_counter()
    scene = resolve_scene(
        scene_name,
        data_dir=data_dir,
        config=SceneConfig(**profile.scene_config),
        say=lambda line: print(line, file=sys.stderr),  # which scene a bare name picked
    )
    problem, sdf, sdf_report = scene_problem(
        scene, steps=steps, weights=Weights(), sdf_config=SdfConfig(**profile.sdf_config)
    )
    return PreparedScene(
        name=scene_name,
        scene=scene,
        sdf=sdf,
        steps=steps,
        prep_s=time.perf_counter() - t_prep,
        sdf_mean_abs=float(sdf_report.mean_abs_surface),
        _problem=problem,
    )


@dataclasses.dataclass
class RunOutput:
    """Everything one (scene, method, seed) run writes: its record, history and trajectory."""

    key: tuple[str, str, int]
    record: dict[str, Any]
    history: dict[str, np.ndarray]
    trajectory: Any


def execute_run(
    prep: PreparedScene,
    method: str,
    seed: int,
    cfg,
    *,
    compiled: set[tuple[str, str]],
    on_progress=None,
) -> RunOutput:
    """Plan one (scene, method, seed) with ``cfg`` (from :func:`_plan_config`); writes nothing.

    ``compiled`` holds the (scene, method) pairs this process has already run: the first run of
    a pair includes JIT compilation (or the load from the persistent XLA cache), estimated as
    the first chunk's wall time minus the steady per-iteration time.
    """
    from tsvec_core import make_trajectory, plan

    res = plan(prep.problem, cfg, on_progress=on_progress, units=prep.scene.units)
    compile_s = 0.0
    if (prep.name, method) not in compiled and method != "ipopt":
        compiled.add((prep.name, method))
        th = res.time_history
        if len(th) > 3:
            steady = float(np.median(np.diff(th[len(th) // 2 :])))
            compile_s = max(float(th[0]) - steady, 0.0)
    rec = _record(
        prep.name,
        method,
        seed,
        res,
        {
            **prep.info(),
            "kernel_length": cfg.kernel_length,
            "step": cfg.step,
            "compile_s": compile_s,
        },
        deterministic=method in SINGLE,
    )
    history = dict(
        V_history=res.V_history,
        V_history_all=res.V_history_all,
        time_history=res.time_history,
        best_poses=res.best_poses,
        initial_best=res.initial_poses[res.best_index],
    )
    return RunOutput((prep.name, method, int(seed)), rec, history, make_trajectory(res, prep.scene))


def write_run(out: Path, run: RunOutput) -> None:
    """Write one run's files; the record last (atomically), so a record means a complete run."""
    from tsvec_core import save_trajectory

    k = run_key(*run.key)
    if run.history:
        np.savez_compressed(out / "histories" / f"{k}.npz", **run.history)
    if run.trajectory is not None:
        save_trajectory(out / "trajectories" / f"{k}.json", run.trajectory)
    tmp = out / "runs" / f".{k}.json.tmp"
    tmp.write_text(json.dumps(run.record, indent=1, default=_json_default))
    os.replace(tmp, out / "runs" / f"{k}.json")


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
    stream=None,
    ray: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """Run every missing (scene, method, seed), write all outputs, return the run records.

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
        # A run that failed on a Ray worker (status "failed") is run again.
        have = {
            run_key(r["scene"], r["method"], r["seed"])
            for r in load_records(out)
            if r.get("status") != "failed"
        }
        skipped = [x for x in todo if run_key(*x) in have]
        todo = [x for x in todo if run_key(*x) not in have]
        if skipped:
            stream.write(f"resume: {len(skipped)} runs already in {out}/runs\n")
    # Every run's settings up front: bad options fail before anything runs.
    configs = {x: _plan_config(profile, x[1], x[0], x[2], overrides) for x in todo}
    if ray is not None:
        from app.bench_ray import run_on_ray

        run_on_ray(
            todo,
            configs,
            profile=profile,
            out=out,
            steps=T,
            data_dir=data_dir,
            stream=stream,
            **ray,
        )
    else:
        _run_in_process(
            todo, configs, profile=profile, out=out, steps=T, data_dir=data_dir, stream=stream
        )
    records = load_records(out)
    write_outputs(out, records, profile=profile, scenes=scenes, data_dir=data_dir, stream=stream)
    return records


def _run_in_process(todo, configs, *, profile, out, steps, data_dir, stream) -> None:
    """The default executor: scene by scene, one run after the other, in this process."""
    progress = Progress(todo, profile.estimate_s, stream)
    by_scene: dict[str, list[tuple[str, str, int]]] = {}
    for x in todo:
        by_scene.setdefault(x[0], []).append(x)
    compiled: set[tuple[str, str]] = set()
    for scene_name, runs in by_scene.items():
        prep = prepare_bench_scene(scene_name, profile=profile, steps=steps, data_dir=data_dir)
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


def cloud_arrays(scene, max_points: int = 6000) -> dict[str, Any]:
    """A fixed subsample of the scene's cloud and ROI (object frame) for the renderings."""
    P = scene.n_points
    idx = np.arange(P)
    if P > max_points:
        idx = np.sort(np.random.default_rng(0).choice(P, max_points, replace=False))
    return dict(
        points=np.asarray(scene.points)[idx].astype(np.float32),
        roi=np.asarray(scene.roi)[idx].astype(np.float32),
        offset=np.asarray(scene.offset),
        scale=float(scene.scale),
        units=str(scene.units),
    )


def save_cloud(path: Path, scene, max_points: int = 6000) -> None:
    """Write :func:`cloud_arrays` of the scene (``scenes/<scene>.npz``)."""
    np.savez_compressed(path, **cloud_arrays(scene, max_points))


def load_records(out: Path) -> list[dict[str, Any]]:
    return [json.loads(p.read_text()) for p in sorted((out / "runs").glob("*.json"))]


def write_csv(path: Path, records: list[dict[str, Any]]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(CSV_FIELDS), extrasaction="ignore")
        w.writeheader()
        for r in _sorted(records):
            w.writerow({k: r.get(k, "") for k in CSV_FIELDS})


def _sorted(records):
    so = {s: i for i, s in enumerate(BENCH_SCENES + ("cylinder",))}
    mo = {m: i for i, m in enumerate(METHOD_ORDER)}
    return sorted(
        records, key=lambda r: (so.get(r["scene"], 99), r["scene"], mo[r["method"]], r["seed"])
    )


def aggregate(records: list[dict[str, Any]]) -> dict[tuple[str, str], dict[str, Any]]:
    """(scene, method) -> mean / std / min / max over seeds of every numeric column."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in records:
        groups.setdefault((r["scene"], r["method"]), []).append(r)
    agg = {}
    for key, rs in groups.items():
        ok = [r for r in rs if not r["failed"]]
        a: dict[str, Any] = {"n": len(rs), "n_failed": len(rs) - len(ok), "runs": rs}
        for c in TERMS + COVERAGE + ("iterations", "time_s"):
            v = np.array([r[c] for r in ok], float)
            a[c] = {
                "mean": float(v.mean()) if len(v) else float("nan"),
                "std": float(v.std()) if len(v) else float("nan"),
                "min": float(v.min()) if len(v) else float("nan"),
                "max": float(v.max()) if len(v) else float("nan"),
            }
        a["status"] = sorted({r["status"] for r in rs})
        agg[key] = a
    return agg


def _e(x: float) -> str:
    return "–" if not np.isfinite(x) else f"{x:.2e}"


def _t(x: float) -> str:
    return "–" if not np.isfinite(x) else (f"{x:.3g}" if x < 100 else f"{x:.0f}")


def table_markdown(records: list[dict[str, Any]], with_paper: bool = True) -> str:
    """Table I layout: per scene, the single-trajectory group, then the particle group.

    Each cell is the mean over seeds; V also shows ± the standard deviation over seeds (0 for the
    deterministic methods, which run once). Bold: the lowest mean V of each group in a scene.
    With ``with_paper`` the paper's V and iterations are added as the last columns.
    """
    agg = aggregate(records)
    scenes = [s for s in _scene_order(records)]
    head = "| Scen. | Method | V_s | V_a | V_f | V_e | **V** (± std) | Iter. | Time (s) | runs |"
    sep = "|---|---|---|---|---|---|---|---|---|---|"
    if with_paper:
        head += " paper V | paper Iter. |"
        sep += "---|---|"
    lines = [head, sep]
    for s in scenes:
        for group in (SINGLE, tuple(m for m in METHOD_ORDER if m not in SINGLE)):
            present = [m for m in group if (s, m) in agg]
            vals = {m: agg[(s, m)]["V"]["mean"] for m in present}
            finite = {m: v for m, v in vals.items() if np.isfinite(v)}
            best = min(finite, key=finite.get) if finite else None
            for m in present:
                a = agg[(s, m)]
                cells = [_e(a[t]["mean"]) for t in TERMS[:4]]
                v = f"{_e(a['V']['mean'])} ± {a['V']['std']:.1e}"
                if m == best:
                    v = f"**{v}**"
                fail = f" ({a['n_failed']} failed)" if a["n_failed"] else ""
                row = (
                    f"| {SCENE_LABEL.get(s, s)} | {METHOD_LABEL[m]} | "
                    + " | ".join(cells)
                    + f" | {v} | {_t(a['iterations']['mean'])} | {_t(a['time_s']['mean'])} | "
                    + f"{a['n']}{fail} |"
                )
                if with_paper:
                    p = PAPER_TABLE.get(s, {}).get(m, "n/a")
                    if p is None:
                        row += " – | – |"
                    elif p == "n/a":
                        row += " | |"
                    else:
                        row += f" {p[4]:.2e} | {p[5]} |"
                lines.append(row)
    return "\n".join(lines) + "\n"


def paper_table_markdown() -> str:
    """The paper's Table I (all columns), for side-by-side reading."""
    lines = [
        "| Scen. | Method | V_s | V_a | V_f | V_e | V | Iter. | Time (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for s, rows in PAPER_TABLE.items():
        for m in METHOD_ORDER:
            p = rows.get(m)
            cells = ["–"] * 7 if p is None else [f"{x:.2e}" for x in p[:5]] + [str(p[5]), str(p[6])]
            lines.append(f"| {SCENE_LABEL[s]} | {METHOD_LABEL[m]} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def coverage_markdown(records: list[dict[str, Any]]) -> str:
    """Coverage figures (mesh units) of the best trajectory, mean over seeds."""
    agg = aggregate(records)
    units = {r["scene"]: r.get("units", "") for r in records}
    lines = [
        "| Scen. | Method | ROI covered | time over ROI | mean abs SDF | mean align (deg) | "
        "path length | units |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in _scene_order(records):
        for m in METHOD_ORDER:
            if (s, m) not in agg:
                continue
            a = agg[(s, m)]
            lines.append(
                f"| {SCENE_LABEL.get(s, s)} | {METHOD_LABEL[m]} | "
                f"{a['roi_covered_fraction']['mean']:.1%} | "
                f"{a['time_over_roi_fraction']['mean']:.1%} | {_e(a['sdf_abs_mean']['mean'])} | "
                f"{a['align_deg_mean']['mean']:.1f} | {a['path_length']['mean']:.3g} | "
                f"{units[s]} |"
            )
    return "\n".join(lines) + "\n"


def ordering_markdown(records: list[dict[str, Any]]) -> str:
    """Per scene: methods sorted by mean V (ours and the paper's) and the paper's claims checked."""
    agg = aggregate(records)
    lines = [
        "| Scen. | our ordering (mean V, low → high) | paper ordering | TSVEC lowest | "
        "Batch GN < GN | SE worst | TSVEC / GN (ours, paper) |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in _scene_order(records):
        ours = {
            m: agg[(s, m)]["V"]["mean"]
            for m in METHOD_ORDER
            if (s, m) in agg and np.isfinite(agg[(s, m)]["V"]["mean"])
        }
        paper = {m: p[4] for m, p in PAPER_TABLE.get(s, {}).items() if p is not None}

        def order(d):
            return " < ".join(METHOD_LABEL[m] for m in sorted(d, key=d.get))

        def claims(d):
            if not d:
                return ("", "", "")
            lo = min(d, key=d.get) == "tsvec" if "tsvec" in d else None
            bg = d["batch-gn"] < d["gn"] if {"batch-gn", "gn"} <= d.keys() else None
            se = max(d, key=d.get) == "se" if "se" in d else None
            return tuple("" if c is None else ("yes" if c else "**no**") for c in (lo, bg, se))

        c = claims(ours)
        ratio = ""
        if {"tsvec", "gn"} <= ours.keys():
            ratio = f"{ours['tsvec'] / ours['gn']:.2f}"
            if {"tsvec", "gn"} <= paper.keys():
                ratio += f", {paper['tsvec'] / paper['gn']:.2f}"
        lines.append(
            f"| {SCENE_LABEL.get(s, s)} | {order(ours)} | {order(paper) if paper else ''} | "
            f"{c[0]} | {c[1]} | {c[2]} | {ratio} |"
        )
    return "\n".join(lines) + "\n"


def _scene_order(records):
    seen = []
    for r in _sorted(records):
        if r["scene"] not in seen:
            seen.append(r["scene"])
    return seen


def _load_avg() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def write_outputs(out: Path, records, *, profile: Profile, scenes, data_dir, stream) -> None:
    """CSV, Markdown tables, summary and plots from all run records in ``out``."""
    from app import bench_plots

    write_csv(out / "results.csv", records)
    md = [
        f"# tsvec bench — profile `{profile.name}`\n",
        f"{len(records)} runs; generated {_dt.datetime.now().isoformat(timespec='seconds')}; "
        f"load average at the end {_load_avg()} on {os.cpu_count()} CPUs.\n",
        "## Energies (Table I layout)\n",
        table_markdown(records),
        "\n## Orderings\n",
        ordering_markdown(records),
        "\n## Coverage of the best trajectory\n",
        coverage_markdown(records),
    ]
    (out / "table.md").write_text("\n".join(md))
    summary = {
        "profile": dataclasses.asdict(profile),
        "n_runs": len(records),
        "load_average_end": _load_avg(),
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "total_run_s": float(sum(r["time_s"] for r in records)),
        "created": _dt.datetime.now().isoformat(timespec="seconds"),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=_json_default))
    bench_plots.plot_all(out, records, data_dir=data_dir, scene_config=profile.scene_config)
    stream.write(f"wrote {out}/results.csv, table.md, plots/\n")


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
    """Persistent XLA compilation cache (``--jax-cache``) for this process and Ray workers."""
    defaults.enable_jax_cache(cache or defaults.jax_cache_dir())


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
            ray=bench_ray.options_from_args(args),
        )
    except TsvecInputError as e:
        sys.stderr.write(f"tsvec bench: {e}\n")
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(bench_main())
