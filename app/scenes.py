"""Resolve a scene by name or path and build its planning problem (shared by CLI, bench, studio).

A scene ``spec`` is one of:

* ``builtin:NAME`` — a built-in mesh of ``static_meshes/`` (see its ``index.json``);
* ``bench:NAME`` (or ``benchmark:NAME``) — one of the paper's benchmark scenes
  (:data:`tsvec_core.BENCHMARK_SCENES`) in the benchmark data folder;
* a path to a mesh file or a benchmark-format coloured PLY;
* a bare ``NAME``: whichever of the two above exists; a name that is both (``torus``) means the
  benchmark scene when its data is found, else the built-in mesh. The choice is reported in one
  line (:attr:`SceneChoice.note`), so it is never a surprise.

The benchmark data folder is ``--data-dir`` (a folder of scenes, or one with
``benchmark_scenes/`` and ``meshes/`` as ``tsvec data fetch`` writes it), else
``$TSVEC_DATA_DIR``; a folder given either way is the only one used (pointing ``TSVEC_DATA_DIR``
at an empty folder hides the data). Without one, a scene is taken from the first of
``~/.local/share/tsvec/benchmark_scenes`` (the studio's data folder, where ``tsvec data fetch``
writes by default) and ``../shared/benchmark_scenes`` beside a source checkout that has it. The SDF
meshes of the benchmark scenes come from ``<data-dir>/meshes``, else ``$TSVEC_MESH_DIR``, else
the ``meshes`` folder beside the scenes folder. The core library knows none of these places;
the app passes the folders explicitly.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import Literal

from app import defaults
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

log = logging.getLogger("tsvec.scenes")

_FETCH_HINT = (
    " (`tsvec data fetch` downloads the scenes into ~/.local/share/tsvec, found without"
    " options; or give the folder with --data-dir DIR)"
)

#: Prefixes of an explicit scene spec -> kind.
PREFIXES: dict[str, str] = {"builtin": "builtin", "bench": "bench", "benchmark": "bench"}


def _checkout_root() -> Path | None:
    """The source checkout this app runs from, or None for an installed package.

    ``parents[1]`` of this file is the repository root in a checkout and ``site-packages`` in
    an installed wheel; only a checkout has a ``pyproject.toml`` and ``static_meshes/`` there.
    """
    root = Path(__file__).resolve().parents[1]
    if (root / "pyproject.toml").is_file() and (root / "static_meshes").is_dir():
        return root
    return None


def _default_candidates() -> list[tuple[Path, str]]:
    """The default benchmark-scene folders, in priority order."""
    out = [(defaults.studio_data_dir() / "benchmark_scenes", "tsvec data fetch's default")]
    root = _checkout_root()
    if root is not None:
        out.append(((root.parent / "shared" / "benchmark_scenes").resolve(), "beside the checkout"))
    return out


def _data_dir_candidates(data_dir: str | os.PathLike | None) -> list[tuple[Path, str]]:
    """Benchmark-scene folders in priority order, each with where it comes from.

    A folder that is *given* (``data_dir``, then ``$TSVEC_DATA_DIR``) is the only one used, so
    that pointing ``TSVEC_DATA_DIR`` at an empty folder hides the data. Without one, the
    defaults follow: ``benchmark_scenes/`` in the studio's data folder (where ``tsvec data
    fetch`` writes by default), then ``../shared/benchmark_scenes`` beside a source checkout; the
    first that exists is used.
    """
    if data_dir is not None:
        d = Path(data_dir).expanduser()
        return [(d / "benchmark_scenes" if (d / "benchmark_scenes").is_dir() else d, "--data-dir")]
    env = os.environ.get("TSVEC_DATA_DIR")
    if env:
        return [(Path(env).expanduser(), "$TSVEC_DATA_DIR")]
    out = _default_candidates()
    found = [c for c in out if c[0].is_dir()]
    return found[:1] + [c for c in out if c not in found[:1]]


def benchmark_data_dir(data_dir: str | os.PathLike | None = None) -> Path | None:
    """The benchmark-scene folder in use (``<dir>/<scene>/<scene>_colored.ply``), or None.

    ``data_dir`` (a scenes folder or one containing ``benchmark_scenes/``), else
    ``$TSVEC_DATA_DIR``, else the first existing default (see :func:`_data_dir_candidates`);
    the folder may not exist.
    """
    cands = _data_dir_candidates(data_dir)
    return cands[0][0] if cands else None


def data_dir_help() -> str:
    """The default of ``--data-dir`` in words, with the folder it resolves to here (``--help``)."""
    cands = _data_dir_candidates(None)
    now = cands[0][0] if cands and cands[0][0].is_dir() else None
    rule = (
        "$TSVEC_DATA_DIR, else the first of "
        + " and ".join(str(c) for c, _ in _default_candidates())
        + " that has the scene"
    )
    return f"{rule}; here: {now if now is not None else 'none found'}"


def mesh_data_dir(data_dir: str | os.PathLike | None = None) -> Path | None:
    """The folder of the benchmark scenes' SDF meshes, or None.

    ``<data_dir>/meshes`` (or beside ``data_dir``'s scenes folder) when ``data_dir`` is given and
    has one, else ``$TSVEC_MESH_DIR``, else the ``meshes`` folder beside the scenes folder
    (``../shared/meshes``, or ``DIR/meshes`` of ``tsvec data fetch``) if it exists.
    """
    if data_dir is not None:
        d = Path(data_dir).expanduser()
        scenes = benchmark_data_dir(d)
        for m in (d / "meshes", scenes.parent / "meshes" if scenes is not None else None):
            if m is not None and m.is_dir():
                return m
    env = os.environ.get("TSVEC_MESH_DIR")
    if env:
        return Path(env).expanduser()
    scenes = benchmark_data_dir(data_dir)
    if scenes is not None and (scenes.parent / "meshes").is_dir():
        return scenes.parent / "meshes"
    return None


def builtin_meshes() -> dict[str, dict]:
    """name -> entry of ``static_meshes/index.json`` (file, units, description, licence).

    Read as leniently as the studio's catalog: ``{"meshes": [...]}`` or a bare list; entries
    without a file are left out, a missing ``name`` is the file's stem, and an unreadable index
    lists nothing (``$TSVEC_STATIC_MESHES`` may point at any folder).
    """
    index = STATIC_MESHES / "index.json"
    try:
        raw = json.loads(index.read_text())
    except (OSError, ValueError):
        return {}
    if isinstance(raw, dict):
        raw = raw.get("meshes", [])
    out: dict[str, dict] = {}
    for e in raw if isinstance(raw, list) else []:
        if isinstance(e, dict) and isinstance(e.get("file"), str):
            out.setdefault(str(e.get("name") or Path(e["file"]).stem), e)
    return out


@dataclasses.dataclass(frozen=True)
class SceneChoice:
    """What a scene spec resolved to, before anything is loaded.

    Attributes:
        kind: ``file``, ``builtin`` or ``bench``.
        name: the scene's name (no prefix; the file's stem for a file).
        path: the mesh or coloured PLY to load.
        note: one line saying what was chosen (and the alternative, for a shared name).
        mesh_dir: benchmark scenes: the folder of their SDF meshes (None: none found).
    """

    kind: Literal["file", "builtin", "bench"]
    name: str
    path: Path
    note: str
    mesh_dir: Path | None = None

    @property
    def spec(self) -> str:
        """The unambiguous spec of this choice (``builtin:torus``, ``bench:torus``, a path)."""
        return str(self.path) if self.kind == "file" else f"{self.kind}:{self.name}"


def _split_prefix(spec: str) -> tuple[str | None, str]:
    head, sep, rest = spec.partition(":")
    if sep and head.lower() in PREFIXES:
        return PREFIXES[head.lower()], rest.strip()
    return None, spec


def _bench_place(name: str, data_dir) -> tuple[Path | None, list[str]]:
    """The coloured PLY of benchmark scene ``name`` if present, and every place looked at."""
    cands = _data_dir_candidates(data_dir)
    rel = BENCHMARK_SCENES[name][0]
    if not cands:
        return None, ["benchmark scenes: no folder (give --data-dir or set TSVEC_DATA_DIR)"]
    looked = [f"{d / rel} ({why})" for d, why in cands]
    # One given folder, or the defaults in order: a partial `tsvec data fetch` does not hide a
    # scene that ../shared has.
    found = next((d / rel for d, _ in cands if (d / rel).is_file()), None)
    return found, looked


def _mesh_dir_for(ply: Path, data_dir) -> Path | None:
    """SDF-mesh folder of a benchmark scene found at ``ply`` (see :func:`mesh_data_dir`)."""
    if data_dir is not None or os.environ.get("TSVEC_MESH_DIR"):
        return mesh_data_dir(data_dir)
    sibling = ply.parents[2] / "meshes"  # <root>/benchmark_scenes/<scene>/<file> -> <root>/meshes
    return sibling if sibling.is_dir() else None


def scene_label(spec: str | os.PathLike) -> str:
    """A short, file-name-safe name for a scene spec (no file system access): ``NAME`` of
    ``builtin:NAME`` / ``bench:NAME``, a file's stem (without ``_colored``), else the spec."""
    kind, name = _split_prefix(str(spec).strip())
    if kind is not None:
        return name
    p = Path(name)
    if p.suffix or len(p.parts) > 1:
        return p.name.removesuffix(p.suffix).removesuffix("_colored") or p.name
    return name


