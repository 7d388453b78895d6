"""The benchmark data for tests that need it, and their skip marks.

The folders come from the app's own resolution (:mod:`app.scenes`): ``$TSVEC_DATA_DIR`` /
``$TSVEC_MESH_DIR`` when set, else ``~/.local/share/tsvec`` (``tsvec data fetch``'s default) or
``../shared`` beside the checkout. Every test that reads benchmark files uses these marks, so a
fresh clone without the data skips them with a reason, and CI hides the data (both variables
pointed at an empty folder) to prove that nothing else needs it.
"""

from __future__ import annotations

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


def needs_files(*rels: str, what: str = "benchmark data") -> pytest.MarkDecorator:
    """Skip unless every file (``benchmark_scenes/...`` / ``meshes/...``) is present."""
    missing = _missing([data_file(r) for r in rels])
    reason = f"{what} not found ({', '.join(missing[:2])}{' …' if len(missing) > 2 else ''}); "
    reason += "set TSVEC_DATA_DIR / TSVEC_MESH_DIR or run `tsvec data fetch`"
    return pytest.mark.skipif(bool(missing), reason=reason)


def needs_scene(name: str) -> pytest.MarkDecorator:
    """Skip unless benchmark scene ``name``'s coloured PLY is present."""
    return needs_files(f"benchmark_scenes/{BENCHMARK_SCENES[name][0]}", what=f"benchmark {name}")


#: Every benchmark scene's coloured PLY.
needs_all_scenes = needs_files(
    *(f"benchmark_scenes/{ply}" for ply, _, _ in BENCHMARK_SCENES.values())
)
#: Every benchmark scene's SDF mesh (``restricted/`` ones excluded: not in every copy).
needs_all_meshes = needs_files(
    *(f"meshes/{m}" for _, m, _ in BENCHMARK_SCENES.values() if not m.startswith("restricted/")),
    what="benchmark meshes",
)
