"""One entry point for every method: ``plan(problem, method, config, on_progress)``.

The optimisation runs as a Python loop over jitted chunks of iterations. The chunk length is a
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
import types
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ._errors import TsvecInputError
from ._metrics import trajectory_metrics
from ._optimizers import _common
from ._optimizers._gn import GNParams, gn_chunk, gn_init
from ._optimizers._ipopt import run_ipopt
from ._optimizers._lbfgs import lbfgs_chunk, lbfgs_init
from ._optimizers._stein import SteinParams, stein_chunk, stein_init
from ._problem import Problem, farthest_roi_pair, initial_trajectories

METHODS = ("tsvec", "se", "gn", "batch-gn", "lbfgs", "ipopt")
PARTICLE_METHODS = ("tsvec", "se", "batch-gn")
STEIN_METHODS = ("tsvec", "se")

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

_PAPER = {
    "tsvec": dict(n_particles=100, iters=1000, step=0.1),
    "se": dict(n_particles=100, iters=9999, step=0.02),
    "gn": dict(n_particles=1, iters=500),
    "batch-gn": dict(n_particles=100, iters=500),
    "lbfgs": dict(n_particles=1, iters=1000),
    "ipopt": dict(n_particles=1, iters=1000, time_limit=600.0),
}
_FAST = {
    "tsvec": dict(n_particles=16, iters=200, step=0.1),
    "se": dict(n_particles=16, iters=1000, step=0.02),
    "gn": dict(n_particles=1, iters=200),
    "batch-gn": dict(n_particles=16, iters=200),
    "lbfgs": dict(n_particles=1, iters=500),
    "ipopt": dict(n_particles=1, iters=300, time_limit=120.0),
}


@dataclasses.dataclass(frozen=True)
class PlanConfig:
    """Settings of one planning run (see docs/optimizers.md for every choice).

    ``n_particles`` is forced to 1 and ``init_noise`` to 0 for the single-trajectory methods
    (gn, lbfgs, ipopt): they start from the noise-free straight line, as in the paper.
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
        _check_method(method)
        return cls(method=method, **{**_PAPER[method], **overrides})._checked()

    @classmethod
    def fast(cls, method: str = "tsvec", **overrides: Any) -> PlanConfig:
        """A preset for an ordinary 2-core CPU: fewer particles and iterations."""
        _check_method(method)
        return cls(method=method, **{**_FAST[method], **overrides})._checked()

    def _checked(self) -> PlanConfig:
        """Validated, but settings left to the variant stay None (so that replacing ``variant``
        later still changes them); :meth:`validated` fills them in."""
        v = self.validated()
        return dataclasses.replace(v, **{k: getattr(self, k) for k in VARIANTS[v.variant]})

    def validated(self) -> PlanConfig:
        """Return a checked copy (single-trajectory methods get N = 1, no noise)."""
        _check_method(self.method)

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
        if self.method not in ("tsvec",):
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
        if cfg.method not in PARTICLE_METHODS:
            cfg = dataclasses.replace(cfg, n_particles=1, init_noise=0.0)
        return cfg

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _check_method(method: str) -> None:
    if method not in METHODS:
        raise TsvecInputError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")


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
    terms: dict[str, np.ndarray]  # V_s, V_a, V_f, V_e, V: (N,) of each particle's best iterate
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


_jit_terms = jax.jit(_common.batched_terms)
_jit_gn_init = jax.jit(gn_init)
_jit_gn_chunk = jax.jit(gn_chunk)
_jit_stein_init = jax.jit(stein_init)
_jit_stein_chunk = jax.jit(stein_chunk)
_jit_lbfgs_init = jax.jit(lbfgs_init)
_jit_lbfgs_chunk = jax.jit(lbfgs_chunk)


def _np_terms(problem: Problem, X: np.ndarray) -> dict[str, np.ndarray]:
    return {k: np.asarray(v, np.float64) for k, v in _jit_terms(problem, jnp.asarray(X)).items()}


