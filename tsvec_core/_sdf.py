"""Neural signed distance function of the object surface (IGR-style JAX MLP).

The planner needs ``f``, ``∇f`` and second derivatives of a smooth SDF in the **object frame**
(``[0, 1]^3``, longest side 1). This module owns the network, its training from surface samples
(surface, normal and eikonal losses), an on-disk cache and a fit report.

Network (``depth`` hidden layers of ``width`` units, softplus with β = 100 so ``f ∈ C^∞``)::

    z   = 2 p - 1                                   # object box -> [-1, 1]^3
    h_0 = z
    h_{l+1} = softplus_β(W_l h_l + b_l)             # l = 0 .. depth-1
              with h_skip <- [h_skip, z] / √2        # input re-injected at the middle layer
    f(p) = ½ (W_depth h_depth + b_depth)            # ½ undoes the 2x of the input map

Geometric initialisation (Atzmon & Lipman) makes the initial ``f`` approximately the SDF of a
sphere of radius 0.5 around the box centre, so training starts from a valid SDF.

Loss on a batch of surface points ``x_i`` with normals ``n_i`` and off-surface points ``y_j``::

    L = mean |f(x_i)| + τ mean ‖∇f(x_i) - n_i‖ + λ mean (‖∇f(y_j)‖ - 1)^2
        [+ μ mean δ softplus(-s_j f(u_j) / δ)]

where ``y`` are surface points perturbed by N(0, σ²) plus uniform samples in the (slightly
enlarged) box. When a watertight mesh is given, the optional last term pushes ``f`` to have the
sign ``s_j`` (+1 outside, -1 inside, from ray-cast containment) at uniform points ``u_j``.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
import time
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import jax_dataclasses as jdc
import numpy as np
import optax

from ._errors import TsvecInputError

#: The file layout (``save_sdf`` / ``load_sdf``); bumped when it changes.
_CACHE_FORMAT = 1
#: Bumped whenever the training procedure changes, so old cache files miss (the layout stays
#: readable). 2: the loss evaluates surface and off-surface points in one pass.
_TRAIN_VERSION = 2


@jdc.pytree_dataclass
class SdfModel:
    """IGR MLP weights.

    ``layers[l] = (W_l, b_l)`` with ``W_l`` of shape ``(in_l, out_l)`` and ``b_l`` ``(out_l,)``
    (float32); the last layer has ``out = 1``. ``skip`` is the index of the layer whose input is
    ``[h, z] / √2`` (so layer ``skip - 1`` outputs ``width - 3`` units); ``beta`` is the softplus
    sharpness.
    """

    layers: tuple[tuple[jax.Array, jax.Array], ...]
    skip: jdc.Static[int]
    beta: jdc.Static[float] = 100.0


@dataclasses.dataclass(frozen=True)
class SdfConfig:
    """Training settings.

    Attributes:
        width, depth: hidden width and number of hidden layers.
        steps: Adam steps (1000; 600 keeps the documented accuracy in 40 % less time but fits
            worse, docs/sdf.md). batch: surface points per step.
        lr: initial learning rate, cosine-decayed to ``lr * lr_final_ratio`` over ``steps``.
        normal_weight (τ), eikonal_weight (λ): loss weights (see module docstring).
        seed: PRNG seed (init, sampling, held-out split).
        n_train_points: surface samples drawn from the mesh when a mesh is given.
        perturb_sigma: std of the off-surface perturbation of batch points (object units).
        box_margin: uniform eikonal points are drawn in ``[-m, 1 + m]^3``.
        sign_weight (μ): weight of the inside/outside sign term (only with a watertight mesh;
            0 disables it).
        chunk: steps per ``lax.scan`` (one jitted call).
    """

    width: int = 128
    depth: int = 4
    steps: int = 1000
    batch: int = 512
    lr: float = 5e-3
    lr_final_ratio: float = 0.01
    normal_weight: float = 1.0
    eikonal_weight: float = 0.1
    seed: int = 0
    n_train_points: int = 50000
    perturb_sigma: float = 0.01
    box_margin: float = 0.1
    sign_weight: float = 0.0
    chunk: int = 100


@dataclasses.dataclass(frozen=True)
class SdfReport:
    """Fit quality and cost of one :func:`train_sdf` call.

    Attributes:
        mean_abs_surface: mean ``|f|`` on held-out surface points (object units).
        mean_normal_angle_deg: mean angle between ``∇f`` and the held-out normals (degrees).
        train_seconds: wall time spent training in this call (0.0 on a cache hit).
        steps: optimisation steps of the stored model.
        cached: True when the model was loaded from the cache.
        source: ``"mesh"`` (trained on mesh samples) or ``"points"`` (on the given points).
    """

    mean_abs_surface: float
    mean_normal_angle_deg: float
    train_seconds: float
    steps: int
    cached: bool
    source: str


# --------------------------------------------------------------------------------------------
# Network
# --------------------------------------------------------------------------------------------


@jax.custom_jvp
def _softplus1(x: jax.Array) -> jax.Array:
    """``log(1 + e^x)``, stable; with a plain sigmoid derivative rule.

    ``jax.nn.softplus`` goes through ``logaddexp`` whose derivative graph (with inf guards) is
    1.3-1.7x slower in the double-backprop training step on CPU; this one is equivalent for
    finite inputs and stays C^∞ (the derivative rule is itself differentiable).
    """
    return jnp.maximum(x, 0.0) + jnp.log1p(jnp.exp(-jnp.abs(x)))


@_softplus1.defjvp
def _softplus1_jvp(primals, tangents):
    (x,), (t,) = primals, tangents
    return _softplus1(x), jax.nn.sigmoid(x) * t


def _softplus(x: jax.Array, beta: float) -> jax.Array:
    return _softplus1(beta * x) / beta


def _forward(model: SdfModel, p: jax.Array) -> jax.Array:
    """f for points ``p`` (..., 3) -> (...)."""
    z = 2.0 * p - 1.0
    h = z
    n = len(model.layers)
    for i, (w, b) in enumerate(model.layers):
        if i == model.skip:
            h = jnp.concatenate([h, z], axis=-1) * (1.0 / math.sqrt(2.0))
        h = h @ w + b
        if i < n - 1:
            h = _softplus(h, model.beta)
    return 0.5 * h[..., 0]


def sdf_value(model: SdfModel, p: jax.Array) -> jax.Array:
    """Signed distance at one point.

    Args:
        model: trained :class:`SdfModel`.
        p: (3,) point in the object frame.

    Returns:
        () float32, positive outside the surface. Smooth (C^∞), vmappable, jittable.
    """
    return _forward(model, p)


def sdf_value_and_grad(model: SdfModel, p: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(f(p), ∇f(p))`` with shapes ``()`` and ``(3,)`` for one object-frame point ``p`` (3,)."""
    return jax.value_and_grad(_forward, argnums=1)(model, p)


