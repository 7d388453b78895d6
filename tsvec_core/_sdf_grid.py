"""The neural SDF sampled once on a grid and evaluated as a C² tricubic B-spline while planning.

The network stays the source of truth (it is what is trained, cached and reported); planning
only needs ``f``, ``∇f`` and ``∇²f`` at every waypoint many times per iteration, and one pass of
the MLP with its Hessian costs ~20 matrix products per point. Here the network's values on an
``R³`` grid over the object box (plus a margin) are turned into cubic B-spline coefficients
(``scipy.ndimage.spline_filter``, so the spline *interpolates* the network at the nodes); a
query then reads a 4×4×4 stencil and 3×4 polynomial weights. The spline is C² (continuous
Hessian), and its error against the network is measured in docs/optimizers.md.

Grid (object frame, ``[0, 1]³`` box, margin ``m``): spacing ``h = (1 + 2m)/(R − 4)``, node 0 at
``−m − h``, so every point of ``[−m, 1 + m]³`` has its full stencil inside the grid. Outside
that box the value continues as ``f(clamp(p)) + ‖p − clamp(p)‖`` (a distance bound that keeps
pulling waypoints back; planning never goes there in practice).

Building it (the network at R³ ≈ 2.1 M nodes, ~5 s of CPU at R = 128) is the cost; with
``band > 0`` the network is evaluated exactly at every other node (R³/8) and, of the rest, only
at the nodes whose value lies within ``band`` of the surface (judged from the cubic spline
through the coarse nodes); the far nodes keep that spline's value. Planning works on the
surface (the attachment residual is ``f`` itself), so the spline there is the exact-node
spline's to float32 rounding; docs/scene.md has the measured effect. ``band = 0`` evaluates
every node.
"""

from __future__ import annotations

import functools
import hashlib
import os
import threading
from pathlib import Path

import jax
import jax.numpy as jnp
import jax_dataclasses as jdc
import numpy as np

from ._errors import TsvecInputError

#: Bumped whenever the grid layout or the evaluation changes, so old cache files miss.
_GRID_FORMAT = 2
DEFAULT_RESOLUTION = 128
DEFAULT_MARGIN = 0.25
#: Nodes with |f| below this (object units) are evaluated exactly; 0 = every node (see above).
DEFAULT_BAND = 0.1
#: Points per jitted network call (fixed, so the evaluation compiles once per SDF function).
_CHUNK = 32768


@jdc.pytree_dataclass
class SdfGrid:
    """Cubic B-spline coefficients of an SDF on a regular grid (object frame).

    coeffs: (R, R, R) float32; origin: (3,) position of node (0, 0, 0); inv_h: () 1 / spacing;
    lo, hi: (3,) the box (in node units) where a query's stencil lies inside the grid.
    """

    coeffs: jax.Array
    origin: jax.Array
    inv_h: jax.Array
    lo: jax.Array
    hi: jax.Array


def _bspline_weights(t: jax.Array) -> jax.Array:
    """Uniform cubic B-spline weights (…, 4) of nodes i−1 … i+2 at fraction ``t`` ∈ [0, 1)."""
    t2 = t * t
    t3 = t2 * t
    return jnp.stack(
        [
            (1.0 - t) ** 3 / 6.0,
            (3.0 * t3 - 6.0 * t2 + 4.0) / 6.0,
            (-3.0 * t3 + 3.0 * t2 + 3.0 * t + 1.0) / 6.0,
            t3 / 6.0,
        ],
        axis=-1,
    )