def plan(
    problem: Problem,
    method: str | PlanConfig = "tsvec",
    config: PlanConfig | None = None,
    on_progress: Callable[[Snapshot], bool | None] | None = None,
    *,
    units: str = "unitless",
    initial: np.ndarray | None = None,
) -> PlanResult:
    """Optimise a coverage trajectory with one of :data:`METHODS`.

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
        _check_method(method)
        config = PlanConfig.paper(method) if config is None else config
        config = dataclasses.replace(config, method=method)
    config = config.validated()
    T, N = problem.steps, config.n_particles
    if initial is None:
        ends = farthest_roi_pair(np.asarray(problem.points), np.asarray(problem.roi))
        X0 = initial_trajectories(ends, T, N, seed=config.seed, noise_std=config.init_noise)
    else:
        X0 = np.asarray(initial, np.float32)
        if X0.shape != (N, T, 7) or not np.all(np.isfinite(X0)):
            raise TsvecInputError(f"initial trajectories must be finite with shape {(N, T, 7)}")
    if config.method == "ipopt":
        return _plan_ipopt(problem, config, X0, on_progress, units)
    return _plan_chunked(problem, config, X0, on_progress, units)


def stein_params(config: PlanConfig) -> SteinParams:
    """The Stein optimiser's parameters for a validated TSVEC/SE config."""
    return SteinParams(
        step=config.step,
        kernel_length=config.kernel_length,
        damping=config.damping,
        preconditioned=(config.method == "tsvec"),
        precond=config.precond,
        kernel_normalize=config.kernel_normalize,
        kernel=config.kernel,
        kernel_rank=None if config.kernel_rank is None else int(config.kernel_rank),
        step_control=bool(config.step_control),
        repulsion_half_life=float(config.repulsion_half_life),
        polish=bool(config.polish),
        polish_at=int(round(float(config.polish_after) * config.iters)),
        stop_window=int(config.stop_window),
        stop_tol=float(config.stop_tol),
        gn=GNParams(damping=config.damping, tol=config.tol),
    )


def _method_fns(problem: Problem, config: PlanConfig, X0j: jax.Array):
    """(initial state, chunk(state, best, n)) of a chunked method."""
    m = config.method
    if m in ("gn", "batch-gn"):
        params = GNParams(damping=config.damping, tol=config.tol)
        state = _jit_gn_init(problem, X0j, params)
        return state, lambda s, b, n: _jit_gn_chunk(problem, s, params, n, b)
    if m in STEIN_METHODS:
        params = stein_params(config)
        state = _jit_stein_init(problem, X0j, params)
        return state, lambda s, b, n: _jit_stein_chunk(problem, s, params, n, b)
    state = _jit_lbfgs_init(problem, X0j)
    tol = jnp.float32(config.tol)
    return state, lambda s, b, n: _jit_lbfgs_chunk(problem, s, tol, n, b)


def _phase(config: PlanConfig, state: Any) -> str:
    if config.method != "tsvec":
        return ""
    return "polish" if int(state.phase) == 1 else "stein"


def _plan_chunked(problem, config, X0, on_progress, units) -> PlanResult:
    m = config.method
    state, chunk = _method_fns(problem, config, jnp.asarray(X0))
    best = _common.Best.of(state.X, state.V)
    t0 = time.perf_counter()
    hist: list[np.ndarray] = []
    times: list[float] = []
    done_iters, n_chunk, status, message = 0, 1, "max_iters", ""
    n_calls = 0
    while done_iters < config.iters:
        n = min(n_chunk, config.iters - done_iters, _common.MAX_CHUNK)
        tc = time.perf_counter()
        state, best, h, taken, diverged = chunk(state, best, jnp.int32(n))
        taken, diverged = int(taken), bool(diverged)
        dt = time.perf_counter() - tc
        n_calls += 1
        if n_calls >= 2 and taken > 0:  # the first call includes compilation
            per_iter = dt / taken
            n_chunk = int(np.clip(config.report_every / max(per_iter, 1e-6), 1, _common.MAX_CHUNK))
        elif n_calls == 1:
            n_chunk = 1
        now = time.perf_counter() - t0
        h = np.asarray(h)[:taken]
        if len(h):
            start = times[-1] if times else 0.0
            times.extend(np.linspace(start, now, len(h) + 1)[1:].tolist())
            hist.extend(list(h))
            done_iters += len(h)
        # The chunk keeps the last finite state itself; here it is only reported.
        if diverged:
            status = "diverged"
            message = (
                f"{m}: the energy became non-finite at iteration {done_iters + 1}; "
                "stopped and kept the best finite iterate (try a smaller step or other weights)"
            )
            break
        stopped = bool(np.all(np.asarray(state.done)))
        if stopped:
            status = "converged"
        if on_progress is not None:
            snap = _snapshot(problem, m, state, best, done_iters, config, now, hist)
            if on_progress(snap) is False:
                if not stopped:
                    status, message = "cancelled", f"{m}: cancelled at iteration {done_iters}"
                break
        if stopped:
            break
        if config.time_limit is not None and now > config.time_limit:
            status, message = "time_limit", f"{m}: stopped at the time limit {config.time_limit} s"
            break
        if taken == 0:
            break
    iters = done_iters
    if m in ("gn", "batch-gn", "lbfgs"):
        iters = int(np.max(np.asarray(state.iters)))
    if status == "converged" and m in STEIN_METHODS:
        message = (
            f"{m}: converged after {iters} iterations (best V improved by less than "
            f"{config.stop_tol:g} over {config.stop_window} iterations"
            + (", after the polish phase" if _phase(config, state) == "polish" else "")
            + ")"
        )
    return _result(
        problem,
        config,
        X0,
        np.asarray(best.X),
        np.asarray(state.X),
        hist,
        times,
        iters,
        status,
        message,
        time.perf_counter() - t0,
        units,
    )


