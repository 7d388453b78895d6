"""Which scenes this cache folder has prepared already, so a warm start needs no child process.

Scenes of ``prepare_child_min_points`` points or more are prepared in a child process
(app/studio/prepare_child.py) so that the work can be cancelled. On a warm cache that child
only imports the core (2-3 s) and finds everything cached; the worker then reads the same
cache. After a successful load the studio leaves a mark here: the source (kind, name, path,
the file's size and modification time) and the scene settings. When the mark is present the
worker reads the cache at once, without the child.

A mark can be wrong only if the cache files were removed while the marks stayed (they live in
the same folder, ``CACHE/studio-prepared``) or the core changed how it keys its cache; then
that one load prepares the scene in the worker (correct, but not cancellable) and the mark is
written again.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

_FOLDER = "studio-prepared"


def _mark_path(source: Any, scene_config: Any, cache_dir: Path) -> Path | None:
    """The mark of ``source`` prepared with ``scene_config`` (None: no file to identify)."""
    if source.path is None:
        return None
    try:
        st = Path(source.path).stat()
    except OSError:
        return None
    ident = {
        "kind": source.kind,
        "name": source.name,
        "units": source.units,
        "path": str(Path(source.path).resolve()),
        "size": st.st_size,
        "mtime_ns": st.st_mtime_ns,
        "scene_config": dataclasses.asdict(scene_config),
    }
    digest = hashlib.sha256(json.dumps(ident, sort_keys=True, default=str).encode()).hexdigest()
    return Path(cache_dir) / _FOLDER / f"{digest[:40]}.json"


def prepared_before(source: Any, scene_config: Any, cache_dir: Path) -> bool:
    """Whether this cache folder holds a finished preparation of ``source``."""
    path = _mark_path(source, scene_config, cache_dir)
    return path is not None and path.is_file()


def mark_prepared(source: Any, scene_config: Any, cache_dir: Path) -> None:
    """Remember that ``source`` is prepared in this cache folder (a failure is no error)."""
    path = _mark_path(source, scene_config, cache_dir)
    if path is None:
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"source": source.key}))
    except OSError:
        pass
