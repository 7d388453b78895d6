"""Scene preparation: from a mesh or an ROI-coloured cloud to everything the planner needs.

A :class:`Scene` holds, in the **object frame** (``p_obj = (p_mesh - offset) / scale``, offset
= bounding-box minimum, scale = longest bounding-box side, of the mesh if one is given, else of
the cloud — the benchmark's normalisation):

* the cloud (points, unit normals, ROI weights in [0, 1]);
* its Laplace–Beltrami eigenbasis (lumped mass, eigenvalues, M-orthonormal eigenvectors);
* the spectral target ``c*`` of the ROI and the frequency weights Λ;
* a :class:`~tsvec_core._neighbors.NeighborGrid` for jittable kNN;
* the mesh (object frame), if any.

The eigenbasis and the neighbour grid depend on the points and the config only, not on the
ROI, so they are cached on disk under ``basis_key`` and :meth:`Scene.with_roi` reuses them.
See docs/scene.md for the choices.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from ._errors import TsvecInputError
from ._io import ColoredCloud, load_colored_ply, load_mesh
from ._neighbors import NeighborGrid, build_neighbor_grid
from ._spectral import (
    eigenbasis,
    frequency_weights,
    laplacian_and_mass,
    mean_knn_spacing,
    target_coefficients,
)

__all__ = [
    "BENCHMARK_SCENES",
    "Scene",
    "SceneConfig",
    "load_benchmark_scene",
    "prepare_scene",
    "scene_from_colored_ply",
    "scene_from_mesh",
    "target_coefficients",
]

#: Bump when the cached arrays' meaning changes (invalidates old cache files).
CACHE_VERSION = "tsvec-basis-v1"

UNITS = ("m", "mm", "unitless")

#: name -> (colored PLY relative to the benchmark-scene folder, mesh file in the mesh folder, units)
BENCHMARK_SCENES: dict[str, tuple[str, str, str]] = {
    "mustardbottle": ("mustardbottle/mustardbottle_colored.ply", "mustard_bottle.obj", "m"),
    "pig": ("pig/pig_colored.ply", "restricted/pig_poisson_40k.obj", "unitless"),
    "spot": ("spot/spot_colored.ply", "spot.obj", "unitless"),
    "bunny": ("bunny/bunny_colored.ply", "bunny_closed.obj", "m"),
    "hand": ("hand/hand_colored.ply", "hand_closed.obj", "unitless"),
    "torus": ("torus/torus_colored.ply", "torus.obj", "unitless"),
    "cylinder": ("cylinder/cylinder_colored.ply", "pot_cylinder.obj", "m"),
}


def default_cache_dir() -> Path:
    """``$TSVEC_CACHE_DIR`` or ``~/.cache/tsvec``."""
    env = os.environ.get("TSVEC_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "tsvec"


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """Scene-preparation parameters (all validated on construction).

    Attributes:
        n_points: area-uniform samples when the scene is built from a mesh.
        n_eig: S, number of Laplace–Beltrami modes.
        laplacian_neighbors: neighbours of the robust point-cloud Laplacian.
        heat_alpha: heat time ``dt = heat_alpha · h²``, h = mean 3-NN spacing (object frame).
        beta: target mix ``c* = ((1-β) e^{-λ dt} + β) c_raw``.
        lambda_exponent: s in ``Λ_i = (1 + λ_i/λ_1)^(-s)``.
        knn_k: neighbours per query of the coverage footprint (the neighbour grid's k).
        seed: seed of the surface sampling.
        eig_slice: eigenpairs per ARPACK call (spectrum slicing, ``_spectral._sliced_eigsh``:
            the same basis to ~1e-12, 2-3x less CPU at 300 modes); 0 = all modes in one call.
    """

    n_points: int = 20000
    n_eig: int = 300
    laplacian_neighbors: int = 30
    heat_alpha: float = 100.0
    beta: float = 0.9
    lambda_exponent: float = 0.5
    knn_k: int = 60
    seed: int = 0
    eig_slice: int = 100

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> None:
            raise TsvecInputError(f"SceneConfig.{name}={getattr(self, name)!r}: {why}")

        for name in ("n_points", "n_eig", "laplacian_neighbors", "knn_k", "seed", "eig_slice"):
            v = getattr(self, name)
            if not isinstance(v, int | np.integer) or isinstance(v, bool):
                bad(name, "must be an integer")
        if self.n_points < 10:
            bad("n_points", "must be >= 10")
        if self.n_eig < 2:
            bad("n_eig", "must be >= 2")
        if self.laplacian_neighbors < 3:
            bad("laplacian_neighbors", "must be >= 3")
        if self.knn_k < 1:
            bad("knn_k", "must be >= 1")
        if self.eig_slice < 0:
            bad("eig_slice", "must be >= 0 (0 = one eigensolver call)")
        if not (np.isfinite(self.heat_alpha) and self.heat_alpha >= 0):
            bad("heat_alpha", "must be finite and >= 0")
        if not (0.0 <= self.beta <= 1.0):
            bad("beta", "must be in [0, 1]")
        if not (np.isfinite(self.lambda_exponent) and self.lambda_exponent >= 0):
            bad("lambda_exponent", "must be finite and >= 0")

    def basis_fields(self) -> dict:
        """The fields the cached basis/grid depend on."""
        return {
            "n_eig": self.n_eig,
            "lap_nn": self.laplacian_neighbors,
            "knn_k": self.knn_k,
            "eig_slice": self.eig_slice,
        }


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """A prepared scene (object frame; see the module docstring).

    Attributes:
        name, units: ``units`` in {"m", "mm", "unitless"} (of the mesh frame).
        offset: (3,), scale: float — ``p_object = (p_mesh - offset) / scale``.
        points: (P, 3) float64; normals: (P, 3) unit (outward where a watertight mesh is known);
        roi: (P,) in [0, 1].
        mass: (P,) lumped area; evals: (S,) ascending (evals[0] ≈ 0); evecs: (P, S) with
        ``evecsᵀ diag(mass) evecs = I``.
        target: (S,) c*; freq_weights: (S,) Λ; heat_dt: dt; spacing_h: h.
        mesh: trimesh in the object frame, or None.
        sha256: hash of (points, roi, config); basis_key: hash of (points, basis config).
        grid: neighbour grid for ``knn``; config: the SceneConfig.
        normals_source: "file", "file+mesh" (file normals flipped to agree with the mesh),
            "mesh" (closest mesh face), "mesh_samples" (faces the points were sampled on) or
            "estimated" (PCA on 16-NN, oriented away from the centroid).
        cache_hit: whether basis and grid came from the disk cache.
    """

    name: str
    units: str
    offset: np.ndarray
    scale: float
    points: np.ndarray
    normals: np.ndarray
    roi: np.ndarray
    mass: np.ndarray
    evals: np.ndarray
    evecs: np.ndarray
    target: np.ndarray
    freq_weights: np.ndarray
    heat_dt: float
    spacing_h: float
    mesh: trimesh.Trimesh | None
    sha256: str
    basis_key: str
    grid: NeighborGrid
    config: SceneConfig
    normals_source: str = "file"
    cache_hit: bool = False

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])

    @property
    def n_eig(self) -> int:
        return int(self.evals.shape[0])

    def with_roi(self, roi: np.ndarray) -> Scene:
        """Same scene, new ROI: only target and sha256 change; the basis is reused."""
        r = _check_roi(roi, self.n_points, "with_roi")
        target = target_coefficients(
            self.evals, self.evecs, self.mass, r, self.heat_dt, self.config.beta
        )
        return dataclasses.replace(
            self, roi=r, target=target, sha256=_scene_hash(self.basis_key, r, self.config)
        )

    def to_object(self, p_mesh: np.ndarray) -> np.ndarray:
        """Mesh-frame points (..., 3) -> object frame."""
        return (np.asarray(p_mesh, dtype=np.float64) - self.offset) / self.scale

    def to_mesh(self, p_object: np.ndarray) -> np.ndarray:
        """Object-frame points (..., 3) -> mesh frame (and units)."""
        return np.asarray(p_object, dtype=np.float64) * self.scale + self.offset

    def poses_to_mesh(self, Ts_object_waypoint: np.ndarray) -> np.ndarray:
        """Object-frame poses (..., 7) wxyz_xyz -> ``Ts_mesh_waypoint`` (..., 7) wxyz_xyz.

        The two frames differ by a scale and an offset only, so the orientation is unchanged
        and the translation maps like a point (:meth:`to_mesh`).
        """
        T = np.array(Ts_object_waypoint, dtype=np.float64)
        T[..., 4:] = self.to_mesh(T[..., 4:])
        return T

    def poses_to_object(self, Ts_mesh_waypoint: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`poses_to_mesh`: mesh-frame wxyz_xyz (..., 7) -> object frame."""
        T = np.array(Ts_mesh_waypoint, dtype=np.float64)
        T[..., 4:] = self.to_object(T[..., 4:])
        return T


# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------


def _check_roi(roi: np.ndarray | None, P: int, where: str) -> np.ndarray:
    if roi is None:
        return np.ones(P)
    r = np.asarray(roi, dtype=np.float64).reshape(-1)
    if r.shape != (P,):
        raise TsvecInputError(f"{where}: roi must have shape ({P},), got {np.shape(roi)}")
    if not np.all(np.isfinite(r)):
        raise TsvecInputError(f"{where}: roi contains NaN or inf")
    if r.min() < -1e-9 or r.max() > 1 + 1e-9:
        raise TsvecInputError(f"{where}: roi must be in [0, 1] (got {r.min()}..{r.max()})")
    return np.clip(r, 0.0, 1.0)


def _basis_hash(points: np.ndarray, config: SceneConfig) -> str:
    h = hashlib.sha256(CACHE_VERSION.encode())
    h.update(json.dumps(config.basis_fields(), sort_keys=True).encode())
    h.update(np.ascontiguousarray(points, dtype=np.float64).tobytes())
    return h.hexdigest()


def _scene_hash(basis_key: str, roi: np.ndarray, config: SceneConfig) -> str:
    h = hashlib.sha256(basis_key.encode())
    h.update(json.dumps(dataclasses.asdict(config), sort_keys=True).encode())
    h.update(np.ascontiguousarray(roi, dtype=np.float64).tobytes())
    return h.hexdigest()


def _estimate_normals(points: np.ndarray, k: int = 16) -> np.ndarray:
    """PCA normals on the k nearest neighbours, oriented away from the centroid."""
    kk = min(k, len(points))
    _, idx = cKDTree(points).query(points, k=kk)
    nb = points[idx] - points[idx].mean(axis=1, keepdims=True)
    cov = np.einsum("pki,pkj->pij", nb, nb)
    _, vecs = np.linalg.eigh(cov)
    n = vecs[:, :, 0]
    flip = np.sum(n * (points - points.mean(0)), axis=1) < 0
    n[flip] *= -1
    return n


def _unit(n: np.ndarray) -> np.ndarray:
    nrm = np.linalg.norm(n, axis=1, keepdims=True)
    bad = nrm[:, 0] < 1e-12
    out = n / np.where(nrm < 1e-12, 1.0, nrm)
    out[bad] = np.array([0.0, 0.0, 1.0])
    return out


def _mesh_is_outward(mesh: trimesh.Trimesh) -> bool:
    return bool(mesh.is_watertight and mesh.is_winding_consistent)


def _mesh_face_normals_at(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Normal of the closest mesh face of each point (outward if the mesh is closed)."""
    _, _, tri = mesh.nearest.on_surface(points)
    fn = np.asarray(mesh.face_normals[tri], dtype=np.float64)
    if _mesh_is_outward(mesh) and mesh.volume < 0:
        fn = -fn
    return fn


def _cached_mesh_normals(mesh: trimesh.Trimesh, points: np.ndarray, cache_dir: Path) -> np.ndarray:
    """:func:`_mesh_face_normals_at`, cached on disk (the closest-point query takes ~1-2 s)."""
    h = hashlib.sha256(b"tsvec-mesh-normals-v1")
    for a in (points, mesh.vertices, mesh.faces):
        h.update(np.ascontiguousarray(a).tobytes())
    key = h.hexdigest()
    path = cache_dir / f"normals-{key[:40]}.npz"
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) == key and z["normals"].shape == points.shape:
                fn = np.asarray(z["normals"], dtype=np.float64)
                if np.all(np.isfinite(fn)):
                    return fn
    except Exception:  # missing or corrupt: recompute
        pass
    fn = _mesh_face_normals_at(mesh, points)
    try:
        _atomic_savez(path, key=np.asarray(key), normals=fn)
    except OSError:
        pass
    return fn


def _atomic_savez(path: Path, **arrays: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name, suffix=".tmp.npz", dir=path.parent)
    os.close(fd)
    try:
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _load_cached_basis(path: Path, key: str, P: int, S: int) -> dict | None:
    """Cached basis arrays, or None if missing/corrupt/stale (never raises)."""
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {name: z[name] for name in z.files}
        if str(d["key"]) != key:
            return None
        if d["evecs"].shape != (P, S) or d["evals"].shape != (S,) or d["mass"].shape != (P,):
            return None
        if not (np.all(np.isfinite(d["evecs"])) and np.all(np.isfinite(d["evals"]))):
            return None
        d["grid"] = NeighborGrid.from_numpy(d)
        return d
    except Exception:  # corrupt file: recompute
        return None


def _basis(points: np.ndarray, config: SceneConfig, cache_dir: Path | None):
    """(mass, evals, evecs, spacing_h, grid, basis_key, cache_hit), cached on disk."""
    P = len(points)
    key = _basis_hash(points, config)
    path = None
    if cache_dir is not None:
        path = Path(cache_dir) / f"basis-{key[:40]}.npz"
        d = _load_cached_basis(path, key, P, config.n_eig)
        if d is not None:
            return (d["mass"], d["evals"], d["evecs"], float(d["spacing_h"]), d["grid"], key, True)
    if config.knn_k > P:
        raise TsvecInputError(f"SceneConfig.knn_k={config.knn_k} exceeds the {P} points")
    if config.n_eig >= P - 1:
        raise TsvecInputError(
            f"SceneConfig.n_eig={config.n_eig} must be < P - 1 = {P - 1} (cloud has {P} points)"
        )
    L, mass = laplacian_and_mass(points, min(config.laplacian_neighbors, P - 1))
    evals, evecs = eigenbasis(L, mass, config.n_eig, slice_size=config.eig_slice)
    h = mean_knn_spacing(points, 3)
    grid = build_neighbor_grid(points, config.knn_k)
    if path is not None:
        try:
            _atomic_savez(
                path,
                key=np.asarray(key),
                mass=mass,
                evals=evals,
                evecs=evecs,
                spacing_h=np.asarray(h),
                **grid.to_numpy(),
            )
        except OSError:
            pass  # a read-only cache dir must not stop the preparation
    return mass, evals, evecs, h, grid, key, False


# ----------------------------------------------------------------------------------------------
# public constructors
# ----------------------------------------------------------------------------------------------


def prepare_scene(
    points: np.ndarray,
    normals: np.ndarray | None,
    roi: np.ndarray | None,
    *,
    name: str,
    units: str = "unitless",
    mesh: trimesh.Trimesh | None = None,
    config: SceneConfig = SceneConfig(),
    cache_dir: str | os.PathLike | None = None,
) -> Scene:
    """Build a :class:`Scene` from a cloud in mesh units.

    Args:
        points: (P, 3) in the mesh frame/units.
        normals: (P, 3) or None. If None: closest mesh face normals if a mesh is given, else
            PCA estimates. If given and a watertight mesh is known, each normal is flipped to
            agree with the outward mesh normal.
        roi: (P,) in [0, 1]; None = 1 everywhere (cover the whole surface).
        name, units: ``units`` in {"m", "mm", "unitless"}.
        mesh: optional mesh (mesh frame); its bounding box defines the normalisation.
        config: SceneConfig.
        cache_dir: basis cache folder; None = ``$TSVEC_CACHE_DIR`` or ``~/.cache/tsvec``.

    Raises:
        TsvecInputError: bad shapes/values, all-zero ROI, too few points for ``n_eig``.
    """
    return _prepare(
        points,
        normals,
        roi,
        name=name,
        units=units,
        mesh=mesh,
        config=config,
        cache_dir=cache_dir,
        normals_source="file",
        orient_with_mesh=True,
    )


def _prepare(
    points: np.ndarray,
    normals: np.ndarray | None,
    roi: np.ndarray | None,
    *,
    name: str,
    units: str,
    mesh: trimesh.Trimesh | None,
    config: SceneConfig,
    cache_dir: str | os.PathLike | None,
    normals_source: str,
    orient_with_mesh: bool,
) -> Scene:
    if units not in UNITS:
        raise TsvecInputError(f"units={units!r} must be one of {UNITS}")
    if not isinstance(config, SceneConfig):
        raise TsvecInputError("config must be a SceneConfig")
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise TsvecInputError(f"scene '{name}': points must be (P, 3), got {pts.shape}")
    if len(pts) < 10:
        raise TsvecInputError(f"scene '{name}': need at least 10 points, got {len(pts)}")
    if not np.all(np.isfinite(pts)):
        raise TsvecInputError(f"scene '{name}': points contain NaN or inf")
    P = len(pts)
    r = _check_roi(roi, P, f"scene '{name}'")
    if mesh is not None:
        lo, hi = np.asarray(mesh.bounds[0], float), np.asarray(mesh.bounds[1], float)
    else:
        lo, hi = pts.min(0), pts.max(0)
    scale = float((hi - lo).max())
    if not scale > 0:
        raise TsvecInputError(f"scene '{name}': the bounding box is degenerate")
    offset = lo.copy()
    p_obj = (pts - offset) / scale

    cdir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    if normals is not None:
        n = np.asarray(normals, dtype=np.float64)
        if n.shape != (P, 3) or not np.all(np.isfinite(n)):
            raise TsvecInputError(f"scene '{name}': normals must be finite (P, 3)")
        n = _unit(n)
        source = normals_source
        if orient_with_mesh and mesh is not None and _mesh_is_outward(mesh):
            fn = _cached_mesh_normals(mesh, pts, cdir)
            flip = np.sum(n * fn, axis=1) < 0
            if np.any(flip):
                n[flip] *= -1
                source = f"{source}+mesh"
    elif mesh is not None:
        n = _unit(_cached_mesh_normals(mesh, pts, cdir))
        source = "mesh"
    else:
        n = _unit(_estimate_normals(p_obj))
        source = "estimated"

    mesh_obj = None
    if mesh is not None:
        mesh_obj = mesh.copy()
        mesh_obj.apply_translation(-offset)
        mesh_obj.apply_scale(1.0 / scale)

    mass, evals, evecs, h, grid, key, hit = _basis(p_obj, config, cdir)
    heat_dt = float(config.heat_alpha * h * h)
    target = target_coefficients(evals, evecs, mass, r, heat_dt, config.beta)
    return Scene(
        name=str(name),
        units=units,
        offset=offset,
        scale=scale,
        points=p_obj,
        normals=n,
        roi=r,
        mass=mass,
        evals=evals,
        evecs=evecs,
        target=target,
        freq_weights=frequency_weights(evals, config.lambda_exponent),
        heat_dt=heat_dt,
        spacing_h=h,
        mesh=mesh_obj,
        sha256=_scene_hash(key, r, config),
        basis_key=key,
        grid=grid,
        config=config,
        normals_source=source,
        cache_hit=hit,
    )


def scene_from_mesh(
    mesh: trimesh.Trimesh,
    *,
    name: str,
    units: str = "unitless",
    roi: np.ndarray | None = None,
    config: SceneConfig = SceneConfig(),
    cache_dir: str | os.PathLike | None = None,
) -> Scene:
    """Sample ``config.n_points`` points area-uniformly (seeded) on a mesh and prepare it.

    Normals are the normals of the sampled faces (outward for a closed, consistently wound mesh).
    ``roi`` (n_points,) refers to the samples; None = 1 everywhere.
    """
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise TsvecInputError(f"scene '{name}': mesh must be a non-empty trimesh.Trimesh")
    if mesh.area <= 0:
        raise TsvecInputError(f"scene '{name}': mesh has zero area")
    pts, fidx = trimesh.sample.sample_surface(mesh, config.n_points, seed=config.seed)
    pts = np.asarray(pts, dtype=np.float64)
    fn = np.asarray(mesh.face_normals[fidx], dtype=np.float64)
    if _mesh_is_outward(mesh) and mesh.volume < 0:
        fn = -fn
    return _prepare(
        pts,
        fn,
        roi,
        name=name,
        units=units,
        mesh=mesh,
        config=config,
        cache_dir=cache_dir,
        normals_source="mesh_samples",
        orient_with_mesh=False,  # exact face normals already
    )


def scene_from_colored_ply(
    path: str | os.PathLike,
    *,
    mesh_path: str | os.PathLike | None = None,
    name: str | None = None,
    units: str | None = None,
    config: SceneConfig = SceneConfig(),
    cache_dir: str | os.PathLike | None = None,
) -> Scene:
    """Scene from a benchmark-format coloured PLY (ROI = green / 255).

    The PLY's points are used as they are (no voxel downsampling, unlike the reference code).
    With ``mesh_path`` the normalisation uses the mesh's bounding box (as the benchmark does)
    and the mesh is kept (object frame). Normals: the PLY's (flipped to agree with a watertight
    mesh), else the closest mesh face's, else PCA estimates; ``Scene.normals_source`` says which.
    A file without any ROI (no green) gives ROI = 1 everywhere.
    """
    p = Path(path)
    cloud: ColoredCloud = load_colored_ply(p)
    mesh = load_mesh(mesh_path) if mesh_path is not None else None
    if name is None:
        name = p.stem[: -len("_colored")] if p.stem.endswith("_colored") else p.stem
    return prepare_scene(
        cloud.points,
        cloud.normals,
        cloud.roi if np.any(cloud.roi > 0) else None,  # no ROI painted: cover everything
        name=name,
        units=units or "unitless",
        mesh=mesh,
        config=config,
        cache_dir=cache_dir,
    )


def load_benchmark_scene(
    name: str,
    *,
    data_dir: str | os.PathLike | None = None,
    mesh_dir: str | os.PathLike | None = None,
    config: SceneConfig = SceneConfig(),
    cache_dir: str | os.PathLike | None = None,
) -> Scene:
    """One of :data:`BENCHMARK_SCENES` by name.

    Args:
        data_dir: the benchmark-scene folder (``<data_dir>/<scene>/<scene>_colored.ply``);
            None = ``$TSVEC_DATA_DIR``. The library knows no default location (the app's
            ``app.scenes`` does).
        mesh_dir: folder of the scenes' SDF meshes; None = ``$TSVEC_MESH_DIR`` if set. If the
            scene's mesh file is missing there (or no folder is given) the scene is prepared
            without a mesh (normalisation from the cloud's bounding box, which matches the
            mesh's to ~1e-4).
    """
    if name not in BENCHMARK_SCENES:
        raise TsvecInputError(
            f"unknown benchmark scene {name!r}; choose one of {sorted(BENCHMARK_SCENES)}"
        )
    ply_rel, mesh_file, units = BENCHMARK_SCENES[name]
    if data_dir is None:
        data_dir = os.environ.get("TSVEC_DATA_DIR")
    if not data_dir:
        raise TsvecInputError(
            f"benchmark scene {name!r}: no benchmark data folder (pass data_dir or set "
            "TSVEC_DATA_DIR)"
        )
    if mesh_dir is None:
        mesh_dir = os.environ.get("TSVEC_MESH_DIR") or None
    mpath = Path(mesh_dir) / mesh_file if mesh_dir is not None else None
    return scene_from_colored_ply(
        Path(data_dir) / ply_rel,
        mesh_path=mpath if mpath is not None and mpath.exists() else None,
        name=name,
        units=units,
        config=config,
        cache_dir=cache_dir,
    )
