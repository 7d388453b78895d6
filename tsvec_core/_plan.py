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
    kernel: str = "timestep"
    kernel_rank: int | None = 32
    time_limit: float | None = None
    ipopt_hessian: str = "limited-memory"
    report_every: float = 0.3

    @classmethod
    def paper(cls, method: str = "tsvec", **overrides: Any) -> PlanConfig:
        """The paper's settings (100 particles, 1000 TSVEC / 9999 SE iterations, …)."""
        _check_method(method)
        return cls(method=method, **{**_PAPER[method], **overrides}).validated()

    @classmethod
    def fast(cls, method: str = "tsvec", **overrides: Any) -> PlanConfig:
        """A preset for an ordinary 2-core CPU: fewer particles and iterations."""
        _check_method(method)
        return cls(method=method, **{**_FAST[method], **overrides}).validated()

    def validated(self) -> PlanConfig:
        """Return a checked copy (single-trajectory methods get N = 1, no noise)."""
        _check_method(self.method)

        def num(name, lo, hi, integer=False):
            v = getattr(self, name)
            ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            if integer and ok:
                ok = float(v).is_integer()
            if not ok or not (lo <= v <= hi):
                kind = "an integer" if integer else "a number"
                raise TsvecInputError(f"{name}={v!r} must be {kind} in [{lo}, {hi}]")

        num("n_particles", 1, 1000, True)
        num("iters", 1, 1_000_000, True)
        num("seed", 0, 2**31 - 1, True)
        num("step", 1e-8, 10.0)
        num("kernel_length", 1e-6, 1e3)
        num("init_noise", 0.0, 1.0)
        num("damping", 0.0, 1e6)
        num("tol", 0.0, 1.0)
        num("report_every", 0.01, 60.0)
        if self.time_limit is not None:
            num("time_limit", 0.1, 1e6)
        if self.precond not in ("structured", "exact"):
            raise TsvecInputError(f"precond={self.precond!r} must be 'structured' or 'exact'")
        if self.kernel not in ("timestep", "trajectory"):
            raise TsvecInputError(f"kernel={self.kernel!r} must be 'timestep' or 'trajectory'")
        if self.kernel_rank is not None:
            num("kernel_rank", 1, 1000, True)
        if self.kernel_normalize not in ("mean", "sum"):
            raise TsvecInputError(f"kernel_normalize={self.kernel_normalize!r}: 'mean' or 'sum'")
        if self.ipopt_hessian not in ("limited-memory", "exact"):
            raise TsvecInputError(f"ipopt_hessian={self.ipopt_hessian!r}: 'limited-memory'|'exact'")
        cfg = dataclasses.replace(
            self, n_particles=int(self.n_particles), iters=int(self.iters), seed=int(self.seed)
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
    """Progress of a running plan (numpy, object frame)."""

    method: str
    iteration: int
    total: int
    poses: np.ndarray  # (N, T, 7) wxyz_xyz
    V: np.ndarray  # (N,)
    terms: dict[str, np.ndarray]  # V_s, V_a, V_f, V_e, V: (N,)
    best: int
    elapsed: float
    V_history: np.ndarray  # (k,) best V per iteration so far


@dataclasses.dataclass(frozen=True)
class PlanResult:
    """Outcome of :func:`plan` (object frame; ``metrics`` in mesh units, see ``_metrics``)."""

    method: str
    config: PlanConfig
    best_poses: np.ndarray  # (T, 7)
    best_index: int
    particles: np.ndarray  # (N, T, 7)
    V: np.ndarray  # (N,) final energies
    terms: dict[str, np.ndarray]  # (N,) each
    V_history: np.ndarray  # (K,) best V after each iteration
    V_history_all: np.ndarray  # (K, N)
    time_history: np.ndarray  # (K,) seconds since the start
    iterations: int
    status: str  # converged | max_iters | cancelled | diverged | time_limit
    message: str
    wall_time: float
    metrics: dict[str, Any]
    initial_poses: np.ndarray  # (N, T, 7)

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


def _plan_chunked(problem, config, X0, on_progress, units) -> PlanResult:
    m = config.method
    X0j = jnp.asarray(X0)
    if m in ("gn", "batch-gn"):
        params = GNParams(damping=config.damping, tol=config.tol)
        state = _jit_gn_init(problem, X0j, params)
        chunk = lambda s, n: _jit_gn_chunk(problem, s, params, n)  # noqa: E731
    elif m in ("tsvec", "se"):
        params = SteinParams(
            step=config.step,
            kernel_length=config.kernel_length,
            damping=config.damping,
            preconditioned=(m == "tsvec"),
            precond=config.precond,
            kernel_normalize=config.kernel_normalize,
            kernel=config.kernel,
            kernel_rank=None if config.kernel_rank is None else int(config.kernel_rank),
        )
        state = _jit_stein_init(problem, X0j)
        chunk = lambda s, n: _jit_stein_chunk(problem, s, params, n)  # noqa: E731
    else:  # lbfgs
        state = _jit_lbfgs_init(problem, X0j)
        tol = jnp.float32(config.tol)
        chunk = lambda s, n: _jit_lbfgs_chunk(problem, s, tol, n)  # noqa: E731

    t0 = time.perf_counter()
    hist: list[np.ndarray] = []
    times: list[float] = []
    done_iters, n_chunk, status, message = 0, 1, "max_iters", ""
    per_iter: float | None = None
    n_calls = 0
    while done_iters < config.iters:
        n = min(n_chunk, config.iters - done_iters, _common.MAX_CHUNK)
        tc = time.perf_counter()
        new_state, h, taken = chunk(state, jnp.int32(n))
        h = np.asarray(h)
        taken = int(taken)
        dt = time.perf_counter() - tc
        n_calls += 1
        if n_calls >= 2 and taken > 0:  # the first call includes compilation
            per_iter = dt / taken
            n_chunk = int(np.clip(config.report_every / max(per_iter, 1e-6), 1, _common.MAX_CHUNK))
        elif n_calls == 1:
            n_chunk = 1
        h = h[:taken]
        finite = np.all(np.isfinite(np.asarray(new_state.V))) and np.all(
            np.isfinite(np.asarray(new_state.X))
        )
        if not finite:
            good = np.all(np.isfinite(h), axis=1)
            status = "diverged"
            message = (
                f"{m}: the energy became non-finite at iteration {done_iters + taken}; "
                "stopped and kept the last finite iterate (try a smaller step or other weights)"
            )
            # Keep the previous chunk's state: h rows after the first bad one are dropped.
            first_bad = int(np.argmin(good)) if not good.all() else taken
            h = h[:first_bad]
        now = time.perf_counter() - t0
        if len(h):
            start = times[-1] if times else 0.0
            times.extend(np.linspace(start, now, len(h) + 1)[1:].tolist())
            hist.extend(list(h))
            done_iters += len(h)
        if status == "diverged":
            break
        state = new_state
        stopped = m not in ("tsvec", "se") and bool(np.all(np.asarray(state.done)))
        if stopped:
            status = "converged"
        if on_progress is not None:
            snap = _snapshot(problem, m, np.asarray(state.X), done_iters, config.iters, now, hist)
            if on_progress(snap) is False:
                status = "cancelled" if not stopped else status
                if not stopped:
                    message = f"{m}: cancelled at iteration {done_iters}"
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
    return _result(
        problem,
        config,
        X0,
        np.asarray(state.X),
        hist,
        times,
        iters,
        status,
        message,
        time.perf_counter() - t0,
        units,
    )


def _snapshot(problem, method, X, it, total, elapsed, hist) -> Snapshot:
    terms = _np_terms(problem, X)
    V = terms["V"]
    best = int(np.nanargmin(np.where(np.isfinite(V), V, np.inf)))
    vh = np.array([np.nanmin(r) for r in hist]) if hist else np.zeros(0)
    return Snapshot(
        method=method,
        iteration=it,
        total=total,
        poses=X.copy(),
        V=V,
        terms=terms,
        best=best,
        elapsed=elapsed,
        V_history=vh,
    )


def _result(problem, config, X0, X, hist, times, iters, status, message, wall, units):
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
        V_history=np.nanmin(H, axis=1) if len(H) else np.zeros(0),
        V_history_all=H,
        time_history=np.asarray(times),
        iterations=iters,
        status=status,
        message=message,
        wall_time=wall,
        metrics=metrics,
        initial_poses=np.asarray(X0),
    )


def _plan_ipopt(problem, config, X0, on_progress, units) -> PlanResult:
    t0 = time.perf_counter()
    seen: list[float] = []
    last = {"t": -1e9, "cancel": False}

    def on_iterate(it, X, V):
        seen.append(V)
        if on_progress is None:
            return True
        now = time.perf_counter() - t0
        if now - last["t"] < config.report_every:
            return True
        last["t"] = now
        snap = _snapshot(
            problem, "ipopt", X[None], it, config.iters, now, [np.array([v]) for v in seen]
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
    return _result(problem, config, X0, X[None], hist, t_hist, iters, status, "", wall, units)
