"""The work the studio's worker does, as plain functions on immutable inputs.

Everything here runs on the worker thread (the only thread that touches JAX) and calls only
``tsvec_core``'s API. Inputs are captured when the user presses a button; outputs are frozen
dataclasses holding numpy arrays, so the GUI thread can draw them while the worker moves on.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from pathlib import Path
from typing import Any

import numpy as np

from app import defaults
from tsvec_core import PlanConfig, PlanResult, TsvecInputError, Weights

from .catalog import SceneSource
from .worker import JobContext

# The studio's own caps, tighter than the core's bounds where memory or time is at stake: checked
# before anything is compiled, so a typo cannot exhaust memory. The limits used are these caps
# intersected with the core's one table (tsvec_core.PLAN_BOUNDS); "steps" is the problem's T.
_STUDIO_CAPS = {
    "n_particles": (1, 512),
    "iters": (1, 100_000),
    "steps": (3, 2000),
    "kernel_length": (1e-6, 10.0),
    "step": (1e-8, 10.0),
    "report_every": (0.05, 60.0),
    "init_noise": (0.0, 1.0),
}


def _limits() -> dict[str, tuple[float, float]]:
    from tsvec_core import PLAN_BOUNDS

    out = {}
    for name, (lo, hi) in _STUDIO_CAPS.items():
        if name in PLAN_BOUNDS:
            clo, chi, _ = PLAN_BOUNDS[name]
            lo, hi = max(lo, clo), min(hi, chi)
        out[name] = (lo, hi)
    return out


#: name -> (min, max) of every Plan-tab number: the validation and the widgets read this.
PLAN_PARAM_LIMITS = _limits()
# Particles × waypoints bound the planner's memory (the ergodic term evaluates every eigenfunction
# at every waypoint of every particle): 100 000 poses is 5× the paper's 100 × 200.
MAX_POSES = 100_000


@dataclasses.dataclass(frozen=True)
class PreparedScene:
    """A scene ready to paint (``sdf`` None until trained) — one per load generation."""

    generation: int
    source: SceneSource
    scene: Any  # tsvec_core.Scene (object frame)
    roi_from_file: bool = False  # True: start painting from scene.roi; False: from nothing
    sdf: Any = None  # tsvec_core SdfModel
    sdf_report: Any = None
    scene_seconds: float = 0.0
    sdf_seconds: float = 0.0


@dataclasses.dataclass(frozen=True)
class PlanRequest:
    """Everything a plan needs, captured at submit time (GUI values are not read later).

    Attributes:
        generation: the scene load this request was made on.
        roi: ``(P,)`` float32 ROI weights of that scene's points.
        config: the core's settings (method, particles, iterations, step …).
        weights: the energy weights of the problem.
        steps: waypoints ``T`` of the problem (not a PlanConfig setting: ``make_problem``'s).
        sdf_eval: how the problem evaluates the SDF (``make_problem``'s, one of
            ``tsvec_core.SDF_EVALS``).
    """

    generation: int
    roi: np.ndarray
    config: PlanConfig
    weights: Weights
    steps: int
    sdf_eval: str = defaults.SDF_EVAL

    @property
    def method(self) -> str:
        return self.config.method

    def replace(self, **changes: Any) -> PlanRequest:
        """A copy with ``changes``: request fields, or PlanConfig fields (``n_particles=2``)
        applied to its config; nothing is checked (:func:`validate_request` does)."""
        names = PlanConfig.__dataclass_fields__
        cfg = {k: changes.pop(k) for k in list(changes) if k in names}
        if cfg:
            changes["config"] = dataclasses.replace(changes.get("config", self.config), **cfg)
        return dataclasses.replace(self, **changes)


@dataclasses.dataclass(frozen=True)
class LiveSnapshot:
    """One streamed plan state: the core's snapshot and the V curve up to it.

    Attributes:
        job_id: the worker job streaming it.
        snapshot: the core's :class:`tsvec_core.Snapshot` (object frame, numpy arrays).
        V_history: ``(K, 2)`` iteration, best V so far, one row per snapshot of this run.
    """

    job_id: int
    snapshot: Any
    V_history: np.ndarray

    @property
    def best_v(self) -> float:
        """The lowest V seen so far (the status line and the live panel show this number)."""
        return best_v(self.snapshot)


def best_v(snap: Any) -> float:
    """The lowest V a core Snapshot has seen so far: what the run returns if it stops now."""
    V = snap.V if getattr(snap, "best_V", None) is None else snap.best_V
    V = np.asarray(V, dtype=np.float64)
    return float(V[snap.best]) if V.size else float("nan")


@dataclasses.dataclass(frozen=True)
class StoredResult:
    """What ``results/`` keeps of a :class:`tsvec_core.PlanResult`: a run restored at start
    reads the attributes a RunRecord shows from here (``result_id`` names its folder)."""

    result_id: str
    best_poses: np.ndarray  # (T, 7) wxyz_xyz object frame
    particles: np.ndarray  # (N, T, 7)
    V_history: np.ndarray  # (K,)
    iterations: int
    status: str
    message: str
    metrics: dict[str, float]


@dataclasses.dataclass(frozen=True)
class RunRecord:
    """A finished (or cancelled) plan of this session, or one restored from ``results/``.

    Attributes:
        result: the core's PlanResult (a plan of this session) or a :class:`StoredResult`.
        cancelled: the plan stopped early (its result's status, or a cancel seen by the job).
        coverage: ``(P,)`` time density of the best path on the cloud, sums to 1.
        target_density: ``(P,)`` the ROI's target density, sums to 1.
    """

    run_id: int
    job_id: int
    generation: int
    scene_name: str
    request: PlanRequest
    result: PlanResult | StoredResult
    seconds: float
    cancelled: bool
    coverage: np.ndarray
    target_density: np.ndarray

    @property
    def stored(self) -> bool:
        """Restored from ``results/`` (no PlanResult in memory)."""
        return isinstance(self.result, StoredResult)

    @property
    def best_poses(self) -> np.ndarray:
        return self.result.best_poses

    @property
    def particles(self) -> np.ndarray:
        return self.result.particles

    @property
    def V_history(self) -> np.ndarray:
        return self.result.V_history

    @property
    def iterations(self) -> int:
        return int(self.result.iterations)

    @property
    def status(self) -> str:
        """The core's status: converged, max_iters, cancelled, diverged, time_limit."""
        return str(self.result.status)

    @property
    def message(self) -> str:
        return str(self.result.message)

    @functools.cached_property
    def metrics(self) -> dict[str, float]:
        """The result's numeric metrics (mesh units)."""
        return {
            k: float(v)
            for k, v in dict(self.result.metrics).items()
            if isinstance(v, int | float) and not isinstance(v, bool)
        }

    @property
    def label(self) -> str:
        flag = " (cancelled)" if self.cancelled else ""
        if self.status == "diverged":
            flag = " (diverged)"
        v = self.metrics.get("V", float("nan"))
        return f"#{self.run_id} {self.request.method} V={v:.4g}{flag}"


def _readonly(a: Any) -> np.ndarray:
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


# ---- scene ---------------------------------------------------------------------------------


def load_scene(
    ctx: JobContext,
    source: SceneSource,
    *,
    generation: int,
    scene_config: Any,
    cache_dir: Path,
    in_child: bool = False,
) -> PreparedScene:
    """Load a mesh / colored cloud / benchmark scene and build its spectral basis.

    With ``in_child`` the expensive part runs first in a child process that fills
    ``cache_dir`` and is killed when the job is cancelled (app/studio/prepare_child.py); this
    call then only reads the cache. A scene this cache folder prepared before (a mark, see
    app/studio/prepared_marks.py) skips the child: a warm start reads the cache at once."""
    from .prepared_marks import mark_prepared, prepared_before

    if in_child and not prepared_before(source, scene_config, cache_dir):
        from .prepare_child import Cancelled, prepare_in_child

        ctx.progress(
            f"Sampling {scene_config.n_points} points and computing {scene_config.n_eig} "
            "Laplacian eigenfunctions (Cancel or a newer Load stops it)…"
        )
        try:
            prepare_in_child(source, scene_config, cache_dir, cancelled=lambda: ctx.cancelled)
        except Cancelled:
            ctx.check_cancelled()
            raise
    from tsvec_core import load_any, load_benchmark_scene, prepare_scene, scene_from_mesh

    t0 = time.monotonic()
    if source.kind == "benchmark":
        ctx.progress(f"Preparing benchmark scene '{source.name}' (eigenbasis, neighbour grid)…")
        from app.scenes import benchmark_data_dir, mesh_data_dir

        data_dir = source.path.parents[1] if source.path is not None else benchmark_data_dir()
        scene = load_benchmark_scene(
            source.name,
            data_dir=data_dir,
            mesh_dir=mesh_data_dir(data_dir),
            config=scene_config,
            cache_dir=cache_dir,
        )
        roi_from_file = True
    else:
        assert source.path is not None
        ctx.progress(f"Reading {source.path.name}…")
        if source.kind == "upload":  # parsed at upload time (maybe in a child process)
            from .parse_child import load_upload

            mesh, _cloud = load_upload(source.path)
        else:
            mesh, _cloud = load_any(source.path)
        ctx.check_cancelled()
        ctx.progress(
            f"Sampling {scene_config.n_points} points and computing {scene_config.n_eig} "
            "Laplacian eigenfunctions…"
        )
        roi_from_file = mesh is None
        if mesh is not None:
            scene = scene_from_mesh(
                mesh, name=source.name, units=source.units, config=scene_config, cache_dir=cache_dir
            )
        else:  # a colored point cloud (benchmark format), sampled down like a mesh
            keep = cloud_sample(len(_cloud.points), scene_config.n_points, scene_config.seed)
            if len(keep) < len(_cloud.points):
                ctx.progress(
                    f"Cloud has {len(_cloud.points)} points: using {len(keep)} of them "
                    "(Preparation → Points); computing the eigenfunctions…"
                )
            roi = np.asarray(_cloud.roi)[keep]
            scene = prepare_scene(
                np.asarray(_cloud.points)[keep],
                None if _cloud.normals is None else np.asarray(_cloud.normals)[keep],
                roi if np.any(roi > 0) else None,  # no ROI painted: cover everything
                name=source.name,
                units=source.units,
                config=scene_config,
                cache_dir=cache_dir,
            )
    if in_child:
        mark_prepared(source, scene_config, cache_dir)
    return PreparedScene(
        generation=generation,
        source=source,
        scene=scene,
        roi_from_file=roi_from_file,
        scene_seconds=time.monotonic() - t0,
    )


def cloud_sample(n: int, cap: int, seed: int = 0) -> np.ndarray:
    """Indices of at most ``cap`` of ``n`` cloud points (all of them when ``n <= cap``): a
    seeded uniform subset, in file order, so the work of preparing an uploaded cloud is
    bounded by the Points setting exactly as for a mesh (which is sampled to that many)."""
    if n <= cap:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, size=int(cap), replace=False))


