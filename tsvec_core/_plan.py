"""One entry point for every method: ``plan(problem, method, config, on_progress)``.

The method is looked up in the registry (:data:`tsvec_core.METHODS`, ``_optimizers/_registry``):
its spec turns the config into parameters, builds the state and runs the chunks; this module
never branches on a method's name. The optimisation runs as a Python loop over jitted chunks
of iterations (IPOPT: its own host loop, :func:`_plan_host`). The chunk length is a
traced value, so the loop adapts it (after timing one chunk) to report roughly every
``config.report_every`` seconds without recompiling. After each chunk ``on_progress`` receives a
:class:`Snapshot` of immutable numpy arrays; returning ``False`` cancels the run at that point.
A non-finite energy stops the run and keeps the last finite state (status ``"diverged"``).
Results are deterministic for a given seed.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from typing import Any

import jax.numpy as jnp
import numpy as np

from ._errors import TsvecInputError
from ._metrics import jit_terms, trajectory_metrics
from ._optimizers import _common
from ._optimizers._registry import Method, method_spec
from ._problem import Problem, farthest_roi_pair, initial_trajectories

#: The one table of numeric bounds of :class:`PlanConfig`: name -> (lowest, highest, integer).
#: ``validated()`` enforces it; the studio's widgets and the app's checks read it.
PLAN_BOUNDS: dict[str, tuple[float, float, bool]] = {
    "n_particles": (1, 1000, True),
    "iters": (1, 1_000_000, True),
    "seed": (0, 2**31 - 1, True),
    "step": (1e-8, 10.0, False),
    "kernel_length": (1e-6, 1e3, False),
    "init_noise": (0.0, 1.0, False),
    "damping": (0.0, 1e6, False),
    "tol": (0.0, 1.0, False),
    "report_every": (0.01, 60.0, False),
    "time_limit": (0.1, 1e6, False),
    "repulsion_half_life": (0.0, 1e9, False),
    "polish_after": (0.0, 1.0, False),
    "stop_window": (0, 1_000_000, True),
    "stop_tol": (0.0, 1.0, False),
    "kernel_rank": (1, 1000, True),
}

# The two TSVEC/SE update rules (docs/formulation.md, "Convergent TSVEC"). Step control and the
# polish phase are TSVEC's (they need the Gauss–Newton preconditioner); SE keeps the plain SVGD
# step and only takes the kernel and the stopping rule.
VARIANTS: dict[str, dict[str, Any]] = {
    "robust": dict(
        kernel="trajectory",
        step_control=True,
        polish=True,
        polish_after=0.5,
        repulsion_half_life=0.0,
        stop_window=20,
        stop_tol=1e-3,
    ),
    "paper": dict(
        kernel="timestep",
        step_control=False,
        polish=False,
        polish_after=0.5,
        repulsion_half_life=0.0,
        stop_window=0,
        stop_tol=1e-3,
    ),
}


@dataclasses.dataclass(frozen=True)
class PlanConfig:
    """Settings of one planning run (see docs/optimizers.md for every choice).

    ``n_particles`` is forced to 1 and ``init_noise`` to 0 for the single-trajectory methods
    (``Method.particles`` false: gn, lbfgs, ipopt): they start from the noise-free straight
    line, as in the paper. The presets' values are the methods' (``Method.presets``).
    """

    method: str = "tsvec"
    n_particles: int = 100
    iters: int = 1000
    step: float = 0.1
    kernel_length: float = 0.05
    seed: int = 0
    init_noise: float = 0.005
    damping: float = 1e-3
    tol: float = 1e-4
    precond: str = "structured"
    kernel_normalize: str = "mean"
    kernel_rank: int | None = 32
    # TSVEC/SE update rule: "robust" (convergent, default) or "paper" (the literal update). The
    # settings below left at None take the variant's value (:data:`VARIANTS`) in validated().
    variant: str = "robust"
    kernel: str | None = None
    step_control: bool | None = None
    polish: bool | None = None
    polish_after: float | None = None
    repulsion_half_life: float | None = None
    stop_window: int | None = None
    stop_tol: float | None = None
    time_limit: float | None = None
    ipopt_hessian: str = "limited-memory"
    report_every: float = 0.3

    @classmethod
    def paper(cls, method: str = "tsvec", **overrides: Any) -> PlanConfig:
        """The paper's settings (100 particles, 1000 TSVEC / 9999 SE iterations, …)."""
        return cls.preset("paper", method, **overrides)

    @classmethod
    def fast(cls, method: str = "tsvec", **overrides: Any) -> PlanConfig:
        """A preset for an ordinary 2-core CPU: fewer particles and iterations."""
        return cls.preset("fast", method, **overrides)

    @classmethod
    def preset(cls, name: str, method: str = "tsvec", **overrides: Any) -> PlanConfig:
        """The settings preset ``name`` ("paper" or "fast") of a method, with overrides."""
        values = method_spec(method).presets.get(name)
        if values is None:
            raise TsvecInputError(f"unknown preset {name!r}; choose 'paper' or 'fast'")
        return cls(method=method, **{**values, **overrides})._checked()

    def _checked(self) -> PlanConfig:
        """Validated, but settings left to the variant stay None (so that replacing ``variant``
        later still changes them); :meth:`validated` fills them in."""
        v = self.validated()
        return dataclasses.replace(v, **{k: getattr(self, k) for k in VARIANTS[v.variant]})

    def validated(self) -> PlanConfig:
        """Return a checked copy (single-trajectory methods get N = 1, no noise)."""
        spec = method_spec(self.method)

        def num(name):
            lo, hi, integer = PLAN_BOUNDS[name]
            v = getattr(self, name)
            ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            if integer and ok:
                ok = float(v).is_integer()
            if not ok or not (lo <= v <= hi):
                kind = "an integer" if integer else "a number"
                raise TsvecInputError(f"{name}={v!r} must be {kind} in [{lo}, {hi}]")

        for name in ("n_particles", "iters", "seed", "step", "kernel_length", "init_noise"):
            num(name)
        for name in ("damping", "tol", "report_every"):
            num(name)
        if self.time_limit is not None:
            num("time_limit")
        if self.precond not in ("structured", "exact"):
            raise TsvecInputError(f"precond={self.precond!r} must be 'structured' or 'exact'")
        if self.variant not in VARIANTS:
            raise TsvecInputError(f"variant={self.variant!r} must be one of {', '.join(VARIANTS)}")
        resolved = {
            k: (v if getattr(self, k) is None else getattr(self, k))
            for k, v in VARIANTS[self.variant].items()
        }
        if not spec.preconditioned:  # step control and polish need the GN preconditioner
            resolved.update(step_control=False, polish=False)
        self = dataclasses.replace(self, **resolved)
        if self.kernel not in ("timestep", "trajectory"):
            raise TsvecInputError(f"kernel={self.kernel!r} must be 'timestep' or 'trajectory'")
        for flag in ("step_control", "polish"):
            if not isinstance(getattr(self, flag), bool):
                raise TsvecInputError(f"{flag}={getattr(self, flag)!r} must be true or false")
        for name in ("repulsion_half_life", "polish_after", "stop_window", "stop_tol"):
            num(name)
        if self.kernel_rank is not None:
            num("kernel_rank")
        if self.kernel_normalize not in ("mean", "sum"):
            raise TsvecInputError(f"kernel_normalize={self.kernel_normalize!r}: 'mean' or 'sum'")
        if self.ipopt_hessian not in ("limited-memory", "exact"):
            raise TsvecInputError(f"ipopt_hessian={self.ipopt_hessian!r}: 'limited-memory'|'exact'")
        cfg = dataclasses.replace(
            self,
            n_particles=int(self.n_particles),
            iters=int(self.iters),
            seed=int(self.seed),
            stop_window=int(self.stop_window),
        )
        if not spec.particles:
            cfg = dataclasses.replace(cfg, n_particles=1, init_noise=0.0)
        return cfg

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class Snapshot:
    """Progress of a running plan (numpy, object frame).

    ``poses``/``V`` are the current iterate; ``best_V`` is every particle's lowest V so far and
    ``best`` the particle holding the lowest of them, whose trajectory is ``best_poses``: what
    the run returns if it stops now.
    """

    method: str
    iteration: int
    total: int
    poses: np.ndarray  # (N, T, 7) wxyz_xyz, current iterate
    V: np.ndarray  # (N,) current energies
    terms: dict[str, float]  # V_s, V_a, V_f, V_e, V of best_poses (the overall best iterate)
    best: int
    elapsed: float
    V_history: np.ndarray  # (k,) lowest V seen after each iteration so far (non-increasing)
    best_V: np.ndarray  # (N,) lowest V of each particle so far
    best_poses: np.ndarray  # (T, 7) the overall best iterate so far
    phase: str = ""  # tsvec: "stein" or "polish"


