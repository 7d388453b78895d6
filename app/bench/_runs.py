"""One benchmark run: the prepared scene, the plan, its record and the files it writes."""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from app import defaults
from app.scenes import scene_label

from ._entries import SINGLE
from ._profiles import Profile

TERMS = ("V_s", "V_a", "V_f", "V_e", "V")
COVERAGE = (
    "roi_covered_fraction",
    "time_over_roi_fraction",
    "sdf_abs_mean",
    "align_deg_mean",
    "path_length",
)


def run_key(scene: str, method: str, seed: int) -> str:
    """File stem of a run; ``scene`` may be a spec (``builtin:torus``): its label is used."""
    return f"{scene_label(scene)}__{method}__s{seed}"


def json_default(o: Any) -> Any:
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
    "sdf_eval",
    "kernel_length",
    "step",
    "compile_s",
)


@dataclasses.dataclass
class PreparedScene:
    """A benchmark scene ready to plan on: the scene, its SDF and the problem for horizon T
    (its SDF evaluated as ``sdf_eval``, one of ``tsvec_core.SDF_EVALS``).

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
    sdf_eval: str = defaults.SDF_EVAL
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

            self._problem = make_problem(
                self.scene, self.sdf, steps=self.steps, weights=Weights(), sdf_eval=self.sdf_eval
            )
        return self._problem

    def info(self) -> dict[str, Any]:
        """Scene columns of every run record."""
        s = self.scene
        return {
            "n_points": s.n_points,
            "n_eig": s.n_eig,
            "steps": self.steps,
            "sdf_eval": self.sdf_eval,
            "prep_s": self.prep_s,
        }

    def summary_line(self) -> str:
        s = self.scene
        return (
            f"scene {self.name}: {s.n_points} points, {s.n_eig} modes, T={self.steps}, "
            f"SDF {self.sdf_eval}, "
            f"prepared in {self.prep_s:.1f} s (SDF |f| {self.sdf_mean_abs:.2e})\n"
        )


def prepare_bench_scene(
    scene_name: str,
    *,
    profile: Profile,
    steps: int,
    data_dir: str | None = None,
    sdf_eval: str = defaults.SDF_EVAL,
) -> PreparedScene:
    """Scene (points, ROI, basis), SDF and problem of one benchmark scene (disk-cached);
    ``sdf_eval``: how the energy evaluates the SDF (``tsvec_core.SDF_EVALS``)."""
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
        scene,
        steps=steps,
        weights=Weights(),
        sdf_config=SdfConfig(**profile.sdf_config),
        sdf_eval=sdf_eval,
    )
    return PreparedScene(
        name=scene_name,
        scene=scene,
        sdf=sdf,
        steps=steps,
        prep_s=time.perf_counter() - t_prep,
        sdf_mean_abs=float(sdf_report.mean_abs_surface),
        sdf_eval=sdf_eval,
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
    """Plan one (scene, method, seed) with ``cfg`` (from :func:`run_config`); writes nothing.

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
    tmp.write_text(json.dumps(run.record, indent=1, default=json_default))
    os.replace(tmp, out / "runs" / f"{k}.json")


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
