"""How to run the studio: :class:`StudioOptions` (what ``tsvec serve`` passes to ``Studio``)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from .catalog import DEFAULT_UPLOAD_CAP_MB, STATIC_MESH_DIR


@dataclasses.dataclass
class StudioOptions:
    """How to run the studio.

    Attributes:
        data_dir: working folder: ``uploads/``, ``results/``, ``status.json``.
        cache_dir: scene + SDF caches; None = the folder ``tsvec plan`` and ``tsvec bench`` use
            too (:func:`app.defaults.cache_dir`), so a scene prepared by one is not prepared
            again by the other.
        host, port: where to listen (port 0 picks a free port).
        scene_config, sdf_config: core preparation settings (None: the core's defaults).
        upload_cap_mb: largest accepted upload.
        initial_scene: scene key or name to open on (None: the built-in pot, else the first
            entry; "" opens on no scene).
        warmup: compile the planner in the background once the first scene is ready.
        plan_defaults: overrides for the Plan tab's initial values (``n_particles``, ``iters``,
            ``steps``, ``chunk`` …), e.g. small values for tests.
        mesh_dir: folder of built-in meshes (``static_meshes/``).
        draw_hz: live redraw rate of the plan (>= 2 so updates arrive at least every 0.5 s).
        max_runs, max_runs_mb: runs kept in memory (the run list); older ones are dropped from
            memory (their result folders stay on disk). At start the newest ``max_runs`` stored
            results are listed.
        persist: write every finished run to ``data_dir/results/`` (see app/studio/results.py).
        heartbeat_s: period of ``data_dir/status.json`` (worker liveness for health checks;
            0 disables it).
        token: access token (app/studio/access.py); None: none on a loopback bind, a fresh
            random one on any other bind (``Studio.access_url`` carries it).
        allow_origins: browser origins allowed besides the studio's own (reverse proxies).
        worker_stall_s: ``/healthz`` fails when a job has not reported for this long.
        health_timeout_s: how long ``/healthz`` waits for its own websocket's full state.
        upload_inflight_mb: bytes of all unfinished uploads together (None: twice
            ``upload_cap_mb``); an upload that would go over is refused when it starts.
        upload_stall_s: an unfinished upload that sends nothing for this long is dropped.
        parse_inline_mb, parse_timeout_s, parse_memory_mb: uploads larger than
            ``parse_inline_mb`` are parsed in a child process limited to that time and memory.
        prepare_child_min_points: scenes of at least this many points are prepared in a
            child process that a newer Load / shutdown kills (0: always in the worker).
    """

    data_dir: Path
    host: str = "127.0.0.1"
    port: int = 8080
    scene_config: Any = None
    sdf_config: Any = None
    upload_cap_mb: float = DEFAULT_UPLOAD_CAP_MB
    initial_scene: str | None = None
    warmup: bool = True
    plan_defaults: dict[str, Any] = dataclasses.field(default_factory=dict)
    mesh_dir: Path = STATIC_MESH_DIR
    draw_hz: float = 4.0
    label: str = "tsvec studio"
    max_runs: int = 50
    max_runs_mb: float = 1024.0
    persist: bool = True
    heartbeat_s: float = 5.0
    token: str | None = None
    allow_origins: tuple[str, ...] = ()
    worker_stall_s: float = 900.0
    health_timeout_s: float = 4.0
    upload_inflight_mb: float | None = None
    upload_stall_s: float = 120.0
    parse_inline_mb: float = 1.0
    prepare_child_min_points: int = 5000
    parse_timeout_s: float = 120.0
    parse_memory_mb: float = 3072.0
    cache_dir: Path | None = None