def find_scene(spec: str, *, data_dir: str | os.PathLike | None = None) -> SceneChoice:
    """Resolve a scene spec (see the module docstring) without loading anything.

    Raises TsvecInputError with one line naming every place looked at when nothing matches.
    """
    spec = str(spec).strip()
    if not spec:
        raise TsvecInputError(
            "empty scene name: give a file path, NAME, builtin:NAME or bench:NAME"
        )
    builtins = builtin_meshes()
    path = Path(spec).expanduser()
    if path.suffix and path.is_file():
        return SceneChoice("file", path.stem, path, f"scene {spec!r}: the file {path.resolve()}")
    kind, name = _split_prefix(spec)
    builtin_place = f"built-in meshes in {STATIC_MESHES} ({', '.join(sorted(builtins)) or 'none'})"

    def builtin_choice(note: str) -> SceneChoice:
        return SceneChoice("builtin", name, STATIC_MESHES / builtins[name]["file"], note)

    def bench_choice(ply: Path, note: str) -> SceneChoice:
        return SceneChoice("bench", name, ply, note, mesh_dir=_mesh_dir_for(ply, data_dir))

    if kind == "builtin":
        if name not in builtins:
            raise TsvecInputError(f"unknown built-in mesh {name!r}: looked in {builtin_place}")
        return builtin_choice(
            f"scene {spec!r}: the built-in mesh {STATIC_MESHES / builtins[name]['file']}"
        )
    if kind == "bench":
        if name not in BENCHMARK_SCENES:
            raise TsvecInputError(
                f"unknown benchmark scene {name!r}; choose one of {', '.join(BENCHMARK_SCENES)}"
            )
        ply, looked = _bench_place(name, data_dir)
        if ply is None:
            raise TsvecInputError(
                f"benchmark scene {name!r} not found: looked for {' and '.join(looked)}"
                + _FETCH_HINT
            )
        return bench_choice(ply, f"scene {spec!r}: the benchmark scene {ply}")

    # A bare name: whichever exists; a shared name prefers the benchmark scene when present.
    ply, looked = (None, [])
    if name in BENCHMARK_SCENES:
        ply, looked = _bench_place(name, data_dir)
    if ply is not None:
        also = f" (the built-in mesh is builtin:{name})" if name in builtins else ""
        return bench_choice(ply, f"scene {name!r}: the benchmark scene {ply}{also}")
    if name in builtins:
        also = ""
        if name in BENCHMARK_SCENES:
            also = f" (no benchmark data for bench:{name} at {' or '.join(looked)})"
        return builtin_choice(
            f"scene {name!r}: the built-in mesh {STATIC_MESHES / builtins[name]['file']}{also}"
        )
    if path.suffix:
        raise TsvecInputError(f"{spec}: no such file ({path.resolve()})")
    places = [f"a file {path.resolve()} (none)", builtin_place + " (not one of them)"]
    if name in BENCHMARK_SCENES:
        places.append("the benchmark scene at " + " or ".join(looked) + " (missing)")
        hint = _FETCH_HINT
    else:
        places.append(f"benchmark scenes ({', '.join(BENCHMARK_SCENES)}; not one of them)")
        hint = ""
    raise TsvecInputError(f"scene {spec!r} not found; looked at {'; '.join(places)}{hint}")


