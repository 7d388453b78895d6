"""Where scenes come from: built-in meshes, benchmark scenes, uploads.

* Built-in meshes live in ``static_meshes/`` at the repository root (shipped with the project),
  described by ``static_meshes/index.json``. The index is read leniently: either a list of entries
  or ``{"meshes": [...]}``; an entry needs a file (``file`` or ``path``) and may give ``name``,
  ``label``/``title``, ``units`` and ``description``. Without an index every mesh file in the
  folder is listed (units unknown).
* Benchmark scenes are the paper's colored point clouds; they are listed when the benchmark data
  directory exists (``$TSVEC_DATA_DIR``, else ``<data-dir>/benchmark_scenes`` or ``../shared``).
* Uploads are checked here (extension, size cap, a safe file name) before any parser sees them.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import re
import uuid
from pathlib import Path
from typing import Literal

from tsvec_core import TsvecInputError

log = logging.getLogger("tsvec.studio")
REPO_ROOT = Path(__file__).resolve().parents[2]
# ``$TSVEC_STATIC_MESHES`` points the studio at another folder of meshes with an index.json.
from static_meshes import MESH_DIR as STATIC_MESH_DIR  # noqa: E402  (honours $TSVEC_STATIC_MESHES)

MESH_EXTENSIONS = (".obj", ".ply", ".stl", ".off", ".glb")
DEFAULT_UPLOAD_CAP_MB = 50.0
UNITS = ("m", "mm", "unitless")  # what tsvec_core's Scene accepts


@dataclasses.dataclass(frozen=True)
class SceneSource:
    """One entry of the scene menu.

    Attributes:
        key: unique id used in the dropdown (``builtin:pot``, ``benchmark:torus``, ``upload:...``).
        label: what the user reads.
        kind: ``builtin`` | ``benchmark`` | ``upload``.
        name: scene name (file stem or benchmark name).
        path: file to load (None for benchmark scenes, which the core resolves).
        units: physical units of the file coordinates.
        description: one line for the info panel (source, licence).
    """

    key: str
    label: str
    kind: Literal["builtin", "benchmark", "upload"]
    name: str
    path: Path | None
    units: str = "unitless"
    description: str = ""


def _norm_units(u: object) -> str:
    u = str(u or "unitless").strip().lower()
    aliases = {"meter": "m", "meters": "m", "metre": "m", "metres": "m", "millimeter": "mm"}
    u = aliases.get(u, u)
    return u if u in UNITS else "unitless"


def builtin_sources(mesh_dir: Path = STATIC_MESH_DIR) -> list[SceneSource]:
    """Entries of ``static_meshes/index.json`` whose files exist (or every mesh file)."""
    mesh_dir = Path(mesh_dir)
    if not mesh_dir.is_dir():
        return []
    entries: list[dict] = []
    index = mesh_dir / "index.json"
    if index.is_file():
        try:
            raw = json.loads(index.read_text())
        except (OSError, ValueError):
            raw = []
        if isinstance(raw, dict):
            raw = raw.get("meshes", raw.get("items", list(raw.values())))
        if isinstance(raw, list):
            entries = [e for e in raw if isinstance(e, dict)]
    if not entries:
        entries = [
            {"file": p.name}
            for p in sorted(mesh_dir.iterdir())
            if p.suffix.lower() in MESH_EXTENSIONS
        ]
    out: list[SceneSource] = []
    seen: set[str] = set()
    for e in entries:
        f = e.get("file") or e.get("path") or e.get("filename")
        if not f:
            continue
        path = (mesh_dir / str(f)).resolve()
        if not path.is_file() or mesh_dir.resolve() not in path.parents:
            continue
        name = str(e.get("name") or path.stem)
        if name in seen:
            continue
        seen.add(name)
        label = str(e.get("label") or e.get("title") or name)
        desc = str(e.get("description") or "")
        lic = e.get("license") or e.get("licence")
        if lic:
            desc = f"{desc} ({lic})" if desc else str(lic)
        out.append(
            SceneSource(
                key=f"builtin:{name}",
                label=label,
                kind="builtin",
                name=name,
                path=path,
                units=_norm_units(e.get("units")),
                description=desc,
            )
        )
    return out


def benchmark_dir(data_dir: Path | None = None) -> Path | None:
    """The benchmark scene folder if one exists: ``$TSVEC_DATA_DIR`` when set (then the only
    place, so that pointing it at an empty folder hides the data), else
    ``<data_dir>/benchmark_scenes``, else ``../shared/benchmark_scenes`` beside a checkout
    (:func:`app.scenes.benchmark_data_dir`)."""
    from app.scenes import benchmark_data_dir

    cands: list[Path] = []
    if data_dir is not None and not os.environ.get("TSVEC_DATA_DIR"):
        cands.append(Path(data_dir) / "benchmark_scenes")
    default = benchmark_data_dir()
    if default is not None:
        cands.append(default)
    for c in cands:
        if c.is_dir():
            return c.resolve()
    return None


def benchmark_sources(data_dir: Path | None = None) -> list[SceneSource]:
    """The paper's scenes whose colored PLY is found: in ``<data_dir>/benchmark_scenes`` (the
    studio's working folder; not when ``$TSVEC_DATA_DIR`` is set), else where ``tsvec plan``
    finds them (:func:`app.scenes.find_scene`: ``$TSVEC_DATA_DIR``, else each scene from the
    first default folder that has it)."""
    from app.scenes import find_scene
    from tsvec_core import BENCHMARK_SCENES

    own = None
    if data_dir is not None and not os.environ.get("TSVEC_DATA_DIR"):
        own = Path(data_dir) / "benchmark_scenes"
    out = []
    for n, (ply_rel, _mesh_file, units) in BENCHMARK_SCENES.items():
        path = own / ply_rel if own is not None and (own / ply_rel).is_file() else None
        if path is None:
            try:
                path = find_scene(f"bench:{n}").path
            except TsvecInputError:
                continue
        out.append(
            SceneSource(
                key=f"benchmark:{n}",
                label=f"benchmark: {n}",
                kind="benchmark",
                name=n,
                path=path.resolve(),
                units=_norm_units(units),
                description="paper benchmark scene with its ROI (tsvec authors' dataset)",
            )
        )
    return out


_SAFE = re.compile(r"[^A-Za-z0-9._-]+")


def safe_upload_name(name: str) -> str:
    """A file name without directories or odd characters (``../../x.obj`` -> ``x.obj``)."""
    base = re.split(r"[\\/]", str(name or ""))[-1]
    base = _SAFE.sub("_", base).strip("._") or "upload"
    return base[-100:]


def check_upload(name: str, content: bytes, cap_mb: float = DEFAULT_UPLOAD_CAP_MB) -> str:
    """Validate an upload before parsing; returns its safe name or raises TsvecInputError."""
    safe = safe_upload_name(name)
    ext = Path(safe).suffix.lower()
    if ext not in MESH_EXTENSIONS:
        raise TsvecInputError(
            f"upload '{safe}': unsupported file type '{ext or '(none)'}'; "
            f"use one of {', '.join(e[1:].upper() for e in MESH_EXTENSIONS)}"
        )
    size_mb = len(content) / 1e6
    if len(content) == 0:
        raise TsvecInputError(f"upload '{safe}' is empty")
    if size_mb > cap_mb:
        raise TsvecInputError(
            f"upload '{safe}' is {size_mb:.1f} MB, over the {cap_mb:g} MB limit: "
            "decimate the mesh (e.g. to ~100k faces) or start the server with a larger "
            "--max-upload-mb"
        )
    return safe


def store_upload(upload_dir: Path, name: str, content: bytes, cap_mb: float) -> Path:
    """Check an upload and write it to a fresh file under ``upload_dir``; returns the path."""
    safe = check_upload(name, content, cap_mb)
    upload_dir = Path(upload_dir)
    upload_dir.mkdir(parents=True, exist_ok=True)
    path = upload_dir / f"{uuid.uuid4().hex[:8]}-{safe}"
    tmp = path.with_suffix(path.suffix + ".part")
    tmp.write_bytes(content)
    os.replace(tmp, path)
    return path


def initial_source(sources: list[SceneSource], want: str | None) -> SceneSource | None:
    """The scene to open on: ``want`` (a key, ``bench:NAME``, or a bare name, which means the
    benchmark scene when both exist), else the built-in pot, else the first; ``""``: none."""
    if want == "":
        return None
    if want:
        # The CLI's scene names (app.scenes): builtin:NAME, bench:NAME (= benchmark:NAME).
        head, sep, rest = want.partition(":")
        key = f"{'benchmark' if head == 'bench' else head}:{rest}" if sep else want
        match = [s for s in sources if s.key == key] or [s for s in sources if s.name == want]
        if match:
            pick = next((s for s in match if s.kind == "benchmark"), match[0])
            others = ", ".join(s.key for s in match if s is not pick)
            log.info("scene %r: %s%s", want, pick.key, f" (also {others})" if others else "")
            return pick
        log.warning("scene %r is not in the scene list (%s); opening the default", want,
                    ", ".join(s.key for s in sources))  # fmt: skip
    for s in sources:
        if s.kind == "builtin" and "pot" in s.name:
            return s
    return sources[0] if sources else None
