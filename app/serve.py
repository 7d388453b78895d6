"""``tsvec serve``: start the planning studio (a viser web app) on this machine.

Run ``tsvec serve --help`` (or ``python -m app.serve --help``) for the options.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
from pathlib import Path

DEFAULT_DATA_DIR = "~/.local/share/tsvec"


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
        help="working folder: scene/SDF caches (cache/), uploads (uploads/), the JAX "
        "compilation cache (jax_cache/); benchmark scenes are also looked for in "
        "DATA_DIR/benchmark_scenes (default ~/.local/share/tsvec) [env TSVEC_STUDIO_DATA_DIR]",
    )
    p.add_argument(
        "--headless",
        action="store_true",
        help="do not open a browser; log to stdout (for servers and containers)",
    )
    p.add_argument(
        "--scene",
        default=None,
        help="scene to open on, e.g. 'pot', 'torus' or 'benchmark:bunny' (default: the pot)",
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
        default=50.0,
        help="largest mesh upload accepted, in MB (default 50)",
    )
    p.add_argument(
        "--no-warmup",
        action="store_true",
        help="do not compile the planner in the background at start-up",
    )
    p.add_argument("--verbose", "-v", action="store_true", help="debug logging")
    return p


def _setup_logging(verbose: bool) -> None:
    logging.basicConfig(
        stream=sys.stdout,
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(asctime)s %(levelname)-7s %(name)s: %(message)s",
        datefmt="%Y-%m-%dT%H:%M:%S",
    )


def _enable_jax_cache(data_dir: Path) -> None:
    """Persistent XLA compilation cache: the second start compiles much less."""
    try:
        import jax

        jax.config.update("jax_compilation_cache_dir", str(data_dir / "jax_cache"))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    except Exception as e:  # an old jax without these options: run without the cache
        logging.getLogger("tsvec.serve").warning("no JAX compilation cache: %s", e)


def serve_main(argv: list[str] | None = None) -> int:
    """Entry point of ``tsvec serve``; returns the process exit code."""
    args = build_parser().parse_args(argv)
    _setup_logging(args.verbose)
    log = logging.getLogger("tsvec.serve")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    data_dir = Path(args.data_dir).expanduser().resolve()
    try:
        data_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        print(f"tsvec serve: cannot create --data-dir {data_dir}: {e}", file=sys.stderr)
        return 2
    for name in ("port", "points", "eig", "sdf_steps"):
        v = getattr(args, name)
        if v is not None and v < (0 if name == "port" else 1):
            print(f"tsvec serve: --{name.replace('_', '-')} must be positive", file=sys.stderr)
            return 2
    _enable_jax_cache(data_dir)

    import dataclasses

    from app.studio.server import Studio, StudioOptions
    from tsvec_core._scene import SceneConfig
    from tsvec_core._sdf import SdfConfig

    scene_cfg = SceneConfig()
    if args.points:
        scene_cfg = dataclasses.replace(scene_cfg, n_points=args.points)
    if args.eig:
        scene_cfg = dataclasses.replace(scene_cfg, n_eig=args.eig)
    sdf_cfg = SdfConfig()
    if args.sdf_steps:
        sdf_cfg = dataclasses.replace(sdf_cfg, steps=args.sdf_steps)

    studio = Studio(
        StudioOptions(
            data_dir=data_dir,
            host=args.host,
            port=args.port,
            scene_config=scene_cfg,
            sdf_config=sdf_cfg,
            upload_cap_mb=args.max_upload_mb,
            initial_scene=args.scene,
            warmup=not args.no_warmup,
        )
    )
    print(f"tsvec studio running at {studio.url}  (data: {data_dir}; Ctrl+C stops)", flush=True)
    if args.host == "0.0.0.0":
        log.warning("listening on all interfaces: anyone who can reach this port can use it")
    if not args.headless:
        try:
            import webbrowser

            webbrowser.open(studio.url)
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
        log.info("shutting down")
        studio.close()
    return 0


def main() -> None:
    raise SystemExit(serve_main(sys.argv[1:]))


if __name__ == "__main__":
    main()