def resolve_scene(
    spec: str,
    *,
    mesh: str | None = None,
    roi: str | None = None,
    data_dir: str | os.PathLike | None = None,
    units: str | None = None,
    config: SceneConfig = SceneConfig(),
    cache_dir: str | os.PathLike | None = None,
    say: Callable[[str], None] | None = None,
) -> Scene:
    """A prepared :class:`Scene` for a spec (see the module docstring and :func:`find_scene`).

    ``roi``: optional benchmark-format coloured PLY whose green channel paints the scene (its
    points must be the scene's points, e.g. a file exported by the studio). ``say`` receives the
    one-line note of what the spec resolved to (default: the ``tsvec.scenes`` logger at INFO).
    """
    choice = find_scene(spec, data_dir=data_dir)
    (say or log.info)(choice.note)
    cache_dir = cache_dir if cache_dir is not None else defaults.cache_dir()
    if choice.kind == "file":
        scene = _scene_from_path(
            choice.path, mesh=mesh, units=units, config=config, cache_dir=cache_dir
        )
    elif choice.kind == "bench":
        scene = load_benchmark_scene(
            choice.name,
            data_dir=choice.path.parents[1],
            mesh_dir=choice.mesh_dir,
            config=config,
            cache_dir=cache_dir,
        )
    else:
        m, _ = load_any(choice.path)
        scene = scene_from_mesh(
            m,
            name=choice.name,
            units=units or builtin_meshes()[choice.name].get("units", "unitless"),
            config=config,
            cache_dir=cache_dir,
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
    scene: Scene, config: SdfConfig = SdfConfig(), cache_dir: str | os.PathLike | None = None
) -> tuple[SdfModel, SdfReport]:
    """Train (or load from the cache) the neural SDF of a scene, from its mesh when it has one.

    ``cache_dir``: None = the shared cache folder (:func:`app.defaults.cache_dir`).
    """
    cdir = cache_dir if cache_dir is not None else defaults.cache_dir()
    return train_sdf(scene.points, scene.normals, config, cache_dir=cdir, mesh=scene.mesh)