def _best_history(hist: list[np.ndarray], V0: np.ndarray | None = None) -> np.ndarray:
    """Lowest V seen after each iteration (non-increasing), from per-iteration V rows."""
    if not hist:
        return np.zeros(0)
    rows = np.asarray(hist, np.float64).reshape(len(hist), -1)
    lowest = np.min(np.where(np.isfinite(rows), rows, np.inf), axis=1)
    if V0 is not None:
        lowest = np.concatenate([[np.min(V0)], lowest])
    return np.minimum.accumulate(lowest)[1 if V0 is not None else 0 :]


def _snapshot(problem, method, state, best, it, config, elapsed, hist) -> Snapshot:
    best_X = np.asarray(best.X)
    terms = _np_terms(problem, best_X)
    best_V = np.asarray(best.V, np.float64)
    b = int(np.argmin(np.where(np.isfinite(best_V), best_V, np.inf)))
    return Snapshot(
        method=method,
        iteration=it,
        total=config.iters,
        poses=np.asarray(state.X).copy(),
        V=np.asarray(state.V, np.float64),
        terms=terms,
        best=b,
        elapsed=elapsed,
        V_history=_best_history(hist, best_V),
        best_V=best_V,
        best_poses=best_X[b].copy(),
        phase=_phase(config, state),
    )


def _result(problem, config, X0, X, X_last, hist, times, iters, status, message, wall, units):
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
        last_particles=np.asarray(X_last).copy(),
    )


def _plan_ipopt(problem, config, X0, on_progress, units) -> PlanResult:
    t0 = time.perf_counter()
    seen: list[float] = []
    last = {"t": -1e9, "cancel": False}
    # IPOPT is not monotone in V (barrier and filter steps): keep the best iterate it visits.
    best = {"X": np.asarray(X0[:1], np.float32), "V": np.array([np.inf])}

    def on_iterate(it, X, V):
        seen.append(V)
        if np.isfinite(V) and V < best["V"][0]:
            best["X"], best["V"] = np.asarray(X, np.float32)[None].copy(), np.array([V])
        if on_progress is None:
            return True
        now = time.perf_counter() - t0
        if now - last["t"] < config.report_every:
            return True
        last["t"] = now
        current = types.SimpleNamespace(X=np.asarray(X)[None], V=np.array([V]))
        snap = _snapshot(
            problem,
            "ipopt",
            current,
            _common.Best(X=best["X"], V=best["V"]),
            it,
            config,
            now,
            [np.array([v]) for v in seen],
        )
        if on_progress(snap) is False:
            last["cancel"] = True
            return False
        return True

    X, V_hist, t_hist, iters = run_ipopt(
        problem,
        X0[0],
        max_iter=config.iters,
        time_limit=config.time_limit or 600.0,
        tol=config.tol,
        hessian=config.ipopt_hessian,
        on_iterate=on_iterate,
    )
    hist = [np.array([v]) for v in V_hist]
    wall = time.perf_counter() - t0
    if last["cancel"]:
        status = "cancelled"
    elif config.time_limit is not None and wall >= config.time_limit:
        status = "time_limit"
    elif iters >= config.iters:
        status = "max_iters"
    else:
        status = "converged"
    X_best = best["X"] if np.isfinite(best["V"][0]) else np.asarray(X, np.float32)[None]
    return _result(
        problem, config, X0, X_best, X[None], hist, t_hist, iters, status, "", wall, units
    )