@dataclasses.dataclass(frozen=True)
class PlanResult:
    """Outcome of :func:`plan` (object frame; ``metrics`` in mesh units, see ``_metrics``).

    ``particles``/``V``/``terms`` are each particle's *best* iterate seen during the run (for GN
    that is its last); ``best_poses`` is the lowest of them; ``last_particles`` the final iterate.
    """

    method: str
    config: PlanConfig
    best_poses: np.ndarray  # (T, 7)
    best_index: int
    particles: np.ndarray  # (N, T, 7) best iterate per particle
    V: np.ndarray  # (N,) their energies
    terms: dict[str, np.ndarray]  # (N,) each
    V_history: np.ndarray  # (K,) lowest V seen after each iteration (non-increasing)
    V_history_all: np.ndarray  # (K, N) every particle's V at each iteration
    time_history: np.ndarray  # (K,) seconds since the start
    iterations: int
    status: str  # converged | max_iters | cancelled | diverged | time_limit
    message: str
    wall_time: float
    metrics: dict[str, Any]
    initial_poses: np.ndarray  # (N, T, 7)
    last_particles: np.ndarray | None = None  # (N, T, 7) final iterate

    @property
    def cancelled(self) -> bool:
        return self.status == "cancelled"


# One trajectory at a time: a snapshot needs only the overall best iterate's terms (all N
# particles' took ~40 % of a 0.3 s chunk at N = 100, measured). The result's N trajectories go
# through the same executable as the metrics (one program to compile instead of two; ~1.5× the
# CPU time of a batched call, once per plan).
def _np_terms(problem: Problem, X: np.ndarray) -> dict[str, np.ndarray]:
    """Energy terms of trajectories X (N, T, 7): dict of (N,) float64."""
    rows = [jit_terms(problem, jnp.asarray(x)) for x in np.asarray(X)]
    return {k: np.asarray([float(r[k]) for r in rows]) for k in rows[0]}