def min_scene_points(scene_config: Any) -> int:
    """Fewest cloud points a scene can be built from with these settings (the core needs
    ``knn_k`` neighbours and ``n_eig < P - 1``)."""
    return max(10, int(scene_config.knn_k), int(scene_config.n_eig) + 2)


def train_scene_sdf(
    ctx: JobContext, prepared: PreparedScene, *, sdf_config: Any, cache_dir: Path
) -> PreparedScene:
    """Fit (or load from the cache) the neural SDF of a prepared scene."""
    from tsvec_core import train_sdf

    scene = prepared.scene
    ctx.progress(f"Training the neural SDF ({sdf_config.steps} steps; cached afterwards)…")
    t0 = time.monotonic()
    normals = scene.normals
    if normals is None:
        raise TsvecInputError(
            f"scene '{scene.name}' has no normals and no mesh: the SDF cannot be trained"
        )

    def on_chunk(done: int, total: int) -> None:
        # Cancel (a newer Load, shutdown) stops the training between chunks: nothing is cached.
        ctx.check_cancelled()
        ctx.progress(f"Training the neural SDF: step {done} / {total} (cached afterwards)…")

    sdf, report = train_sdf(
        scene.points,
        normals,
        sdf_config,
        cache_dir=cache_dir,
        mesh=getattr(scene, "mesh", None),
        on_chunk=on_chunk,
    )
    return dataclasses.replace(
        prepared, sdf=sdf, sdf_report=report, sdf_seconds=time.monotonic() - t0
    )


