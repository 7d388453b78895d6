"""Resolve a scene by name or path and build its planning problem (shared by CLI and bench).

``spec`` is, in this order: a path to a mesh file or a benchmark-format coloured PLY; the name of
a benchmark scene in the data directory (``--data-dir``, ``$TSVEC_DATA_DIR`` or
``../shared/benchmark_scenes`` next to a checkout); or the name of a built-in mesh in
``static_meshes/`` (see its ``index.json``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from static_meshes import MESH_DIR as STATIC_MESHES  # noqa: E402
from tsvec_core import (
    BENCHMARK_SCENES,
    Problem,
    Scene,
    SceneConfig,
    SdfConfig,
    SdfModel,
    SdfReport,
    TsvecInputError,
    Weights,
    load_any,
    load_benchmark_scene,
    make_problem,
    prepare_scene,
    scene_from_colored_ply,
    scene_from_mesh,
    train_sdf,
)


def builtin_meshes() -> dict[str, dict]:
    """name -> entry of ``static_meshes/index.json`` (file, units, description, licence)."""
    index = STATIC_MESHES / "index.json"
    if not index.is_file():
        return {}
    return {m["name"]: m for m in json.loads(index.read_text())["meshes"]}


def use_data_dir(data_dir: str | os.PathLike | None) -> Path | None:
    """Point the core at a data directory; returns the benchmark-scene folder used.

    Accepts both layouts: a folder of scenes (``<dir>/<scene>/<scene>_colored.ply``, like
    ``../shared/benchmark_scenes``) or the one ``tsvec data fetch`` writes
    (``<dir>/benchmark_scenes`` and ``<dir>/meshes``). Sets ``TSVEC_DATA_DIR`` (and
    ``TSVEC_MESH_DIR`` when a ``meshes`` folder is there) for this process.
    """
    if data_dir is None:
        return None
    d = Path(data_dir).expanduser()
    if not d.is_dir():
        raise TsvecInputError(f"--data-dir {d}: no such directory")
    scenes = d / "benchmark_scenes" if (d / "benchmark_scenes").is_dir() else d
    os.environ["TSVEC_DATA_DIR"] = str(scenes)
    for meshes in (d / "meshes", scenes.parent / "meshes"):
        if meshes.is_dir():
            os.environ["TSVEC_MESH_DIR"] = str(meshes)
            break
    return scenes


def resolve_scene(
    spec: str,
    *,
    mesh: str | None = None,
    roi: str | None = None,
    data_dir: str | None = None,
    units: str | None = None,
    config: SceneConfig = SceneConfig(),
    cache_dir: str | None = None,
) -> Scene:
    """A prepared :class:`Scene` for a path or a name (see module docstring).

    ``roi``: optional benchmark-format coloured PLY whose green channel paints the scene (its
    points must be the scene's points, e.g. a file exported by the studio).
    """
    path = Path(spec)
    if path.suffix and path.exists():
        scene = _scene_from_path(path, mesh=mesh, units=units, config=config, cache_dir=cache_dir)
    elif spec in BENCHMARK_SCENES:
        scenes_dir = use_data_dir(data_dir)
        scene = load_benchmark_scene(spec, data_dir=scenes_dir, config=config, cache_dir=cache_dir)
    elif spec in builtin_meshes():
        entry = builtin_meshes()[spec]
        m, _ = load_any(STATIC_MESHES / entry["file"])
        scene = scene_from_mesh(
            m,
            name=spec,
            units=units or entry.get("units", "unitless"),
            config=config,
            cache_dir=cache_dir,
        )
    elif path.suffix:
        raise TsvecInputError(f"{spec}: no such file")
    else:
        names = sorted(set(BENCHMARK_SCENES) | set(builtin_meshes()))
        raise TsvecInputError(
            f"unknown scene {spec!r}: give a file path or one of {', '.join(names)}"
        )
    if roi is not None:
        from tsvec_core import load_colored_ply

        cloud = load_colored_ply(roi)
        if cloud.points.shape != scene.points.shape:
            raise TsvecInputError(
                f"{roi}: has {len(cloud.points)} points, the scene has {scene.n_points}"
            )
        scene = scene.with_roi(cloud.roi)
    return scene


def _scene_from_path(path: Path, *, mesh, units, config, cache_dir) -> Scene:
    m, cloud = load_any(path)
    if cloud is not None:
        mesh_path = mesh
        if mesh_path is None:
            stem = path.name.removesuffix("_colored.ply").removesuffix(".ply")
            cand = path.with_name(f"{stem}.obj")
            mesh_path = str(cand) if cand.is_file() else None
        if cloud.roi.max() <= 0.0 and m is None:
            pass  # unpainted cloud: ROI = everywhere (scene default); the user paints later
        return scene_from_colored_ply(
            path, mesh_path=mesh_path, units=units, config=config, cache_dir=cache_dir
        )
    assert m is not None
    return scene_from_mesh(
        m, name=path.stem, units=units or "unitless", config=config, cache_dir=cache_dir
    )


def scene_sdf(
    scene: Scene, config: SdfConfig = SdfConfig(), cache_dir: str | None = None
) -> tuple[SdfModel, SdfReport]:
    """Train (or load from the cache) the neural SDF of a scene, from its mesh when it has one."""
    return train_sdf(scene.points, scene.normals, config, cache_dir=cache_dir, mesh=scene.mesh)


def scene_problem(
    scene: Scene,
    *,
    steps: int = 200,
    weights: Weights | None = None,
    sdf_config: SdfConfig = SdfConfig(),
    footprint_sigma: float | None = None,
    cache_dir: str | None = None,
) -> tuple[Problem, SdfModel, SdfReport]:
    """SDF + :class:`Problem` for a scene."""
    sdf, report = scene_sdf(scene, sdf_config, cache_dir)
    problem = make_problem(
        scene, sdf, steps=steps, weights=weights, footprint_sigma=footprint_sigma
    )
    return problem, sdf, report


__all__ = [
    "builtin_meshes",
    "prepare_scene",
    "resolve_scene",
    "scene_problem",
    "scene_sdf",
    "use_data_dir",
]