def plan(
    problem: Problem,
    method: str | PlanConfig = "tsvec",
    config: PlanConfig | None = None,
    on_progress: Callable[[Snapshot], bool | None] | None = None,
    *,
    units: str = "unitless",
    initial: np.ndarray | None = None,
) -> PlanResult:
    """Optimise a coverage trajectory with one of :data:`tsvec_core.METHODS`.

    Args:
        problem: the problem (see :func:`tsvec_core.make_problem`).
        method: a method name, or a :class:`PlanConfig` (then ``config`` must be None).
        config: settings; defaults to :meth:`PlanConfig.paper` of the method.
        on_progress: called with a :class:`Snapshot` after each chunk; ``False`` cancels.
        units: the mesh's units, for the metrics.
        initial: optional initial trajectories (N, T, 7) instead of the straight line.

    Returns the best iterate seen (per particle and overall), also when cancelled.
    """
    if isinstance(method, PlanConfig):
        if config is not None:
            raise TsvecInputError("pass the method name or a PlanConfig, not both")
        config = method
    else:
        method_spec(method)
        config = PlanConfig.paper(method) if config is None else config
        config = dataclasses.replace(config, method=method)
    config = config.validated()
    spec = method_spec(config.method)
    T, N = problem.steps, config.n_particles
    if initial is None:
        ends = farthest_roi_pair(np.asarray(problem.points), np.asarray(problem.roi))
        X0 = initial_trajectories(ends, T, N, seed=config.seed, noise_std=config.init_noise)
    else:
        X0 = np.asarray(initial, np.float32)
        if X0.shape != (N, T, 7) or not np.all(np.isfinite(X0)):
            raise TsvecInputError(f"initial trajectories must be finite with shape {(N, T, 7)}")
    run = _plan_chunked if spec.chunk is not None else _plan_host
    return run(problem, spec, config, X0, on_progress, units)