def scene_problem(
    scene: Scene,
    *,
    steps: int | None = None,
    weights: Weights | None = None,
    sdf_config: SdfConfig = SdfConfig(),
    footprint_sigma: float | None = None,
    cache_dir: str | os.PathLike | None = None,
    sdf_eval: str = defaults.SDF_EVAL,
) -> tuple[Problem, SdfModel, SdfReport]:
    """SDF + :class:`Problem` for a scene; ``steps`` None = the default preset's horizon T;
    ``sdf_eval``: how the energy evaluates the SDF (``tsvec_core.SDF_EVALS``)."""
    sdf, report = scene_sdf(scene, sdf_config, cache_dir)
    T = int(steps) if steps is not None else defaults.steps()
    problem = make_problem(
        scene,
        sdf,
        steps=T,
        weights=weights,
        footprint_sigma=footprint_sigma,
        sdf_eval=sdf_eval,
        cache_dir=cache_dir,  # the SDF grid beside its SDF
    )
    return problem, sdf, report


__all__ = [
    "PREFIXES",
    "SceneChoice",
    "benchmark_data_dir",
    "builtin_meshes",
    "data_dir_help",
    "find_scene",
    "mesh_data_dir",
    "prepare_scene",
    "resolve_scene",
    "scene_label",
    "scene_problem",
    "scene_sdf",
]
