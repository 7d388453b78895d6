"""The benchmark data for tests that need it, and their skip marks.

The folders come from the app's own resolution (:mod:`app.scenes`): ``$TSVEC_DATA_DIR`` /
``$TSVEC_MESH_DIR`` when set, else ``~/.local/share/tsvec`` (``tsvec data fetch``'s default) or
``../shared`` beside the checkout. Every test that reads benchmark files uses these marks, so a
fresh clone without the data skips them with a reason, and CI hides the data (both variables
pointed at an empty folder) to prove that nothing else needs it.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from app.scenes import benchmark_data_dir, mesh_data_dir
from tsvec_core import BENCHMARK_SCENES

DATA: Path | None = benchmark_data_dir()
MESHES: Path | None = mesh_data_dir()


def data_file(rel: str) -> Path | None:
    """A file of the data set by its path in ``tsvec data fetch``'s layout
    (``benchmark_scenes/...`` or ``meshes/...``), or None when its folder is unknown."""
    head, _, rest = rel.partition("/")
    root = {"benchmark_scenes": DATA, "meshes": MESHES}.get(head)
    return root / rest if root is not None else None


def _missing(paths: list[Path | None]) -> list[str]:
    return [str(p) for p in paths if p is None or not p.is_file()]


def data_marks(*rels: str, what: str = "benchmark data") -> list[pytest.MarkDecorator]:
    """Marks of a test that reads these files (``benchmark_scenes/...`` / ``meshes/...``): the
    ``data`` marker (``pytest -m data`` selects them; .ci/run runs them with the data) and a
    skip, with the reason, unless every file is present."""
    missing = _missing([data_file(r) for r in rels])
    reason = f"{what} not found ({', '.join(missing[:2])}{' …' if len(missing) > 2 else ''}); "
    reason += "set TSVEC_DATA_DIR / TSVEC_MESH_DIR or run `tsvec data fetch`"
    # TSVEC_REQUIRE_DATA=1 (.ci/run with the data present): missing files fail, never skip.
    skip = bool(missing) and not os.environ.get("TSVEC_REQUIRE_DATA")
    return [pytest.mark.data, pytest.mark.skipif(skip, reason=reason)]


def needs_files(*rels: str, what: str = "benchmark data"):
    """Decorator form of :func:`data_marks`."""
    marks = data_marks(*rels, what=what)

    def apply(fn):
        for m in marks:
            fn = m(fn)
        return fn

    return apply


def scene_marks(name: str) -> list[pytest.MarkDecorator]:
    """:func:`data_marks` of benchmark scene ``name``'s coloured PLY (for ``pytest.param``)."""
    return data_marks(f"benchmark_scenes/{BENCHMARK_SCENES[name][0]}", what=f"benchmark {name}")