def _plan_chunked(problem, spec: Method, config, X0, on_progress, units) -> PlanResult:
    """The loop over jitted chunks (every method with ``Method.chunk``)."""
    params = spec.params(config)
    state = spec.init(problem, params, jnp.asarray(X0))
    t0 = time.perf_counter()
    hist: list[np.ndarray] = []
    times: list[float] = []
    n_chunk, n_calls, status, message = 1, 0, "max_iters", ""
    while len(hist) < config.iters:
        n = min(n_chunk, config.iters - len(hist), _common.MAX_CHUNK)
        tc = time.perf_counter()
        state, trace = spec.chunk(problem, params, state, jnp.int32(n))
        taken = int(trace.steps)
        n_calls += 1
        n_chunk = _next_chunk_length(config, n_chunk, n_calls, time.perf_counter() - tc, taken)
        now = time.perf_counter() - t0
        _extend_history(hist, times, np.asarray(trace.V)[:taken], now)
        # The chunk keeps the last finite state itself; here it is only reported.
        status, message, go_on = _after_chunk(
            problem, spec, config, state, trace, now, hist, on_progress
        )
        if not go_on:
            break
    if status == "converged" and spec.stein:
        message = (
            f"{config.method}: converged after {int(state.iterations)} iterations (best V "
            f"improved by less than {config.stop_tol:g} over {config.stop_window} iterations"
            + (", after the polish phase" if spec.phase(state) == "polish" else "")
            + ")"
        )
    wall = time.perf_counter() - t0
    return _result(problem, config, X0, state, hist, times, status, message, wall, units)


def _next_chunk_length(config, n_chunk: int, n_calls: int, dt: float, taken: int) -> int:
    """Iterations of the next chunk: ~``report_every`` seconds at the measured pace (the first
    call includes compilation, so the second is one iteration too)."""
    if n_calls >= 2 and taken > 0:
        per_iter = dt / taken
        return int(np.clip(config.report_every / max(per_iter, 1e-6), 1, _common.MAX_CHUNK))
    return 1 if n_calls == 1 else n_chunk


def _extend_history(hist: list, times: list, h: np.ndarray, now: float) -> None:
    """Append a chunk's V rows; their times are spread evenly over the chunk's duration."""
    if len(h):
        start = times[-1] if times else 0.0
        times.extend(np.linspace(start, now, len(h) + 1)[1:].tolist())
        hist.extend(list(h))


def _after_chunk(problem, spec, config, state, trace, now, hist, on_progress):
    """(status, message, go on?) after a chunk: divergence, stopping rule, progress report and
    cancel, time limit, no progress; ``max_iters`` while the run goes on."""
    m = config.method
    if bool(trace.diverged):
        message = (
            f"{m}: the energy became non-finite at iteration {len(hist) + 1}; "
            "stopped and kept the best finite iterate (try a smaller step or other weights)"
        )
        return "diverged", message, False
    stopped = bool(np.all(np.asarray(state.done)))
    status = "converged" if stopped else "max_iters"
    if on_progress is not None:
        if on_progress(_snapshot(problem, spec, state, config, now, hist)) is False:
            if stopped:
                return status, "", False
            return "cancelled", f"{m}: cancelled at iteration {len(hist)}", False
    if stopped:
        return status, "", False
    if config.time_limit is not None and now > config.time_limit:
        return "time_limit", f"{m}: stopped at the time limit {config.time_limit} s", False
    return status, "", int(trace.steps) > 0


