"""The Scene tab's actions: the scene list, loading a scene, uploads, units and size.

GUI callbacks land here (viser's pool). Loading submits a job to the worker (latest request
wins; the old scene stays usable until the new one is ready); an upload is checked and parsed
at once (app/studio/uploads.py) so that a bad file never reaches the worker. Units and size
rescale the session's scene (the object frame is unchanged) and signal the drawing thread.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import viser

from tsvec_core import TsvecInputError

from .catalog import (
    UNITS,
    SceneSource,
    benchmark_sources,
    builtin_sources,
    safe_upload_name,
    store_upload,
)
from .jobs import load_scene, min_scene_points, train_scene_sdf
from .pump import Pump
from .session import Session
from .ui import MAX_SIZE, MIN_SIZE, StudioUI
from .uploads import UploadShelf, check_parses, delete_upload
from .worker import Worker


class SceneDesk:
    """The Scene tab's callbacks and the studio's scene API.

    Args:
        studio: the studio whose ``ui``, ``session``, ``worker``, ``pump``, ``uploads``,
            ``options``, folders and base scene/SDF configs this desk uses.
    """

    def __init__(self, studio: Any) -> None:
        self._ui: StudioUI = studio.ui
        self._session: Session = studio.session
        self._worker: Worker = studio.worker
        self._pump: Pump = studio.pump
        self._uploads: UploadShelf = studio.uploads
        self._options = studio.options
        self._notify: Callable[..., None] = studio.notify
        self._fit_radius: Callable[[], None] = studio.brush.fit_radius_slider
        self._data_dir: Path = studio.data_dir
        self._cache_dir: Path = studio.cache_dir
        self._upload_dir: Path = studio.upload_dir
        self._scene_config = studio.scene_config
        self._sdf_config = studio.sdf_config
        self.sources: list[SceneSource] = []  # built-in and benchmark scenes (uploads apart)

    def wire(self, guard: Callable[[str], Callable]) -> None:
        """Attach the Scene tab's callbacks (loading, upload, units)."""
        g, ui = guard, self._ui
        ui.load_btn.on_click(g("Load scene")(lambda e: self.load_selected()))
        ui.upload_btn.on_upload(g("Upload")(self.on_upload))
        ui.units_btn.on_click(g("Units")(lambda e: self.apply_units()))

    def say(self, text: str) -> None:
        """A message in the status line (until the next job reports)."""
        self._pump.post(("text", self._ui.status, text))

    def refresh_sources(self) -> None:
        self.sources = builtin_sources(self._options.mesh_dir) + benchmark_sources(self._data_dir)
        self._ui.source_dd.options = [s.label for s in self.all_sources()] or ["(none)"]

    def all_sources(self) -> list[SceneSource]:
        return self.sources + self._uploads.sources

    def source_by_label(self, label: str) -> SceneSource | None:
        for s in self.all_sources():
            if s.label == label or s.key == label or s.name == label:
                return s
        return None

    def load_selected(self) -> None:
        src = self.source_by_label(self._ui.source_dd.value)
        if src is None:
            raise TsvecInputError("choose a scene in the list first (or upload a mesh)")
        self.load_source(src)

    def on_upload(self, event) -> None:
        f = self._ui.upload_btn.value
        self.upload_mesh(f.name, f.content)

    def upload_mesh(self, filename: str, content: bytes) -> int:
        """What the upload button does: check, store, list and load a mesh file.

        Raises TsvecInputError at once for a bad name, type, size or a file that does not parse
        (it is deleted; the current scene stays); scene-preparation errors arrive later as a
        notification from the worker. Returns the job id.
        """
        f = viser.UploadedFile(filename, content)
        path = store_upload(self._upload_dir, f.name, f.content, self._options.upload_cap_mb)
        shown = safe_upload_name(f.name)
        o = self._options
        # A large file is parsed in a child process (bounded time and memory; the GIL stays
        # free for the event loop); the scene job reuses what it parsed.
        child = len(f.content) > float(o.parse_inline_mb) * 1e6
        mesh, cloud = check_parses(path, shown, child=child, timeout_s=o.parse_timeout_s,
                                   memory_mb=o.parse_memory_mb)  # fmt: skip
        if cloud is not None:
            need = min_scene_points(self._current_scene_config())
            if len(cloud.points) < need:
                delete_upload(path)
                raise TsvecInputError(
                    f"upload '{shown}': a cloud of {len(cloud.points)} points is too small: "
                    f"these settings need at least {need} (Preparation → Eigenfunctions + 2, "
                    "and the footprint's neighbours); upload a denser cloud or lower them"
                )
        del mesh, cloud
        p = self._session.prepared
        src = self._uploads.add(path, current_key=None if p is None else p.source.key)
        self.refresh_sources()
        self._ui.source_dd.value = src.label
        self._notify("Upload", f"{shown}: {len(f.content) / 1e6:.2f} MB received, preparing…")
        return self.load_source(src)

    def _current_scene_config(self) -> Any:
        return dataclasses.replace(self._scene_config, n_points=int(self._ui.npts_num.value),
                                   n_eig=int(self._ui.neig_num.value))  # fmt: skip

    def load_source(self, src: SceneSource) -> int:
        """Prepare a scene in the background (latest request wins; the old scene stays usable
        until the new one is ready). Returns the worker job id."""
        gen = self._session.next_generation()
        scene_cfg = self._current_scene_config()
        sdf_cfg = dataclasses.replace(self._sdf_config, steps=int(self._ui.sdf_steps_num.value))
        cache = self._cache_dir
        min_child = int(self._options.prepare_child_min_points)
        in_child = 0 < min_child <= int(scene_cfg.n_points)

        def job(ctx):
            prepared = load_scene(ctx, src, generation=gen, scene_config=scene_cfg,
                                  cache_dir=cache, in_child=in_child)  # fmt: skip
            ctx.check_cancelled()
            ctx.progress("Scene ready to paint; training the SDF…", payload=prepared)
            return train_scene_sdf(ctx, prepared, sdf_config=sdf_cfg, cache_dir=cache)

        self.say(f"Preparing **{src.label}**…")
        return self._worker.submit(
            "scene", f"Preparing '{src.label}'", job, preempts=("plan", "warmup")
        )

    def apply_units(self) -> None:
        p = self._session.prepared
        if p is None:
            raise TsvecInputError("no scene loaded")
        units, size = self._ui.units_dd.value, float(self._ui.size_num.value)
        if not (np.isfinite(size) and MIN_SIZE <= size <= MAX_SIZE):
            raise TsvecInputError(
                f"Longest side must be a number in [{MIN_SIZE:g}, {MAX_SIZE:g}], got {size:g}"
            )
        if units not in UNITS:
            raise TsvecInputError(f"Units must be one of {', '.join(UNITS)}, got {units!r}")
        self._session.rescale(p, units, size)
        self._fit_radius()
        self._pump.mark("scene_md", "results")
        self._notify("Units", f"Scene is now {size:g} {units} along its longest side.")
