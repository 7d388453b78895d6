"""``tsvec serve``: start the planning studio (a viser web app) on this machine.

Run ``tsvec serve --help`` (or ``python -m app.serve --help``) for the options.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import logging
import os
import signal
import sys
import threading
from pathlib import Path

from app import defaults

DEFAULT_DATA_DIR = defaults.STUDIO_DATA_DIR


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="tsvec serve",
        description=(
            "Start the tsvec planning studio: load a mesh, paint the region of interest in the "
            "browser, plan coverage trajectories live in a background worker, inspect the "
            "results and download the trajectory. Open the printed address in a browser."
        ),
    )
    p.add_argument(
        "--host",
        default=os.environ.get("TSVEC_HOST", "127.0.0.1"),
        help="address to listen on; 0.0.0.0 exposes the studio to the network (containers) "
        "(default 127.0.0.1) [env TSVEC_HOST]",
    )
    p.add_argument(
        "--port",
        type=int,
        default=int(os.environ.get("TSVEC_PORT", "8080")),
        help="TCP port; if it is taken the next free one is used (the address is printed); "
        "0 picks any free port (default 8080) [env TSVEC_PORT]",
    )
    p.add_argument(
        "--data-dir",
        default=os.environ.get("TSVEC_STUDIO_DATA_DIR", DEFAULT_DATA_DIR),
        help="working folder: uploads (uploads/), results (results/), status.json; "
        "benchmark scenes are also looked for in DATA_DIR/benchmark_scenes "
        "(default ~/.local/share/tsvec) [env TSVEC_STUDIO_DATA_DIR]",
    )
    p.add_argument(
        "--cache-dir",
        default=None,
        help="scene/SDF caches, shared with tsvec plan and tsvec bench; the JAX compilation "
        f"cache is its jax/ folder [env TSVEC_CACHE_DIR, TSVEC_JAX_CACHE] (default "
        f"{defaults.cache_dir()})",
    )
    p.add_argument(
        "--headless",
        action="store_true",
        default=os.environ.get("TSVEC_HEADLESS", "") not in ("", "0", "false", "no"),
        help="do not open a browser; log one key=value line per event to stdout (servers and "
        "containers) [env TSVEC_HEADLESS=1]",
    )
    p.add_argument(
        "--log-format",
        choices=("text", "kv", "json"),
        default=os.environ.get("TSVEC_LOG_FORMAT") or None,
        help="log lines: 'kv' (ts=… level=… logger=… msg=\"…\" key=value…), 'json' (one JSON "
        "object per line) or 'text' (default: kv with --headless, else text) "
        "[env TSVEC_LOG_FORMAT]",
    )
    p.add_argument(
        "--max-runs",
        type=int,
        default=int(os.environ.get("TSVEC_MAX_RUNS", "50")),
        help="runs kept in memory and listed (older results stay on disk in DATA_DIR/results) "
        "(default 50) [env TSVEC_MAX_RUNS]",
    )
    p.add_argument(
        "--scene",
        default=None,
        help="scene to open on: builtin:NAME, bench:NAME or a bare NAME (the benchmark scene "
        "when both exist), e.g. 'pot', 'builtin:torus' or 'bench:bunny' (default: the pot)",
    )
    p.add_argument(
        "--points",
        type=int,
        default=None,
        help="cloud points per scene (default: the core's SceneConfig; fewer is faster)",
    )
    p.add_argument(
        "--eig",
        type=int,
        default=None,
        help="Laplacian eigenfunctions per scene (default: the core's SceneConfig)",
    )
    p.add_argument(
        "--sdf-steps",
        type=int,
        default=None,
        help="neural SDF training steps (default: the core's SdfConfig)",
    )
    p.add_argument(
        "--max-upload-mb",
        type=float,
        default=float(os.environ.get("TSVEC_MAX_UPLOAD_MB", "50")),
        help="largest mesh upload accepted, in MB (default 50) [env TSVEC_MAX_UPLOAD_MB]",
    )
    p.add_argument(
        "--token",
        default=os.environ.get("TSVEC_TOKEN") or None,
        help="access token browsers must present once (open http://HOST:PORT/?token=TOKEN; "
        "it is then kept in a cookie). Required for any non-loopback --host: a random one is "
        "generated and printed when not given; optional on 127.0.0.1 [env TSVEC_TOKEN]",
    )
    p.add_argument(
        "--allow-origin",
        action="append",
        default=[o for o in os.environ.get("TSVEC_ALLOW_ORIGINS", "").split(",") if o.strip()],
        metavar="ORIGIN",
        help="a browser origin allowed besides the studio's own address, e.g. the public "
        "https://studio.example.org of a reverse proxy (repeatable) "
        "[env TSVEC_ALLOW_ORIGINS, comma-separated]",
    )
    p.add_argument(
        "--no-warmup",
        action="store_true",
        help="do not compile the planner in the background at start-up",
    )
    p.add_argument("--verbose", "-v", action="store_true", help="debug logging")
    return p


_RECORD_FIELDS = set(vars(logging.LogRecord("", 0, "", 0, "", (), None))) | {
    "message",
    "asctime",
    "taskName",
}


def _extras(record: logging.LogRecord) -> dict:
    """Fields passed with ``log.info(..., extra={...})`` (event=…, result_id=…)."""
    return {k: v for k, v in vars(record).items() if k not in _RECORD_FIELDS}


def _iso(t: float) -> str:
    return _dt.datetime.fromtimestamp(t).astimezone().isoformat(timespec="milliseconds")


def _kv_value(v) -> str:
    s = str(v)
    if s and all(c.isalnum() or c in "._-:/+@" for c in s):
        return s
    return json.dumps(s, ensure_ascii=False)


class KeyValueFormatter(logging.Formatter):
    """One line per event: ``ts=… level=info logger=tsvec.studio msg="…" key=value …``.

    Values with spaces or quotes are JSON-quoted, so a line splits unambiguously on spaces
    outside quotes; a traceback goes into one quoted ``exc=`` field (never extra lines).
    """

    def format(self, record: logging.LogRecord) -> str:
        ts = _iso(record.created)
        parts = [
            f"ts={ts}",
            f"level={record.levelname.lower()}",
            f"logger={record.name}",
            f"msg={json.dumps(record.getMessage(), ensure_ascii=False)}",
        ]
        parts += [f"{k}={_kv_value(v)}" for k, v in _extras(record).items()]
        if record.exc_info:
            parts.append(f"exc={json.dumps(self.formatException(record.exc_info))}")
        return " ".join(parts)


class JsonFormatter(logging.Formatter):
    """One JSON object per line: ``{"ts", "level", "logger", "msg", …extras, "exc"?}``."""

    def format(self, record: logging.LogRecord) -> str:
        doc = {
            "ts": _iso(record.created),
            "level": record.levelname.lower(),
            "logger": record.name,
            "msg": record.getMessage(),
        }
        doc.update({k: v if isinstance(v, int | float | bool) else str(v)
                    for k, v in _extras(record).items()})  # fmt: skip
        if record.exc_info:
            doc["exc"] = self.formatException(record.exc_info)
        return json.dumps(doc, ensure_ascii=False)


class TextFormatter(logging.Formatter):
    """``time level logger: message key=value…`` for a terminal."""

    def __init__(self) -> None:
        super().__init__("%(asctime)s %(levelname)-7s %(name)s: %(message)s", "%Y-%m-%dT%H:%M:%S")

    def format(self, record: logging.LogRecord) -> str:
        line = super().format(record)
        ex = _extras(record)
        return line + ("".join(f" {k}={_kv_value(v)}" for k, v in ex.items()) if ex else "")


def _setup_logging(verbose: bool, fmt: str = "text") -> None:
    handler = logging.StreamHandler(sys.stdout)
    handler.setFormatter({"kv": KeyValueFormatter, "json": JsonFormatter}.get(fmt, TextFormatter)())
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    root.addHandler(handler)
    root.setLevel(logging.DEBUG if verbose else logging.INFO)
    # Third-party chatter (jax compilation cache, websockets handshakes) only when asked.
    for noisy in ("jax", "websockets", "absl", "matplotlib", "trimesh"):
        logging.getLogger(noisy).setLevel(logging.DEBUG if verbose else logging.WARNING)


def _enable_jax_cache(cache_dir: Path) -> None:
    """Persistent XLA compilation cache (``$TSVEC_JAX_CACHE`` or CACHE_DIR/jax, the one
    ``tsvec plan`` and ``tsvec bench`` use): the second start compiles much less."""
    if defaults.enable_jax_cache(defaults.jax_cache_dir(cache_dir)) is None:
        logging.getLogger("tsvec.serve").warning("no JAX compilation cache in this JAX")
    # The planner's executables too: a warm start's JIT warm-up then skips tracing them.
    defaults.enable_executable_cache(cache_dir)
    defaults.enable_native_cache(cache_dir)


def _make_studio(Studio, StudioOptions, data_dir: Path, args, scene_cfg, sdf_cfg):
    return Studio(
        StudioOptions(
            data_dir=data_dir,
            host=args.host,
            port=args.port,
            scene_config=scene_cfg,
            sdf_config=sdf_cfg,
            upload_cap_mb=args.max_upload_mb,
            initial_scene=args.scene,
            warmup=not args.no_warmup,
            max_runs=args.max_runs,
            cache_dir=Path(args.cache_dir).expanduser() if args.cache_dir else None,
            token=args.token,
            allow_origins=tuple(args.allow_origin),
        )
    )


def serve_main(argv: list[str] | None = None) -> int:
    """Entry point of ``tsvec serve``; returns the process exit code."""
    args = build_parser().parse_args(argv)
    log_format = args.log_format or ("kv" if args.headless else "text")
    _setup_logging(args.verbose, log_format)
    log = logging.getLogger("tsvec.serve")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    data_dir = Path(args.data_dir).expanduser().resolve()
    try:
        data_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        print(f"tsvec serve: cannot create --data-dir {data_dir}: {e}", file=sys.stderr)
        return 2
    for name in ("port", "points", "eig", "sdf_steps", "max_runs"):
        v = getattr(args, name)
        if v is not None and v < (0 if name == "port" else 1):
            print(f"tsvec serve: --{name.replace('_', '-')} must be positive", file=sys.stderr)
            return 2
    if args.port > 65535:
        print("tsvec serve: --port must be at most 65535", file=sys.stderr)
        return 2
    if not (0 < args.max_upload_mb <= 4096):
        print("tsvec serve: --max-upload-mb must be in (0, 4096]", file=sys.stderr)
        return 2
    if not args.host.strip():
        print("tsvec serve: --host is empty", file=sys.stderr)
        return 2
    from app.studio.access import AccessPolicy

    try:  # checked here so that a bad --token / --allow-origin is one line, not a traceback
        AccessPolicy.create(args.host, 0, args.token, args.allow_origin)
    except ValueError as e:
        print(f"tsvec serve: {e}", file=sys.stderr)
        return 2
    cache_dir = Path(args.cache_dir).expanduser() if args.cache_dir else defaults.cache_dir()
    _enable_jax_cache(cache_dir)

    import dataclasses

    from app.studio.server import Studio, StudioOptions
    from tsvec_core import SceneConfig, SdfConfig

    scene_cfg = SceneConfig()
    if args.points:
        scene_cfg = dataclasses.replace(scene_cfg, n_points=args.points)
    if args.eig:
        scene_cfg = dataclasses.replace(scene_cfg, n_eig=args.eig)
    sdf_cfg = SdfConfig()
    if args.sdf_steps:
        sdf_cfg = dataclasses.replace(sdf_cfg, steps=args.sdf_steps)

    import contextlib
    import io

    # viser prints a banner box on start; structured logs keep stdout one line per event.
    banner = io.StringIO()
    quiet = contextlib.redirect_stdout(banner) if log_format != "text" else contextlib.nullcontext()
    with quiet:
        studio = _make_studio(Studio, StudioOptions, data_dir, args, scene_cfg, sdf_cfg)
    if banner.getvalue().strip():
        log.debug("viser banner: %s", " ".join(banner.getvalue().split()))
    if log_format == "text":
        # One write: print() writes the text and its newline separately, and the worker's
        # first log line (already running) could land between the two.
        sys.stdout.write(
            f"tsvec studio running at {studio.access_url}  (data: {data_dir}; Ctrl+C stops)\n"
        )
        sys.stdout.flush()
    log.info(
        "listening",
        extra={
            "event": "listening",
            "url": studio.access_url,
            "host": args.host,
            "port": studio.port,
            "data_dir": str(data_dir),
            "pid": os.getpid(),
        },
    )
    if studio.access.token is not None and not args.token:
        log.warning(
            "listening on %s: browsers need the access token in the printed address (set "
            "--token / TSVEC_TOKEN to choose a stable one)",
            args.host,
            extra={"event": "token_generated"},
        )
    if not args.headless:
        try:
            import webbrowser

            webbrowser.open(studio.access_url)
        except Exception:
            pass

    stop = threading.Event()

    def _stop(signum, frame):
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            signal.signal(sig, _stop)
        except ValueError:  # not the main thread (embedded use)
            pass
    try:
        while not stop.wait(0.5):
            pass
    finally:
        log.info("shutting down", extra={"event": "shutdown"})
        studio.close()
    return 0


def main() -> None:
    raise SystemExit(serve_main(sys.argv[1:]))


if __name__ == "__main__":
    main()