def _best_history(hist: list[np.ndarray], V0: np.ndarray | None = None) -> np.ndarray:
    """Lowest V seen after each iteration (non-increasing), from per-iteration V rows."""
    if not hist:
        return np.zeros(0)
    rows = np.asarray(hist, np.float64).reshape(len(hist), -1)
    lowest = np.min(np.where(np.isfinite(rows), rows, np.inf), axis=1)
    if V0 is not None:
        lowest = np.concatenate([[np.min(V0)], lowest])
    return np.minimum.accumulate(lowest)[1 if V0 is not None else 0 :]


def _snapshot(problem, spec: Method, state, config, elapsed, hist) -> Snapshot:
    best_X = np.asarray(state.best.X)
    best_V = np.asarray(state.best.V, np.float64)
    b = int(np.argmin(np.where(np.isfinite(best_V), best_V, np.inf)))
    terms = {k: float(v[0]) for k, v in _np_terms(problem, best_X[b : b + 1]).items()}
    return Snapshot(
        method=spec.name,
        iteration=int(state.iterations),
        total=config.iters,
        poses=np.asarray(state.X).copy(),
        V=np.asarray(state.V, np.float64),
        terms=terms,
        best=b,
        elapsed=elapsed,
        V_history=_best_history(hist, best_V),
        best_V=best_V,
        best_poses=best_X[b].copy(),
        phase=spec.phase(state),
    )


def _result(problem, config, X0, state, hist, times, status, message, wall, units):
    """The :class:`PlanResult` of a finished run from its last state."""
    X = np.asarray(state.best.X)
    iters = int(state.iterations)
    terms = _np_terms(problem, X)
    V = terms["V"]
    best = int(np.argmin(np.where(np.isfinite(V), V, np.inf)))
    H = np.asarray(hist, np.float64).reshape(len(hist), -1) if hist else np.zeros((0, X.shape[0]))
    metrics = trajectory_metrics(problem, X[best], scale=float(problem.scale), units=units)
    metrics["iterations"] = iters
    metrics["time_s"] = wall
    if not message:
        message = f"{config.method}: {status} after {iters} iterations, V = {V[best]:.4g}"
    return PlanResult(
        method=config.method,
        config=config,
        best_poses=X[best].copy(),
        best_index=best,
        particles=X.copy(),
        V=V,
        terms=terms,
        V_history=_best_history(hist),
        V_history_all=H,
        time_history=np.asarray(times),
        iterations=iters,
        status=status,
        message=message,
        wall_time=wall,
        metrics=metrics,
        initial_poses=np.asarray(X0),
        last_particles=np.asarray(state.X).copy(),
    )


def _plan_host(problem, spec: Method, config, X0, on_progress, units) -> PlanResult:
    """A method that runs its own loop on the host (``Method.solve``: IPOPT)."""
    t0 = time.perf_counter()
    seen: list[np.ndarray] = []
    last = {"t": -1e9, "cancel": False}

    def on_iterate(state) -> bool:
        seen.append(np.asarray(state.V, np.float64))
        if on_progress is None:
            return True
        now = time.perf_counter() - t0
        if now - last["t"] < config.report_every:
            return True
        last["t"] = now
        if on_progress(_snapshot(problem, spec, state, config, now, seen)) is False:
            last["cancel"] = True
            return False
        return True

    params = spec.params(config)
    state = spec.solve(problem, params, spec.init(problem, params, X0), on_iterate)
    hist = [np.array([v]) for v in state.V_history]
    wall = time.perf_counter() - t0
    if last["cancel"]:
        status = "cancelled"
    elif config.time_limit is not None and wall >= config.time_limit:
        status = "time_limit"
    elif state.iterations >= config.iters:
        status = "max_iters"
    else:
        status = "converged"
    return _result(
        problem, config, X0, state, hist, list(state.time_history), status, "", wall, units
    )