# ---- plan ----------------------------------------------------------------------------------


def validate_request(req: PlanRequest, n_points: int) -> None:
    """Reject bad parameters with a message naming the parameter (before any JAX work): the
    studio's caps first, then the core's own check of the whole config (what the worker would
    run), so that nothing passes here and fails on the worker."""
    from tsvec_core import SDF_EVALS, VARIANTS, method_spec

    cfg = req.config
    method_spec(cfg.method)  # an unknown method: TsvecInputError listing the choices
    if req.sdf_eval not in SDF_EVALS:
        raise TsvecInputError(
            f"SDF evaluation '{req.sdf_eval}' is not one of {', '.join(SDF_EVALS)}"
        )
    if cfg.variant not in VARIANTS:
        raise TsvecInputError(f"update '{cfg.variant}' is not one of {', '.join(VARIANTS)}")
    for name, (lo, hi) in PLAN_PARAM_LIMITS.items():
        v = req.steps if name == "steps" else getattr(cfg, name)
        try:  # float(): a huge int (10**300) or a string must not raise TypeError here
            ok = not isinstance(v, bool) and bool(np.isfinite(float(v))) and lo <= v <= hi
        except (TypeError, ValueError, OverflowError):
            ok = False
        if not ok:
            shown = repr(v) if len(repr(v)) <= 30 else repr(v)[:20] + "…"
            raise TsvecInputError(f"{name}={shown} must be in [{lo:g}, {hi:g}]")
    if cfg.n_particles * req.steps > MAX_POSES:
        raise TsvecInputError(
            f"n_particles × steps = {cfg.n_particles} × {req.steps} is over {MAX_POSES} poses: "
            "use fewer particles or fewer steps T (memory grows with their product)"
        )
    cfg.validated()
    req.weights.validate()  # the core's own check, same message as the CLI
    if req.roi.shape != (n_points,):
        raise TsvecInputError("the ROI does not match the scene: repaint it")
    if not np.any(req.roi > 0.1):
        raise TsvecInputError(
            "the region of interest is empty: paint some points on the surface (Paint tab: "
            "click on the object, or Shift+drag a rectangle), or import an ROI PLY, then Plan"
        )