def _values_and_grads(model: SdfModel, p: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Batched ``(f, ∇f)`` for ``p`` (N, 3): ``(N,)``, ``(N, 3)``."""
    return jax.vmap(sdf_value_and_grad, in_axes=(None, 0))(model, p)


_values_and_grads_jit = jax.jit(_values_and_grads)


def _init_model(seed: int, width: int, depth: int, beta: float = 100.0) -> SdfModel:
    """Geometric init: ``f(p) ≈ ‖p - c‖ - 0.5`` with ``c`` the box centre.

    Drawn with numpy: eager ``jax.random`` calls each compile a kernel, which costs seconds on
    a small CPU before training even starts.
    """
    if depth < 2:
        raise TsvecInputError(f"SdfConfig.depth must be >= 2, got {depth}")
    if width < 8:
        raise TsvecInputError(f"SdfConfig.width must be >= 8, got {width}")
    rng = np.random.default_rng(seed)
    skip = depth // 2 + depth % 2  # middle hidden layer (2 for depth 4)
    dims_in = [3] + [width] * depth
    dims_out = [width] * depth + [1]
    dims_out[skip - 1] = width - 3  # the skip layer input is [h (width-3), z (3)]
    layers = []
    for i in range(depth + 1):
        din, dout = dims_in[i], dims_out[i]
        if i < depth:
            # ReLU-preserving variance: each layer keeps E‖h‖² so the net stays ≈ ‖z‖.
            w = rng.normal(0.0, math.sqrt(2.0 / dout), (din, dout))
            b = np.zeros((dout,))
        else:
            # Mean √π/√din makes E[w·h] = ‖z‖ for ReLU features; bias -1 puts the zero set at
            # ‖z‖ = 1, i.e. radius 0.5 in the object frame after the ½ output scale.
            w = math.sqrt(math.pi) / math.sqrt(din) + rng.normal(0.0, 1e-5, (din, 1))
            b = -np.ones((1,))
        layers.append((jnp.asarray(w, jnp.float32), jnp.asarray(b, jnp.float32)))
    return SdfModel(layers=tuple(layers), skip=skip, beta=beta)


# --------------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------------


def _safe_norm(x: jax.Array) -> jax.Array:
    return jnp.sqrt(jnp.sum(x * x, axis=-1) + 1e-12)


def _chunk_len(config: SdfConfig) -> int:
    return int(min(config.chunk, config.steps))


def _make_train_chunk(config: SdfConfig, opt: optax.GradientTransformation, use_sign: bool):
    """One jitted call = ``_chunk_len(config)`` Adam steps inside a ``lax.scan``."""
    bsz = config.batch
    n_unif = max(bsz // 8, 1)
    lo, hi = -config.box_margin, 1.0 + config.box_margin

    def loss_fn(model, xs, ns, ys, us, ss):
        # One pass over surface and off-surface points together: the same loss as two passes,
        # with half the ops to compile (2.5 against 3.4 s of CPU for the chunk) and wider matmuls.
        f, g = _values_and_grads(model, jnp.concatenate([xs, ys]))
        n = xs.shape[0]
        l_surf = jnp.mean(jnp.abs(f[:n]))
        l_norm = jnp.mean(_safe_norm(g[:n] - ns))
        l_eik = jnp.mean((_safe_norm(g[n:]) - 1.0) ** 2)
        loss = l_surf + config.normal_weight * l_norm + config.eikonal_weight * l_eik
        if use_sign:
            # Penalise the wrong sign only (smooth hinge at a 0.01 margin).
            f_u = _forward(model, us)
            delta = 0.01
            l_sign = jnp.mean(delta * jax.nn.softplus(-ss * f_u / delta))
            loss = loss + config.sign_weight * l_sign
        return loss

    def step(carry, i, base_key, data):
        model, opt_state = carry
        pts, nrm, sgn_pts, sgn = data
        k1, k2, k3, k4 = jax.random.split(jax.random.fold_in(base_key, i), 4)
        idx = jax.random.randint(k1, (bsz,), 0, pts.shape[0])
        xs, ns = pts[idx], nrm[idx]
        ys = jnp.concatenate(
            [
                xs + config.perturb_sigma * jax.random.normal(k2, xs.shape),
                jax.random.uniform(k3, (n_unif, 3), minval=lo, maxval=hi),
            ]
        )
        if use_sign:
            j = jax.random.randint(k4, (bsz // 2,), 0, sgn_pts.shape[0])
            us, ss = sgn_pts[j], sgn[j]
        else:
            us, ss = sgn_pts[:1], sgn[:1]
        loss, grads = jax.value_and_grad(loss_fn)(model, xs, ns, ys, us, ss)
        updates, new_state = opt.update(grads, opt_state, model)
        new_model = optax.apply_updates(model, updates)
        # Steps past ``config.steps`` (in the last, partly used chunk) leave everything as is, so
        # every chunk has the same length and the scan compiles once.
        active = i < config.steps
        keep = lambda new, old: jax.tree.map(lambda a, b: jnp.where(active, a, b), new, old)
        return (keep(new_model, model), keep(new_state, opt_state)), loss

    @jax.jit
    def run_chunk(model, opt_state, start, base_key, data):
        idx = start + jnp.arange(_chunk_len(config))
        (model, opt_state), losses = jax.lax.scan(
            lambda c, i: step(c, i, base_key, data), (model, opt_state), idx
        )
        return model, opt_state, losses

    return run_chunk


@functools.lru_cache(maxsize=8)
def _compiled_trainer(config: SdfConfig, use_sign: bool):
    """Optimiser + jitted chunk, shared by calls with the same config (seed excluded: it only
    enters through the init and the PRNG key argument), so retraining another scene with the
    same settings skips the ~2 s compile when the data shapes match."""
    sched = optax.cosine_decay_schedule(
        config.lr, decay_steps=config.steps, alpha=config.lr_final_ratio
    )
    opt = optax.adam(sched)
    return opt, _make_train_chunk(config, opt, use_sign)


def _sample_mesh(mesh: Any, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform surface samples with their (outward) face normals, (n, 3) each."""
    import trimesh

    pts, fidx = trimesh.sample.sample_surface(mesh, n, seed=seed)
    nrm = np.asarray(mesh.face_normals)[fidx]
    return np.asarray(pts, np.float32), np.asarray(nrm, np.float32)


def _check_points(points: Any, normals: Any) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(points, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 10:
        raise TsvecInputError(f"train_sdf: points must have shape (P>=10, 3), got {p.shape}")
    if n.shape != p.shape:
        raise TsvecInputError(
            f"train_sdf: normals must have the shape of points {p.shape}, got {n.shape}"
        )
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(n))):
        raise TsvecInputError("train_sdf: points/normals contain NaN or inf")
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    if np.any(norm < 1e-8):
        raise TsvecInputError("train_sdf: normals contain zero vectors")
    return p.astype(np.float32), (n / norm).astype(np.float32)


