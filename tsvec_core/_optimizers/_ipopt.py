"""IPOPT baseline through cyipopt, on Lie-algebra coordinates.

Decision variables are ``ξ ∈ R^{6T}``, one twist per waypoint, with poses ``x_t = exp(ξ_t)``
(canonical coordinates of the first kind, as the paper's "SE(3) trajectories parameterized in Lie
algebra space and mapped back to the manifold via the exponential map"). The objective is V, its
gradient comes from JAX autodiff. The Hessian is IPOPT's limited-memory quasi-Newton
approximation by default (``hessian="limited-memory"``); ``hessian="exact"`` gives IPOPT the
dense autodiff Hessian (lower triangle of a 6T×6T matrix: the paper's setting, very slow).
The run is capped by ``max_iter`` and ``max_cpu_time``; the intermediate callback reports
progress and can stop the solver (cancel).

cyipopt runs its own loop and cannot be paused between iterations, so this method has no
jitted chunk: :func:`ipopt_init` gives the same kind of state as the other methods (host-side
numpy, :class:`_common.OptimizerState`) and :func:`ipopt_solve` runs the whole solve on the
host, handing that state to a callback after every IPOPT iteration.
"""

from __future__ import annotations

import dataclasses
import time
from collections import deque
from collections.abc import Callable

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np

from .. import _energy
from .._errors import TsvecInputError
from .._problem import Problem
from ._common import Best


@dataclasses.dataclass(frozen=True)
class IpoptParams:
    max_iter: int = 1000
    time_limit: float = 600.0  # IPOPT's max_cpu_time, seconds
    tol: float = 1e-4
    hessian: str = "limited-memory"  # "limited-memory" | "exact"


@dataclasses.dataclass(frozen=True)
class IpoptState:
    """:class:`_common.OptimizerState` of IPOPT, on the host (numpy, one trajectory).

    ``best`` is the lowest-V iterate IPOPT reported (its steps are not monotone in V: barrier
    and filter); before the first report its V is inf. ``V_history`` / ``time_history`` hold
    the objective and the seconds since the start at every IPOPT iteration.
    """

    X: np.ndarray  # (1, T, 7)
    V: np.ndarray  # (1,)
    best: Best
    done: np.ndarray  # (1,) bool: the solver has returned
    iterations: int
    V_history: tuple[float, ...] = ()
    time_history: tuple[float, ...] = ()


def ipopt_available() -> bool:
    try:
        import cyipopt  # noqa: F401
    except Exception:
        return False
    return True


_jit_energy = jax.jit(_energy.energy)


def ipopt_init(problem: Problem, params: IpoptParams, X0: np.ndarray) -> IpoptState:
    """State at the first trajectory of X0 (N, T, 7) (the others are not used)."""
    X = np.asarray(X0[:1], np.float32)
    return IpoptState(
        X=X,
        V=np.asarray(_jit_energy(problem, jnp.asarray(X[0])), np.float64)[None],
        best=Best(X=X, V=np.array([np.inf])),
        done=np.zeros((1,), bool),
        iterations=0,
    )


def ipopt_solve(
    problem: Problem,
    params: IpoptParams,
    state: IpoptState,
    on_iterate: Callable[[IpoptState], bool] | None = None,
) -> IpoptState:
    """Minimise V from ``state.X`` with IPOPT; returns the final state (``done`` set).

    ``on_iterate(state) -> bool`` is called after every IPOPT iteration with the current
    iterate (``iterations`` = IPOPT's iteration count); False stops the solver (cancel).
    The final state's X is the solver's answer (or the best point it evaluated, when the
    answer is worse or not finite), ``best`` the best reported iterate (X when none was finite)
    and ``iterations`` the number of reported iterations.
    """
    best = {"X": state.best.X, "V": state.best.V}

    def report(it: int, X: np.ndarray, V: float) -> bool:
        if np.isfinite(V) and V < best["V"][0]:
            best["X"], best["V"] = np.asarray(X, np.float32)[None].copy(), np.array([V])
        if on_iterate is None:
            return True
        current = dataclasses.replace(
            state,
            X=np.asarray(X)[None],
            V=np.array([V]),
            best=Best(X=best["X"], V=best["V"]),
            iterations=it,
        )
        return on_iterate(current) is not False

    X, V_hist, t_hist, iters = _run(
        problem,
        state.X[0],
        max_iter=params.max_iter,
        time_limit=params.time_limit,
        tol=params.tol,
        hessian=params.hessian,
        on_iterate=report,
    )
    X = np.asarray(X, np.float32)[None]
    V = np.asarray(_jit_energy(problem, jnp.asarray(X[0])), np.float64)[None]
    if not np.isfinite(best["V"][0]):  # no finite iterate was reported: the answer is the best
        best["X"], best["V"] = X, V
    return IpoptState(
        X=X,
        V=V,
        best=Best(X=best["X"], V=best["V"]),
        done=np.ones((1,), bool),
        iterations=iters,
        V_history=tuple(V_hist),
        time_history=tuple(t_hist),
    )


