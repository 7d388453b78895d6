"""Uploaded meshes: checked when they arrive, kept in ``uploads/``, listed in the scene menu.

An upload is stored (app/studio/catalog.py names and caps it), then parsed at once (trimesh /
the core's readers, no JAX), in a child process when it is large (app/studio/parse_child.py):
a bad file is refused with its own name, deleted, and never reaches the worker or the current
scene. The header checks use the core's public :func:`tsvec_core.precheck_upload` and
:func:`tsvec_core.check_declared_counts`. At most :data:`MAX_UPLOADS_LISTED` uploads are kept,
listed and on disk, across restarts.
"""

from __future__ import annotations

import logging
import re
import threading
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tsvec_core import TsvecInputError

from .catalog import MESH_EXTENSIONS, SceneSource
from .parse_child import PARSED_SUFFIX, load_parsed, parse_in_child, parsed_path
from .worker import describe_exception

log = logging.getLogger("tsvec.studio")

MAX_UPLOADS_LISTED = 20  # uploaded meshes kept in the scene list (and in uploads/)
_UPLOAD_NAME = re.compile(r"^[0-9a-f]{8}-[A-Za-z0-9._-]{1,100}$")  # what store_upload writes


def user_errors(fn: Callable, path: Path, what: str) -> Any:
    """``fn(path)`` with every failure as a TsvecInputError naming ``what`` (never the server's
    path; never a traceback to the user — it goes to the log)."""
    try:
        return fn(path)
    except TsvecInputError as e:
        msg = str(e).replace(str(path), what).replace(path.name, what)
        raise TsvecInputError(msg if what in msg else f"{what}: {msg}") from None
    except MemoryError:
        raise TsvecInputError(f"{what}: too large to read") from None
    except Exception as e:  # a parser bug must not reach the user as a traceback
        log.error("reading %s failed:\n%s", what, traceback.format_exc())
        raise TsvecInputError(f"{what}: cannot read the file ({describe_exception(e)})") from None


def check_parses(
    path: Path, shown: str, *, child: bool = False, timeout_s: float = 120.0,
    memory_mb: float = 3072.0,
) -> tuple[Any, Any]:  # fmt: skip
    """Parse an uploaded mesh / colored cloud: ``(mesh, None)`` or ``(None, cloud)``; on
    failure delete it and raise a clean error. With ``child`` the file is parsed in a child
    process limited to ``timeout_s`` and ``memory_mb`` (the header checks run here first)."""
    from tsvec_core import check_declared_counts, load_any, precheck_upload

    what = f"upload '{shown}'"
    try:
        if not child:
            loaded = user_errors(load_any, path, what)
        else:
            user_errors(precheck_upload, path, what)  # header checks: no child for those
            out = parse_in_child(path, shown=what, timeout_s=timeout_s, memory_mb=memory_mb)
            loaded = load_parsed(out)
        check_declared_counts(path, what)
    except BaseException:
        delete_upload(path)
        raise
    return loaded


def upload_source(path: Path) -> SceneSource:
    """The scene-menu entry of a stored upload ``<8 hex>-<safe name>``."""
    shown = path.name.split("-", 1)[-1]
    return SceneSource(
        key=f"upload:{path.name}",
        label=f"upload: {shown}"[:60],
        kind="upload",
        name=shown.rsplit(".", 1)[0],
        path=path,
        units="unitless",
        description=f"uploaded file {shown}",
    )


def delete_upload(path: Path) -> None:
    """Remove an upload and what its parse left beside it."""
    path.unlink(missing_ok=True)
    parsed_path(path).unlink(missing_ok=True)


class UploadShelf:
    """The uploads in the scene menu (oldest first), at most :data:`MAX_UPLOADS_LISTED`."""

    def __init__(self, upload_dir: Path) -> None:
        self.dir = upload_dir
        self._lock = threading.Lock()
        self._sources: list[SceneSource] = []

    @property
    def sources(self) -> list[SceneSource]:
        with self._lock:
            return list(self._sources)

    def add(self, path: Path, current_key: str | None) -> SceneSource:
        """List a stored upload; the oldest go (never the scene ``current_key`` loaded)."""
        src = upload_source(path)
        with self._lock:
            self._sources.append(src)
            while len(self._sources) > MAX_UPLOADS_LISTED:
                old = next((u for u in self._sources if u.key != current_key), None)
                if old is None:
                    break
                self._sources.remove(old)
                if old.path is not None:
                    delete_upload(old.path)
        return src

    def restore(self) -> None:
        """List the uploads kept from earlier runs (newest MAX_UPLOADS_LISTED) and enforce the
        cap on disk: older uploads, unfinished writes (``.part``) and parse results without
        their upload are deleted, so ``uploads/`` never grows across restarts."""
        files, removed = [], 0
        for p in self.dir.iterdir():
            if not p.is_file() or p.is_symlink():
                continue
            if p.name.endswith(PARSED_SUFFIX):
                if not p.with_name(p.name[: -len(PARSED_SUFFIX)]).is_file():
                    p.unlink(missing_ok=True)
                    removed += 1
            elif _UPLOAD_NAME.match(p.name) and p.suffix.lower() in MESH_EXTENSIONS:
                files.append(p)
            else:  # .part, .tmp, anything the studio did not write
                p.unlink(missing_ok=True)
                removed += 1
        files.sort(key=lambda p: p.stat().st_mtime)
        for p in files[:-MAX_UPLOADS_LISTED]:
            delete_upload(p)
            removed += 1
        with self._lock:
            self._sources = [upload_source(p) for p in files[-MAX_UPLOADS_LISTED:]]
            kept = len(self._sources)
        if removed or kept:
            extra = {"event": "uploads_restored", "count": kept, "removed": removed}
            log.info("uploads: %d kept, %d removed", kept, removed, extra=extra)
