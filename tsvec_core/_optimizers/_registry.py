"""The method registry: one :class:`Method` spec per optimiser, read by ``plan()`` and the app.

Every method has the same shape (optax-like): ``params = spec.params(config)`` turns a
validated :class:`tsvec_core.PlanConfig` into the optimiser's parameters, ``state =
spec.init(problem, params, X0)`` builds the state at the initial trajectories X0 (N, T, 7), and
``state, trace = spec.chunk(problem, params, state, n)`` applies up to n iterations in one
jitted call (:func:`_common.run_chunk`). Every state carries ``X, V, best, done, iterations``
(:class:`_common.OptimizerState`). IPOPT runs its own loop on the host: its spec has ``solve``
instead of ``chunk`` (see :mod:`._ipopt`).

The names, labels, one-line summaries and preset values here are the only list of methods:
``plan()``, ``PlanConfig``, the CLI, the bench and the studio read them from :data:`METHODS`.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

from .._compiled import cached_jit
from .._errors import TsvecInputError
from ._gn import GNParams, gn_chunk, gn_init
from ._ipopt import IpoptParams, ipopt_init, ipopt_solve
from ._lbfgs import LbfgsParams, lbfgs_chunk, lbfgs_init
from ._stein import SteinParams, stein_chunk, stein_init

if TYPE_CHECKING:
    from .._plan import PlanConfig


@dataclasses.dataclass(frozen=True)
class Method:
    """One optimiser behind :func:`tsvec_core.plan`.

    Attributes:
        name: the method's name (``PlanConfig.method``, ``tsvec plan --method``).
        label: short display name (tables, plots, menus).
        summary: one line on what it does.
        particles: runs N trajectories (``n_particles``, initial noise); else N = 1 from the
            noise-free straight line.
        stein: a Stein method: the kernel settings and the update rule (``variant``) apply.
        preconditioned: the Gauss–Newton preconditioned update, which the variant's step
            control and polish phase need (TSVEC).
        presets: ``{"paper": {...}, "fast": {...}}``: PlanConfig values of each preset.
        params: validated PlanConfig -> the optimiser's parameters.
        init: ``(problem, params, X0 (N, T, 7)) -> state``.
        chunk: ``(problem, params, state, n) -> (state, ChunkTrace)``, jitted; None for a
            host-side method.
        solve: host-side methods only: ``(problem, params, state, on_iterate) -> state``, the
            whole run with ``on_iterate(state) -> bool`` after every iteration (False stops);
            the final state also carries ``V_history`` and ``time_history`` (per iteration).
        phases: names of the values of ``state.phase`` (empty: the method has no phases).
    """

    name: str
    label: str
    summary: str
    particles: bool
    stein: bool
    preconditioned: bool
    presets: Mapping[str, Mapping[str, Any]]
    params: Callable[[PlanConfig], Any]
    init: Callable[..., Any]
    chunk: Callable[..., Any] | None = None
    solve: Callable[..., Any] | None = None
    phases: tuple[str, ...] = ()

    def phase(self, state: Any) -> str:
        """The name of the phase ``state`` is in ("" for a method without phases)."""
        return self.phases[int(state.phase)] if self.phases else ""


def _gn_params(config: PlanConfig) -> GNParams:
    return GNParams(damping=config.damping, tol=config.tol)


def _lbfgs_params(config: PlanConfig) -> LbfgsParams:
    return LbfgsParams(tol=config.tol)


def _ipopt_params(config: PlanConfig) -> IpoptParams:
    return IpoptParams(
        max_iter=config.iters,
        time_limit=config.time_limit or 600.0,
        tol=config.tol,
        hessian=config.ipopt_hessian,
    )


def _stein_params(config: PlanConfig, *, preconditioned: bool) -> SteinParams:
    return SteinParams(
        step=config.step,
        kernel_length=config.kernel_length,
        damping=config.damping,
        preconditioned=preconditioned,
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
        gn=_gn_params(config),
    )


def _presets(paper: dict[str, Any], fast: dict[str, Any]) -> Mapping[str, Mapping[str, Any]]:
    return MappingProxyType({"paper": MappingProxyType(paper), "fast": MappingProxyType(fast)})


# Compiled once per process (and per shape): every plan() of a method shares them; with the
# executable cache on (tsvec_core.set_executable_cache) a later process loads them untraced.
_stein_init, _stein_chunk = cached_jit(stein_init), cached_jit(stein_chunk)
_gn_init, _gn_chunk = cached_jit(gn_init), cached_jit(gn_chunk)

_SPECS = (
    Method(
        name="tsvec",
        label="TSVEC",
        summary="preconditioned SE(3) Stein variational ergodic coverage (particles)",
        particles=True,
        stein=True,
        preconditioned=True,
        presets=_presets(
            dict(n_particles=100, iters=1000, step=0.1), dict(n_particles=16, iters=200, step=0.1)
        ),
        params=functools.partial(_stein_params, preconditioned=True),
        init=_stein_init,
        chunk=_stein_chunk,
        phases=("stein", "polish"),
    ),
    Method(
        name="se",
        label="SE",
        summary="Stein Ergodic, plain SVGD steps on SE(3) (particles)",
        particles=True,
        stein=True,
        preconditioned=False,
        presets=_presets(
            dict(n_particles=100, iters=9999, step=0.02),
            dict(n_particles=16, iters=1000, step=0.02),
        ),
        params=functools.partial(_stein_params, preconditioned=False),
        init=_stein_init,
        chunk=_stein_chunk,
    ),
    Method(
        name="gn",
        label="GN",
        summary="damped Gauss-Newton on SE(3) with a line search (one trajectory)",
        particles=False,
        stein=False,
        preconditioned=False,
        presets=_presets(dict(n_particles=1, iters=500), dict(n_particles=1, iters=200)),
        params=_gn_params,
        init=_gn_init,
        chunk=_gn_chunk,
    ),
    Method(
        name="batch-gn",
        label="Batch GN",
        summary="independent damped Gauss-Newton runs from noisy starts (particles)",
        particles=True,
        stein=False,
        preconditioned=False,
        presets=_presets(dict(n_particles=100, iters=500), dict(n_particles=16, iters=200)),
        params=_gn_params,
        init=_gn_init,
        chunk=_gn_chunk,
    ),
    Method(
        name="lbfgs",
        label="LBFGS",
        summary="optax L-BFGS on the raw pose numbers (one trajectory)",
        particles=False,
        stein=False,
        preconditioned=False,
        presets=_presets(dict(n_particles=1, iters=1000), dict(n_particles=1, iters=500)),
        params=_lbfgs_params,
        init=cached_jit(lbfgs_init),
        chunk=cached_jit(lbfgs_chunk),
    ),
    Method(
        name="ipopt",
        label="IPOPT",
        summary="interior point (cyipopt) on Lie-algebra coordinates, host loop (one trajectory)",
        particles=False,
        stein=False,
        preconditioned=False,
        presets=_presets(
            dict(n_particles=1, iters=1000, time_limit=600.0),
            dict(n_particles=1, iters=300, time_limit=120.0),
        ),
        params=_ipopt_params,
        init=ipopt_init,
        solve=ipopt_solve,
    ),
)

#: Every method, by name, in the order menus and help texts list them.
METHODS: Mapping[str, Method] = MappingProxyType({m.name: m for m in _SPECS})


def method_spec(name: str) -> Method:
    """The :class:`Method` called ``name``; a :class:`TsvecInputError` names the choices."""
    try:
        return METHODS[name]
    except (KeyError, TypeError):
        raise TsvecInputError(
            f"unknown method {name!r}; choose one of {', '.join(METHODS)}"
        ) from None