def grid_sdf_value(grid: SdfGrid, p: jax.Array) -> jax.Array:
    """Signed distance at one object-frame point ``p`` (3,) -> (); same contract as
    :func:`tsvec_core._sdf.sdf_value` (smooth, vmappable, differentiable twice)."""
    u = (p - grid.origin) * grid.inv_h
    uc = jnp.clip(u, grid.lo, grid.hi)
    i = jnp.floor(uc)
    t = uc - i  # carries the derivative; floor has none
    start = i.astype(jnp.int32) - 1
    C = jax.lax.dynamic_slice(grid.coeffs, (start[0], start[1], start[2]), (4, 4, 4))
    w = _bspline_weights(t)  # (3, 4)
    f = jnp.einsum("i,j,k,ijk->", w[0], w[1], w[2], C)
    out = (u - uc) / grid.inv_h
    n2 = jnp.sum(out * out)
    outside = n2 > 0.0  # the double where keeps every derivative exactly 0 inside
    return f + jnp.where(outside, jnp.sqrt(jnp.where(outside, n2, 1.0)), 0.0)


def _weights_key(model, resolution: int, margin: float, band: float) -> str:
    h = hashlib.sha256(f"grid{_GRID_FORMAT}:{resolution}:{margin:.6g}:{band:.6g}".encode())
    for leaf in jax.tree_util.tree_leaves(model):
        a = np.ascontiguousarray(np.asarray(leaf))
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()[:24]


_MEMO: dict[str, SdfGrid] = {}
_MEMO_LOCK = threading.Lock()
_MEMO_SIZE = 4


def sdf_grid(
    model,
    *,
    resolution: int = DEFAULT_RESOLUTION,
    margin: float = DEFAULT_MARGIN,
    cache_dir: str | os.PathLike | None = None,
    sdf_fn=None,
    band: float = DEFAULT_BAND,
) -> SdfGrid:
    """Sample the SDF ``model`` on a grid and prefilter it into B-spline coefficients.

    Args:
        model: the trained SDF (``tsvec_core.SdfModel``, or any pytree ``sdf_fn`` takes).
        resolution: nodes per axis R (32 … 512).
        margin: how far beyond the ``[0, 1]³`` object box the spline is exact, object units.
        cache_dir: folder for the coefficients (keyed by the weights), None = the SDF cache
            folder; ``""`` disables the disk cache. An in-process memo of the last few grids
            is always kept.
        sdf_fn: ``(model, p (3,)) -> f``; default the neural SDF's.
        band: nodes whose value is within ``band`` of 0 are evaluated exactly, the far ones
            are taken from the spline through every other node (module docstring); 0 = all
            nodes exactly.

    Returns: an :class:`SdfGrid` (≈ 4 R³ bytes: 8 MB at R = 128).
    """
    from scipy import ndimage

    from ._sdf import _default_cache_dir, sdf_value

    if not 32 <= int(resolution) <= 512:
        raise TsvecInputError(f"SDF grid resolution {resolution} must be in [32, 512]")
    if not 0.0 < float(margin) <= 2.0:
        raise TsvecInputError(f"SDF grid margin {margin} must be in (0, 2]")
    if not float(band) >= 0.0:
        raise TsvecInputError(f"SDF grid band {band} must be >= 0")
    R, m, band = int(resolution), float(margin), float(band)
    fn = sdf_fn or sdf_value
    key = _weights_key(model, R, m, band) + ("" if sdf_fn is None else f"-{id(sdf_fn)}")
    with _MEMO_LOCK:
        if key in _MEMO:
            return _MEMO[key]
    h = (1.0 + 2.0 * m) / (R - 4)
    origin = np.full(3, -m - h)
    path = None
    if cache_dir != "" and sdf_fn is None:
        path = Path(cache_dir or _default_cache_dir()) / f"sdfgrid_{key}.npy"
    coeffs = None
    if path is not None and path.is_file():
        try:
            coeffs = np.load(path, allow_pickle=False)
            if coeffs.shape != (R, R, R) or not np.all(np.isfinite(coeffs)):
                coeffs = None
        except (OSError, ValueError):
            coeffs = None
    if coeffs is None:
        values = _sample(model, fn, origin, h, R, band)
        coeffs = ndimage.spline_filter(values.astype(np.float64), order=3, mode="mirror")
        coeffs = coeffs.astype(np.float32)
        if path is not None:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.with_suffix(f".tmp{os.getpid()}.npy")
                np.save(tmp, coeffs)
                os.replace(tmp, path)
            except OSError:
                pass  # a read-only cache only costs the rebuild next time
    grid = SdfGrid(
        coeffs=jnp.asarray(coeffs),
        origin=jnp.asarray(origin, jnp.float32),
        inv_h=jnp.asarray(1.0 / h, jnp.float32),
        lo=jnp.full(3, 1.0, jnp.float32),
        hi=jnp.full(3, R - 3 - 1e-3, jnp.float32),
    )
    with _MEMO_LOCK:
        _MEMO[key] = grid
        while len(_MEMO) > _MEMO_SIZE:
            _MEMO.pop(next(iter(_MEMO)))
    return grid


