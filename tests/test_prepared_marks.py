"""Prepared-scene marks (app/studio/prepared_marks.py): a scene prepared before in a cache
folder skips the preparation child; any change of the file or the settings needs it again."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from app.studio import jobs
from app.studio.catalog import SceneSource
from app.studio.prepared_marks import mark_prepared, prepared_before
from tsvec_core import SceneConfig


def _source(path: Path) -> SceneSource:
    return SceneSource(key=f"upload:{path.name}", label=path.name, kind="upload",
                       name=path.stem, path=path)  # fmt: skip


def test_mark_follows_file_and_settings(tmp_path):
    mesh = tmp_path / "a.obj"
    mesh.write_text("v 0 0 0\n")
    src, cfg, cache = _source(mesh), SceneConfig(), tmp_path / "cache"
    assert not prepared_before(src, cfg, cache)
    mark_prepared(src, cfg, cache)
    assert prepared_before(src, cfg, cache)
    assert not prepared_before(src, dataclasses.replace(cfg, n_points=cfg.n_points + 1), cache)
    assert not prepared_before(src, cfg, tmp_path / "other-cache")
    st = mesh.stat()
    os.utime(mesh, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # the file changed
    assert not prepared_before(src, cfg, cache)
    no_file = dataclasses.replace(src, path=None)
    mark_prepared(no_file, cfg, cache)  # nothing to identify: never marked
    assert not prepared_before(no_file, cfg, cache)


class _Ctx:
    cancelled = False

    def progress(self, *a, **k) -> None:
        pass

    def check_cancelled(self) -> None:
        pass


def test_marked_scene_skips_the_child(tmp_path, monkeypatch):
    import app.studio.prepare_child as pc

    calls = []
    monkeypatch.setattr(pc, "prepare_in_child", lambda *a, **k: calls.append(a))
    src = _source(tmp_path / "b.obj")
    src.path.write_text("v 0 0 0\n")
    cfg, cache = SceneConfig(n_points=500, n_eig=8), tmp_path / "cache"

    def fake_scene(mesh, **kw):
        return "scene"

    import tsvec_core

    monkeypatch.setattr(tsvec_core, "scene_from_mesh", fake_scene)
    monkeypatch.setattr("app.studio.parse_child.load_upload", lambda p: ("mesh", None))
    for expected_calls in (1, 1):  # the first load runs the child and marks; the second not
        p = jobs.load_scene(_Ctx(), src, generation=1, scene_config=cfg, cache_dir=cache,
                            in_child=True)  # fmt: skip
        assert p.scene == "scene"
        assert len(calls) == expected_calls