def _split_points(
    p: np.ndarray, n: np.ndarray, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Hold out 10% (at most 2000) of the points for the report when there is no mesh."""
    rng = np.random.default_rng(seed + 7919)
    perm = rng.permutation(p.shape[0])
    n_hold = int(min(2000, max(1, p.shape[0] // 10)))
    hold, train = perm[:n_hold], perm[n_hold:]
    return p[train], n[train], p[hold], n[hold]


def sdf_fit_report(model: SdfModel, points: Any, normals: Any) -> tuple[float, float]:
    """Fit quality on surface samples.

    Args:
        model: the SDF.
        points, normals: (P, 3) surface points and unit (or unnormalised) normals, object frame.

    Returns:
        ``(mean |f(p)|, mean ∠(∇f(p), n) in degrees)``.
    """
    p = jnp.asarray(np.asarray(points, np.float32))
    n = np.asarray(normals, np.float64)
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    f, g = _values_and_grads_jit(model, p)
    f, g = np.asarray(f, np.float64), np.asarray(g, np.float64)
    g = g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
    cos = np.clip(np.sum(g * n, axis=1), -1.0, 1.0)
    return float(np.mean(np.abs(f))), float(np.degrees(np.mean(np.arccos(cos))))


def _cache_key(points: np.ndarray, normals: np.ndarray, mesh: Any | None, config: SdfConfig) -> str:
    h = hashlib.sha256()
    h.update(f"tsvec-sdf-v{_CACHE_FORMAT}-t{_TRAIN_VERSION}".encode())
    for a in (points, normals):
        h.update(np.ascontiguousarray(a, np.float32).tobytes())
    if mesh is not None:
        h.update(np.ascontiguousarray(mesh.vertices, np.float64).tobytes())
        h.update(np.ascontiguousarray(mesh.faces, np.int64).tobytes())
    h.update(json.dumps(dataclasses.asdict(config), sort_keys=True).encode())
    return h.hexdigest()


def _default_cache_dir() -> Path:
    env = os.environ.get("TSVEC_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "tsvec"


def train_sdf(
    points: Any,
    normals: Any,
    config: SdfConfig = SdfConfig(),
    *,
    cache_dir: str | os.PathLike | None = None,
    mesh: Any | None = None,
    on_chunk: Callable[[int, int], None] | None = None,
) -> tuple[SdfModel, SdfReport]:
    """Fit the neural SDF to a surface, or load it from the cache.

    Args:
        points, normals: (P, 3) surface points and outward normals in the object frame. Without
            a mesh they are the training data (10%, at most 2000, are held out for the report);
            with a mesh they are the held-out set.
        config: training settings.
        cache_dir: cache folder (default ``$TSVEC_CACHE_DIR`` or ``~/.cache/tsvec``). The file
            is ``<cache_dir>/sdf-<sha256>.npz``, keyed by the points, normals, mesh and config.
            An unreadable file is retrained and overwritten.
        mesh: optional ``trimesh.Trimesh`` in the object frame. Training then uses
            ``n_train_points`` fresh area-uniform samples with exact face normals, and (if
            ``config.sign_weight > 0`` and the mesh is watertight) inside/outside supervision.
        on_chunk: called as ``on_chunk(steps_done, steps_total)`` after every jitted chunk of
            training steps: progress, and cancellation (an exception it raises stops the
            training and propagates; nothing is cached).

    Returns:
        ``(model, report)``.
    """
    p, n = _check_points(points, normals)
    for name in ("width", "depth", "steps", "batch", "n_train_points", "chunk"):
        if int(getattr(config, name)) < 1:
            raise TsvecInputError(f"SdfConfig.{name} must be >= 1, got {getattr(config, name)}")
    if not config.lr > 0:
        raise TsvecInputError(f"SdfConfig.lr must be > 0, got {config.lr}")

    cdir = Path(cache_dir) if cache_dir is not None else _default_cache_dir()
    key_hex = _cache_key(p, n, mesh, config)
    path = cdir / f"sdf-{key_hex}.npz"
    if path.exists():
        try:
            model, meta = _load(path)
            rep = SdfReport(
                mean_abs_surface=float(meta["mean_abs_surface"]),
                mean_normal_angle_deg=float(meta["mean_normal_angle_deg"]),
                train_seconds=0.0,
                steps=int(meta["steps"]),
                cached=True,
                source=str(meta["source"]),
            )
            return model, rep
        except (TsvecInputError, KeyError, ValueError, TypeError):
            pass  # corrupt or foreign file: retrain and overwrite

    t0 = time.perf_counter()
    if mesh is not None:
        source = "mesh"
        tr_p, tr_n = _sample_mesh(mesh, config.n_train_points, config.seed)
        ho_p, ho_n = p, n
    else:
        source = "points"
        tr_p, tr_n, ho_p, ho_n = _split_points(p, n, config.seed)

    use_sign = mesh is not None and config.sign_weight > 0 and bool(mesh.is_watertight)
    rng = np.random.default_rng(config.seed + 1)
    if use_sign:
        m = config.box_margin
        sgn_pts = rng.uniform(-m, 1.0 + m, size=(20000, 3)).astype(np.float32)
        inside = np.asarray(mesh.contains(sgn_pts), bool)
        sgn = np.where(inside, -1.0, 1.0).astype(np.float32)
    else:
        sgn_pts = np.zeros((1, 3), np.float32)
        sgn = np.ones((1,), np.float32)

    model = _train(tr_p, tr_n, sgn_pts, sgn, config, use_sign, on_chunk)
    train_seconds = time.perf_counter() - t0
    mean_abs, mean_ang = sdf_fit_report(model, ho_p, ho_n)
    rep = SdfReport(
        mean_abs_surface=mean_abs,
        mean_normal_angle_deg=mean_ang,
        train_seconds=train_seconds,
        steps=int(config.steps),
        cached=False,
        source=source,
    )
    try:
        cdir.mkdir(parents=True, exist_ok=True)
        meta = {
            "mean_abs_surface": mean_abs,
            "mean_normal_angle_deg": mean_ang,
            "steps": int(config.steps),
            "source": source,
            "train_seconds": train_seconds,
        }
        # Write then rename so a crash never leaves a half-written file under the final name.
        tmp = cdir / f".sdf-{key_hex}.{os.getpid()}.tmp.npz"
        _save(tmp, model, meta)
        os.replace(tmp, path)
    except OSError:
        pass  # a read-only cache is not an error; the model is still returned
    return model, rep


def _train(
    tr_p: np.ndarray,
    tr_n: np.ndarray,
    sgn_pts: np.ndarray,
    sgn: np.ndarray,
    config: SdfConfig,
    use_sign: bool,
    on_chunk: Callable[[int, int], None] | None = None,
) -> SdfModel:
    model = _init_model(config.seed, config.width, config.depth)
    opt, run_chunk = _compiled_trainer(dataclasses.replace(config, seed=0), use_sign)
    opt_state = jax.jit(opt.init)(model)
    data = tuple(jnp.asarray(a) for a in (tr_p, tr_n, sgn_pts, sgn))
    base_key = jax.random.PRNGKey(config.seed)
    n = _chunk_len(config)
    for s in range(0, config.steps, n):
        model, opt_state, _ = run_chunk(model, opt_state, np.int32(s), base_key, data)
        if on_chunk is not None:
            jax.block_until_ready(model)
            on_chunk(min(s + n, int(config.steps)), int(config.steps))
    return jax.block_until_ready(model)


# --------------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------------


def _save(path: str | os.PathLike, model: SdfModel, meta: dict | None = None) -> None:
    arrays: dict[str, np.ndarray] = {
        "format": np.array(_CACHE_FORMAT, np.int64),
        "n_layers": np.array(len(model.layers), np.int64),
        "skip": np.array(model.skip, np.int64),
        "beta": np.array(model.beta, np.float64),
        "meta_json": np.array(json.dumps(meta or {})),
    }
    for i, (w, b) in enumerate(model.layers):
        arrays[f"W{i}"] = np.asarray(w, np.float32)
        arrays[f"b{i}"] = np.asarray(b, np.float32)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def _load(path: str | os.PathLike) -> tuple[SdfModel, dict]:
    try:
        with np.load(path, allow_pickle=False) as z:
            if int(z["format"]) != _CACHE_FORMAT:
                raise TsvecInputError(f"{path}: SDF file format {int(z['format'])} unsupported")
            n_layers = int(z["n_layers"])
            skip = int(z["skip"])
            beta = float(z["beta"])
            meta = json.loads(str(z["meta_json"]))
            layers = []
            for i in range(n_layers):
                w = np.asarray(z[f"W{i}"], np.float32)
                b = np.asarray(z[f"b{i}"], np.float32)
                layers.append((w, b))
    except TsvecInputError:
        raise
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, json.JSONDecodeError) as e:
        raise TsvecInputError(f"{path}: not a readable tsvec SDF file ({e})") from e
    _validate_layers(path, layers, skip)
    model = SdfModel(
        layers=tuple((jnp.asarray(w), jnp.asarray(b)) for w, b in layers), skip=skip, beta=beta
    )
    return model, meta


def _validate_layers(path: Any, layers: list, skip: int) -> None:
    if len(layers) < 3 or not 1 <= skip < len(layers):
        raise TsvecInputError(f"{path}: bad SDF layout ({len(layers)} layers, skip {skip})")
    din = 3
    for i, (w, b) in enumerate(layers):
        if i == skip:
            din += 3
        if w.ndim != 2 or w.shape[0] != din or b.shape != (w.shape[1],):
            raise TsvecInputError(f"{path}: SDF layer {i} has inconsistent shapes {w.shape}")
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
            raise TsvecInputError(f"{path}: SDF layer {i} holds NaN/inf")
        din = w.shape[1]
    if din != 1:
        raise TsvecInputError(f"{path}: SDF output layer must have 1 unit, has {din}")


def save_sdf(path: str | os.PathLike, model: SdfModel) -> None:
    """Write ``model`` to ``path`` as an ``.npz`` (plain arrays, no pickle)."""
    _save(path, model)


def load_sdf(path: str | os.PathLike) -> SdfModel:
    """Read a model written by :func:`save_sdf` (or a cache file); bad file -> TsvecInputError."""
    return _load(path)[0]