class _Nlp:
    """cyipopt's problem object: V, its gradient and Hessian on ξ (6T,), and the bookkeeping
    of the intermediate callback (history, best evaluated point, progress reports)."""

    def __init__(self, f, g, h, poses, z0: np.ndarray, on_iterate) -> None:
        self._f, self._g, self._h, self._poses, self._on_iterate = f, g, h, poses, on_iterate
        self.rows, self.cols = np.tril_indices(z0.size)
        self.history_v: list[float] = []
        self.history_t: list[float] = []
        self.t0 = time.perf_counter()
        self.best = {"z": z0.copy(), "V": float(f(jnp.asarray(z0, jnp.float32)))}
        # IPOPT < 3.14 (Debian's 3.11) cannot report the current iterate from the intermediate
        # callback; the accepted iterate is the most recent point whose objective was evaluated
        # with the reported value, so remember the last few evaluations.
        self._recent: deque[tuple[float, np.ndarray]] = deque(maxlen=16)

    def _current_iterate(self, obj_value: float) -> np.ndarray | None:
        if not self._recent:
            return None
        return min(self._recent, key=lambda e: abs(e[0] - obj_value))[1]

    def objective(self, z):
        v = float(self._f(jnp.asarray(z, jnp.float32)))
        self._recent.append((v, np.array(z, copy=True)))
        return v

    def gradient(self, z):
        return np.asarray(self._g(jnp.asarray(z, jnp.float32)), np.float64)

    def constraints(self, z):
        return np.zeros(0)

    def jacobian(self, z):
        return np.zeros(0)

    def hessianstructure(self):
        return self.rows, self.cols

    def hessian(self, z, lagrange, obj_factor):
        H = np.asarray(self._h(jnp.asarray(z, jnp.float32)), np.float64)
        return obj_factor * H[self.rows, self.cols]

    def intermediate(self, alg_mod, iter_count, obj_value, *args):
        self.history_v.append(float(obj_value))
        self.history_t.append(time.perf_counter() - self.t0)
        z = self._current_iterate(float(obj_value))
        best = self.best
        if z is not None and np.isfinite(obj_value) and obj_value <= best["V"]:
            best["z"], best["V"] = np.array(z, copy=True), float(obj_value)
        if self._on_iterate is not None and z is not None:
            keep = self._on_iterate(
                int(iter_count),
                np.asarray(self._poses(jnp.asarray(z, jnp.float32))),
                float(obj_value),
            )
            if keep is False:
                return False
        return True


def _run(
    problem: Problem,
    X0: np.ndarray,
    *,
    max_iter: int = 1000,
    time_limit: float = 600.0,
    tol: float = 1e-4,
    hessian: str = "limited-memory",
    on_iterate: Callable[[int, np.ndarray, float], bool] | None = None,
) -> tuple[np.ndarray, list[float], list[float], int]:
    """Minimise V from X0 (T, 7). Returns (X (T, 7), V history, time history, iterations).

    ``on_iterate(iteration, X (T, 7), V) -> bool``: called every IPOPT iteration; False stops.
    """
    try:
        import cyipopt
    except Exception as exc:  # pragma: no cover - depends on the installation
        raise TsvecInputError(
            "method 'ipopt' needs cyipopt: apt-get install coinor-libipopt-dev liblapack-dev "
            "libblas-dev pkg-config && pip install 'tsvec[ipopt]'"
        ) from exc
    if hessian not in ("limited-memory", "exact"):
        raise TsvecInputError(f"ipopt hessian={hessian!r} must be 'limited-memory' or 'exact'")
    T = problem.steps

    def to_poses(z):
        return jaxlie.SE3.exp(z.reshape(T, 6)).wxyz_xyz

    def fun(z):
        return _energy.energy(problem, to_poses(z))

    h_jit = jax.jit(jax.hessian(fun)) if hessian == "exact" else None
    poses_jit = jax.jit(to_poses)
    z0 = np.asarray(jaxlie.SE3(jnp.asarray(X0)).log(), np.float64).reshape(-1)
    obj = _Nlp(jax.jit(fun), jax.jit(jax.grad(fun)), h_jit, poses_jit, z0, on_iterate)
    nlp = cyipopt.Problem(n=z0.size, m=0, problem_obj=obj, lb=None, ub=None, cl=[], cu=[])
    nlp.add_option("max_iter", int(max_iter))
    nlp.add_option("max_cpu_time", float(time_limit))
    nlp.add_option("tol", float(tol))
    nlp.add_option("print_level", 0)
    nlp.add_option("sb", "yes")
    if hessian == "limited-memory":
        nlp.add_option("hessian_approximation", "limited-memory")
    z, info = nlp.solve(z0)
    if not np.all(np.isfinite(z)) or not np.isfinite(info.get("obj_val", np.nan)):
        z = obj.best["z"]
    elif float(info["obj_val"]) > obj.best["V"]:
        z = obj.best["z"]
    X = np.asarray(poses_jit(jnp.asarray(z, jnp.float32)))
    return X, obj.history_v, obj.history_t, len(obj.history_v)