@functools.lru_cache(maxsize=8)
def _evaluator(fn):
    """``(model, q (_CHUNK, 3)) -> f (_CHUNK,)``, jitted once per SDF function."""
    return jax.jit(lambda mdl, q: jax.vmap(lambda x: fn(mdl, x))(q))


def _evaluate(model, fn, q: np.ndarray) -> np.ndarray:
    """``fn`` at points ``q`` (N, 3) float32 -> (N,) float32, in fixed-size padded chunks."""
    ev = _evaluator(fn)
    out = np.empty(len(q), np.float32)
    buf = np.zeros((_CHUNK, 3), np.float32)
    for s in range(0, len(q), _CHUNK):
        n = min(_CHUNK, len(q) - s)
        buf[:n] = q[s : s + n]
        out[s : s + n] = np.asarray(ev(model, buf))[:n]
    return out


def _node_values(model, fn, ax: np.ndarray) -> np.ndarray:
    """``fn`` at every node of the grid ``ax × ax × ax`` -> (n, n, n) float32."""
    q = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)
    return _evaluate(model, fn, q).reshape(len(ax), len(ax), len(ax))


def _upsample2(values: np.ndarray, R: int) -> np.ndarray:
    """The cubic B-spline interpolating ``values`` (n, n, n) on the even nodes of an
    ``R``-node grid, at every node -> (R, R, R) float32 (separable: per axis, a node sits on a
    coarse node (weights 1, 4, 1 / 6) or halfway (1, 23, 23, 1 / 48))."""
    from scipy import ndimage

    c = ndimage.spline_filter(values.astype(np.float64), order=3, mode="mirror")
    for axis in range(3):
        n = c.shape[axis]
        p = np.pad(c, [(1, 2) if a == axis else (0, 0) for a in range(3)], mode="reflect")
        t0, t1, t2, t3 = (np.take(p, np.arange(j, j + n), axis=axis) for j in range(4))
        on = (t0 + 4.0 * t1 + t2) / 6.0
        half = (t0 + 23.0 * (t1 + t2) + t3) / 48.0
        shape = list(c.shape)
        shape[axis] = 2 * n
        fine = np.empty(shape)
        sl = [slice(None)] * 3
        sl[axis] = slice(0, None, 2)
        fine[tuple(sl)] = on
        sl[axis] = slice(1, None, 2)
        fine[tuple(sl)] = half
        sl[axis] = slice(0, R)
        c = fine[tuple(sl)]
    return c.astype(np.float32)


def _sample(model, fn, origin: np.ndarray, h: float, R: int, band: float) -> np.ndarray:
    """The SDF at every node, (R, R, R) float32: exact, or exact within ``band`` (see the
    module docstring)."""
    ax = (origin[0] + h * np.arange(R)).astype(np.float32)
    if band <= 0.0:
        return _node_values(model, fn, ax)
    coarse = _node_values(model, fn, ax[::2])
    values = _upsample2(coarse, R)
    need = np.abs(values) < band
    if R % 2 == 0:  # the last layer lies beyond the coarse grid: no spline value there
        need[-1], need[:, -1], need[:, :, -1] = True, True, True
    need[::2, ::2, ::2] = False
    idx = np.nonzero(need)
    values[idx] = _evaluate(model, fn, np.stack([ax[i] for i in idx], -1))
    values[::2, ::2, ::2] = coarse
    return values