def coverage_density(
    points: np.ndarray, mass: np.ndarray, positions: np.ndarray, sigma: float
) -> np.ndarray:
    """Where a path spends its time on the cloud: ``c_n ∝ m_n Σ_t exp(-‖p_n - x_t‖² / 2σ²)``.

    Args: points (P, 3), mass (P,), positions (T, 3) waypoints, sigma footprint std (same units).
    Returns: (P,) density summing to 1 (zeros if the path never comes near the surface).
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(points)
    c = np.zeros(len(points))
    for x in positions:
        idx = tree.query_ball_point(x, r=3.0 * sigma)
        if idx:
            d2 = np.sum((points[idx] - x) ** 2, axis=1)
            c[idx] += np.exp(-0.5 * d2 / sigma**2)
    c *= mass
    s = c.sum()
    return c / s if s > 0 else c


def run_plan(
    ctx: JobContext,
    prepared: PreparedScene,
    req: PlanRequest,
    *,
    run_id: int,
    publish: Any,
) -> RunRecord:
    """Build the problem, run ``plan()`` streaming snapshots to ``publish``, compute metrics."""
    from tsvec_core import make_problem, plan

    validate_request(req, len(prepared.scene.points))
    if prepared.sdf is None:
        raise TsvecInputError("the scene's SDF is not trained yet: wait for 'Scene ready'")
    scene = prepared.scene.with_roi(req.roi)
    ctx.progress("Building the problem…", 0.0)
    problem = make_problem(
        scene, prepared.sdf, steps=int(req.steps), weights=req.weights, sdf_eval=req.sdf_eval
    )
    history: list[tuple[int, float]] = []
    t0 = time.monotonic()
    ctx.progress(f"Compiling / running {req.method}…", 0.0)

    def on_progress(snap: Any) -> bool:
        vb = best_v(snap)  # never goes up
        history.append((int(snap.iteration), vb))
        publish(LiveSnapshot(ctx.job_id, snap, _readonly(np.asarray(history, np.float64))))
        ctx.progress(
            f"{req.method}: iteration {snap.iteration}/{snap.total}, best V = {vb:.5g}"
            + (" (polishing)" if snap.phase == "polish" else ""),
            snap.iteration / max(1, snap.total),
        )
        return not ctx.cancelled

    result = plan(problem, req.config, on_progress=on_progress, units=str(scene.units))
    seconds = time.monotonic() - t0
    best = np.asarray(result.best_poses, dtype=np.float64)
    if not np.all(np.isfinite(best)):
        raise TsvecInputError(
            "the optimisation diverged (non-finite poses): lower the step size or the weights"
        )
    sigma = float(np.asarray(problem.footprint_sigma))
    mass = np.asarray(scene.mass, dtype=np.float64)
    target = np.asarray(req.roi, dtype=np.float64) * mass
    return RunRecord(
        run_id=run_id,
        job_id=ctx.job_id,
        generation=prepared.generation,
        scene_name=str(scene.name),
        request=req,
        result=result,
        seconds=seconds,
        cancelled=bool(result.cancelled) or ctx.cancelled,
        coverage=_readonly(coverage_density(np.asarray(scene.points), mass, best[:, 4:], sigma)),
        target_density=_readonly(target / max(target.sum(), 1e-300)),
    )


def warm_up(ctx: JobContext, prepared: PreparedScene, req: PlanRequest) -> float:
    """Compile the planner for the current shapes with one chunk on a throw-away ROI."""
    from tsvec_core import make_problem, plan

    t0 = time.monotonic()
    pts = np.asarray(prepared.scene.points)
    # A ball of points around the first point: any non-empty ROI compiles the same program.
    d = np.linalg.norm(pts - pts[0], axis=1)
    roi = (d <= np.quantile(d, 0.05)).astype(np.float32)
    scene = prepared.scene.with_roi(roi)
    problem = make_problem(
        scene, prepared.sdf, steps=int(req.steps), weights=req.weights, sdf_eval=req.sdf_eval
    )
    # Two iterations: the chunk length is a traced value, so this compiles every program a
    # real run of the same shapes uses.
    cfg = dataclasses.replace(req.config, iters=2)
    plan(problem, cfg, on_progress=lambda s: not ctx.cancelled)
    return time.monotonic() - t0
